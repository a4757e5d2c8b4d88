"""The held-out half of a search (octosweep/validate.py, analysis/validation.py) on a tiny real
study: 2 trials of the training app on RandomDirection on 1 tuning seed, validated at the
study's end (hydra.sweeper.validation.at_end) on 2 test seeds beside one baseline, then again
on demand (python -m octosweep.validate), which trains nothing a second time."""

import datetime as dt
import subprocess
import sys
from pathlib import Path

import optuna
import pandas as pd
import pytest
import yaml
from conftest import ROOT, TINY, app_env

from analysis.validation import _clock
from octosweep import validate
from octosweep.trial import trials_wall_s

# One baseline: the preset's her_fast left out.
BASELINE = [
    "++hydra.sweeper.validation.baselines.her_ddpg=['agent=her_ddpg']",
    "~hydra.sweeper.validation.baselines.her_fast",
]


def search(sweep_dir, baselines_dir, *overrides):
    return [
        sys.executable, "-m", "octosweep", "-m", "+search=quick", f"hydra.sweep.dir={sweep_dir}", *TINY, "epochs=1",
        "hydra.sweeper.n_trials=2", "+hydra.sweeper.params.agent.hidden_size='choice(16,32)'",
        "hydra.sweeper.validation.test_seeds=[0,1]", *BASELINE,
        f"hydra.sweeper.validation.baselines_dir={baselines_dir}",
        *overrides,
    ]  # fmt: skip


def table_rows(text: str, heading: str) -> list[list[str]]:
    """The cells of the first markdown table after ``heading``, its header and rule dropped."""
    rows: list[list[str]] = []
    for line in text.split(heading, 1)[1].splitlines():
        if line.startswith("|"):
            rows.append([c.strip() for c in line.strip("|").split("|")])
        elif rows:
            break
    return rows[2:]


def test_the_incumbent_runs_on_the_test_seeds_beside_the_baseline_and_a_second_call_trains_nothing(tmp_path, capsys):
    sweep, baselines = tmp_path / "sweep", tmp_path / "baselines"
    proc = subprocess.run(
        search(sweep, baselines, "hydra.sweeper.validation.at_end=true"),
        cwd=ROOT,
        env=app_env(),
        capture_output=True,
        text=True,
        timeout=400,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]

    page = (sweep / "validation" / "README.md").read_text()
    results = table_rows(page, "## Time to solve and final success")
    assert [row[:2] for row in results] == [["RandomDirection", "incumbent"], ["RandomDirection", "her_ddpg"]]
    assert all(row[2].endswith("/2") for row in results)  # n/N solved of the 2 test seeds
    assert "budget x `objective.unsolved_penalty`" in page  # what an unsolved run counts as
    improvement = table_rows(page, "## P(incumbent faster than baseline)")
    assert [row[0] for row in improvement] == ["her_ddpg"] and "(" in improvement[0][3]
    assert "P(incumbent faster) (95 % CI)" in page
    assert (sweep / "validation" / "validation.png").stat().st_size > 0

    runs = pd.read_csv(sweep / "validation" / "runs.csv")
    assert sorted(zip(runs.configuration, runs.seed, strict=True)) == [
        ("her_ddpg", 0), ("her_ddpg", 1), ("incumbent", 0), ("incumbent", 1)
    ]  # fmt: skip
    assert (runs.status == "complete").all()
    best = optuna.load_study(study_name="tune_quick", storage=f"sqlite:///{sweep / 'optuna.db'}").best_trial
    for row in runs.itertuples():
        config = yaml.safe_load((Path(row.run_dir) / "config.yaml").read_text())
        assert config["seed"] == row.seed  # a test seed, not the tuning seed 1000
        if row.configuration == "incumbent":
            assert row.run_dir.startswith(str(sweep.parent / f"{sweep.name}_incumbent"))
            assert config["agent"]["actor_lr"] == best.params["agent.actor_lr"]
            assert config["agent"]["hidden_size"] == best.params["agent.hidden_size"]
        else:
            assert row.run_dir.startswith(str(baselines))
            assert config["agent"]["name"] == "her_ddpg" and config["agent"]["hidden_size"] == 256
    values = {row[0]: row[1:] for row in table_rows(page, "## The searched keys in each configuration")}
    assert values["agent.hidden_size"] == [str(best.params["agent.hidden_size"]), "256"]

    # The search's own cost: its 2 trial runs' last cpu_s, the validation runs apart.
    trial_runs = [p.parent for p in sweep.glob("RandomDirection/*/progress.csv")]
    assert len(trial_runs) == 2
    cost = sum(pd.read_csv(run / "progress.csv").cpu_s.iloc[-1] for run in trial_runs)
    assert f"The search: 2 runs of its 2 trials, **{cost:,.1f} CPU seconds**" in page
    # Its wall time: from the first trial's start to the last one's end, less any gap between the two.
    study = optuna.load_study(study_name="tune_quick", storage=f"sqlite:///{sweep / 'optuna.db'}")
    first, second = sorted((t.datetime_start, t.datetime_complete) for t in study.trials)
    gap = max(second[0] - first[1], dt.timedelta(0))
    ran = (max(first[1], second[1]) - first[0] - gap).total_seconds()
    assert f"It ran for **{_clock(ran)} of wall time**" in page
    assert "python -m octosweep.validate" in page and "hydra/sweeper=grid" in page

    # On demand, elsewhere: every run is found finished; none starts, nothing is trained again.
    before = {row.run_dir: (Path(row.run_dir) / "progress.csv").read_text() for row in runs.itertuples()}
    assert validate.main([str(sweep), "--out", str(tmp_path / "page")]) == 0
    said = capsys.readouterr().out
    assert said.count("none started") == 2, said
    assert "-m octosweep -m" not in said  # no grid started
    for run_dir, progress in before.items():
        assert (Path(run_dir) / "progress.csv").read_text() == progress
    assert table_rows((tmp_path / "page" / "README.md").read_text(), "## Time to solve and final success") == results

    # The tuner comparison's page (python -m benchmarks.tuners) reads validated searches: this
    # one counts as two tuners' repeats here.
    from analysis.tuners import Search, write_page

    searches = [Search("random", 0, sweep), Search("tpe", 0, sweep), Search("tpe", 1, sweep)]
    comparison = write_page(searches, tmp_path / "tuners", "a title", ["a command"], ["a setting"]).read_text()
    per_tuner = {row[0]: row[1:] for row in table_rows(comparison, "## Per tuner")}
    incumbent = runs[runs.configuration == "incumbent"]
    assert per_tuner["random's incumbents (1 searches pooled)"][0] == f"{int(incumbent.solved.sum())}/2"
    assert per_tuner["tpe's incumbents (2 searches pooled)"][0] == f"{2 * int(incumbent.solved.sum())}/4"
    assert per_tuner["her_ddpg"][0] == f"{int(runs[runs.configuration == 'her_ddpg'].solved.sum())}/2"
    per_search = table_rows(comparison, "## Per search")
    assert [row[:2] for row in per_search] == [["random", "0"], ["tpe", "0"], ["tpe", "1"]]
    assert all(row[2] == "2 / 0 / 0" and row[3] == f"{cost:,.0f}" and row[4] == _clock(ran) for row in per_search)


def test_test_seeds_that_share_a_tuning_seed_stop_the_search_and_the_command_in_one_line(tmp_path, capsys):
    from conftest import run_command

    code, err = run_command(
        capsys, "-m", "+search=quick", f"hydra.sweep.dir={tmp_path}", "hydra.sweeper.validation.test_seeds=[0,1000]"
    )
    lines = [line for line in err.splitlines() if line.strip() and "HYDRA_FULL_ERROR" not in line]
    assert code != 0 and len(lines) == 1, err
    assert "hydra.sweeper.validation.test_seeds share 1000 with the tuning seeds" in lines[0]
    assert not (tmp_path / "optuna.db").exists()  # stopped before the study
    code, err = run_command(
        capsys,
        "-m",
        "+search=quick",
        f"hydra.sweep.dir={tmp_path}",
        "+hydra.sweeper.validation.baselines.b=['seed=1,2']",
    )
    lines = [line for line in err.splitlines() if line.strip() and "HYDRA_FULL_ERROR" not in line]
    assert code != 0 and len(lines) == 1 and "hydra.sweeper.validation.baselines.b: 'seed=1,2' is a sweep" in err, err

    # The command reads the same settings from a sweep dir's multirun.yaml.
    (tmp_path / "multirun.yaml").write_text(
        yaml.safe_dump({"hydra": {"sweeper": {"study_name": "s", "seed_base": 1000, "seeds_per_trial": 3,
                                              "validation": {"test_seeds": [0, 1002]}}}})
    )  # fmt: skip
    assert validate.main([str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "share 1002 with the tuning seeds 1000..1002" in err, err
    assert validate.main([str(tmp_path / "nowhere")]) == 2
    assert "has no multirun.yaml" in capsys.readouterr().err


@pytest.mark.parametrize(
    "variants", [[], ["task=random_direction", "task=wall_near"], ["task=wall_near goal_frame=thesis"]]
)
def test_a_grid_per_configuration_names_the_run_dirs_hydra_will(variants):
    """The run dir names come from the overrides as Hydra's grid passes them to each job."""
    plan = validate.Plan(
        sweep_dir=ROOT / "multirun" / "x", cwd=ROOT, study_name="x", direction="maximize",
        incumbent={"number": 0, "value": 1.0, "params": {}}, trials={"complete": 1}, wall_s=0.0, tuning_seeds=[1000],
        test_seeds=[0, 1], variants=variants, fixed=["+search=quick", "task=random_direction", "epochs=1"],
        searched=["agent.actor_lr"], extra=["stop.max_cost=30"],
        configurations=[validate.Configuration("incumbent", ["agent.actor_lr=0.001"], ROOT / "multirun" / "x")],
        launcher="local", max_parallel=None, search_command=[],
        exclude_keys=["mpi.ranks", "hydra/launcher", "hydra/sweeper"],
    )  # fmt: skip
    (configuration,) = plan.configurations
    jobs = plan.jobs(configuration)
    assert len(jobs) == 2 * max(1, len(variants))
    grids = plan.grids(configuration)
    assert len(grids) == (len(variants) if variants and " " in variants[0] else 1)
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    passed = [
        job
        for grid in grids
        for batch in BasicSweeper.split_arguments(
            OverridesParser.create().parse_overrides([a for a in grid if not a.startswith("hydra")]), None
        )
        for job in batch
    ]
    assert sorted(plan.dir_name(job) for job in passed) == sorted(job.dir_name for job in jobs)
    assert all("stop.max_cost=30" in job.overrides and "agent.actor_lr=0.001" in job.overrides for job in jobs)


def test_a_search_s_wall_time_counts_the_time_some_trial_ran_once():
    """Overlapping trials count once, the pause between two sessions not at all (nor the time
    an orphaned trial waited to be failed), and a trial still running until now."""
    t0, minute = dt.datetime(2026, 12, 25, 10, 0), dt.timedelta(minutes=1)
    study = optuna.create_study()
    spans = [(0, 10), (5, 12), (12, 14), (60, 70)]  # two overlap, one follows at once, one after a pause
    for number, (start, end) in enumerate(spans):
        study.add_trial(
            optuna.trial.FrozenTrial(
                number=number, state=optuna.trial.TrialState.COMPLETE, value=0.0, datetime_start=t0 + start * minute,
                datetime_complete=t0 + end * minute, params={}, distributions={}, user_attrs={}, system_attrs={},
                intermediate_values={}, trial_id=number,
            )
        )  # fmt: skip
    assert trials_wall_s(study.trials, now=t0 + 200 * minute) == 24 * 60
    # Orphaned by a killed sweeper at minute 85 and failed when the study resumed at 300: it
    # ran until its members last published.
    last = {"values": [0.0], "done": False, "cpu_s": 5.0, "run": "r", "at": (t0 + 85 * minute).timestamp()}
    study.add_trial(
        optuna.trial.FrozenTrial(
            number=4, state=optuna.trial.TrialState.FAIL, value=None, datetime_start=t0 + 80 * minute,
            datetime_complete=t0 + 300 * minute, params={}, distributions={}, user_attrs={},
            system_attrs={"octosweep.member_0": last}, intermediate_values={}, trial_id=4,
        )
    )  # fmt: skip
    assert trials_wall_s(study.trials, now=t0 + 400 * minute) == (24 + 5) * 60
    study.ask()  # a trial started now, still running at `now`
    later = study.trials[-1].datetime_start + 3 * minute
    assert trials_wall_s(study.trials, now=later) == pytest.approx((24 + 5 + 3) * 60, abs=1)
    assert _clock(24 * 60 + 7) == "24m 07s" and _clock(2 * 3600 + 19 * 60) == "2h 19m"
