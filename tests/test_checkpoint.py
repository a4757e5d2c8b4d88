"""Checkpoints: a trainer resumed from a saved epoch is the trainer that saved it (networks,
optimizer states, entropy coefficient, normaliser, counters, replay buffer, generators), for
every agent; and a checkpoint is input: a truncated, corrupted or tampered file is a
one-line error naming it, or, when asked for, the run goes back to the set before."""

from __future__ import annotations

import io
import os
import struct
import threading
import time
import zipfile
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pandas as pd
import pytest
import torch as th
from conftest import TINY, run_app, run_job
from test_resume import signal_after_rollouts

from octosweep.checkpoint import CheckpointFiles, point_of
from octosweep.checkpoint_set import CheckpointSet
from octosweep.config import compose
from octosweep.distributed import LocalComm
from octosweep.rundir import CHECKPOINT_FORMAT, CheckpointError, RunDir, RunDirInUse, read_checkpoint
from octosweep.trainer import Trainer


def assert_same(a: Any, b: Any, where: str = "state") -> None:
    """Equal nested dicts/lists of tensors, arrays and plain values."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), where
        for key in a:
            assert_same(a[key], b[key], f"{where}.{key}")
    elif isinstance(a, (list, tuple)):
        assert isinstance(b, (list, tuple)) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, th.Tensor):
        assert th.equal(a, b), where
    elif isinstance(a, np.ndarray):
        np.testing.assert_array_equal(a, b, err_msg=where)
    else:
        assert a == b, where


def optimizers(agent) -> dict[str, th.optim.Optimizer]:
    found = {"actor": agent.actor.optimizer, "critic": agent.critic.optimizer}
    if getattr(agent, "ent_coef_optimizer", None) is not None:
        found["ent_coef"] = agent.ent_coef_optimizer
    return found


@pytest.mark.parametrize("algo", ["her_ddpg", "her_td3", "her_sac", "her_tqc", "her_crossq"])
def test_a_resumed_trainer_is_the_saved_one(tmp_path, algo):
    cfg = compose(*TINY, f"agent={algo}")
    saved = Trainer(cfg, LocalComm(), seed=0)
    saved.run_epoch()
    run_dir = RunDir(tmp_path)
    run_dir.save(saved.records, saved.state_dict())
    resumed = Trainer(cfg, LocalComm(), seed=0)
    resumed.load_state_dict(run_dir.load_checkpoint())

    a, b = saved.agent, resumed.agent
    # Actor, critics and targets (CrossQ's batch renormalisation statistics and step counts too).
    assert_same(a.policy.state_dict(), b.policy.state_dict(), "policy")
    for name, optimizer in optimizers(a).items():
        assert_same(optimizer.state_dict(), optimizers(b)[name].state_dict(), name)
    if algo in ("her_sac", "her_tqc", "her_crossq"):
        assert th.equal(a.log_ent_coef, b.log_ent_coef) and a.log_ent_coef.item() != 0.0  # trained, then restored
        # Restored in place: the entropy optimizer still steps the coefficient SAC reads.
        assert b.ent_coef_optimizer.param_groups[0]["params"][0] is b.log_ent_coef
    assert_same(a.normalizer.state_dict(), b.normalizer.state_dict(), "normalizer")
    assert (resumed.epoch, resumed.env_steps, resumed.wall_s) == (saved.epoch, saved.env_steps, saved.wall_s)
    assert resumed.updates == saved.updates == 4 and resumed.records == saved.records
    assert_same(a.replay_buffer.state_dict(), b.replay_buffer.state_dict(), "replay")
    assert a.replay_buffer.pos == b.replay_buffer.pos > 0 and b.replay_buffer.valid_indices().size > 0

    # The same gradient step from both (same batch, same noise) leaves the same networks:
    # optimizer moments, TD3's and CrossQ's actor delay and the entropy coefficient all took part.
    th.manual_seed(1)
    np.random.seed(1)
    batch = a.replay_buffer.sample(16, env=a.normalizer)
    for agent in (a, b):
        th.manual_seed(2)
        agent.gradient_step(batch)
    assert_same(a.policy.state_dict(), b.policy.state_dict(), "policy after a step")
    saved.close()
    resumed.close()


RUN = [*TINY, "evaluate=false"]


def killed_after(run_dir: Path, epochs: int, monkeypatch: pytest.MonkeyPatch) -> RunDir:
    """A run dir as a run stopped after ``epochs`` epochs leaves it (the set before kept)."""
    with monkeypatch.context() as patch:
        signal_after_rollouts(patch, epochs * 2)  # TINY's 2 cycles per epoch
        with pytest.raises(SystemExit):
            run_job(run_dir, *RUN, "epochs=3")
    return RunDir(run_dir)


def truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def flip_a_byte(path: Path) -> None:
    """One byte of the file's largest tensor flipped (not of the zip's padding, which no CRC covers)."""
    with zipfile.ZipFile(path) as archive:
        largest = max(archive.infolist(), key=lambda info: info.compress_size)
    data = bytearray(path.read_bytes())
    header = largest.header_offset  # local header: 30 bytes, then the name and the extra field
    name_length, extra_length = struct.unpack("<HH", data[header + 26 : header + 30])
    data[header + 30 + name_length + extra_length + largest.compress_size // 2] ^= 0xFF
    path.write_bytes(bytes(data))


class Payload:
    """What a tampered checkpoint would carry: unpickling it runs code (here, a file)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def newest_chunk(run_dir: RunDir) -> Path:
    """The file of the replay rows that rank 0's newest checkpoint added."""
    return run_dir.replay_chunk(0, *read_checkpoint(run_dir.checkpoint)["replay"]["chunks"][-1])


@pytest.mark.parametrize(
    ("target", "damage", "says"),
    [
        (RunDir.checkpoint.fget, truncate, "truncated or not a checkpoint"),
        (RunDir.checkpoint.fget, flip_a_byte, "corrupted"),
        (RunDir.checkpoint.fget, None, "refused"),
        (newest_chunk, flip_a_byte, "corrupted"),
        (newest_chunk, None, "refused"),
        (newest_chunk, Path.unlink, "missing (a replay chunk that {head} lists)"),
    ],
)
def test_a_bad_checkpoint_is_a_one_line_error_naming_it(tmp_path, monkeypatch, target, damage, says):
    run_dir = killed_after(tmp_path / "run", 2, monkeypatch)
    path = target(run_dir)
    marker = tmp_path / "code-ran"
    if damage is None:  # tampered: a pickle that runs code where the state was
        th.save({"format": CHECKPOINT_FORMAT, "epoch": Payload(marker)}, path)
    else:
        damage(path)
    with pytest.raises(CheckpointError) as error:
        run_job(run_dir.path, *RUN, "epochs=3")
    message = str(error.value)
    assert message.startswith(f"{path}: ") and "\n" not in message
    assert says.format(head=run_dir.checkpoint) in message
    assert not marker.exists()


def test_on_bad_checkpoint_previous_resumes_from_the_set_before(tmp_path, monkeypatch):
    run_dir = killed_after(tmp_path / "run", 2, monkeypatch)
    truncate(run_dir.checkpoint)
    run_job(run_dir.path, *RUN, "epochs=3", "resume.on_bad_checkpoint=previous")
    assert (run_dir.path / "checkpoints" / "last.pt.bad").exists()  # kept to be looked at
    reference = tmp_path / "uninterrupted"
    run_job(reference, *RUN, "epochs=3")
    pd.testing.assert_frame_equal(
        pd.read_csv(run_dir.progress_csv).drop(columns=["wall_s", "cpu_s"]),
        pd.read_csv(reference / "progress.csv").drop(columns=["wall_s", "cpu_s"]),
    )


def test_the_app_reports_a_bad_checkpoint_in_one_line(tmp_path, monkeypatch):
    run_dir = killed_after(tmp_path / "run", 1, monkeypatch)
    truncate(run_dir.checkpoint)
    proc = run_app(*RUN, "epochs=3", f"hydra.run.dir={run_dir.path}", check=False)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1].startswith(f"octosweep: error: {run_dir.checkpoint}: truncated")
    assert "Traceback" not in proc.stderr


def test_a_buffer_saved_in_chunks_is_read_back_whole(tmp_path):
    """A buffer that wraps (9 rows, 4 more per epoch; odd, so the newest rows cut old
    episodes in two, whose lengths SB3 zeroes in rows of older chunks): after every save a
    fresh trainer resumed from the run dir holds the very same buffer."""
    cfg = compose(*TINY, "agent.buffer_size=18")
    trainer = Trainer(cfg, LocalComm(), seed=0)
    run_dir = RunDir(tmp_path)
    lists = []
    for _ in range(7):
        trainer.run_epoch()
        run_dir.save(trainer.records, trainer.state_dict())
        resumed = Trainer(cfg, LocalComm(), seed=0)
        assert RunDir(tmp_path).resume(resumed.load_state_dict)
        assert_same(trainer.replay_buffer.state_dict(), resumed.replay_buffer.state_dict(), "replay")
        np.testing.assert_array_equal(trainer.replay_buffer._current_ep_start, resumed.replay_buffer._current_ep_start)
        resumed.close()
        lists.append(run_dir.load_checkpoint()["replay"]["chunks"])
    # A snapshot, the rows of each save since (wrapping at 12), a snapshot again once the
    # chunks would hold over 2 buffers (at 20), then the rows since that.
    assert [[(c["since"], c["until"]) for c in chunks] for chunks in lists[3:]] == [
        [(0, 4), (4, 8), (8, 12), (12, 16)],
        [(0, 20)],
        [(0, 20), (20, 24)],
        [(0, 20), (20, 24), (24, 28)],
    ]
    assert [len(s["columns"]["actions"]) for s in lists[2][2]["segments"]] == [1, 3]  # rows 8-12 wrap
    assert len(lists[2][2]["patch"]["rows"]) > 0  # bookkeeping of an older chunk's row changed
    assert sorted(p.name for p in (tmp_path / "checkpoints" / "replay").iterdir()) == [
        f"rank0.rows{a}-{b}.pt"
        for a, b in [(0, 20), (20, 24), (24, 28)]  # the two newest sets'
    ]
    trainer.close()


def test_a_checkpoint_writes_about_the_same_bytes_every_epoch(tmp_path):
    """Each save writes the rows of its epoch (and the small rest of the state), not the
    whole buffer again: the bytes written per save stay flat as the buffer fills."""
    cfg = compose(*TINY, "protocol.rollouts_per_cycle=32", "protocol.n_cycles=4")
    trainer = Trainer(cfg, LocalComm(), seed=0)
    run_dir = RunDir(tmp_path)
    written, whole = [], []
    for _ in range(6):
        start = time.time_ns()  # an epoch before the save: the file system's coarser clock is past it by then
        trainer.run_epoch()
        run_dir.save(trainer.records, trainer.state_dict())
        written.append(sum(p.stat().st_size for p in tmp_path.rglob("*.pt") if p.stat().st_mtime_ns >= start))
        whole.append(size_of(trainer.replay_buffer.state_dict()))
    trainer.close()
    assert whole[-1] > 5 * whole[0]  # the whole buffer grew with every epoch
    assert max(written[1:]) < 1.1 * min(written[1:]), written


def size_of(state: dict[str, Any]) -> int:
    buffer = io.BytesIO()
    th.save(state, buffer)
    return len(buffer.getvalue())


# --- the checkpoint set alone (octosweep.checkpoint_set): two ranks as two threads ----------


class ThreadComm:
    """Rank ``rank`` of ``size`` threads: the barrier and sum that a checkpoint set calls."""

    def __init__(self, rank: int, size: int, barrier: threading.Barrier, board: list) -> None:
        self.rank, self.size, self._barrier, self._board = rank, size, barrier, board

    def barrier(self) -> None:
        self._barrier.wait(timeout=30)

    def allreduce_sum(self, array: np.ndarray) -> np.ndarray:
        self._board[self.rank] = np.asarray(array)
        self.barrier()
        total = np.sum(self._board, axis=0)
        self.barrier()  # every rank has read the board before it is written again
        return total


def on_ranks(work: Callable[[ThreadComm], Any], size: int = 2) -> list[Any]:
    """``work(comm)`` on ``size`` ranks at once; each rank's result, or the exception it
    raised (a rank that fails breaks the barrier the others wait at, as an MPI abort would)."""
    barrier, board = threading.Barrier(size), [None] * size
    results: list[Any] = [None] * size

    def run(rank: int) -> None:
        try:
            results[rank] = work(ThreadComm(rank, size, barrier, board))
        except Exception as error:  # noqa: BLE001  (handed to the test)
            results[rank] = error
            barrier.abort()

    threads = [threading.Thread(target=run, args=(rank,)) for rank in range(size)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    return results


ROWS = 10  # the fake replay buffer's rows (one env)


def fake_state(epoch: int, rank: int) -> dict[str, Any]:
    """A rank's state after ``epoch`` epochs: a value, and a buffer of 2 rows per epoch in
    the layout of octosweep.replay_chunks.replay_state (rows never wrap here)."""
    added = 2 * epoch
    actions = np.arange(ROWS, dtype=np.float32).reshape(ROWS, 1) + 100 * rank
    ep_start = np.zeros((ROWS, 1), dtype=np.int64)
    ep_length = np.where(np.arange(ROWS) < added, 2, 0).reshape(ROWS, 1).astype(np.int64)
    columns = {"actions": actions, "ep_start": ep_start, "ep_length": ep_length}
    snapshot = {
        "since": 0,
        "until": added,
        "segments": [{"start": 0, "columns": {k: th.from_numpy(v[:added]) for k, v in columns.items()}}],
        "patch": {"rows": th.zeros(0, dtype=th.int64), "ep_start": th.zeros((0, 1), dtype=th.int64),
                  "ep_length": th.zeros((0, 1), dtype=th.int64)},
    }  # fmt: skip
    replay = {"buffer_size": ROWS, "n_envs": 1, "pos": added, "full": False, "added": added, "chunks": [snapshot]}
    return {"epoch": epoch, "cycle": 0, "value": th.tensor([epoch + 10.0 * rank]), "replay": replay}


def test_a_set_is_committed_by_rank_0s_file_after_every_other_ranks(tmp_path):
    files = CheckpointFiles(tmp_path / "checkpoints")
    sets = [CheckpointSet(files), CheckpointSet(files)]  # one per rank, kept over the saves
    seen_at_commit = []

    def save(epoch: int) -> Callable[[ThreadComm], None]:
        def work(comm: ThreadComm) -> None:
            def committed() -> None:  # rank 0, its head just written: rank 1's file is there
                seen_at_commit.append((files.rank(1, (epoch, 0)).exists(), point_of(read_checkpoint(files.head))))

            sets[comm.rank].save(fake_state(epoch, comm.rank), comm, on_commit=committed)

        return work

    for epoch in (1, 2, 3):
        assert on_ranks(save(epoch)) == [None, None]
    assert seen_at_commit == [(True, (1, 0)), (True, (2, 0)), (True, (3, 0))]
    assert point_of(read_checkpoint(files.previous)) == (2, 0)
    # Each rank keeps its files of the two newest sets, and the replay chunks they list.
    assert sorted(p.name for p in files.rank_files()) == ["rank1.epoch2.cycle0.pt", "rank1.epoch3.cycle0.pt"]
    assert read_checkpoint(files.head)["replay"]["chunks"] == [(0, 2), (2, 4), (4, 6)]
    assert sorted(p.name for p in files.replay_chunks()) == [
        f"rank{r}.rows{a}-{b}.pt" for r in (0, 1) for a, b in [(0, 2), (2, 4), (4, 6)]
    ]
    head = read_checkpoint(files.head)
    assert (head["rank"], head["ranks"], head["format"]) == (0, 2, CHECKPOINT_FORMAT)

    # Resumed by fresh processes: every rank its own state of the newest set, buffer whole.
    def resume(comm: ThreadComm) -> dict[str, Any]:
        loaded = {}
        assert CheckpointSet(files).resume(loaded.update, comm)
        return loaded

    for rank, state in enumerate(on_ranks(resume)):
        assert point_of(state) == (3, 0) and state["value"].item() == 3 + 10 * rank
        chunks = state["replay"]["chunks"]
        assert [(c["since"], c["until"]) for c in chunks] == [(0, 2), (2, 4), (4, 6)]
        assert th.cat([s["columns"]["actions"] for c in chunks for s in c["segments"]]).flatten().tolist() == [
            float(i + 100 * rank) for i in range(6)
        ]

    CheckpointSet(files).drop_previous()  # the run finished: only the newest set stays
    assert not files.previous.exists() and [p.name for p in files.rank_files()] == ["rank1.epoch3.cycle0.pt"]
    assert len(files.replay_chunks()) == 6  # the newest set lists them all


class Killed(Exception):
    """A process's end, in the middle of a save."""


def test_a_save_killed_before_its_commit_leaves_the_set_before(tmp_path, monkeypatch):
    files = CheckpointFiles(tmp_path / "checkpoints")
    sets = [CheckpointSet(files), CheckpointSet(files)]
    assert on_ranks(lambda comm: sets[comm.rank].save(fake_state(1, comm.rank), comm)) == [None, None]

    from octosweep import checkpoint_set

    write = checkpoint_set.write_checkpoint

    def killed_at_the_head(path: Path, state: dict[str, Any]) -> None:
        if path == files.head:
            raise Killed  # rank 0 dies once every other rank's file of the point is written
        write(path, state)

    monkeypatch.setattr(checkpoint_set, "write_checkpoint", killed_at_the_head)
    rank0, rank1 = on_ranks(lambda comm: sets[comm.rank].save(fake_state(2, comm.rank), comm))
    monkeypatch.undo()
    assert isinstance(rank0, Killed) and isinstance(rank1, threading.BrokenBarrierError)
    assert files.rank(1, (2, 0)).exists() and not files.head.exists()
    assert point_of(read_checkpoint(files.previous)) == (1, 0) and files.rank(1, (1, 0)).exists()

    def resume(comm: ThreadComm) -> dict[str, Any]:
        loaded = {}
        assert CheckpointSet(files).resume(loaded.update, comm)
        return loaded

    # The head went before the kill (rotated to previous.pt): the set before is resumed.
    assert [point_of(state) for state in on_ranks(resume)] == [(1, 0), (1, 0)]


def test_a_bad_file_of_another_rank_stops_every_rank_or_falls_back_to_the_set_before(tmp_path):
    files = CheckpointFiles(tmp_path / "checkpoints")
    sets = [CheckpointSet(files), CheckpointSet(files)]
    for epoch in (1, 2):
        assert on_ranks(lambda comm, e=epoch: sets[comm.rank].save(fake_state(e, comm.rank), comm)) == [None, None]
    truncate(files.rank(1, (2, 0)))

    def resume(fall_back: bool) -> Callable[[ThreadComm], Any]:
        def work(comm: ThreadComm) -> Any:
            loaded: dict[str, Any] = {}
            CheckpointSet(files).resume(loaded.update, comm, fall_back=fall_back)
            return point_of(loaded)

        return work

    rank0, rank1 = on_ranks(resume(fall_back=False))
    assert isinstance(rank1, CheckpointError) and str(rank1).startswith(f"{files.rank(1, (2, 0))}: truncated")
    assert isinstance(rank0, threading.BrokenBarrierError)  # waited for the abort that rank 1's error is
    assert on_ranks(resume(fall_back=True)) == [(1, 0), (1, 0)]
    assert (files.directory / "last.pt.bad").exists() and not files.head.exists()


def test_a_run_dir_is_held_by_one_process_at_a_time(tmp_path):
    run_dir = RunDir(tmp_path / "run")
    with run_dir.hold():
        with pytest.raises(RunDirInUse, match=f"is in use by pid {os.getpid()} "):
            with RunDir(tmp_path / "run").hold():  # another open file: flock refuses it too
                pass
    with run_dir.hold():  # let go of at the end: taken again
        assert (run_dir.path / ".lock").read_text().startswith(f"pid {os.getpid()} ")
    assert (run_dir.path / ".lock").read_text() == ""
