"""analysis: loading, success curves, statistics, per-step metrics and the report, on small
run directories written here in the format of docs/CONTRACTS.md."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from conftest import CHROMIUM, chromium_probe

from analysis.curves import plot_success_curves, success_curves
from analysis.load import AnalysisError, assign_variants, load_runs, task_family
from analysis.metrics import METRICS, aggregate_metrics, plot_step_metrics, step_metrics
from analysis.report import build_report, main
from analysis.stats import iqm, stratified_bootstrap_iqm, success_table
from octosweep.run_files import EPISODE_COLUMNS

PROGRESS_COLUMNS = [
    "epoch",
    "env_steps",
    "updates",
    "train_success",
    "test_success",
    "test_mean_return",
    "actor_loss",
    "critic_loss",
    "mean_q",
    "wall_s",
]


def write_run(
    run_dir: Path,
    success: list[float],
    *,
    task: str = "RandomDirection",
    task_id: str = "octree/RandomDirectionSparseContinuous-v0",
    reward: str = "sparse",
    observation: str = "continuous",
    seed: int = 0,
    status: str | None = "complete",
    episodes: pd.DataFrame | None = None,
    max_step_size: float = 1.0,
    goal_frame: str = "absolute",
    n_batches: int = 40,
    solved: dict | None = None,
    agent: str = "her_ddpg",
    actor_lr: float = 1e-3,
) -> Path:
    """A run directory as octosweep.train writes it (status None: no result.json yet;
    ``solved``: result.json's record of when it solved, absent by default)."""
    run_dir.mkdir(parents=True)
    (run_dir / ".hydra").mkdir()
    config = {
        "name": "test",
        "seed": seed,
        "epochs": len(success),
        "reward_type": reward,
        "observation_type": observation,
        "goal_frame": goal_frame,
        "task": {"name": task, "id": task_id, "max_episode_steps": 2, "kwargs": {}},
        "agent": {"name": agent, "actor_lr": actor_lr},
        "trial": {"number": None},
        "protocol": {"n_cycles": 10, "rollouts_per_cycle": 2, "n_batches": n_batches},
    }
    (run_dir / "config.yaml").write_text(yaml.safe_dump(config))
    n = len(success)
    progress = pd.DataFrame({c: np.arange(n, dtype=float) for c in PROGRESS_COLUMNS})
    progress["epoch"] = np.arange(n)
    progress["test_success"] = success
    progress.to_csv(run_dir / "progress.csv", index=False)
    if status is not None:
        (run_dir / "result.json").write_text(
            json.dumps(
                {
                    "status": status,
                    "final_test_success": success[-1],
                    "best_test_success": max(success),
                    "objective": {"name": "last5_mean", "value": float(np.mean(success[-5:]))},
                    "wall_s": 1.0,
                    "env_steps": 10,
                    "updates": 10,
                    "seed": seed,
                    "command": "test",
                    "versions": {},
                    **({} if solved is None else {"solved": solved}),
                }
            )
        )
    if episodes is not None:
        episodes[list(EPISODE_COLUMNS)].to_parquet(run_dir / "episodes.parquet", index=False)
        (run_dir / "evaluation.json").write_text(
            json.dumps(
                {
                    "task_id": task_id,
                    "env_kwargs": {"reward_type": reward, "observation_type": observation},
                    "max_episode_steps": 2,
                    "max_step_size": max_step_size,
                    "n_episodes": int(episodes["episode"].nunique()),
                }
            )
        )
    return run_dir


def episode_rows(episode: int, steps: list[tuple], goal=(2.0, 0.0, 0.0)) -> list[dict]:
    """Rows of one episode from (position, offset, collision) triples."""
    rows = []
    for t, (pos, off, collision) in enumerate(steps):
        after = np.asarray(pos) + (0 if collision else np.asarray(off))
        dist = float(np.linalg.norm(np.asarray(goal) - after))
        rows.append(
            dict(
                episode=episode,
                t=t,
                x=pos[0],
                y=pos[1],
                z=pos[2],
                ax=off[0],
                ay=off[1],
                az=off[2],
                goal_x=goal[0],
                goal_y=goal[1],
                goal_z=goal[2],
                dg_x=0.0,
                dg_y=0.0,
                dg_z=0.0,
                collision=collision,
                distance=dist,
                success=dist <= 0.5,
            )
        )
    return rows


# Two episodes toward (2, 0, 0), max step 1: (a) one full step then a sideways one,
# (b) a collision, then a half step.
EPISODES = pd.DataFrame(
    episode_rows(0, [((0, 0, 0), (1, 0, 0), False), ((1, 0, 0), (0, 1, 0), False)])
    + episode_rows(1, [((0, 0, 0), (-1, 0, 0), True), ((0, 0, 0), (0.5, 0, 0), False)])
)

# Four variants x three seeds of RandomDirection; success rises linearly at a rate per seed.
VARIANTS = [("sparse", "continuous"), ("sparse", "discrete"), ("dense", "continuous"), ("dense", "discrete")]


def success_of(variant: int, seed: int, epochs: int = 8) -> list[float]:
    return [min(1.0, 0.01 * (variant + 1) * (seed + 1) * e) for e in range(epochs)]


@pytest.fixture
def sweep(tmp_path: Path) -> Path:
    root = tmp_path / "sweep"
    for v, (reward, obs) in enumerate(VARIANTS):
        for seed in range(3):
            write_run(
                root / "RandomDirection" / f"reward_type={reward},observation_type={obs},seed={seed}",
                success_of(v, seed),
                reward=reward,
                observation=obs,
                seed=seed,
                episodes=EPISODES if v == 0 else None,
            )
    write_run(root / "running", [0.0, 0.1], status=None)
    broken = write_run(root / "broken_result", [0.0])
    (broken / "result.json").write_text('{"status": "compl')  # half-written
    bad_csv = write_run(root / "bad_progress", [0.0])
    (bad_csv / "progress.csv").write_text("foo,bar\n1,2\n")
    (root / "killed_early" / ".hydra").mkdir(parents=True)
    return root


def test_load_lists_and_skips_bad_runs(sweep: Path) -> None:
    runset = load_runs([sweep])
    assert len(runset.runs) == 12
    skipped = dict(zip(runset.issues["run"], runset.issues["problem"], strict=True))
    assert set(skipped) == {"running", "broken_result", "bad_progress", "killed_early"}
    assert "no result.json" in skipped["running"] and "unreadable" in skipped["broken_result"]
    assert "lacks epoch, test_success" in skipped["bad_progress"]
    row = runset.runs.set_index("run").loc["RandomDirection/reward_type=dense,observation_type=discrete,seed=2"]
    assert (row["task"], row["reward_type"], row["observation_type"], row["seed"]) == (
        "RandomDirection",
        "dense",
        "discrete",
        2,
    )
    assert row["agent"] == "her_ddpg" and row["status"] == "complete" and row["task.id"].endswith("-v0")
    assert len(runset.progress) == 12 * 8 and set(runset.progress["run"]) == set(runset.runs["run"])
    assert len(runset.episodes) == 3 * len(EPISODES)
    variants = assign_variants(runset.runs, config_keys=runset.config_keys)
    assert sorted(variants["variant"].unique()) == sorted(f"{r} / {o}" for r, o in VARIANTS)


def test_a_preset_with_overrides_is_a_variant_of_its_own(tmp_path: Path) -> None:
    root = tmp_path / "sweep"
    for task in ("WallFar", "Office"):
        for seed in range(2):
            same = dict(task=task, task_id=f"octree/{task}-v0", seed=seed)
            write_run(root / task / f"ddpg{seed}", [0.0], **same)
            write_run(root / task / f"fast{seed}", [0.5], **same, agent="her_fast")
            write_run(root / task / f"fast_lr{seed}", [1.0], **same, agent="her_fast", actor_lr=2e-3)
    runset = load_runs([root])
    variant = assign_variants(runset.runs, config_keys=runset.config_keys).set_index("run")["variant"]
    # The task (and its id) differs between runs of one agent, yet is no variant key: only actor_lr splits.
    assert variant["Office/fast_lr0"] == variant["WallFar/fast_lr1"] == "her_fast / 0.002"
    assert variant["Office/fast0"] == variant["Office/fast1"] == "her_fast / 0.001"
    assert variant["WallFar/ddpg0"] == "her_ddpg / 0.001"


def test_a_key_that_differs_only_between_tasks_makes_no_variant(tmp_path: Path) -> None:
    # A preset's values for one task (conf/tuned/): her_fast with other protocol values on WallBlind.
    root = tmp_path / "sweep"
    for seed in range(2):
        for task, n_batches in (("WallFar", 40), ("WallBlind", 80)):
            same = dict(task=task, task_id=f"octree/{task}-v0", seed=seed)
            write_run(root / task / f"fast{seed}", [1.0], **same, agent="her_fast", n_batches=n_batches)
    runset = load_runs([root])
    assert set(assign_variants(runset.runs, config_keys=runset.config_keys)["variant"]) == {"all"}
    for seed in range(2):
        for task in ("WallFar", "WallBlind"):
            write_run(root / task / f"ddpg{seed}", [0.0], task=task, task_id=f"octree/{task}-v0", seed=seed)
    runset = load_runs([root])
    variant = assign_variants(runset.runs, config_keys=runset.config_keys).set_index("run")["variant"]
    assert variant["WallBlind/fast0"] == variant["WallFar/fast1"] == "her_fast"
    assert variant["WallBlind/ddpg1"] == "her_ddpg"


def test_a_key_added_since_a_run_takes_its_default(tmp_path: Path) -> None:
    # Runs made before protocol.rollout_share existed, beside runs that record its default,
    # and runs that recorded protocol.rollout_steps (a key since removed) as null.
    root = tmp_path / "sweep"
    for seed in range(2):
        write_run(root / f"old{seed}", [0.0], seed=seed)
        new = write_run(root / f"new{seed}", [0.0], seed=seed)
        config = yaml.safe_load((new / "config.yaml").read_text())
        config["protocol"] |= {"rollout_share": 1.0, "rollout_steps": None}
        (new / "config.yaml").write_text(yaml.safe_dump(config))
        write_run(root / f"short{seed}", [1.0], seed=seed, agent="her_fast")
    runset = load_runs([root])
    assert set(runset.runs["protocol.rollout_share"]) == {1.0}
    variant = assign_variants(runset.runs, config_keys=runset.config_keys).set_index("run")["variant"]
    assert variant["old0"] == variant["new1"] == "her_ddpg" and variant["short0"] == "her_fast"


def test_a_key_null_in_some_runs_and_set_in_others_is_a_variant(tmp_path: Path) -> None:
    # curriculum.goal_scale: null (off) beside 0.25, as a sweep `curriculum.goal_scale=null,0.25` leaves them.
    root = tmp_path / "sweep"
    for seed in range(2):
        for name, scale in (("off", None), ("on", 0.25)):
            run = write_run(root / f"{name}{seed}", [0.0], seed=seed, agent="her_fast")
            config = yaml.safe_load((run / "config.yaml").read_text())
            config["curriculum"] = {"goal_scale": scale}
            (run / "config.yaml").write_text(yaml.safe_dump(config))
    runset = load_runs([root])
    variant = assign_variants(runset.runs, config_keys=runset.config_keys).set_index("run")["variant"]
    assert variant["off0"] == variant["off1"] == "null" and variant["on0"] == variant["on1"] == "0.25"


def test_the_maps_a_policy_trained_on_are_a_variant_its_seed_and_transfer_targets_are_not(tmp_path: Path) -> None:
    # The buildings ablation: one building beside 16 (task.kwargs.map.seed), seeds 0 and 1, and
    # transfer targets added to some runs only.
    root = tmp_path / "sweep"
    for seed in range(2):
        for name, maps in (("one", [0]), ("all", list(range(16)))):
            run = write_run(root / f"{name}{seed}", [0.0], seed=seed, agent="her_fast")
            config = yaml.safe_load((run / "config.yaml").read_text())
            config["task"]["kwargs"]["map"] = {"type": "building", "seed": maps}
            config["transfer"] = ["task=office"] if seed else []
            (run / "config.yaml").write_text(yaml.safe_dump(config))
    runset = load_runs([root])
    variant = assign_variants(runset.runs, config_keys=runset.config_keys).set_index("run")["variant"]
    assert variant["one0"] == variant["one1"] == "(0,)"
    assert variant["all0"] == variant["all1"] == str(tuple(range(16)))


def test_load_globs_and_several_roots(sweep: Path, tmp_path: Path) -> None:
    other = tmp_path / "other"
    write_run(other, [0.5], seed=7)
    runset = load_runs([str(sweep / "Random*"), other])
    assert "other" in set(runset.runs["run"])  # a root that is itself a run: its name
    assert all(r.startswith("RandomDirection/") for r in runset.runs["run"] if r != "other")
    with pytest.raises(AnalysisError, match="no directory matches"):
        load_runs([tmp_path / "missing"])
    with pytest.raises(AnalysisError, match="unknown variant key"):
        assign_variants(runset.runs, by=["no.such.key"])


def test_task_family_strips_variant_words() -> None:
    assert task_family("octree/RandomDirectionDenseDiscrete-v0") == "RandomDirection"
    assert task_family("octree/WallNear-v0") == "WallNear"


def trailing_mean(values: list[float], window: int = 5) -> np.ndarray:
    return np.array([np.mean(values[max(0, i - window + 1) : i + 1]) for i in range(len(values))])


def test_success_curves_median_and_iqr_of_smoothed_seeds(sweep: Path) -> None:
    runset = load_runs([sweep])
    runs = assign_variants(runset.runs)
    curves = success_curves(runset.progress, runs)
    fig = plot_success_curves(curves)
    (ax,) = fig.axes
    labels = [line.get_label() for line in ax.get_lines()]
    assert labels == sorted(labels) and len(labels) == 4
    for v, (reward, obs) in enumerate(VARIANTS):
        smoothed = np.stack([trailing_mean(success_of(v, s)) for s in range(3)])
        line = ax.get_lines()[labels.index(f"{reward} / {obs}")]
        np.testing.assert_allclose(line.get_ydata(), np.median(smoothed, axis=0))
        band = curves[(curves["variant"] == f"{reward} / {obs}")]
        np.testing.assert_allclose(band["q25"], np.percentile(smoothed, 25, axis=0))
        np.testing.assert_allclose(band["q75"], np.percentile(smoothed, 75, axis=0))
    # The band drawn is the IQR: its vertices span q25..q75.
    band_paths = ax.collections[0].get_paths()[0].vertices
    first = curves[curves["variant"] == labels[0]]
    assert band_paths[:, 1].min() == pytest.approx(first["q25"].min())
    assert band_paths[:, 1].max() == pytest.approx(first["q75"].max())


def test_interquartile_mean_is_scipys_trim_mean() -> None:
    # Our numpy IQM replaces scipy.stats.trim_mean(x, 0.25) (half a second to import): the
    # same values, to the bit, for every size (odd sizes cut int(0.25 n) at each end) and axis.
    from scipy.stats import trim_mean

    from octosweep.member_aggregate import interquartile_mean

    rng = np.random.default_rng(0)
    for n in range(1, 23):
        x = rng.random((3, n))
        assert np.array_equal(interquartile_mean(x), trim_mean(x, 0.25, axis=-1))
        assert np.array_equal(interquartile_mean(x.T, axis=0), trim_mean(x.T, 0.25, axis=0))
    assert interquartile_mean([0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 100.0]) == pytest.approx(3.0)  # 1 cut each end


def test_iqm_and_stratified_bootstrap() -> None:
    assert iqm(np.array([0.0, 0.1, 0.2, 0.3, 10.0])) == pytest.approx(0.2)  # mean of the middle three
    # Resampling within strata keeps each stratum's share: pooled IQM is always 0.5 here,
    # while resampling the pooled values would not be.
    point, low, high = stratified_bootstrap_iqm([np.zeros(4), np.ones(4)], n_boot=500)
    assert (point, low, high) == (0.5, 0.5, 0.5)
    values = np.array([0.1, 0.2, 0.3, 0.4, 0.5])
    a = stratified_bootstrap_iqm([values], n_boot=500, seed=3)
    assert a == stratified_bootstrap_iqm([values], n_boot=500, seed=3)
    assert 0.1 <= a[1] < a[0] < a[2] <= 0.5


def test_success_table_against_hand_computed(sweep: Path) -> None:
    runs = assign_variants(load_runs([sweep]).runs)
    table = success_table(runs, n_boot=200).set_index("variant")
    for v, (reward, obs) in enumerate(VARIANTS):
        finals = np.array([success_of(v, s)[-1] for s in range(3)])
        row = table.loc[f"{reward} / {obs}"]
        assert row["n"] == 3 and row["median"] == pytest.approx(np.median(finals))
        assert row["q25"] == pytest.approx(np.percentile(finals, 25))
        assert row["iqm_low"] <= row["iqm"] <= row["iqm_high"]
        assert row["thesis"].startswith("< 20 %")
        assert row["beats_thesis"] == (np.median(finals) > 0.2)


def test_step_metrics_by_hand() -> None:
    frame = step_metrics(EPISODES.assign(run="r"), 1.0).set_index(["episode", "t"])
    # ep 0: full step to the goal direction, then sideways at (1,0,0) with offset (1,0,0) to go
    np.testing.assert_allclose(frame.loc[(0, 0), ["cosine", "magnitude"]].to_numpy(float), [1.0, 1.0])
    np.testing.assert_allclose(frame.loc[(0, 1), ["cosine", "magnitude"]].to_numpy(float), [0.0, 1.0])
    # ep 1: a backward try (cos -1), then a half step (offset (2,0,0) clipped to (1,0,0))
    np.testing.assert_allclose(frame.loc[(1, 0), ["cosine", "magnitude"]].to_numpy(float), [-1.0, 1.0])
    np.testing.assert_allclose(frame.loc[(1, 1), ["cosine", "magnitude"]].to_numpy(float), [1.0, 0.5])
    assert list(frame["collisions"]) == [0, 0, 1, 1]
    agg = aggregate_metrics(frame.reset_index().assign(variant="v"))
    fig = plot_step_metrics(agg, "test")
    lines = {metric: ax.get_lines()[0].get_ydata() for metric, ax in zip(METRICS, fig.axes, strict=True)}
    np.testing.assert_allclose(lines["cosine"], [0.0, 0.5])  # medians of (1, -1) and (0, 1)
    np.testing.assert_allclose(lines["magnitude"], [1.0, 0.75])
    np.testing.assert_allclose(lines["collisions"], [0.5, 0.5])
    np.testing.assert_allclose(lines["distance"], [np.median([1.0, 2.0]), np.median([np.sqrt(2), 1.5])])


def write_study_files(sweep: Path) -> None:
    from analysis.figures import plt  # on the Agg backend

    (sweep / "study").mkdir()
    fig, ax = plt.subplots(figsize=(2, 2))
    ax.plot([0, 1], [1, 0])
    fig.savefig(sweep / "study" / "optimization_history.png")
    plt.close(fig)
    (sweep / "optimization_results.yaml").write_text(
        "name: optuna\nbest_params:\n  agent.actor_lr: 0.001\nbest_value: 0.5\n"
    )


def test_report_has_every_section(sweep: Path, tmp_path: Path) -> None:
    write_study_files(sweep)
    index = build_report([sweep], tmp_path / "report", n_boot=100, maps=False)
    page = index.read_text()
    for name in ("runs", "issues", "configs", "success"):
        assert f'data-table="{name}"' in page
    for title in ("Success rate during training", "Evaluation metrics per time step", "Optuna study"):
        assert title in page
    assert "best_params" in page and "broken_result" in page
    images = re.findall(r'<img alt="[^"]*" src="data:image/png;base64,', page)
    # curves, the four aggregate figures of four variants (intervals, profiles, IQM curves,
    # P(X > Y)), metrics of the one task, the study's PNG
    assert len(images) == 7
    configs = read_table(page, "configs")
    assert list(configs.columns) == ["run", "observation_type", "reward_type", "seed"]  # the differing keys
    assert len(configs) == 12 and len(read_table(page, "success")) == 4


class _TableParser(HTMLParser):
    """Cells of the report's tables, per data-table name (pandas.read_html needs lxml)."""

    def __init__(self) -> None:
        super().__init__()
        self.tables: dict[str, list[list[str]]] = {}
        self._current: list[list[str]] | None = None
        self._cell: list[str] | None = None

    def handle_starttag(self, tag: str, attrs: list) -> None:
        if tag == "table":
            self._current = self.tables.setdefault(dict(attrs).get("data-table", ""), [])
        elif tag == "tr" and self._current is not None:
            self._current.append([])
        elif tag in ("td", "th"):
            self._cell = []

    def handle_endtag(self, tag: str) -> None:
        if tag in ("td", "th") and self._cell is not None and self._current is not None:
            self._current[-1].append("".join(self._cell).strip())
            self._cell = None
        elif tag == "table":
            self._current = None

    def handle_data(self, data: str) -> None:
        if self._cell is not None:
            self._cell.append(data)


def read_table(page: str, name: str) -> pd.DataFrame:
    parser = _TableParser()
    parser.feed(page)
    header, *rows = parser.tables[name]
    return pd.DataFrame(rows, columns=header)


def test_report_map_sections_with_the_envs_package(sweep: Path, tmp_path: Path) -> None:
    pytest.importorskip("envs", reason="the envs package is not importable yet")
    page = build_report([sweep], tmp_path / "report", n_boot=100, maps=True).read_text()
    octree = page[page.index("<h2>Octree trajectory plots") : page.index("<h2>Planner reference")]
    assert octree.count("<img") == 1  # the one variant with episodes, its first episode
    spl = read_table(page, "spl").iloc[0]
    # No episode succeeds, so SPL is 0; the empty box is solvable from anywhere.
    assert (spl["episodes"], spl["success"], spl["spl"], spl["planner_success"]) == ("6", "0", "0", "1")
    # The planner's straight line (0,0,0) -> (2,0,0) less the 0.5 m threshold.
    assert float(spl["median_reference_length"]) == pytest.approx(1.5)


def test_cli_help_and_one_line_errors(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit) as exit_:
        main(["--help"])
    assert exit_.value.code == 0 and "--out" in capsys.readouterr().out
    assert main([str(tmp_path / "nope"), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: no directory matches") and err.count("\n") == 1
    (tmp_path / "empty").mkdir()
    assert main([str(tmp_path / "empty"), "--out", str(tmp_path / "r")]) == 2
    assert "no run directories" in capsys.readouterr().err


@pytest.mark.skipif(not CHROMIUM.exists(), reason="/usr/bin/chromium is not installed (.ci/run installs it)")
def test_report_renders_in_headless_chromium(sweep: Path, tmp_path: Path) -> None:
    write_study_files(sweep)
    try:
        import envs  # noqa: F401
    except ImportError:
        maps = False  # the octree and planner sections need the envs package
    else:
        maps = True
    index = build_report([sweep], tmp_path / "report", n_boot=100, maps=maps)
    n_images = index.read_text().count("<img ")
    # A copy with a script that records every image's decoded width and the table count.
    probe = index.with_name("probe.html")
    probe.write_text(
        index.read_text().replace(
            "</body>",
            (
                "<script>window.addEventListener('load', () => { const out = document.createElement('pre');"
                " out.id = 'probe';"
                " out.textContent = JSON.stringify({widths: [...document.images].map(i => i.naturalWidth),"
                " tables: [...document.querySelectorAll('table[data-table]')].map(t => t.dataset.table)});"
                " document.body.appendChild(out); });</script></body>"
            ),
        )
    )
    probe_data = chromium_probe(probe, "probe", tmp_path)
    assert len(probe_data["widths"]) == n_images >= 3 + maps and all(w > 0 for w in probe_data["widths"])
    assert {"runs", "issues", "configs", "success"} | ({"spl"} if maps else set()) <= set(probe_data["tables"])


def test_time_to_solve_table_by_hand():
    from analysis.stats import format_time_to_solve_table, time_to_solve_table

    def run(seed, epoch, wall, variant="a"):
        return {
            "run": f"{variant}{seed}",
            "task": "WallNear",
            "variant": variant,
            "seed": seed,
            "status": "complete",
            "solved_threshold": 0.9,
            "solved_epoch": epoch,
            "solved_wall_s": wall,
            "solved_cpu_s": wall,
            "solved_updates": None if epoch is None else 100 * epoch,
            "solved_env_steps": None if epoch is None else 1000 * epoch,
        }

    runs = pd.DataFrame(
        [
            run(0, 2, 20.0),
            run(1, 4, 40.0),
            run(2, None, None),
            run(3, 1, 10.0),
            run(0, 3, 30.0, "b"),
            {**run(1, 1, 1.0, "b"), "status": "pruned"},
        ]
    )
    table = time_to_solve_table(runs)
    a = table[table.variant == "a"].iloc[0]
    # sorted [10, 20, 40, unsolved]: median between 20 and 40, q25 at 0.75 of [10, 20], q75 on unsolved
    assert (a.runs, a.solved) == (4, 3)
    assert a.wall_s_median == pytest.approx(30.0) and a.wall_s_q25 == pytest.approx(17.5) and pd.isna(a.wall_s_q75)
    assert a.updates_median == pytest.approx(300) and a.env_steps_q25 == pytest.approx(1750)
    b = table[table.variant == "b"].iloc[0]  # the pruned run is left out
    assert (b.runs, b.solved, b.wall_s_median) == (1, 1, 30.0)
    shown = format_time_to_solve_table(table)
    assert shown.loc[0, "solved"] == "3 / 4" and shown.loc[0, "wall seconds: median [IQR]"] == "30.0 [17.5, -]"
    assert time_to_solve_table(runs.drop(columns=[c for c in runs if c.startswith("solved")])).empty


def two_sweeps(tmp_path: Path, goal_frames: tuple[str, str] = ("absolute", "absolute")) -> list[Path]:
    """Sweeps "before" and "after" of the same two variants x 3 seeds on two tasks, final
    success 0.1 * seed, plus 0.5 in "after" (which also records its commit)."""
    roots = []
    for name, frame, boost in (("before", goal_frames[0], 0.0), ("after", goal_frames[1], 0.5)):
        root = tmp_path / name
        for reward, obs in (("sparse", "continuous"), ("dense", "discrete")):
            for seed in range(3):
                for task, task_id in (
                    ("RandomDirection", "octree/RandomDirectionSparseContinuous-v0"),
                    ("WallNear", "octree/WallNear-v0"),
                ):
                    run = write_run(
                        root / task / f"{reward}_{obs}_{seed}",
                        [0.0, 0.1 * seed + boost],
                        task=task,
                        task_id=task_id,
                        reward=reward,
                        observation=obs,
                        seed=seed,
                        goal_frame=frame,
                    )
                    if name == "after":
                        result = json.loads((run / "result.json").read_text())
                        (run / "result.json").write_text(json.dumps({**result, "commit": "abc1234"}))
        roots.append(root)
    return roots


def test_two_sweeps_become_configurations(tmp_path: Path) -> None:
    from analysis.compare import compare_variants

    roots = two_sweeps(tmp_path)
    runset = load_runs(roots)
    runs = compare_variants(runset.runs, roots, config_keys=runset.config_keys)
    # The same grid in both: the sweep's name keeps the two apart.
    assert sorted(runs["variant"].unique()) == [
        f"{s} / {v}" for s in ("after", "before") for v in ("dense / discrete", "sparse / continuous")
    ]
    assert (runs["sweep"] == runs["run"].str.split("/").str[0]).all()
    # Sweeps that differ in a variant key need no prefix.
    roots = two_sweeps(tmp_path / "frames", ("thesis", "absolute"))
    runset = load_runs(roots)
    labels = set(compare_variants(runset.runs, roots, config_keys=runset.config_keys)["variant"])
    assert labels == {f"{v} / {f}" for v in ("dense / discrete", "sparse / continuous") for f in ("absolute", "thesis")}


def test_compare_report_of_two_sweeps(tmp_path: Path) -> None:
    before, after = two_sweeps(tmp_path)
    out = tmp_path / "compare"
    assert main([str(before), str(after), "--out", str(out), "--no-maps", "--bootstrap", "100"]) == 0
    page = (out / "index.html").read_text()
    # The answer first: the summary and its table before anything else, the runs folded at the end.
    titles = re.findall(r"<h2>(.*?)</h2>", page)
    assert titles[0] == "Summary" and titles[-2:] == ["Runs", "Configs compared"]
    assert (
        titles.index("Aggregates over tasks and runs")
        < titles.index("Probability of improvement")
        < titles.index("Runs")
    )
    assert page.index('data-table="success"') < page.index('class="wide"') < page.index('data-table="runs"')
    assert page.index("<details>") < page.index('data-table="runs"')
    assert "table[data-table=runs] td,table[data-table=configs] td{overflow-wrap:anywhere}" in page  # names wrap
    success = read_table(page, "success")
    assert len(success) == 2 * 4 + 4  # task x variant cells and an 'all tasks' row per variant
    aggregates = read_table(page, "aggregates").set_index("variant")
    # after / sparse / continuous pools (.5, .6, .7) twice: median 60 %; IQM of six cuts one each end.
    assert aggregates.loc["after / sparse / continuous", "median (95 % CI)"].startswith("60.0 %")
    assert aggregates.loc["after / sparse / continuous", "IQM (95 % CI)"].startswith("60.0 %")
    assert aggregates.loc["before / dense / discrete", "optimality gap (95 % CI)"].startswith("90.0 %")
    pairs = read_table(page, "improvement").set_index(["X", "Y"])
    assert len(pairs) == 6
    # after's every run beats before's on both tasks; a variant against its twin scores: ties -> 0.5.
    assert (
        pairs.loc[("after / dense / discrete", "before / dense / discrete"), "P(X > Y) (95 % CI)"]
        == "1.00 (1.00, 1.00)"
    )
    assert pairs.loc[("after / dense / discrete", "after / sparse / continuous"), "P(X > Y) (95 % CI)"].startswith(
        "0.50"
    )
    # Every table says what its numbers stand on.
    for section in page.split("<section")[1:]:
        if "<table" in section and 'data-table="issues"' not in section:
            assert 'class="protocol"' in section
    protocol = re.search(r'<p class="protocol">(.*?)</p>', page).group(1)
    for part in (
        "seeds per task x variant cell: 3 (24 complete runs)",
        "budget 2 epochs x 10 cycles x 40 batches",
        "env steps summed over MPI ranks",
        "commit abc1234",
        "evaluation episodes per seed (episodes.parquet): none",
    ):
        assert part in protocol
    assert read_table(page, "runs")["sweep"].tolist().count("after") == 12


@pytest.mark.skipif(shutil.which("make") is None, reason="make is not installed")
def test_make_compare_names_both_sweeps() -> None:
    root = Path(__file__).resolve().parents[1]
    dry = subprocess.run(
        ["make", "-n", "compare", "A=multirun/a", "B=multirun/b"], cwd=root, capture_output=True, text=True, check=True
    ).stdout
    assert "-m analysis.report multirun/a multirun/b --out reports/compare" in dry
