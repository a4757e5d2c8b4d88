"""The HER agent on two real mpiexec ranks: averaged gradient steps and lockstep training."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mpi_workers.launch import mpirun

TINY = [
    "task=random_direction",
    "protocol.n_cycles=2",
    "protocol.n_batches=2",
    "protocol.batch_size=16",
    "protocol.n_test_rollouts=2",
    "agent.hidden_size=16",
    "agent.buffer_size=2000",
]


def run_agent(out: Path, mode: str, epochs: int, *overrides: str) -> list[dict]:
    proc = mpirun(["tests/mpi_workers/agent_ranks.py", str(out), mode, str(epochs), *TINY, *overrides])
    assert proc.returncode == 0, proc.stderr
    return [dict(np.load(out / f"rank{r}.npz")) for r in range(2)]


@pytest.fixture(scope="module")
def mean_ranks(tmp_path_factory: pytest.TempPathFactory) -> list[dict]:
    return run_agent(tmp_path_factory.mktemp("mean"), "mean", epochs=2)


def test_averaged_step_equals_single_process_step_on_both_batches(mean_ranks: list[dict]) -> None:
    for r in mean_ranks:
        assert int(r["n_grads"]) == 2  # the critic's, then the actor's
        np.testing.assert_allclose(r["distributed_grads"], r["reference_grads"], rtol=1e-4, atol=1e-6)
        np.testing.assert_allclose(r["stepped"], r["reference_stepped"], rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(mean_ranks[0]["initial"], mean_ranks[1]["initial"])


def test_parameters_identical_on_all_ranks_after_training(mean_ranks: list[dict]) -> None:
    rank0, rank1 = mean_ranks
    np.testing.assert_array_equal(rank0["trained"], rank1["trained"])
    assert not np.array_equal(rank0["trained"], rank0["stepped"])  # training did move them
    # ... while each rank collected its own experience, from its own seed.
    assert not np.array_equal(rank0["first_goals"], rank1["first_goals"])
    assert rank0["test_success"] == rank1["test_success"]  # the mean over ranks


def test_sum_mode_combines_twice_the_averaged_gradient(tmp_path: Path) -> None:
    # The critic's step comes first, from the same weights, so its gradients compare exactly;
    # the actor's then sees a critic that Adam moved (almost, not exactly) the same way.
    for r in run_agent(tmp_path, "sum", epochs=0):
        np.testing.assert_allclose(r["critic_grad"], 2 * r["reference_critic_grad"], rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("algo", ["her_tqc", "her_crossq"])
def test_contrib_agents_average_every_gradient_and_stay_in_lockstep(tmp_path: Path, algo: str) -> None:
    # Stochastic actors (and CrossQ's batch statistics) leave no single-process step to
    # compare with: each combined gradient must be the mean of the ranks' own instead.
    rank0, rank1 = run_agent(tmp_path, "mean", 1, f"agent={algo}", "agent.policy_delay=1")
    assert int(rank0["n_grads"]) == 3  # the entropy coefficient's, the critic's, the actor's
    assert not np.array_equal(rank0["local_grads"], rank1["local_grads"])  # their own batches
    np.testing.assert_array_equal(rank0["distributed_grads"], rank1["distributed_grads"])
    np.testing.assert_allclose(
        rank0["distributed_grads"], (rank0["local_grads"] + rank1["local_grads"]) / 2, rtol=1e-6, atol=1e-9
    )
    # An epoch trained with the parameters checked after every cycle (a difference stops the
    # worker), CrossQ's running statistics, each rank's moved by its own batches, included.
    np.testing.assert_array_equal(rank0["trained"], rank1["trained"])
    np.testing.assert_array_equal(rank0["trained_buffers"], rank1["trained_buffers"])
    assert not np.array_equal(rank0["trained"], rank0["stepped"])
    assert (rank0["trained_buffers"].size > 0) == (algo == "her_crossq")
