"""How much our training pipeline costs on top of the bare network updates.

In one run, for every network size and batch of ``--sizes`` (the thesis's 3 x 256 with
batch 256, and small ones where a tuned configuration may land), alternately: (a) the
compute floor, a bare PyTorch DDPG update of that actor and critic on a random batch
(target, critic step, actor step), timed before and after every (b); (b) our pipeline,
whole epochs of the thesis protocol (rollouts, HER sampling and relabelling, normaliser,
gradient steps, Polyak, test rollouts, bookkeeping) on RandomDirection and EmptyRandomized
with the same sizes, per update. Overhead = (b) / (a) - 1; the targets: < 25 % at the
thesis's size, and the pipeline within 1.5x of the floor (overhead < 50 %) at every size.
Both are timed in wall-clock and in this process's CPU time (everything here runs on one
thread): other work on the machine stretches the wall-clock times far more than the CPU
times, though a busy sibling core slows the CPU too.
Writes reports/bench/train.json.

    python -m benchmarks.train [--repeats 3] [--sizes 3x256:256 3x128:256 2x64:256]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import torch as th
from torch import nn

from octosweep.config import compose
from octosweep.distributed import LocalComm
from octosweep.trainer import Trainer

OUT = Path("reports/bench/train.json")
TASKS = {"RandomDirection": "random_direction", "EmptyRandomized": "empty_randomized"}


def mlp(n_in: int, n_out: int, hidden: int = 256, depth: int = 3) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(depth):
        layers += [nn.Linear(n_in if i == 0 else hidden, hidden), nn.ReLU()]
    return nn.Sequential(*layers, nn.Linear(hidden, n_out))


def bare_update_seconds(
    obs_dim: int, n_updates: int, batch: int = 256, depth: int = 3, hidden: int = 256
) -> tuple[float, float]:
    """Wall and CPU seconds per bare DDPG update (the floor: no replay buffer, no env, no
    bookkeeping)."""
    actor, critic = mlp(obs_dim, 3, hidden, depth), mlp(obs_dim + 3, 1, hidden, depth)
    actor_t, critic_t = mlp(obs_dim, 3, hidden, depth), mlp(obs_dim + 3, 1, hidden, depth)
    opt_a, opt_c = th.optim.Adam(actor.parameters(), 1e-3), th.optim.Adam(critic.parameters(), 1e-3)
    obs, next_obs = th.randn(batch, obs_dim), th.randn(batch, obs_dim)
    actions, rewards = th.rand(batch, 3) * 2 - 1, -th.rand(batch, 1)

    def update() -> None:
        with th.no_grad():
            next_q = critic_t(th.cat([next_obs, th.tanh(actor_t(next_obs))], 1))
            target = (rewards + 0.98 * next_q).clamp(-50, 0)
        loss = (critic(th.cat([obs, actions], 1)) - target).pow(2).mean()
        opt_c.zero_grad()
        loss.backward()
        opt_c.step()
        pi = th.tanh(actor(obs))
        loss = -critic(th.cat([obs, pi], 1)).mean() + pi.pow(2).mean()
        opt_a.zero_grad()
        loss.backward()
        opt_a.step()

    for _ in range(10):
        update()
    start, cpu_start = time.perf_counter(), time.process_time()
    for _ in range(n_updates):
        update()
    return (time.perf_counter() - start) / n_updates, (time.process_time() - cpu_start) / n_updates


def pipeline_update_seconds(
    task: str, n_cycles: int, depth: int = 3, hidden: int = 256, batch: int = 256
) -> tuple[float, float, int, int]:
    """Wall and CPU seconds per update of our pipeline over one whole epoch (test rollouts
    included), with the epoch's updates and env steps."""
    cfg = compose(
        f"task={task}",
        f"protocol.n_cycles={n_cycles}",
        f"agent.n_hidden={depth}",
        f"agent.hidden_size={hidden}",
        f"protocol.batch_size={batch}",
    )
    trainer = Trainer(cfg, LocalComm(), seed=0)
    # Warm-up: one cycle's rollouts and batches (fills the buffer, loads the env's kernels).
    trainer.rollout(trainer.train_env, reset_seed=0, train=True)
    trainer.normalizer.sync(trainer.comm)
    trainer.agent.train_batches(40, batch)
    updates, steps = trainer.updates, trainer.env_steps
    start, cpu_start = time.perf_counter(), time.process_time()
    trainer.run_epoch()
    seconds, cpu_seconds = time.perf_counter() - start, time.process_time() - cpu_start
    trainer.close()
    n = trainer.updates - updates
    return seconds / n, cpu_seconds / n, n, trainer.env_steps - steps


def parse_size(text: str) -> tuple[int, int, int]:
    """``"2x64:128"`` -> (depth 2, width 64, batch 128)."""
    net, _, batch = text.partition(":")
    depth, _, hidden = net.partition("x")
    return int(depth), int(hidden), int(batch or 256)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=2, help="alternations of floor and pipeline")
    parser.add_argument("--cycles", type=int, default=50, help="cycles per timed epoch (40 batches each)")
    parser.add_argument(
        "--sizes",
        nargs="+",
        default=["3x256:256", "3x128:256", "2x64:256"],  # her_ddpg, her_fast, a small one
        help="DEPTHxWIDTH:BATCH of actor and critic, and the batch size",
    )
    parser.add_argument("--smoke", action="store_true", help="one repeat of one cycle: checks that it runs")
    args = parser.parse_args()
    out = OUT.parent / "smoke" / OUT.name if args.smoke else OUT
    if args.smoke:
        args.repeats, args.cycles = 1, 1
    th.set_num_threads(1)
    records = []
    for depth, hidden, batch in map(parse_size, args.sizes):
        for name, task in TASKS.items():
            obs_dim = 26 + 3 + 3  # observation + achieved + desired goal (visual range 1)
            floor, ours, floor_cpu, ours_cpu = [], [], [], []
            for _ in range(args.repeats):
                # The floor both before and after the pipeline: a load that changes meanwhile
                # moves both sides.
                for step in ("floor", "pipeline", "floor"):
                    if step == "floor":
                        wall, cpu = bare_update_seconds(obs_dim, n_updates=400, batch=batch, depth=depth, hidden=hidden)
                        floor.append(wall), floor_cpu.append(cpu)
                    else:
                        wall, cpu, updates, env_steps = pipeline_update_seconds(task, args.cycles, depth, hidden, batch)
                        ours.append(wall), ours_cpu.append(cpu)
            f, p = statistics.median(floor), statistics.median(ours)
            fc, pc = statistics.median(floor_cpu), statistics.median(ours_cpu)
            records.append(
                dict(
                    task=name,
                    n_batches=40,
                    batch_size=batch,
                    hidden=f"{depth}x{hidden}",
                    torch_threads=1,
                    bare_update_ms=f * 1e3,
                    pipeline_update_ms=p * 1e3,
                    overhead=p / f - 1,
                    within_1_5x=p / f <= 1.5,
                    bare_update_cpu_ms=fc * 1e3,
                    pipeline_update_cpu_ms=pc * 1e3,
                    cpu_overhead=pc / fc - 1,
                    updates_per_epoch=updates,
                    env_steps_per_epoch=env_steps,
                )
            )
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(records, indent=2) + "\n")
    print(
        f"{'task':<16} {'net':>6} {'batch':>5} {'bare ms':>8} {'ours ms':>8} {'overhead':>9}"
        f" {'bare cpu':>9} {'ours cpu':>9} {'cpu ovh':>8}"
    )
    for r in records:
        print(
            f"{r['task']:<16} {r['hidden']:>6} {r['batch_size']:>5} {r['bare_update_ms']:8.2f} "
            f"{r['pipeline_update_ms']:8.2f} {r['overhead']:9.1%} {r['bare_update_cpu_ms']:9.2f} "
            f"{r['pipeline_update_cpu_ms']:9.2f} {r['cpu_overhead']:8.1%}"
        )
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
