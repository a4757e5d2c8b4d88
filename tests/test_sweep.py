"""`make sweep`'s path on a tiny scale: the quick preset through the MPI launcher, then the
report over its sweep directory; and every preset and group composes."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import pytest
from conftest import ROOT, TINY, app_env, run_app

from octosweep.config import compose

CONF = ROOT / "conf"


@pytest.mark.parametrize("experiment", sorted(p.stem for p in (CONF / "experiment").glob("*.yaml")))
def test_every_experiment_preset_composes(experiment):
    cfg = compose(f"+experiment={experiment}")
    assert cfg.name == experiment


@pytest.mark.parametrize("search", sorted(p.stem for p in (CONF / "search").glob("*.yaml")))
def test_every_search_preset_composes(search):
    assert compose(f"+search={search}").name.startswith(("tune_", search))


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
