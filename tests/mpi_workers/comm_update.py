"""One gradient update of a small model on two ranks, next to its single-process reference.

Rank r trains on batch ``r`` (A or B) through :class:`MpiComm`; every rank also computes,
alone, the gradients of both batches and the update a single process would make with their
mean. Each rank saves both to ``OUT/rank{r}.npz`` for the test to compare.

usage: comm_update.py OUT {mean,sum}
"""

import sys
from pathlib import Path

import numpy as np
import torch

from octosweep.distributed import get_comm


def make_model(seed: int) -> torch.nn.Module:
    torch.manual_seed(seed)
    return torch.nn.Sequential(torch.nn.Linear(5, 16), torch.nn.Tanh(), torch.nn.Linear(16, 2))


def batch(index: int) -> tuple[torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(100 + index)
    return torch.randn(32, 5, generator=gen), torch.randn(32, 2, generator=gen)


def flat_grads(model: torch.nn.Module) -> np.ndarray:
    return torch.cat([p.grad.reshape(-1) for p in model.parameters()]).numpy().copy()


def flat_params(model: torch.nn.Module) -> np.ndarray:
    return torch.cat([p.detach().reshape(-1) for p in model.parameters()]).numpy().copy()


def backward(model: torch.nn.Module, index: int) -> None:
    x, y = batch(index)
    model.zero_grad()
    torch.nn.functional.mse_loss(model(x), y).backward()


def main(out: Path, mode: str) -> None:
    torch.set_num_threads(1)
    comm = get_comm(mode)
    # Different initial weights on each rank: broadcast_module must replace them with rank 0's.
    model = make_model(seed=comm.rank)
    init_before = flat_params(model)
    comm.broadcast_module(model)
    init = flat_params(model)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-2)

    backward(model, comm.rank)
    comm.allreduce_grads(model.parameters())
    reduced = flat_grads(model)
    optimizer.step()
    comm.check_identical(model, "model")

    # The single-process reference, from rank 0's initial weights.
    ref = make_model(seed=0)
    grads = []
    for index in range(comm.size):
        backward(ref, index)
        grads.append(flat_grads(ref))
    mean_grad = np.mean(grads, axis=0)
    offset = 0
    for p in ref.parameters():
        p.grad = torch.from_numpy(mean_grad[offset : offset + p.numel()].reshape(p.shape).copy())
        offset += p.numel()
    ref_optimizer = torch.optim.Adam(ref.parameters(), lr=1e-2)
    ref_optimizer.step()

    np.savez(
        out / f"rank{comm.rank}.npz",
        size=comm.size,
        init_before=init_before,
        init=init,
        reduced=reduced,
        grads=np.stack(grads),
        params=flat_params(model),
        ref_params=flat_params(ref),
        summed=comm.allreduce_sum(np.array([comm.rank + 1.0, 10.0])),
        mean=comm.mean(float(comm.rank)),
        allreduce_seconds=comm.allreduce_seconds,
    )


if __name__ == "__main__":
    main(Path(sys.argv[1]), sys.argv[2])
