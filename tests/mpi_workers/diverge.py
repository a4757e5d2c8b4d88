"""Rank 1 nudges one weight; ``check_identical`` must then fail on every rank, naming rank 1.

Each rank writes the error it got (or "no error") to ``OUT/rank{r}.txt``.

usage: diverge.py OUT
"""

import sys
from pathlib import Path

import torch

from octosweep.distributed import get_comm


def main(out: Path) -> None:
    comm = get_comm()
    model = torch.nn.Linear(3, 3)
    comm.broadcast_module(model)
    comm.check_identical(model, "critic")  # equal after the broadcast: must pass
    if comm.rank == 1:
        with torch.no_grad():
            model.weight[0, 0] += 1e-6
    try:
        comm.check_identical(model, "critic")
        message = "no error"
    except RuntimeError as err:
        message = str(err)
    (out / f"rank{comm.rank}.txt").write_text(message)


if __name__ == "__main__":
    main(Path(sys.argv[1]))
