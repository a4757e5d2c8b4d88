"""What a checkpoint costs: size, seconds to write, seconds to read back.

A checkpoint holds each rank's replay buffer as chunk files (octosweep/replay_chunks.py): a save
writes the rows added since the one before, and now and then a snapshot of all of them.
For Office (``task=office``) at ``budget=long`` this fills a real buffer of the real env's
spaces with what one rank's buffer holds at the run's end (epochs x n_cycles x
rollouts_per_cycle x T transitions, the newest ``agent.buffer_size`` of them: random values
of the right types, whole episodes of T steps; sampling speed does not matter here), then
times the app's own save (``RunDir.save``: ``torch.save`` into a temp file, fsync, rename):

- the snapshot: the first save of a run directory, as a run writes it when its chunks
  would hold over 2 buffers (the largest a checkpoint gets);
- an epoch's checkpoint after it: the rows of one more epoch of 10 cycles, then of one of
  50 (``budget=long``'s own; ``conf/experiment/time_to_solve.yaml`` runs it in epochs of 10);

then its resume (``RunDir.resume``: CRC checks, ``torch.load(weights_only=True)``, the
chunks copied in order into a fresh trainer's buffer). Writes ``reports/bench/checkpoint.json``.

    python -m benchmarks.checkpoint [--dir DIR] [--smoke] [overrides ...]

``--dir`` puts the checkpoint on the file system to measure (a shared one, say); the
default is a temporary directory. ``--smoke`` holds 10,000 transitions and epochs of 1,000.
"""

from __future__ import annotations

import argparse
import gc
import json
import tempfile
import time
from pathlib import Path

import numpy as np
from gymnasium import spaces

from octosweep.config import compose
from octosweep.distributed import LocalComm
from octosweep.replay import NStepHerReplayBuffer
from octosweep.rundir import RunDir
from octosweep.trainer import Trainer

OUT = Path("reports/bench/checkpoint.json")
WORKLOAD = ["task=office", "budget=long"]
EPOCH_CYCLES = (10, 50)  # the epochs whose checkpoint is measured after the snapshot
MIB = 2**20
BLOCK = 50_000  # rows filled at a time: the random values' temporaries stay small


def transitions_stored(cfg) -> int:
    """Transitions one rank stores over the run ``cfg`` describes (its buffer keeps the
    newest ``agent.buffer_size``)."""
    protocol = cfg.protocol
    return int(cfg.epochs * protocol.n_cycles * protocol.rollouts_per_cycle * cfg.task.max_episode_steps)


def append(buffer: NStepHerReplayBuffer, transitions: int, episode_steps: int, space: spaces.Dict) -> None:
    """``transitions`` more random transitions, whole episodes of ``episode_steps`` per env,
    at the buffer's stream position as ``add`` would put them (only the rows that stay)."""
    rng = np.random.default_rng(buffer.added)
    rows = transitions // buffer.n_envs
    first = buffer.added + max(rows - buffer.buffer_size, 0)
    for block in range(first, buffer.added + rows, BLOCK):
        stream = np.arange(block, min(block + BLOCK, buffer.added + rows))
        at = stream % buffer.buffer_size
        for store in (buffer.observations, buffer.next_observations):
            for key, array in store.items():
                box = space[key]
                assert isinstance(box, spaces.Box)
                low, high = np.maximum(box.low, -1e3), np.minimum(box.high, 1e3)
                array[at] = rng.uniform(low, high, size=(len(at), buffer.n_envs, *box.shape)).astype(array.dtype)
        buffer.actions[at] = rng.uniform(-1, 1, size=buffer.actions[at].shape)
        buffer.rewards[at] = -1.0
        step = stream % episode_steps
        buffer.ep_start[at] = ((stream - step) % buffer.buffer_size)[:, None]
        buffer.ep_length[at] = episode_steps
        buffer.timeouts[at] = (step == episode_steps - 1)[:, None]
        buffer.dones[at] = buffer.timeouts[at]
    buffer.added += rows
    buffer.pos = buffer.added % buffer.buffer_size
    buffer.full = buffer.full or buffer.added >= buffer.buffer_size
    buffer._current_ep_start[:] = buffer.pos


def timed_save(run_dir: RunDir, trainer: Trainer) -> dict:
    """Save ``trainer`` into ``run_dir`` (rank 0 alone): seconds, and the size of the files
    it wrote (``last.pt`` and the replay chunks that were not there before)."""
    chunks = run_dir.path / "checkpoints" / "replay"
    before = set(chunks.glob("*.pt"))
    start = time.perf_counter()
    run_dir.save(trainer.records, trainer.state_dict())
    write_s = time.perf_counter() - start
    replay = sum(p.stat().st_size for p in set(chunks.glob("*.pt")) - before)
    size = run_dir.checkpoint.stat().st_size + replay
    return {"size_mib": round(size / MIB, 1), "replay_mib": round(replay / MIB, 1), "write_s": round(write_s, 2)}


def measure(overrides: list[str], directory: Path, smoke: bool = False) -> dict:
    """The snapshot's and the epochs' checkpoints of the run ``overrides`` describe, saved in
    ``directory``, and their resume; with ``smoke``, 10,000 transitions and epochs of 1,000."""
    cfg = compose(*overrides)
    T = int(cfg.task.max_episode_steps)
    per_cycle = int(cfg.protocol.rollouts_per_cycle) * T
    target = 10_000 if smoke else transitions_stored(cfg)
    epochs = {cycles: 1_000 if smoke else cycles * per_cycle for cycles in EPOCH_CYCLES}
    trainer = Trainer(cfg, LocalComm(), seed=0)
    buffer = trainer.replay_buffer
    space = trainer.train_env.observation_space
    assert isinstance(space, spaces.Dict)
    append(buffer, target - sum(epochs.values()), T, space)
    run_dir = RunDir(directory)
    snapshot = timed_save(run_dir, trainer)  # a run dir's first save: every row
    held = (buffer.buffer_size if buffer.full else buffer.pos) * buffer.n_envs
    snapshot["replay_bytes_per_transition"] = round(snapshot["replay_mib"] * MIB / max(held, 1), 1)
    incremental = {}
    for cycles, added in epochs.items():
        append(buffer, added, T, space)
        incremental[f"{cycles}_cycles"] = {"transitions": added, **timed_save(run_dir, trainer)}
    head = run_dir.load_checkpoint()
    assert head is not None
    chunks = len(head["replay"]["chunks"])
    trainer.close()
    del trainer, buffer
    gc.collect()

    fresh = Trainer(cfg, LocalComm(), seed=0)
    start = time.perf_counter()
    assert run_dir.resume(fresh.load_state_dict)
    load_s = time.perf_counter() - start
    buffer = fresh.replay_buffer
    fresh.close()
    return {
        "overrides": overrides,
        "transitions_stored": target,
        "transitions": (buffer.buffer_size if buffer.full else buffer.pos) * buffer.n_envs,
        "buffer_size": int(cfg.agent.buffer_size),
        "observation_floats": int(sum(np.prod(s.shape) for s in space.spaces.values() if s.shape)),
        "snapshot": snapshot,
        "epoch_checkpoint": incremental,
        "load": {"chunks": chunks, "load_s": round(load_s, 2)},
    }


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.checkpoint", description=__doc__.splitlines()[0])
    parser.add_argument("--dir", type=Path, default=None, help="where to write the checkpoint (default: a temp dir)")
    parser.add_argument("--smoke", action="store_true", help="10,000 transitions, epochs of 1,000: checks that it runs")
    parser.add_argument("overrides", nargs="*", help="config overrides after the workload's")
    args = parser.parse_args()
    out = OUT.parent / "smoke" / OUT.name if args.smoke else OUT
    with tempfile.TemporaryDirectory(dir=args.dir) as tmp:
        result = measure([*WORKLOAD, *args.overrides], Path(tmp), smoke=args.smoke)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
