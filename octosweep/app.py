"""One Hydra job = one training run in its run directory, resumable and skippable.

``train_app`` is the task function behind ``python -m octosweep``: it validates the config,
makes sure the run directory holds this config's run (``octosweep.identity``), hands the job
to ``mpiexec`` when ``mpi.ranks > 1``, skips a finished run, resumes a killed one from its
last checkpoint, trains epoch by epoch (:func:`train`), evaluates the final policy and
returns the run's objective.

The epoch loop calls small parts: the :class:`~octosweep.stopping.Stopper` decides why the
run stops (solved, cost budgets, trial pruning, epochs), the monitors show progress
(``octosweep.monitors``), ``RunDir.save`` checkpoints, and a preemption signal
(``octosweep.preemption``) makes every rank checkpoint at the next cycle boundary and end
as requeued; the same command then resumes it where it stopped.
"""

from __future__ import annotations

import contextlib
import logging
import shlex
import signal
import time

import numpy as np
import optuna
import torch as th
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig
from stable_baselines3.common.utils import set_random_seed

from octosweep import mpi_run
from octosweep.config import plain, solve_threshold, validate
from octosweep.distributed import Comm, get_comm, rank_seed
from octosweep.evaluate import check_transfers, transfer_targets, write_episodes, write_transfers
from octosweep.files import write_json
from octosweep.fine_tune import start_from
from octosweep.identity import reconcile
from octosweep.monitors import monitors
from octosweep.objective import objective, solved_summary
from octosweep.preemption import PreemptionGuard
from octosweep.provenance import source_commit, versions
from octosweep.run_files import RunResult
from octosweep.rundir import RunDir
from octosweep.stopping import SolvedRule, Stopper, StopReason
from octosweep.trainer import Trainer
from octosweep.trial import TrialReporter, open_trial

log = logging.getLogger(__name__)


def train_app(cfg: DictConfig) -> float | None:
    """Train (or skip, or resume) the run ``cfg`` describes; return its objective.

    On the ranks of a job spread over MPI (``mpi.ranks > 1``) this returns None: the job's
    front process, which started ``mpiexec``, reads the finished run's result once every
    rank has ended, and reports it (a pruned run included) as a single run would.
    """
    validate(cfg)
    transfer_targets(cfg)  # a bad target is one line now, not after training
    source_commit()  # cached now: the code that runs is the code at start
    run_dir = RunDir(HydraConfig.get().runtime.output_dir)
    front = mpi_run.world().Get_size() == 1
    # The job's own process holds the directory; the MPI ranks it starts are inside its claim.
    with run_dir.hold() if front else contextlib.nullcontext():
        if front:  # before anything is skipped, resumed or trained
            reconcile(run_dir.path, cfg, plain(cfg.resume.on_config_change))
        return _train_or_skip(cfg, run_dir)


def _train_or_skip(cfg: DictConfig, run_dir: RunDir) -> float | None:
    result = run_dir.result()
    if result is not None:
        log.info("%s is finished; skipping it", run_dir.path)
        if cfg.transfer and result["status"] != "pruned":  # targets added since it ended
            trainer = Trainer.from_run_dir(run_dir)
            write_transfers(run_dir.path, trainer.agent, cfg)
            trainer.close()
        reporter = open_trial(cfg.trial, run_dir.path)
        if reporter is not None:  # a re-queued trial: its other seeds' pruning needs this one's curve
            reporter.publish(run_dir.records(), done=True)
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
    """Train on this rank (every rank checkpoints after every epoch; rank 0 writes the
    progress), then rank 0 writes the evaluation and ``result.json``, which the ranks wait
    for. Returns the communicator the ranks trained with.

    On a preemption signal every rank checkpoints at the same cycle boundary and the process
    ends as :meth:`PreemptionGuard.end_preempted` says (requeued)."""
    with PreemptionGuard() as guard:
        comm = get_comm(cfg.mpi.grad_reduce)
        seed = rank_seed(cfg.seed, comm.rank)
        th.set_num_threads(cfg.torch_threads)
        set_random_seed(seed)
        trainer = Trainer(cfg, comm, seed)
        if not resume(cfg, run_dir, trainer) and cfg.init_from is not None:
            start_from(trainer, cfg.init_from)
        if comm.rank == 0:
            check_transfers(trainer.agent, cfg)
        reporter = open_trial(cfg.trial, run_dir.path) if comm.rank == 0 else None
        if reporter is not None and trainer.records:  # resumed: the trial learns the epochs before
            reporter.publish(trainer.records)
        reason = epoch_loop(cfg, run_dir, trainer, Preemption(guard, comm), Stopper(cfg, comm, reporter))
        if reason == StopReason.preempted:
            end_preempted(guard, trainer)
        if comm.rank == 0:
            finish(cfg, run_dir, trainer, reason, seed, reporter)
        trainer.close()
        comm.barrier()
        return comm


def epoch_loop(
    cfg: DictConfig, run_dir: RunDir, trainer: Trainer, preemption: Preemption, stopper: Stopper
) -> StopReason:
    """Train epoch after epoch, checkpointing each, until the stopper or a preemption ends the run."""
    shown = monitors(cfg, run_dir.path, trainer.epoch, writer=trainer.comm.rank == 0)
    reason = stopper.at_start(trainer.records)  # a run killed after its last epoch is done
    try:
        while reason is None:
            # At an epoch's start the state is the one on disk (just saved, or resumed from).
            if preemption.requested():
                reason = StopReason.preempted
                break
            record = trainer.run_epoch(preemption.requested)
            run_dir.save(trainer.records, trainer.state_dict(), trainer.comm)
            if record is None:  # stopped inside the epoch: saved at that cycle
                reason = StopReason.preempted
                break
            for monitor in shown:
                monitor.epoch_done(record)
            reason = stopper.after_epoch(trainer.records)
    finally:
        for monitor in shown:
            monitor.close(reason)
    return reason


class Preemption:
    """Whether any rank got a preemption signal: a collective (one small allreduce per
    cycle), so that all ranks stop at the same cycle boundary."""

    def __init__(self, guard: PreemptionGuard, comm: Comm) -> None:
        self.guard, self.comm = guard, comm

    def requested(self) -> bool:
        return bool(self.comm.allreduce_sum(np.array([float(self.guard.requested)]))[0])


def resume(cfg: DictConfig, run_dir: RunDir, trainer: Trainer) -> bool:
    """Load the run's newest checkpoint set into ``trainer``, if it has one (True then)."""
    fall_back = plain(cfg.resume.on_bad_checkpoint) == "previous"
    if not run_dir.resume(trainer.load_state_dict, trainer.comm, fall_back=fall_back):
        return False
    log.info("resuming %s after epoch %d, cycle %d", run_dir.path, trainer.epoch, trainer.cycle)
    return True


def end_preempted(guard: PreemptionGuard, trainer: Trainer) -> None:
    log.warning(
        "preempted (signal %s): checkpointed after epoch %d, cycle %d; the same command resumes",
        guard.signum,
        trainer.epoch,
        trainer.cycle,
    )
    trainer.close()
    trainer.comm.barrier()
    # MPICH's proxy sends SIGUSR1 to every live rank once one has exited (its failure notice,
    # pmodels/mpich#1598): a rank that has saved the run must not die of it, or mpiexec's exit
    # code says "killed by signal 10" where the ranks said "requeue".
    guard.end_preempted(ignore=(signal.SIGUSR1,) if trainer.comm.size > 1 else ())


def finish(
    cfg: DictConfig, run_dir: RunDir, trainer: Trainer, reason: StopReason, seed: int, reporter: TrialReporter | None
) -> None:
    """Rank 0's end of a run: the evaluation episodes, ``result.json``, and the trial told."""
    if reason != StopReason.pruned and cfg.evaluate and cfg.task.eval_episodes > 0:
        write_episodes(run_dir.path, trainer.agent, cfg, seed)
    if reason != StopReason.pruned:
        write_transfers(run_dir.path, trainer.agent, cfg)
    write_json(run_dir.result_json, run_result(cfg, trainer, reason).to_json())
    run_dir.drop_previous()  # only a resume needs the set before
    if reporter is not None:
        reporter.finish(trainer.records)


def run_result(cfg: DictConfig, trainer: Trainer, reason: StopReason) -> RunResult:
    """What ``result.json`` says of the run ``trainer`` trained, ended for ``reason``."""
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
    return RunResult(
        status="pruned" if reason == StopReason.pruned else "complete",
        solved=solved_summary(records, threshold, patience),
        stopped_when_solved=SolvedRule(cfg.stop.threshold, cfg.stop.patience).met(records),
        stop_reason=reason.value,
        epochs=trainer.epoch,
        final_test_success=records[-1].test_success if records else None,
        best_test_success=max((r.test_success for r in records), default=None),
        objective={"name": name, "value": value},
        wall_s=trainer.wall_s,
        env_steps=records[-1].env_steps if records else 0,
        updates=records[-1].updates if records else 0,
        seed=int(cfg.seed),
        ranks=trainer.comm.size,
        command=command_line(),
        versions=versions(),
        commit=source_commit(),
        finished_at=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    )


def command_line() -> str:
    """The command that reproduces this run: the app and its overrides."""
    overrides = list(HydraConfig.get().overrides.task)
    return " ".join(["python -m octosweep", *map(shlex.quote, overrides)])
