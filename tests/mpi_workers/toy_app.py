"""A small Hydra app with octosweep's MPI relaunch, for the launcher and fault tests.

Every rank joins one collective, then rank ``fail_rank`` (if set) raises, or rank
``kill_rank`` kills itself with SIGKILL, while the others wait in a second collective:
without fail-fast handling that is a hang. ``x=2`` raises on
all ranks and ``x=3`` raises ``optuna.TrialPruned``; otherwise the job returns the sum of
``x`` over the ranks. Rank 0 writes that value to ``toy_result.json`` in the run directory.
``wait_for_signal=true`` (one rank): write ``started`` in the run directory, wait for a
preemption signal, write ``signalled`` and end as a preempted run does (exit 75).

usage: python tests/mpi_workers/toy_app.py [x=1] [mpi.ranks=2] [fail_rank=1] [-m ...]
"""

import json
import os
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import hydra
from hydra.core.config_store import ConfigStore
from hydra.core.hydra_config import HydraConfig
from mpi4py import MPI

from octosweep import mpi_run
from octosweep.preemption import PreemptionGuard


@dataclass
class Mpi:
    ranks: int = 1


@dataclass
class ToyConfig:
    x: int = 1
    fail_rank: Optional[int] = None
    kill_rank: Optional[int] = None
    wait_for_signal: bool = False
    mpi: Mpi = field(default_factory=Mpi)


ConfigStore.instance().store(name="toy", node=ToyConfig)


@hydra.main(version_base="1.3", config_name="toy")
def main(cfg: ToyConfig) -> float:
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    result = run_dir / "toy_result.json"
    if cfg.wait_for_signal:
        with PreemptionGuard() as guard:
            (run_dir / "started").touch()
            for _ in range(600):
                if guard.requested:
                    (run_dir / "signalled").touch()
                    guard.end_preempted()
                time.sleep(0.1)
        raise TimeoutError("no signal came in 60 s")
    if mpi_run.maybe_relaunch(cfg):
        return json.loads(result.read_text())["value"]
    # Plain mpi4py, not octosweep's Comm: torch would triple these tests' start-up time.
    comm = MPI.COMM_WORLD
    total = float(comm.allreduce(cfg.x))
    if cfg.fail_rank == comm.rank:
        raise ValueError(f"toy failure on rank {comm.rank}")
    if cfg.kill_rank == comm.rank:
        os.kill(os.getpid(), signal.SIGKILL)
    comm.barrier()
    if cfg.x == 2:
        raise ValueError("job x=2 fails")
    if cfg.x == 3:
        import optuna

        raise optuna.TrialPruned("x=3 is pruned")
    if comm.rank == 0:
        result.write_text(json.dumps({"value": total, "size": comm.size}))
    return total


if __name__ == "__main__":
    main()
