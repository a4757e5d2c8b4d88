"""`make sweep`'s path on a tiny scale: the quick preset through the MPI launcher, then the
report over its sweep directory; and every preset and group composes."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import pytest
from conftest import ROOT, TINY, app_env, run_app
from omegaconf import OmegaConf

from octosweep.config import compose

CONF = ROOT / "conf"


@pytest.mark.parametrize("experiment", sorted(p.stem for p in (CONF / "experiment").glob("*.yaml")))
def test_every_experiment_preset_composes(experiment):
    cfg = compose(f"+experiment={experiment}")
    assert cfg.name == experiment


SEARCHES = sorted(p.stem for p in (CONF / "search").glob("*.yaml"))
PRESETS = [f"experiment/{p.stem}" for p in sorted((CONF / "experiment").glob("*.yaml"))] + [
    f"search/{s}" for s in SEARCHES
]


def compose_with_hydra(*overrides: str):
    """compose() with the hydra node kept (its launcher, sweep dir), resolved as the app's."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    from octosweep.config import CONF_DIR, register_schema

    register_schema()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return hydra_compose(config_name="config", overrides=list(overrides), return_hydra_config=True)


@pytest.mark.parametrize("search", SEARCHES)
def test_every_search_preset_composes(search):
    cfg = compose_with_hydra(f"+search={search}")
    assert cfg.name.startswith(("tune_", search))
    assert cfg.hydra.sweeper.study_name == cfg.name
    assert cfg.hydra.sweep.dir == f"multirun/{cfg.name}"


def make_tune_dir(*variables: str) -> str:
    """What `make tune-dir` prints: the sweep directory `make tune` reads its results from
    (run with this interpreter, and without setting .venv up again)."""
    proc = subprocess.run(
        ["make", "-s", "--no-print-directory", "-o", ".venv/.setup-stamp", "tune-dir", f"PY={sys.executable}",
         *variables],
        cwd=ROOT, env=app_env(), capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.strip()


@pytest.mark.parametrize("search", SEARCHES)
def test_make_tune_reads_the_sweep_dir_of_every_search(search):
    # solve_fast and thesis_random_search are not named tune_<file>: the Makefile asks Hydra.
    assert make_tune_dir(f"SEARCH={search}") == compose_with_hydra(f"+search={search}").hydra.sweep.dir


def test_make_tune_prints_the_results_of_the_sweep_it_ran(tmp_path):
    sweep = tmp_path / "sweep"
    # One test seed and one baseline: the validation's wiring, not its statistics.
    validation = ["hydra.sweeper.validation.test_seeds=[0]", "~hydra.sweeper.validation.baselines.her_fast"]
    args = [*TINY, "epochs=1", "hydra.sweeper.n_trials=1", f"hydra.sweep.dir={sweep}", *validation]
    assert make_tune_dir("SEARCH=quick", f"ARGS={' '.join(args)}") == str(sweep)
    proc = subprocess.run(
        ["make", "-s", "--no-print-directory", "-o", ".venv/.setup-stamp", "tune", f"PY={sys.executable}",
         "SEARCH=quick", f"ARGS={' '.join(args)}"],
        cwd=ROOT, env=app_env(), capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    results = sweep / "optimization_results.yaml"
    assert f"{results}:" in proc.stdout
    assert results.read_text().strip() in proc.stdout
    # It ends with the best trial validated on the search's test seeds beside its baselines.
    page = (sweep / "validation" / "README.md").read_text()
    assert "her_ddpg" in page and "incumbent" in page


@pytest.mark.parametrize("preset", PRESETS)
def test_every_preset_runs_its_jobs_through_the_local_launcher(preset):
    import yaml

    preset_yaml = yaml.safe_load((CONF / f"{preset}.yaml").read_text())
    group, name = preset.split("/")
    cfg = compose_with_hydra(f"+{group}={name}")
    assert cfg.hydra.runtime.choices["hydra/launcher"] == "local"
    # ranks and max_parallel are conf/hydra/launcher/local.yaml's, written there once, except
    # that a search whose trials run several members runs them all at once (the pruner
    # judges them together), in this preset or in the one it extends.
    launcher = preset_yaml.get("hydra", {}).get("launcher", {})
    assert set(launcher) <= {"max_parallel"}
    sweeper = cfg.hydra.sweeper
    members = sweeper.get("seeds_per_trial", 1) * max(1, len(sweeper.get("variants") or []))
    expected = members if members > 1 and sweeper.get("pruner", {}).get("name") == "hyperband" else 2
    assert (cfg.hydra.launcher.max_parallel, cfg.hydra.launcher.ranks) == (expected, 1)


def test_local_is_the_mpi_launcher_with_this_machines_defaults_and_mpi_still_works():
    local = compose_with_hydra("hydra/launcher=local").hydra.launcher
    old = compose_with_hydra("hydra/launcher=mpi").hydra.launcher
    assert local._target_ == old._target_ == "hydra_plugins.octosweep_mpi_launcher.launcher.MpiLauncher"
    assert (local.max_parallel, local.ranks) == (2, 1)
    assert (old.max_parallel, old.ranks) == (1, None)  # the registered node's own defaults
    assert compose_with_hydra("hydra/launcher=local", "hydra.launcher.max_parallel=4").hydra.launcher.max_parallel == 4


@pytest.mark.parametrize("budget", sorted(p.stem for p in (CONF / "budget").glob("*.yaml")))
def test_a_budget_applies_with_or_without_a_preset(budget):
    import yaml

    values = yaml.safe_load((CONF / "budget" / f"{budget}.yaml").read_text())
    expected = (values["epochs"], values["protocol"]["n_cycles"])
    assert (compose(f"budget={budget}").epochs, compose(f"budget={budget}").protocol.n_cycles) == expected
    on_a_preset = compose("+experiment=walls_long", f"budget={budget}", "task=wall_near")
    assert (on_a_preset.epochs, on_a_preset.protocol.n_cycles) == expected
    with_a_search = compose("+search=office", f"budget={budget}")
    assert (with_a_search.epochs, with_a_search.protocol.n_cycles) == expected


def test_no_budget_keeps_the_schemas_epochs_and_cycles():
    from octosweep.config import Config

    cfg = compose()
    assert (cfg.epochs, cfg.protocol.n_cycles) == (Config.epochs, Config().protocol.n_cycles)
    assert compose_with_hydra().hydra.runtime.choices["budget"] is None


@pytest.mark.parametrize("cell", sorted(p.stem for p in (CONF / "cell").glob("*.yaml")))
def test_every_cell_sets_its_task_reward_and_observation(cell):
    cfg = compose(f"+cell={cell}")
    if cell.startswith("random_direction_"):
        reward, observation = cell.removeprefix("random_direction_").split("_")
        assert (cfg.task.name, cfg.reward_type, cfg.observation_type) == ("RandomDirection", reward, observation)
    else:
        # docs/environments.md, Tasks: the room and office tasks ran with sparse reward and continuous observation.
        assert cfg.task.name == compose(f"task={cell}").task.name
        assert (cfg.reward_type, cfg.observation_type) == ("sparse", "continuous")


def test_thesis_repro_is_the_grid_in_three_frames():
    import itertools

    import yaml

    params = yaml.safe_load((CONF / "experiment" / "thesis_repro.yaml").read_text())["hydra"]["sweeper"]["params"]
    values = {key: str(v).split(",") for key, v in params.items()}
    assert set(values["+cell"]) == {p.stem for p in (CONF / "cell").glob("*.yaml")}  # 6 tasks + 4 RandomDirection
    assert values["goal_frame"] == ["thesis", "relative", "absolute"]
    assert values["seed"] == ["0", "1", "2", "3", "4"]
    assert len(list(itertools.product(*values.values()))) == 150
    budgets = {b: compose("+experiment=thesis_repro", f"budget={b}") for b in ("two_hours", "thesis", "smoke")}
    assert [(c.epochs, c.protocol.n_cycles) for c in budgets.values()] == [(15, 10), (100, 50), (2, 2)]
    assert compose("+experiment=thesis_repro").epochs == 15  # two_hours is the default


@pytest.mark.parametrize("task", sorted(p.stem for p in (CONF / "task").glob("*.yaml")))
def test_every_task_config_names_a_registered_id(task):
    import gymnasium as gym

    import envs  # noqa: F401

    cfg = compose(f"task={task}")
    spec = gym.spec(cfg.task.id)
    assert spec.max_episode_steps == cfg.task.max_episode_steps


@pytest.mark.parametrize("tuned", sorted(p.stem for p in (CONF / "tuned").glob("*.yaml")))
def test_every_tuned_file_names_an_agent_and_a_task(tuned):
    # A misspelt name would never apply (the defaults entry is optional), so say so here.
    pairs = {f"{a.stem}_{t.stem}" for a in (CONF / "agent").glob("*.yaml") for t in (CONF / "task").glob("*.yaml")}
    assert tuned in pairs
    # The run's config.yaml and its report's label name the file that applied.
    assert OmegaConf.load(CONF / "tuned" / f"{tuned}.yaml").tuned == tuned


def test_a_tuned_file_applies_to_its_agent_on_its_task_only():
    def share(*overrides: str) -> float:
        return compose(*overrides).protocol.rollout_share

    # conf/tuned/: her_fast's short rollouts longer on WallBlind, and more of them on RandomDirection.
    assert share("agent=her_fast", "task=wall_blind") == share("agent=her_fast", "+cell=wall_blind") == 0.5
    assert share("+experiment=time_to_solve", "agent=her_fast", "+cell=wall_blind") == 0.5
    assert share("agent=her_fast", "task=wall_far") == 0.2
    assert share("agent=her_ddpg", "task=wall_blind") == 1.0
    assert share("agent=her_fast", "task=wall_blind", "protocol.rollout_share=0.3") == 0.3  # the command line wins
    rollouts = {
        (agent, task): compose(f"agent={agent}", f"task={task}").protocol.rollouts_per_cycle
        for agent in ("her_fast", "her_ddpg")
        for task in ("random_direction", "wall_blind")
    }
    assert rollouts == {
        ("her_fast", "random_direction"): 16,
        ("her_fast", "wall_blind"): 2,
        ("her_ddpg", "random_direction"): 2,
        ("her_ddpg", "wall_blind"): 2,
    }


def test_quick_sweep_then_report(tmp_path):
    sweep = tmp_path / "sweep"
    run_app(
        "-m",
        "+experiment=quick",
        *TINY,
        "epochs=2",
        "goal_frame=thesis,absolute",
        "reward_type=sparse",
        "observation_type=continuous",
        "seed=0",
        f"hydra.sweep.dir={sweep}",
        timeout=600,
    )
    results = sorted(sweep.rglob("result.json"))
    assert len(results) == 2
    assert {json.loads(r.read_text())["status"] for r in results} == {"complete"}
    # Each job in its own directory named by its overrides.
    assert sorted("goal_frame=absolute" in p.parent.name for p in results) == [False, True]

    out = tmp_path / "report"
    proc = subprocess.run(
        [sys.executable, "-m", "analysis.report", str(sweep), "--out", str(out)],
        cwd=ROOT,
        env=app_env(),
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    page = (out / "index.html").read_text()
    assert page.count("<table") >= 2
    assert len(re.findall(r'<img[^>]+src="data:image/png;base64,', page)) >= 3
    assert "thesis" in page and "absolute" in page


def test_keys_the_plugins_set_stay_out_of_run_dir_names():
    import yaml

    from octosweep.jobs import PLUGIN_KEYS

    hydra = yaml.safe_load((ROOT / "conf" / "config.yaml").read_text())["hydra"]
    excluded = hydra["job"]["config"]["override_dirname"]["exclude_keys"]
    assert set(PLUGIN_KEYS) <= set(excluded)


def test_a_path_among_the_overrides_does_not_nest_run_dirs():
    from octosweep.config import run_dir_name

    assert run_dir_name("seed=1,task.kwargs.map=/data/scan.ply") == "seed=1,task.kwargs.map=%2Fdata%2Fscan.ply"
    assert "/" not in run_dir_name("task.kwargs.map=/" + "d/" * 80 + "scan.ply")
