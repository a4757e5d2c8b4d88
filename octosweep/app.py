"""One Hydra job = one training run in its run directory, resumable and skippable.

``train_app`` is the task function behind ``python -m octosweep``: it validates the config,
hands the job to ``mpiexec`` when ``mpi.ranks > 1``, skips a finished run, resumes a killed
one from its last checkpoint, trains epoch by epoch (reporting to an Optuna trial when
the sweeper set one), evaluates the final policy and returns the run's objective.

A preemption signal (``octosweep.preemption``) makes the run checkpoint at the next cycle
boundary and end as requeued; the same command then resumes it where it stopped.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import importlib.util
import logging
import shlex
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path

import numpy as np
import optuna
import torch as th
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf
from stable_baselines3.common.utils import set_random_seed
from tqdm import tqdm

from octosweep import mpi_run
from octosweep.config import plain, solve_threshold, validate
from octosweep.distributed import Comm, get_comm, rank_seed
from octosweep.evaluate import write_episodes
from octosweep.files import write_json, write_text
from octosweep.objective import cost, objective, solved_at, solved_summary
from octosweep.preemption import PreemptionGuard
from octosweep.rundir import EpochRecord, RunDir
from octosweep.trainer import Trainer
from octosweep.trial import TrialReporter, open_trial

log = logging.getLogger(__name__)

VERSIONED = (
    "octosweep",
    "torch",
    "stable_baselines3",
    "gymnasium",
    "octomap-python",
    "hydra-core",
    "optuna",
    "numpy",
    "mpi4py",
)


def train_app(cfg: DictConfig) -> float | None:
    """Train (or skip, or resume) the run ``cfg`` describes; return its objective.

    On the ranks of a job spread over MPI (``mpi.ranks > 1``) this returns None: the job's
    front process, which started ``mpiexec``, reads the finished run's result once every
    rank has ended, and reports it (a pruned run included) as a single run would.
    """
    validate(cfg)
    source_commit()  # cached now: the code that runs is the code at start
    run_dir = RunDir(HydraConfig.get().runtime.output_dir)
    # The job's own process holds the directory; the MPI ranks it starts are inside its claim.
    with run_dir.hold() if mpi_run.world().Get_size() == 1 else contextlib.nullcontext():
        return _train_or_skip(cfg, run_dir)


def _train_or_skip(cfg: DictConfig, run_dir: RunDir) -> float | None:
    if run_dir.result() is not None:
        log.info("%s is finished; skipping it", run_dir.path)
        reporter = open_trial(cfg.trial)
        if reporter is not None:  # a re-queued trial: its other seeds' pruning needs this one's curve
            reporter.publish([r.test_success for r in run_dir.records()], done=True)
    elif not mpi_run.maybe_relaunch(cfg):  # the ranks train it, or this process does
        if train(cfg, run_dir).size > 1:
            return None
    return finished_objective(run_dir)


def finished_objective(run_dir: RunDir) -> float:
    """The objective a finished run recorded; raises ``TrialPruned`` for a pruned one."""
    result = run_dir.result()
    if result is None:
        raise RuntimeError(f"{run_dir.path} has no result.json: the run did not finish")
    if result["status"] == "pruned":
        raise optuna.TrialPruned(f"pruned after epoch {result['epochs']}")
    return float(result["objective"]["value"])


def train(cfg: DictConfig, run_dir: RunDir) -> Comm:
    """Train on this rank; every rank checkpoints after every epoch (rank 0 writes the
    progress), and at the end rank 0 writes the evaluation and ``result.json``, which the
    ranks wait for (one end for the job). Returns the communicator the ranks trained with.

    On a preemption signal every rank checkpoints at the same cycle boundary and the process
    ends as :meth:`PreemptionGuard.end_preempted` says (requeued)."""
    with PreemptionGuard() as guard:
        comm = get_comm(cfg.mpi.grad_reduce)
        return _train(cfg, run_dir, comm, guard)


def preempted(guard: PreemptionGuard, comm: Comm) -> bool:
    """Whether any rank got a preemption signal: a collective, so that all ranks stop at the
    same cycle boundary (one small allreduce per cycle)."""
    return bool(comm.allreduce_sum(np.array([float(guard.requested)]))[0])


def _train(cfg: DictConfig, run_dir: RunDir, comm: Comm, guard: PreemptionGuard) -> Comm:
    writer = comm.rank == 0
    seed = rank_seed(cfg.seed, comm.rank)
    th.set_num_threads(cfg.torch_threads)
    set_random_seed(seed)
    if writer:
        write_text(run_dir.path / "config.yaml", OmegaConf.to_yaml(cfg, resolve=True))

    board = open_tensorboard(cfg, run_dir, writer)
    trainer = Trainer(cfg, comm, seed)
    fall_back = plain(cfg.resume.on_bad_checkpoint) == "previous"
    if run_dir.resume(trainer.load_state_dict, comm, fall_back=fall_back):
        log.info("resuming %s after epoch %d, cycle %d", run_dir.path, trainer.epoch, trainer.cycle)
    reporter = open_trial(cfg.trial) if writer else None
    if reporter is not None and trainer.records:  # resumed: the trial learns the epochs before
        reporter.publish([r.test_success for r in trainer.records])
    stop = stop_reason(cfg, trainer.records, reporter, comm)  # a run killed after its last epoch is done
    stopped = False  # by a preemption signal
    preempt = functools.partial(preempted, guard, comm)
    with tqdm(
        total=cfg.epochs,
        initial=trainer.epoch,
        desc=cfg.task.name,
        unit="epoch",
        disable=not (writer and show_progress(cfg)),
    ) as bar:
        while trainer.epoch < cfg.epochs and stop is None:
            # At an epoch's start the state is the one on disk (just saved, or resumed from).
            stopped = preempt()
            if stopped:
                break
            record = trainer.run_epoch(preempt)
            run_dir.save(trainer.records, trainer.state_dict(), comm)
            if record is None:  # stopped inside the epoch: saved at that cycle
                stopped = True
                break
            if board is not None:
                for key, value in dataclasses.asdict(record).items():
                    board.record(f"progress/{key}", value)
                board.dump(step=record.env_steps)
            bar.update(1)
            bar.set_postfix(test_success=f"{record.test_success:.2f}")
            log.info("epoch %d: test success %.3f", record.epoch, record.test_success)
            stop = stop_reason(cfg, trainer.records, reporter, comm)
            if pruned_by_trial(reporter, record, comm, last=stop is not None or trainer.epoch >= cfg.epochs):
                stop = "pruned"
        if stop == "solved":
            log.info(
                "solved at epoch %d (stop.threshold %s for %d epochs): stopping",
                trainer.epoch,
                cfg.stop.threshold,
                cfg.stop.patience,
            )
        elif stop in ("max_cost", "beat_best"):
            log.info("unsolved after epoch %d at its cost limit (stop.%s): stopping", trainer.epoch, stop)

    if stopped:
        log.warning(
            "preempted (signal %s): checkpointed after epoch %d, cycle %d; the same command resumes",
            guard.signum,
            trainer.epoch,
            trainer.cycle,
        )
        trainer.close()
        comm.barrier()
        guard.end_preempted()
    if writer:
        if stop != "pruned" and cfg.evaluate and cfg.task.eval_episodes > 0:
            write_episodes(run_dir, trainer.agent, cfg, seed)
        write_result(cfg, run_dir, trainer, stop)
        run_dir.drop_previous()  # only a resume needs the set before
        if reporter is not None:
            reporter.finish()
    if board is not None:
        board.close()
    trainer.close()
    comm.barrier()
    return comm


def stops_solved(cfg: DictConfig, records: list[EpochRecord]) -> bool:
    """True once ``stop.threshold`` (when set) has held for ``stop.patience`` epochs."""
    return cfg.stop.threshold is not None and solved_at(records, cfg.stop.threshold, cfg.stop.patience) is not None


def stop_reason(cfg: DictConfig, records: list[EpochRecord], reporter: TrialReporter | None, comm: Comm) -> str | None:
    """Why the run ends after its last epoch in ``records``, before ``epochs`` runs out:
    "solved" (``stop.threshold``), "max_cost" (it has cost ``stop.max_cost``) or "beat_best"
    (``stop.beat_best`` times the best trial's time to solve); None: it goes on.

    Every rank sees the same records (rank-summed costs, rank-averaged success), but only
    rank 0 holds the trial: rank 0 decides on the cost limits and tells the others.
    """
    if not records:
        return None
    if stops_solved(cfg, records):
        return "solved"
    reason = 0.0  # 1: max_cost, 2: beat_best
    if comm.rank == 0:
        spent = cost(records[-1], plain(cfg.objective.unit))
        best = reporter.best_value() if (reporter is not None and cfg.stop.beat_best is not None) else None
        if cfg.stop.max_cost is not None and spent >= cfg.stop.max_cost:
            reason = 1.0
        elif best is not None and best < 0 and spent >= cfg.stop.beat_best * -best:
            reason = 2.0
    reason = float(comm.allreduce_sum(np.array([reason]))[0])
    return {1.0: "max_cost", 2.0: "beat_best"}.get(reason)


def pruned_by_trial(reporter: TrialReporter | None, record: EpochRecord, comm: Comm, last: bool) -> bool:
    """Report the epoch to the Optuna trial (rank 0 holds it) and tell every rank its verdict.
    After the last epoch the run is complete whatever the pruner says: nothing is left to save."""
    pruned = 0.0
    if reporter is not None:
        try:
            reporter.report(record.epoch, record.test_success)
        except optuna.TrialPruned:
            pruned = 0.0 if last else 1.0
    return bool(comm.allreduce_sum(np.array([pruned]))[0])


def open_tensorboard(cfg: DictConfig, run_dir: RunDir, writer: bool):
    """SB3's logger writing TensorBoard events to ``<run dir>/tensorboard/`` (rank 0 only), or
    None; every rank checks for the package, so that all of them stop alike without it."""
    if plain(cfg.logger) != "tensorboard":
        return None
    if importlib.util.find_spec("tensorboard") is None:
        raise ValueError("logger=tensorboard needs the tensorboard package: pip install 'octosweep[tensorboard]'")
    from stable_baselines3.common.logger import configure

    return configure(str(run_dir.path / "tensorboard"), ["tensorboard"]) if writer else None


def show_progress(cfg: DictConfig) -> bool:
    if cfg.progress_bar is not None:
        return bool(cfg.progress_bar)
    return HydraConfig.get().mode != RunMode.MULTIRUN and sys.stderr.isatty()


def write_result(cfg: DictConfig, run_dir: RunDir, trainer: Trainer, stop: str | None) -> None:
    """``result.json``; ``stop`` is what ended the run early (:func:`stop_reason`, or
    "pruned"), None when it ran every epoch."""
    records = trainer.records
    name = plain(cfg.objective.name)
    threshold, patience = solve_threshold(cfg), int(cfg.stop.patience)
    value = objective(
        records,
        name,
        threshold=threshold,
        patience=patience,
        unit=plain(cfg.objective.unit),
        unsolved_penalty=cfg.objective.unsolved_penalty,
        budget=cfg.stop.max_cost,
    )
    write_json(
        run_dir.result_json,
        {
            "status": "pruned" if stop == "pruned" else "complete",
            "solved": solved_summary(records, threshold, patience),
            "stopped_when_solved": stops_solved(cfg, records),
            # What ended it: "epochs" (all ran), "solved", "max_cost", "beat_best" or "pruned".
            "stop_reason": stop or "epochs",
            "epochs": trainer.epoch,
            "final_test_success": records[-1].test_success if records else None,
            "best_test_success": max((r.test_success for r in records), default=None),
            "objective": {"name": name, "value": value},
            "wall_s": trainer.wall_s,
            "env_steps": records[-1].env_steps if records else 0,
            "updates": records[-1].updates if records else 0,
            "seed": int(cfg.seed),
            "ranks": trainer.comm.size,
            "command": command_line(),
            "versions": versions(),
            "commit": source_commit(),
            "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        },
    )


def command_line() -> str:
    """The command that reproduces this run: the app and its overrides."""
    overrides = list(HydraConfig.get().overrides.task)
    return " ".join(["python -m octosweep", *map(shlex.quote, overrides)])


OCTOSWEEP_ROOT = Path(__file__).resolve().parent.parent
# What a run's result depends on: edits elsewhere (docs, tests, analysis) leave it clean.
CODE_PATHS = ("envs", "octosweep", "conf", "hydra_plugins", "pyproject.toml")


@functools.cache
def source_commit(root: Path = OCTOSWEEP_ROOT) -> str | None:
    """The git commit of the checkout at ``root`` (octosweep's own), "-dirty" when the code
    or configs that a run uses (CODE_PATHS, untracked files included) differ from it; None
    outside a git checkout. Results pages name it beside their figures."""

    def git(*args: str) -> str:
        return subprocess.run(
            ["git", "-C", str(root), *args], capture_output=True, text=True, check=True, timeout=30
        ).stdout.strip()

    try:
        head = git("rev-parse", "--short", "HEAD")
        dirty = git("status", "--porcelain", "--", *CODE_PATHS)
    except (OSError, subprocess.SubprocessError):
        return None
    return head + ("-dirty" if dirty else "")


def versions() -> dict[str, str]:
    found = {}
    for name in VERSIONED:
        try:
            found[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    return found
