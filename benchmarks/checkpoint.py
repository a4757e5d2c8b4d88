"""What a checkpoint costs at its largest: size, seconds to write, seconds to read back.

A checkpoint holds the replay buffer's filled rows, so it is largest at the end of a run.
For Office (``task=office``) at ``+budget=long`` this computes how many transitions one rank's
buffer then holds (epochs x n_cycles x rollouts_per_cycle x T steps, at most
``agent.buffer_size``), fills a real buffer of the real env's spaces with that many (random
values of the right types, whole episodes of T steps: sampling speed does not matter here),
then times the app's own save (``RunDir.save``: ``torch.save`` into a temp file, fsync,
rename) and resume (``RunDir.resume``: CRC check, ``torch.load(weights_only=True)``, copy
into a fresh trainer's buffer). Writes ``reports/bench/checkpoint.json``.

    python -m benchmarks.checkpoint [--dir DIR] [--smoke] [overrides ...]

``--dir`` puts the checkpoint on the file system to measure (a shared one, say); the
default is a temporary directory. ``--smoke`` fills 10,000 transitions only.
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
from octosweep.replay import FilledHerReplayBuffer
from octosweep.rundir import RunDir
from octosweep.trainer import Trainer

OUT = Path("reports/bench/checkpoint.json")
WORKLOAD = ["task=office", "+budget=long"]
MIB = 2**20


def transitions_at_end(cfg) -> int:
    """Transitions one rank's replay buffer holds at the end of the run ``cfg`` describes."""
    protocol = cfg.protocol
    stored = cfg.epochs * protocol.n_cycles * protocol.rollouts_per_cycle * cfg.task.max_episode_steps
    return min(int(stored), int(cfg.agent.buffer_size))


def fill(buffer: FilledHerReplayBuffer, transitions: int, episode_steps: int, space: spaces.Dict) -> None:
    """``transitions`` random transitions in whole episodes of ``episode_steps`` per env."""
    rng = np.random.default_rng(0)
    rows = transitions // buffer.n_envs
    for store in (buffer.observations, buffer.next_observations):
        for key, array in store.items():
            box = space[key]
            assert isinstance(box, spaces.Box)
            low, high = np.maximum(box.low, -1e3), np.minimum(box.high, 1e3)
            array[:rows] = rng.uniform(low, high, size=(rows, buffer.n_envs, *box.shape)).astype(array.dtype)
    buffer.actions[:rows] = rng.uniform(-1, 1, size=buffer.actions[:rows].shape)
    buffer.rewards[:rows] = -1.0
    step = np.arange(rows) % episode_steps
    buffer.ep_start[:rows] = (np.arange(rows) - step)[:, None]
    buffer.ep_length[:rows] = episode_steps
    buffer.timeouts[:rows] = (step == episode_steps - 1)[:, None]
    buffer.dones[:rows] = buffer.timeouts[:rows]
    buffer.pos = rows % buffer.buffer_size
    buffer.full = rows == buffer.buffer_size
    buffer._current_ep_start[:] = buffer.pos


def measure(overrides: list[str], transitions: int | None, directory: Path) -> dict:
    cfg = compose(*overrides)
    target = transitions_at_end(cfg) if transitions is None else transitions
    trainer = Trainer(cfg, LocalComm(), seed=0)
    fill(trainer.replay_buffer, target, int(cfg.task.max_episode_steps), trainer.train_env.observation_space)
    run_dir = RunDir(directory)
    start = time.perf_counter()
    run_dir.save(trainer.records, trainer.state_dict())
    write_s = time.perf_counter() - start
    size = run_dir.checkpoint.stat().st_size
    trainer.close()
    del trainer
    gc.collect()

    fresh = Trainer(cfg, LocalComm(), seed=0)
    start = time.perf_counter()
    assert run_dir.resume(fresh.load_state_dict)
    load_s = time.perf_counter() - start
    buffer = fresh.replay_buffer
    held = (buffer.buffer_size if buffer.full else buffer.pos) * buffer.n_envs
    fresh.close()
    return {
        "overrides": overrides,
        "transitions": held,
        "buffer_size": int(cfg.agent.buffer_size),
        "observation_floats": int(sum(np.prod(s.shape) for s in fresh.train_env.observation_space.spaces.values())),
        "size_mib": round(size / MIB, 1),
        "bytes_per_transition": round(size / max(held, 1), 1),
        "write_s": round(write_s, 2),
        "load_s": round(load_s, 2),
    }


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.checkpoint", description=__doc__.splitlines()[0])
    parser.add_argument("--dir", type=Path, default=None, help="where to write the checkpoint (default: a temp dir)")
    parser.add_argument("--smoke", action="store_true", help="10,000 transitions: checks that it runs")
    parser.add_argument("overrides", nargs="*", help="config overrides after the workload's")
    args = parser.parse_args()
    out = OUT.parent / "smoke" / OUT.name if args.smoke else OUT
    with tempfile.TemporaryDirectory(dir=args.dir) as tmp:
        result = measure([*WORKLOAD, *args.overrides], 10_000 if args.smoke else None, Path(tmp))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
