"""MPI scaling: the training protocol on 1 rank against N ranks, in one run.

Run ``python -m benchmarks.mpi`` (``--ranks 1 2``, ``--epochs``, then config overrides).
For each rank count it starts ``mpiexec -n R python -m mpi4py -m benchmarks.mpi --worker``;
every rank builds the run's Trainer (as ``python -m octosweep mpi.ranks=R`` would, one
torch thread per rank), trains one warm-up epoch, then times ``--epochs`` epochs: its env
steps/s, updates/s and the seconds its gradient allreduces took (``Comm.allreduce_seconds``,
waiting for the slower rank included), then one allreduce of the critic's size alone.
Writes ``reports/bench/mpi.json``: per rank count the per-rank figures and the totals, and
the ratio of total env steps/s (and samples/s) of the largest rank count to 1 rank, against
the target of 1.7x for 2 ranks. The machine's load average is recorded with them: on a
shared machine the ratio says as much about the neighbours as about MPI.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "reports" / "bench" / "mpi.json"
TARGET_RATIO_2_RANKS = 1.7
# A room task with the thesis's network and batch, shortened to a few cycles per epoch.
WORKLOAD = ["task=empty_randomized", "protocol.n_cycles=4", "protocol.n_test_rollouts=2",
            "agent.buffer_size=100000", "evaluate=false"]


def worker(out: Path, epochs: int, overrides: list[str]) -> None:
    """One rank: warm up, time ``epochs`` epochs, rank 0 writes every rank's figures."""
    import torch as th
    from mpi4py import MPI

    from octosweep.config import compose, validate
    from octosweep.distributed import get_comm, rank_seed
    from octosweep.trainer import Trainer

    th.set_num_threads(1)  # one core per rank: 1 rank and N ranks compare core for core
    cfg = compose(*overrides)
    validate(cfg)
    comm = get_comm(cfg.mpi.grad_reduce)
    trainer = Trainer(cfg, comm, rank_seed(cfg.seed, comm.rank))
    trainer.run_epoch()  # warm-up: first allocations, buffer filling
    steps, updates, reduce_s = trainer.env_steps, trainer.agent._n_updates, comm.allreduce_seconds
    MPI.COMM_WORLD.Barrier()
    start = time.perf_counter()
    for _ in range(epochs):
        trainer.run_epoch()
    wall = time.perf_counter() - start
    n_updates = trainer.agent._n_updates - updates
    mine = {
        "rank": comm.rank,
        "wall_s": wall,
        "env_steps": trainer.env_steps - steps,
        "updates": n_updates,
        # Every rank's update uses its own batch, so the samples learned from scale with ranks.
        "samples": n_updates * int(cfg.protocol.batch_size),
        "env_steps_per_s": (trainer.env_steps - steps) / wall,
        "updates_per_s": n_updates / wall,
        "allreduce_s_per_update": (comm.allreduce_seconds - reduce_s) / max(n_updates, 1),
    }
    mine["allreduce_only_s"] = allreduce_only_seconds(trainer.agent.critic.parameters())
    trainer.close()
    ranks = MPI.COMM_WORLD.gather(mine)
    if comm.rank == 0:
        out.write_text(json.dumps(ranks))


def allreduce_only_seconds(params, repeats: int = 50) -> float:
    """One allreduce of the critic's gradient size, the ranks first lined up by a barrier.

    In training, ``allreduce_seconds`` also holds the wait for the slowest rank; this is the
    communication alone.
    """
    import numpy as np
    from mpi4py import MPI

    buffer = np.zeros(sum(p.numel() for p in params), dtype=np.float32)
    total = 0.0
    for _ in range(repeats):
        MPI.COMM_WORLD.Barrier()
        start = time.perf_counter()
        MPI.COMM_WORLD.Allreduce(MPI.IN_PLACE, buffer, op=MPI.SUM)
        total += time.perf_counter() - start
    return total / repeats


def measure(ranks: int, epochs: int, overrides: list[str]) -> dict:
    """Run the worker on ``ranks`` ranks; its per-rank figures and their totals."""
    mpiexec = Path(sys.executable).parent / "mpiexec"
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "ranks.json"
        subprocess.run([str(mpiexec), "-n", str(ranks), sys.executable, "-m", "mpi4py", "-m", "benchmarks.mpi",
                        "--worker", str(out), "--epochs", str(epochs), *overrides],
                       cwd=ROOT, env=env, check=True)
        per_rank = json.loads(out.read_text())
    wall = max(r["wall_s"] for r in per_rank)
    return {
        "ranks": ranks,
        "per_rank": per_rank,
        "wall_s": wall,
        "total_env_steps_per_s": sum(r["env_steps"] for r in per_rank) / wall,
        "total_updates_per_s": sum(r["updates"] for r in per_rank) / wall,
        "total_samples_per_s": sum(r["samples"] for r in per_rank) / wall,
        "allreduce_s_per_update": sum(r["allreduce_s_per_update"] for r in per_rank) / len(per_rank),
        "allreduce_only_s": sum(r["allreduce_only_s"] for r in per_rank) / len(per_rank),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ranks", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--epochs", type=int, default=2, help="timed epochs after one warm-up epoch")
    parser.add_argument("--worker", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("overrides", nargs="*", help="config overrides after the built-in workload")
    args = parser.parse_args()
    overrides = [*WORKLOAD, *args.overrides]
    if args.worker:
        worker(args.worker, args.epochs, overrides)
        return
    load_before = os.getloadavg()
    results = [measure(r, args.epochs, overrides) for r in args.ranks]
    base = next((r for r in results if r["ranks"] == 1), None)
    report = {
        "workload": overrides,
        "timed_epochs": args.epochs,
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
        "results": results,
    }
    if base is not None:
        widest = results[-1]
        ratio = widest["total_env_steps_per_s"] / base["total_env_steps_per_s"]
        report["scaling"] = {
            "ranks": widest["ranks"],
            "env_steps_ratio": ratio,
            "samples_ratio": widest["total_samples_per_s"] / base["total_samples_per_s"],
            "target_ratio_2_ranks": TARGET_RATIO_2_RANKS,
            "meets_target": widest["ranks"] != 2 or ratio >= TARGET_RATIO_2_RANKS,
        }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n")
    for r in results:
        print(f"{r['ranks']} rank(s): {r['total_env_steps_per_s']:.0f} env steps/s, "
              f"{r['total_updates_per_s']:.1f} updates/s in total, "
              f"{1e3 * r['allreduce_s_per_update']:.2f} ms allreduce per update "
              f"({1e3 * r['allreduce_only_s']:.2f} ms of it communication)")
    if "scaling" in report:
        s = report["scaling"]
        print(f"{s['ranks']} ranks / 1 rank: {s['env_steps_ratio']:.2f}x env steps/s "
              f"(target {TARGET_RATIO_2_RANKS}x for 2 ranks); load average {load_before[0]:.1f}")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
