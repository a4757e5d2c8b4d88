"""Exact resume, in this process: a run stopped after any cycle (by a real preemption
signal, at a chosen point) and resumed writes the progress.csv of a run never stopped.

tests/test_preemption.py sends the signals from outside to real processes (1 and 2 ranks),
and kills one; these cover the points inside and between epochs, for every agent.
"""

from __future__ import annotations

import signal
from pathlib import Path

import pandas as pd
import pytest
from conftest import TINY, run_job

from octosweep.agents import UpdateStats
from octosweep.distributed import LocalComm
from octosweep.preemption import REQUEUE_EXIT_CODE
from octosweep.rollout import RolloutResult
from octosweep.run_files import EpochRecord
from octosweep.rundir import RunDir, point_of, read_checkpoint
from octosweep.trainer import EpochTally, Trainer

EPOCHS = 3
N_CYCLES = 3  # a stop inside an epoch has cycles on both sides of it
RUN = [*TINY, f"protocol.n_cycles={N_CYCLES}", f"epochs={EPOCHS}", "evaluate=false"]


def progress(run_dir: Path) -> pd.DataFrame:
    """progress.csv without its timings (the one thing a resumed run may change)."""
    return pd.read_csv(run_dir / "progress.csv").drop(columns=["wall_s", "cpu_s"])


_uninterrupted: dict[tuple[str, ...], pd.DataFrame] = {}


def uninterrupted(tmp_path_factory: pytest.TempPathFactory, *overrides: str) -> pd.DataFrame:
    """The progress of the run never stopped (one run per overrides and test session)."""
    if overrides not in _uninterrupted:
        run_dir = tmp_path_factory.mktemp("uninterrupted")
        run_job(run_dir, *RUN, *overrides)
        _uninterrupted[overrides] = progress(run_dir)
    return _uninterrupted[overrides]


def signal_after_rollouts(monkeypatch: pytest.MonkeyPatch, n: int, signum: int = signal.SIGUSR1) -> None:
    """The process signals itself (a real signal, to the run's real handler) at the end of
    its ``n``-th training rollout, i.e. inside cycle n (counted from 1 over the run)."""
    rollout = Trainer.rollout
    done = []

    def counting(self, env, reset_seed, train):
        result = rollout(self, env, reset_seed, train)
        if train:
            done.append(1)
            if len(done) == n:
                signal.raise_signal(signum)
        return result

    monkeypatch.setattr(Trainer, "rollout", counting)


@pytest.mark.parametrize(
    ("algo", "rollouts", "point"),
    [
        ("her_ddpg", 2, (0, 2)),  # inside the first epoch
        ("her_ddpg", 3, (1, 0)),  # in its last cycle: the epoch ends, then the run stops
        ("her_ddpg", 5, (1, 2)),  # inside the second epoch, replay and normaliser filled
        ("her_td3", 5, (1, 2)),
        ("her_sac", 5, (1, 2)),
        ("her_tqc", 5, (1, 2)),
        ("her_crossq", 5, (1, 2)),
    ],
)
def test_a_run_stopped_by_a_signal_resumes_as_if_never_stopped(
    tmp_path, tmp_path_factory, monkeypatch, algo, rollouts, point
):
    run_dir = tmp_path / "run"
    with monkeypatch.context() as patch:
        signal_after_rollouts(patch, rollouts)
        with pytest.raises(SystemExit) as stopped:
            run_job(run_dir, *RUN, f"agent={algo}")
    assert stopped.value.code == REQUEUE_EXIT_CODE
    assert not (run_dir / "result.json").exists()
    assert point_of(read_checkpoint(RunDir(run_dir).checkpoint)) == point
    assert len(pd.read_csv(run_dir / "progress.csv")) == point[0]  # the epochs done

    run_job(run_dir, *RUN, f"agent={algo}")
    pd.testing.assert_frame_equal(progress(run_dir), uninterrupted(tmp_path_factory, f"agent={algo}"))
    assert not RunDir(run_dir).previous_checkpoint.exists()  # a finished run drops the set before


def test_a_run_stopped_twice_resumes_as_if_never_stopped(tmp_path, tmp_path_factory, monkeypatch):
    run_dir = tmp_path / "run"
    for n in (2, 2):  # inside epoch 1, then 2 cycles after the resume: inside epoch 2
        with monkeypatch.context() as patch:
            signal_after_rollouts(patch, n, signal.SIGTERM)
            with pytest.raises(SystemExit):
                run_job(run_dir, *RUN)
    assert point_of(read_checkpoint(RunDir(run_dir).checkpoint)) == (1, 1)
    assert point_of(read_checkpoint(RunDir(run_dir).previous_checkpoint)) == (1, 0)  # epoch 1's end
    run_job(run_dir, *RUN)
    pd.testing.assert_frame_equal(progress(run_dir), uninterrupted(tmp_path_factory))


# The scale rises after every epoch (success 0): each epoch trains at another one.
CURRICULUM = ["curriculum.goal_scale=0.25", "curriculum.success=0"]


def test_a_run_on_a_goal_curriculum_resumes_as_if_never_stopped(tmp_path, tmp_path_factory, monkeypatch):
    run_dir = tmp_path / "run"
    with monkeypatch.context() as patch:
        signal_after_rollouts(patch, 5)  # inside the second epoch, trained at the second scale
        with pytest.raises(SystemExit):
            run_job(run_dir, *RUN, *CURRICULUM)
    assert point_of(read_checkpoint(RunDir(run_dir).checkpoint)) == (1, 2)
    run_job(run_dir, *RUN, *CURRICULUM)
    resumed = progress(run_dir)
    pd.testing.assert_frame_equal(resumed, uninterrupted(tmp_path_factory, *CURRICULUM))
    assert resumed.goal_scale.tolist() == [0.25, 0.5, 0.75] and resumed.curriculum_success.notna().all()


# 9 buffer rows (2 envs): each epoch adds 6, so the buffer wraps in the second, and an odd
# size leaves old episodes cut in two by the newest rows, whose lengths SB3 then zeroes.
WRAPPING = ["agent.buffer_size=18", "epochs=5"]


@pytest.mark.parametrize(
    ("rollouts", "point", "chunks"),
    [
        (8, (2, 2), [(0, 6), (6, 12), (12, 16)]),  # a snapshot, then the rows of each save since
        (12, (4, 0), [(0, 24)]),  # the chunks would have held over 2 buffers: a snapshot again
    ],
)
def test_a_run_stopped_after_its_buffer_wrapped_resumes_as_if_never_stopped(
    tmp_path, tmp_path_factory, monkeypatch, rollouts, point, chunks
):
    run_dir = tmp_path / "run"
    with monkeypatch.context() as patch:
        signal_after_rollouts(patch, rollouts)
        with pytest.raises(SystemExit):
            run_job(run_dir, *RUN, *WRAPPING)
    head = read_checkpoint(RunDir(run_dir).checkpoint)
    assert point_of(head) == point and head["replay"]["full"]
    assert head["replay"]["chunks"] == chunks
    if len(chunks) > 1:  # the episode bookkeeping of older chunks' rows changed, and was saved
        last = read_checkpoint(RunDir(run_dir).replay_chunk(0, *chunks[-1]))
        assert len(last["patch"]["rows"]) > 0 and last["segments"][0]["start"] == chunks[-1][0] % 9

    run_job(run_dir, *RUN, *WRAPPING)
    pd.testing.assert_frame_equal(progress(run_dir), uninterrupted(tmp_path_factory, *WRAPPING))


def test_a_handler_installed_before_is_called_after_the_checkpoint(tmp_path, monkeypatch):
    """submitit's: it requeues the job and exits; one that returns leaves the exit to us."""
    run_dir = tmp_path / "run"
    seen = []

    def submitit_like(signum, frame):
        seen.append((signum, point_of(read_checkpoint(RunDir(run_dir).checkpoint))))

    previous = signal.signal(signal.SIGUSR2, submitit_like)
    try:
        signal_after_rollouts(monkeypatch, 2, signal.SIGUSR2)
        with pytest.raises(SystemExit) as stopped:
            run_job(run_dir, *RUN)
        assert signal.getsignal(signal.SIGUSR2) is submitit_like  # ours is gone again
    finally:
        signal.signal(signal.SIGUSR2, previous)
    assert seen == [(signal.SIGUSR2, (0, 2))]  # once, with the checkpoint already written
    assert stopped.value.code == REQUEUE_EXIT_CODE


def test_the_epoch_so_far_is_checkpointed_and_averaged_into_its_row():
    stats = [UpdateStats(critic_loss=0.5, actor_loss=float("nan"), mean_q=-1.0), UpdateStats(0.25, 0.2, -2.0)]
    tally = EpochTally.from_state_dict(EpochTally([1.0, 0.0, 1.0, 1.0], stats).state_dict())  # a resume's
    test = RolloutResult(successes=[1.0, 0.0], returns=[-1.0, -3.0])
    record = tally.record(LocalComm(), test, epoch=2, env_steps=40, updates=8, wall_s=1.23456, cpu_s=2.0)
    assert record == EpochRecord(
        epoch=2,
        env_steps=40,
        updates=8,
        train_success=0.75,
        test_success=0.5,
        test_mean_return=-2.0,
        actor_loss=0.2,  # TD3's skipped actor steps (NaN) left out
        critic_loss=0.375,
        mean_q=-1.5,
        wall_s=1.235,
        cpu_s=2.0,
    )
    assert record.goal_scale == 1.0 and record.curriculum_success is None  # no curriculum test
