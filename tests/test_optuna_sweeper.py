"""The Optuna sweeper (hydra_plugins/octosweep_optuna_sweeper) and octosweep.trial.

End-to-end tests run tests/optuna_toy_app.py as a Hydra multirun in a subprocess, each
with its own SQLite study in tmp_path, and check the study in storage afterwards.
"""

import json
import signal
import statistics
import subprocess
import time
from datetime import datetime
from pathlib import Path
from wsgiref.util import setup_testing_defaults

import numpy as np
import optuna
import pandas as pd
import pytest
import yaml
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.utils import JobReturn, JobStatus
from hydra.errors import HydraException
from omegaconf import OmegaConf
from optuna.distributions import CategoricalDistribution, FloatDistribution, IntDistribution
from optuna.trial import TrialState
from optuna_toy_app import objective, sweep_command, sweep_env

from hydra_plugins.octosweep_optuna_sweeper._impl import counted, spent_cpu_s, trial_outcome
from hydra_plugins.octosweep_optuna_sweeper._sampler import (
    TrialSeededPriorSampler,
    TrialSeededRandomSampler,
    TrialSeededTPESampler,
    build_sampler,
)
from hydra_plugins.octosweep_optuna_sweeper._search_space import format_value, parse_search_space
from hydra_plugins.octosweep_optuna_sweeper.config import SamplerConf

optuna.logging.set_verbosity(optuna.logging.WARNING)


def run_sweep(sweep_dir: Path, *overrides: str, check: bool = True, timeout: float = 90) -> subprocess.CompletedProcess:
    proc = subprocess.run(
        sweep_command(sweep_dir, *overrides), env=sweep_env(), capture_output=True, text=True, timeout=timeout
    )
    if check and proc.returncode != 0:
        raise AssertionError(f"sweep failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    return proc


def load(sweep_dir: Path) -> optuna.Study:
    return optuna.load_study(study_name="octosweep", storage=f"sqlite:///{sweep_dir / 'optuna.db'}")


def toy_value(params: dict, seed: int = 1000) -> float:
    """The toy objective of a trial's params on top of the toy's defaults, on ``seed`` (the
    sweeper's first seed by default)."""
    cfg = OmegaConf.merge(
        OmegaConf.load(Path(__file__).parent / "optuna_toy_conf" / "config.yaml"), {"seed": seed}, params
    )
    return objective(cfg)


# --- search space ---------------------------------------------------------------------


def test_search_space_maps_hydra_grammar_to_optuna():
    params = {
        "lr": "tag(log, interval(1e-4, 1e-2))",
        "polyak": "interval(0.9, 0.99)",
        "n_hidden": "range(1, 4)",
        "batch": "range(64, 513, 64)",
        "gamma": "choice(0.9, 0.95, 0.98)",
        "agent": {"name": "her_ddpg,her_td3"},  # nested, as a command line override makes it
        "epochs": 3,
    }
    space = parse_search_space(OverridesParser.create(), params, ["+extra=interval(0, 1)", "seed=7"])
    assert space.distributions == {
        "lr": FloatDistribution(1e-4, 1e-2, log=True),
        "polyak": FloatDistribution(0.9, 0.99),
        "n_hidden": IntDistribution(1, 3),  # Hydra's range excludes its stop
        "batch": IntDistribution(64, 512, step=64),
        "gamma": CategoricalDistribution([0.9, 0.95, 0.98]),
        "agent.name": CategoricalDistribution(["her_ddpg", "her_td3"]),
        "extra": FloatDistribution(0.0, 1.0),
    }
    assert space.fixed == ["epochs=3", "seed=7"]
    overrides = space.job_overrides(
        {"lr": 1e-3, "polyak": 0.95, "n_hidden": 2, "batch": 128, "gamma": 0.9, "agent.name": "her_td3", "extra": 0.5}
    )
    assert overrides[-2:] == ["agent.name=her_td3", "+extra=0.5"]


@pytest.mark.parametrize("bad", ["tag(log, choice(1, 2))", "tag(shuffle, interval(0, 1))", "range(5, 5)"])
def test_search_space_rejects_what_optuna_cannot_sample(bad):
    with pytest.raises(HydraException):
        parse_search_space(OverridesParser.create(), {"a": bad}, [])


@pytest.mark.parametrize(
    "value",
    [None, True, 3, 1e-5, 0.1, "adam", "null", "a b,c", "it's", "1e-3", "postgresql+psycopg2://u:p@host:5432/db?x=1"],
)
def test_format_value_parses_back_to_the_value(value):
    parsed = OverridesParser.create().parse_override(f"k={format_value(value)}").value()
    assert parsed == value and type(parsed) is type(value)


# --- job results ----------------------------------------------------------------------


def job(status: JobStatus, value) -> JobReturn:
    ret = JobReturn()
    ret.status, ret._return_value = status, value
    return ret


@pytest.mark.parametrize(
    "ret, state, value",
    [
        (job(JobStatus.COMPLETED, 0.25), TrialState.COMPLETE, 0.25),
        (job(JobStatus.COMPLETED, None), TrialState.FAIL, None),
        (job(JobStatus.COMPLETED, float("nan")), TrialState.FAIL, None),
        (job(JobStatus.FAILED, optuna.TrialPruned("epoch 2")), TrialState.PRUNED, None),
        (job(JobStatus.FAILED, RuntimeError("boom")), TrialState.FAIL, None),
    ],
)
def test_trial_outcome(ret, state, value):
    assert trial_outcome(ret)[:2] == (state, value)


def test_the_budget_counts_each_run_once_whichever_trials_published_it():
    def trial(number: int, *members: tuple[str, float]) -> optuna.trial.FrozenTrial:
        attrs = {f"octosweep.member_{m}": {"values": [], "done": True, "cpu_s": c, "run": r}
                 for m, (r, c) in enumerate(members)}  # fmt: skip
        frozen = optuna.trial.create_trial(state=TrialState.COMPLETE, value=0.0, system_attrs=attrs)
        frozen.number = number
        return frozen

    killed = trial(0, ("/runs/a", 10.0), ("/runs/b", 4.0))  # b was killed at 4 CPU s
    retry = trial(1, ("/runs/a", 10.0), ("/runs/b", 9.0))  # a found done, b resumed to its end
    twice = trial(2, ("/runs/a", 10.0), ("/runs/b", 9.0))  # the same params asked again
    assert spent_cpu_s([killed, retry, twice]) == 10.0 + 9.0
    assert spent_cpu_s([killed, trial(3, ("/runs/c", 2.5))]) == 16.5
    # Members that do not name their run count per trial and member.
    assert spent_cpu_s([trial(n, ("", 3.0), ("", 1.0)) for n in (4, 5)]) == 8.0


def test_random_sampler_draws_depend_on_trial_number_only():
    def draws(n_trials: int) -> list:
        study = optuna.create_study(sampler=TrialSeededRandomSampler(seed=3))
        study.optimize(lambda t: t.suggest_float("x", 0, 1) + t.suggest_int("n", 0, 100), n_trials=n_trials)
        return [t.params for t in study.trials]

    first, again = draws(3), draws(5)
    assert again[:3] == first  # a resumed or second process does not replay trial 0's draws...
    assert len({p["x"] for p in again}) == 5  # ...and the trials differ from each other


@pytest.mark.parametrize("seeded_per_trial", [False, True])
def test_a_resumed_tpe_study_does_not_ask_again_for_its_first_params(seeded_per_trial):
    def sampler() -> optuna.samplers.BaseSampler:  # a new one per process, as each sweeper start makes
        if seeded_per_trial:
            return TrialSeededTPESampler(0, n_startup_trials=5)
        return optuna.samplers.TPESampler(seed=0, n_startup_trials=5)

    storage = optuna.storages.InMemoryStorage()
    for _ in range(2):  # the study, then the same command again
        study = optuna.create_study(study_name="s", storage=storage, sampler=sampler(), load_if_exists=True)
        study.optimize(lambda t: t.suggest_float("x", 0, 1), n_trials=2)
    xs = [t.params["x"] for t in study.trials]
    # Optuna's TPE seeded once per process replays its start-up draws: trial 2 is trial 0.
    assert (xs[2] == xs[0]) is not seeded_per_trial
    if seeded_per_trial:
        assert len(set(xs)) == 4


# --- end to end -----------------------------------------------------------------------


def prior_draws(sampler: optuna.samplers.BaseSampler, distribution, n: int = 400, name: str = "k") -> list:
    study = optuna.create_study(sampler=sampler)
    return [study.ask({name: distribution}).params[name] for _ in range(n)]


def test_prior_draws_lie_around_the_centre_on_each_scale():
    sampler = TrialSeededPriorSampler(0, {"lr": 1e-3, "eps": 0.3, "batch": 256, "on": True}, width=0.1, choice=0.7)
    # A log range of 100x: sd 0.1 of it is a factor of 100 ** 0.1 = 1.58; within 2 sd, 95 %.
    lr = np.log10(prior_draws(sampler, FloatDistribution(1e-4, 1e-2, log=True), name="lr"))
    assert lr.min() >= -4 and lr.max() <= -2
    assert abs(np.median(lr) + 3) < 0.05 and 0.92 < np.mean(abs(lr + 3) < 0.4) < 0.98
    # A linear range, truncated at its low end: every draw inside, more of them above the centre.
    eps = np.array(prior_draws(sampler, FloatDistribution(0.0, 0.6), name="eps"))
    assert eps.min() >= 0 and eps.max() <= 0.6 and abs(np.median(eps) - 0.3) < 0.02
    # Integers on their step grid.
    batch = prior_draws(sampler, IntDistribution(64, 1024, step=64), name="batch")
    assert all(isinstance(b, int) and b % 64 == 0 and 64 <= b <= 1024 for b in batch)
    assert statistics.median(batch) == 256
    # A choice keeps its centre 70 % of the time, the others share the rest.
    on = prior_draws(sampler, CategoricalDistribution([True, False]), name="on")
    assert 0.64 < np.mean(on) < 0.76


def test_prior_draws_are_uniform_without_a_centre_or_a_setting():
    no_centre = TrialSeededPriorSampler(0, {"x": None, "c": "z"}, width=0.01, choice=1.0)
    x = np.array(prior_draws(no_centre, FloatDistribution(0.0, 1.0), name="x"))
    assert 0.2 < x.std() < 0.4  # a uniform's 0.29, not a sd of 0.01
    assert len(set(prior_draws(no_centre, CategoricalDistribution(["a", "b"]), name="c"))) == 2  # "z" is no choice
    numbers_only = TrialSeededPriorSampler(0, {"c": "a"}, width=0.1, choice=None)
    assert len(set(prior_draws(numbers_only, CategoricalDistribution(["a", "b"]), name="c"))) == 2
    # The same trial draws the same values, whichever process asks (as the random sampler's).
    again = TrialSeededPriorSampler(0, {"x": 0.5}, width=0.1, choice=None)
    assert prior_draws(again, FloatDistribution(0.0, 1.0), 5, "x") == prior_draws(
        TrialSeededPriorSampler(0, {"x": 0.5}, width=0.1, choice=None), FloatDistribution(0.0, 1.0), 5, "x"
    )


def test_tpe_starts_from_the_prior_and_bad_prior_settings_are_refused():
    tpe = build_sampler(SamplerConf(name="tpe", seed=0, n_startup_trials=50, prior_choice=1.0), {"c": "b"})
    assert set(prior_draws(tpe, CategoricalDistribution(["a", "b", "c"]), 50, "c")) == {"b"}
    for bad in ({"prior_width": 0.0}, {"prior_choice": 1.5}):
        with pytest.raises(ValueError, match="prior_"):
            build_sampler(SamplerConf(**bad))


def test_a_search_draws_around_the_composed_configs_values(tmp_path):
    sweep_dir = tmp_path / "sweep"
    proc = run_sweep(
        sweep_dir,
        "hydra.sweeper.n_trials=3",
        "hydra.sweeper.pruner.name=none",
        "hydra.sweeper.sampler.prior_width=0.001",
        "hydra.sweeper.sampler.prior_choice=1.0",
        "y=0.2",  # a fixed override moves the centre too
        "+hydra.sweeper.params.x='interval(0, 1)'",
        "+hydra.sweeper.params.y='interval(0, 1)'",
        "+hydra.sweeper.params.layers='choice(1, 2, 3)'",
        "epochs=1",
    )
    assert "random draws around the config's values: x=0.5, y=0.2, layers=1" in proc.stderr + proc.stdout
    for trial in load(sweep_dir).trials:
        assert trial.params["layers"] == 1
        assert trial.params["x"] == pytest.approx(0.5, abs=0.01) and trial.params["y"] == pytest.approx(0.2, abs=0.01)


def test_random_search_end_to_end(tmp_path):
    sweep_dir = tmp_path / "sweep"
    run_sweep(
        sweep_dir,
        "hydra.sweeper.n_trials=4",
        "hydra.sweeper.n_jobs=2",
        "hydra.sweeper.pruner.name=none",
        "+hydra.sweeper.params.x='interval(0, 1)'",
        "layers=range(1,4)",
        "y=choice(0.1,0.3)",
        "epochs=2",
    )
    study = load(sweep_dir)
    trials = study.trials
    assert [t.state for t in trials] == [TrialState.COMPLETE] * 4
    assert len({t.params["x"] for t in trials}) == 4
    for t in trials:
        # The job saw the sampled params: its return value is the toy objective of them.
        assert t.value == pytest.approx(toy_value(t.params))
        assert sorted(t.intermediate_values) == [1, 2]  # epochs count from 1
        assert (sweep_dir / str(t.number) / "epoch.txt").read_text() == "1\n"

    results = yaml.safe_load((sweep_dir / "optimization_results.yaml").read_text())
    assert results["best"]["value"] == max(t.value for t in trials)
    assert results["best"]["params"] == study.best_params
    assert results["trials"]["complete"] == 4
    table = pd.read_csv(sweep_dir / "trials.csv")
    assert list(table["number"]) == [0, 1, 2, 3] and set(table["state"]) == {"COMPLETE"}
    for name in ("optimization_history", "param_importances", "parallel_coordinate"):
        assert (sweep_dir / "study" / f"{name}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    # optuna-dashboard's own WSGI app serves the study from this storage.
    import optuna_dashboard

    app = optuna_dashboard.wsgi(f"sqlite:///{sweep_dir / 'optuna.db'}")

    def get(path: str) -> dict:
        environ = {"PATH_INFO": path, "REQUEST_METHOD": "GET"}
        setup_testing_defaults(environ)
        status = []
        body = b"".join(app(environ, lambda s, h, *a: status.append(s)))
        assert status[0].startswith("200"), status
        return json.loads(body)

    (summary,) = get("/api/studies")["study_summaries"]
    assert summary["study_name"] == "octosweep"
    assert len(get(f"/api/studies/{summary['study_id']}")["trials"]) == 4


COMMON = (
    "+hydra.sweeper.params.x='interval(0, 1)'",
    "hydra.sweeper.pruner.name=none",
    "hydra.sweeper.heartbeat_interval=1",
    "hydra.sweeper.grace_period=2",
)


def test_killed_sweep_resumes_and_requeues_its_running_trial(tmp_path):
    sweep_dir, record = tmp_path / "sweep", tmp_path / "record"
    args = (*COMMON, "hydra.sweeper.n_trials=4", "epochs=3", "epoch_s=0.4", f"record_dir={record}")
    proc = subprocess.Popen(
        sweep_command(sweep_dir, *args), env=sweep_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    deadline = time.monotonic() + 60
    while not list(record.glob("2-*")):
        assert proc.poll() is None and time.monotonic() < deadline, "trial 2 never started"
        time.sleep(0.05)
    time.sleep(0.3)  # into trial 2's first epoch
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    killed = load(sweep_dir).trials
    assert [t.state for t in killed] == [TrialState.COMPLETE] * 2 + [TrialState.RUNNING]

    run_sweep(sweep_dir, *args)  # the same command again
    trials = load(sweep_dir).trials
    assert trials[2].state == TrialState.FAIL
    (retry,) = [t for t in trials if t.system_attrs.get("failed_trial") == 2]
    assert retry.state == TrialState.COMPLETE and retry.params == trials[2].params
    assert [t.number for t in counted(trials)] == [0, 1, 3, 4]
    assert all(t.state == TrialState.COMPLETE for t in counted(trials))

    run_sweep(sweep_dir, *args)  # finished: a third run adds nothing
    assert len(load(sweep_dir).trials) == 5


def test_a_sweep_stopped_by_a_signal_requeues_its_running_trial_at_once(tmp_path):
    """SIGTERM (``kill``, a scheduler's preemption) to a sweep whose jobs are processes: the
    running trial is failed and re-queued as the sweep stops, not when it resumes, so that
    its end is when it stopped (a search's wall time: octosweep.validate.trials_wall_s)."""
    sweep_dir, record = tmp_path / "sweep", tmp_path / "record"
    args = (*COMMON, "hydra/launcher=mpi", "hydra.sweeper.n_trials=3", "epochs=3", "epoch_s=0.4",
            f"record_dir={record}")  # fmt: skip
    proc = subprocess.Popen(
        sweep_command(sweep_dir, *args), env=sweep_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    deadline = time.monotonic() + 60
    while not list(record.glob("1-*")):
        assert proc.poll() is None and time.monotonic() < deadline, "trial 1 never started"
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    output = proc.communicate(timeout=60)[0]
    stopped = datetime.now()
    assert proc.returncode == 75, output  # the requeue code: the same command resumes
    trials = load(sweep_dir).trials
    assert [t.state for t in trials] == [TrialState.COMPLETE, TrialState.FAIL, TrialState.WAITING], output
    assert trials[2].system_attrs["failed_trial"] == 1 and trials[2].params == trials[1].params
    assert trials[1].datetime_complete <= stopped
    assert "trial(s) 1 re-queued" in output

    run_sweep(sweep_dir, *args)  # the same command again: the re-queued trial runs first
    trials = load(sweep_dir).trials
    assert [t.state for t in trials] == [TrialState.COMPLETE, TrialState.FAIL, *[TrialState.COMPLETE] * 2]
    assert [t.number for t in counted(trials)] == [0, 2, 3]


def test_median_pruner_prunes_trials_worse_than_the_median(tmp_path):
    sweep_dir = tmp_path / "sweep"
    run_sweep(
        sweep_dir,
        "+hydra.sweeper.params.x='interval(0, 1)'",
        "hydra.sweeper.n_trials=8",
        "hydra.sweeper.pruner.name=median",
        "hydra.sweeper.pruner.n_startup_trials=2",
        "epochs=3",
    )
    trials = load(sweep_dir).trials
    pruned = [t for t in trials if t.state == TrialState.PRUNED]
    assert pruned, "seed 0 draws trials below the median: expected some pruned"
    done: list[float] = []  # first-epoch values of completed trials so far (trials run one by one)
    for t in trials:
        below = len(done) >= 2 and t.intermediate_values[1] < statistics.median(done)
        assert (t.state == TrialState.PRUNED) == below, (t.number, t.intermediate_values, done)
        if t.state == TrialState.PRUNED:
            # Stopped after its first epoch; its value is the last one it reported.
            assert list(t.intermediate_values) == [1] and t.value == t.intermediate_values[1]
            assert (sweep_dir / str(t.number) / "epoch.txt").read_text() == "0\n"
        else:
            done.append(t.intermediate_values[1])


def test_sweep_stops_at_the_max_failure_rate(tmp_path):
    sweep_dir = tmp_path / "sweep"
    proc = run_sweep(
        sweep_dir,
        "+hydra.sweeper.params.x='interval(0, 1)'",
        "hydra.sweeper.n_trials=8",
        "hydra.sweeper.max_failure_rate=0.25",
        "fail_above=0.3",
        check=False,
    )
    assert proc.returncode != 0
    trials = load(sweep_dir).trials
    failed = [t for t in trials if t.state == TrialState.FAIL]
    assert len(failed) == 3 and all(t.params["x"] > 0.3 for t in failed)  # 3 > 0.25 * 8
    assert all(t.params["x"] <= 0.3 for t in trials if t.state == TrialState.COMPLETE)
    assert "3 trials failed, more than max_failure_rate 0.25 of n_trials 8" in proc.stderr
    assert "Traceback" not in proc.stderr  # a one-line error, not a stack
    assert (sweep_dir / "trials.csv").exists()  # the outputs are written all the same


def test_the_pruner_judges_a_trials_seeds_by_their_median(tmp_path):
    sweep_dir = tmp_path / "sweep"
    # The basic launcher runs a trial's seeds one after another: the third completes each
    # epoch's set of three, reports their median and asks the pruner.
    run_sweep(
        sweep_dir,
        "+hydra.sweeper.params.x='interval(0, 1)'",
        "hydra.sweeper.n_trials=6",
        "hydra.sweeper.seeds_per_trial=3",
        "hydra.sweeper.pruner.name=median",
        "hydra.sweeper.pruner.n_startup_trials=2",
        "epochs=3",
        "hydra.sweep.subdir=${hydra.job.num}",
    )
    trials = load(sweep_dir).trials
    assert any(t.state == TrialState.PRUNED for t in trials), "seed 0 draws trials below the median"
    done: list[float] = []
    for t in trials:
        # By hand: seed s scores objective + s / 1000, so the median seed of 1000-1002 is 1001.
        first = toy_value(t.params, seed=1001) / 3
        assert t.intermediate_values[1] == pytest.approx(first)
        below = len(done) >= 2 and first < statistics.median(done)
        assert (t.state == TrialState.PRUNED) == below, (t.number, t.intermediate_values, done)
        if t.state == TrialState.COMPLETE:
            assert t.value == pytest.approx(toy_value(t.params, seed=1001))
            members = {f"seed={s}": pytest.approx(toy_value(t.params, seed=s)) for s in (1000, 1001, 1002)}
            assert t.user_attrs == {**members, "cpu_s": 9.0}  # 3 seeds x 3 epochs of 1 CPU s
            done.append(first)
        else:  # seeds 1000 and 1001 had finished; the third stopped at the cut
            assert list(t.intermediate_values) == [1]
            assert sorted(t.user_attrs) == ["cpu_s", "seed=1000", "seed=1001"]
            assert t.user_attrs["cpu_s"] == 3 + 3 + 1  # a pruned trial's cost counts too


@pytest.mark.parametrize("across", [None, "min"])
def test_a_trial_spans_variants_and_seeds(tmp_path, across):
    sweep_dir = tmp_path / "sweep"
    run_sweep(
        sweep_dir,
        "+hydra.sweeper.params.x='interval(0, 1)'",
        "hydra.sweeper.n_trials=2",
        "hydra.sweeper.seeds_per_trial=2",
        "hydra.sweeper.variants=['layers=1','layers=3']",
        "hydra.sweeper.aggregate=mean",
        f"hydra.sweeper.variant_aggregate={across or 'null'}",
        "hydra.sweeper.pruner.name=none",
        "epochs=2",
        "hydra.sweep.subdir=${hydra.job.num}",
    )
    for t in load(sweep_dir).trials:
        expected = {
            f"layers={layers},seed={seed}": toy_value({**t.params, "layers": layers}, seed=seed)
            for layers in (1, 3)
            for seed in (1000, 1001)
        }
        assert {k: v for k, v in t.user_attrs.items() if k != "cpu_s"} == pytest.approx(expected)
        by_layers = [statistics.mean(v for k, v in expected.items() if k.startswith(f"layers={n},")) for n in (1, 3)]
        # The members' mean, or the worse variant's mean over its seeds.
        assert t.value == pytest.approx(statistics.mean(expected.values()) if across is None else min(by_layers))
        assert t.user_attrs["cpu_s"] == 4 * 2 * 1.0  # 4 members, 2 epochs of epoch_cpu_s
        # The epoch-2 value the pruner saw, combined the same way (the toy curve ends at its value).
        assert t.intermediate_values[2] == pytest.approx(t.value)
    # What a per-variant floor groups members by (octosweep.pruners.FloorPruner).
    from octosweep.jobs import MEMBERS_ATTR

    assert load(sweep_dir).user_attrs[MEMBERS_ATTR]["variants"] == ["layers=1", "layers=1", "layers=3", "layers=3"]


def test_a_cpu_budget_ends_the_study_once_its_trials_have_spent_it(tmp_path):
    sweep_dir = tmp_path / "sweep"
    # Each trial costs 3 CPU s (3 epochs of 1): trials 0-2 start below the budget of 7.
    args = (*COMMON, "hydra.sweeper.n_trials=10", "hydra.sweeper.max_cpu_s=7", "epochs=3", "epoch_cpu_s=1")
    proc = run_sweep(sweep_dir, *args)
    trials = load(sweep_dir).trials
    assert [t.state for t in trials] == [TrialState.COMPLETE] * 3
    assert [t.user_attrs["cpu_s"] for t in trials] == [3.0, 3.0, 3.0]
    assert "the study's 7 CPU s (hydra.sweeper.max_cpu_s) are spent" in proc.stdout
    run_sweep(sweep_dir, *args)  # the same command again: the budget stays spent
    assert len(load(sweep_dir).trials) == 3
    run_sweep(sweep_dir, *args[:-3], "hydra.sweeper.max_cpu_s=10", "epochs=3")  # a larger budget goes on
    assert len(load(sweep_dir).trials) == 4


def test_enqueued_trials_run_first_and_once_per_study(tmp_path):
    sweep_dir = tmp_path / "sweep"
    args = (*COMMON, "epochs=1", "layers=range(1,4)", "hydra.sweeper.enqueue=[{x:0.25,layers:3},{x:0.75}]")
    run_sweep(sweep_dir, "hydra.sweeper.n_trials=3", *args)
    trials = load(sweep_dir).trials
    assert trials[0].params == {"x": 0.25, "layers": 3}
    assert trials[1].params["x"] == 0.75  # its layers drawn by the sampler
    run_sweep(sweep_dir, "hydra.sweeper.n_trials=4", *args)  # resumed: nothing queued again
    trials = load(sweep_dir).trials
    assert len(trials) == 4 and [t.params["x"] for t in trials].count(0.25) == 1
    assert all(t.state == TrialState.COMPLETE for t in trials)

    bad = run_sweep(tmp_path / "bad", *COMMON, "epochs=1", "hydra.sweeper.enqueue=[{z:1}]", check=False)
    assert bad.returncode != 0
    assert "hydra.sweeper.enqueue[0]: z not in the search space (hydra.sweeper.params: x)" in bad.stderr
    assert "Traceback" not in bad.stderr
