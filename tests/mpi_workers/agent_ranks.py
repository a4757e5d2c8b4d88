"""The HER agent on two ranks: one gradient step against a single process, then training.

1. Every rank builds the run's agent (rank 0's weights broadcast) and takes one gradient
   step on its own batch (A on rank 0, B on rank 1). Each rank also builds a single-process
   agent from the same weights and steps it on A and B concatenated: with mean losses over
   equal halves its gradient is the mean of the two, the update an averaged step must make.
   The gradients after every allreduce (critic, then actor) are recorded on both sides.
2. Then the ranks train EPOCHS epochs of the real protocol (lockstep checked every update).

Each rank saves what it saw to ``OUT/rank{r}.npz``.

usage: agent_ranks.py OUT {mean,sum} EPOCHS [overrides...]
"""

import copy
import sys
from pathlib import Path

import numpy as np
import torch as th
from hydra import compose, initialize_config_dir
from stable_baselines3.common.type_aliases import DictReplayBufferSamples

from octosweep.config import register_schema, validate
from octosweep.distributed import Comm, LocalComm, get_comm, rank_seed
from octosweep.trainer import Trainer

CONF = Path(__file__).resolve().parents[2] / "conf"


class RecordingComm:
    """A Comm that keeps a copy of every gradient vector it has combined, as this rank
    computed it (``local``) and as combined (``recorded``)."""

    def __init__(self, inner: Comm) -> None:
        self.inner = inner
        self.local: list[np.ndarray] = []
        self.recorded: list[np.ndarray] = []

    def __getattr__(self, name: str):
        return getattr(self.inner, name)

    def allreduce_grads(self, params) -> None:
        params = [p for p in params if p.requires_grad]  # what MpiComm combines

        def grads() -> np.ndarray:
            return th.cat([(th.zeros_like(p) if p.grad is None else p.grad).reshape(-1) for p in params]).numpy().copy()

        self.local.append(grads())
        self.inner.allreduce_grads(params)
        self.recorded.append(grads())


def synthetic_batch(agent, size: int, seed: int) -> DictReplayBufferSamples:
    """Normalised-looking observations, actions in [-1, 1], rewards in {-1, 0}."""
    gen = th.Generator().manual_seed(seed)
    spaces = agent.observation_space.spaces

    def obs() -> dict[str, th.Tensor]:
        return {k: th.randn(size, *s.shape, generator=gen) for k, s in spaces.items()}

    return DictReplayBufferSamples(
        observations=obs(),
        actions=th.rand(size, *agent.action_space.shape, generator=gen) * 2 - 1,
        next_observations=obs(),
        dones=th.zeros(size, 1),
        rewards=-(th.rand(size, 1, generator=gen) < 0.5).float(),
    )


def concat(a: DictReplayBufferSamples, b: DictReplayBufferSamples) -> DictReplayBufferSamples:
    return DictReplayBufferSamples(
        observations={k: th.cat([a.observations[k], b.observations[k]]) for k in a.observations},
        actions=th.cat([a.actions, b.actions]),
        next_observations={k: th.cat([a.next_observations[k], b.next_observations[k]]) for k in a.observations},
        dones=th.cat([a.dones, b.dones]),
        rewards=th.cat([a.rewards, b.rewards]),
    )


def flat(agent) -> np.ndarray:
    return np.concatenate(
        [th.cat([p.detach().reshape(-1) for p in net.parameters()]).numpy() for net in agent.networks.values()]
    )


def buffers(agent) -> np.ndarray:
    """The networks' buffers (CrossQ's batch renormalisation statistics; none for the others)."""
    found = [b.detach().double().reshape(-1).numpy() for net in agent.networks.values() for b in net.buffers()]
    return np.concatenate(found) if found else np.empty(0)


def main(out: Path, mode: str, epochs: int, overrides: list[str]) -> None:
    th.set_num_threads(1)
    register_schema()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("config", overrides=[*overrides, f"mpi.grad_reduce={mode}", "mpi.check_every=1"])
    validate(cfg)
    comm = RecordingComm(get_comm(cfg.mpi.grad_reduce))
    assert comm.size == 2, "run me with mpiexec -n 2"
    trainer = Trainer(cfg, comm, rank_seed(cfg.seed, comm.rank))
    agent = trainer.agent
    weights = {name: copy.deepcopy(net.state_dict()) for name, net in agent.networks.items()}

    batches = [synthetic_batch(agent, 16, seed) for seed in (0, 1)]
    agent.gradient_step(batches[comm.rank])
    stepped = flat(agent)
    distributed_grads, local_grads = list(comm.recorded), list(comm.local)

    reference_comm = RecordingComm(LocalComm())
    reference = Trainer(cfg, reference_comm, cfg.seed).agent
    for name, net in reference.networks.items():
        net.load_state_dict(weights[name])
    reference.gradient_step(concat(*batches))

    for _ in range(epochs):
        trainer.run_epoch()
    buffer = agent.replay_buffer
    np.savez(
        out / f"rank{comm.rank}.npz",
        initial=np.concatenate([th.cat([t.reshape(-1) for t in w.values()]).numpy() for w in weights.values()]),
        distributed_grads=np.concatenate(distributed_grads),
        local_grads=np.concatenate(local_grads),
        reference_grads=np.concatenate(reference_comm.recorded),
        n_grads=len(distributed_grads),
        critic_grad=distributed_grads[0],
        reference_critic_grad=reference_comm.recorded[0],
        stepped=stepped,
        reference_stepped=flat(reference),
        trained=flat(agent),
        trained_buffers=buffers(agent),
        first_goals=buffer.observations["desired_goal"][:4].copy(),
        test_success=trainer.records[-1].test_success if trainer.records else np.nan,
    )
    trainer.close()


if __name__ == "__main__":
    main(Path(sys.argv[1]), sys.argv[2], int(sys.argv[3]), sys.argv[4:])
