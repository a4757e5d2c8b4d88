"""Learning checks with generous budgets (``make test-slow``): the HER-consistent goal frame
solves RandomDirection, the thesis's frozen frame stays under the thesis's 20 %."""

from __future__ import annotations

import json

import pytest
from conftest import run_app

pytestmark = pytest.mark.slow

BUDGET = [
    "task=random_direction",
    "epochs=8",
    "protocol.n_cycles=50",
    "protocol.n_test_rollouts=20",
    "task.eval_episodes=100",
]


@pytest.mark.parametrize("agent", ["her_ddpg", "her_td3"])
def test_absolute_frame_solves_random_direction(tmp_path, agent):
    # Without the action L2 penalty: on a 2-step task returns lie in [-2, 0], and the thesis's
    # penalty of 1.0 on a full step outweighs the value of reaching a far goal (measured:
    # 76-88 % with it, 100 % without, benchmarks/learn.py and the closing note of issue 3).
    run_app(
        *BUDGET,
        f"agent={agent}",
        "agent.action_l2=0.0",
        "goal_frame=absolute",
        f"hydra.run.dir={tmp_path}",
        timeout=3000,
    )
    evaluation = json.loads((tmp_path / "evaluation.json").read_text())
    assert evaluation["n_episodes"] == 100
    assert evaluation["success_rate"] >= 0.9


def test_thesis_frame_reproduces_the_failure(tmp_path):
    # The thesis's claim (docs/environments.md, Thesis results): under 20 % success on
    # RandomDirection in every variant, sparse + continuous (the default) the best. It holds
    # as the thesis's agent ran and counted episodes (protocol.episode_end=fixed_horizon: T
    # steps, is_success at the last), not with octosweep's terminate, where the first success
    # ends and counts (25-40 %: README, RandomDirection counted as the thesis counted it).
    # Measured at this budget (docs/results/random_direction_counting): 14 % of 5 seeds x 100
    # evaluation episodes, 13.1 % of 5 x 2,000, with 1.0-1.2 points of standard error over
    # the 5 seeds (about 2.5 points from seed to seed). So the bound is the claim's own,
    # without a margin, and the evaluation is 1,000 episodes (2 steps each, binomial standard
    # error about 1 point): one seed's rate varies by about 2.7 points, and 20 % lies about
    # 2.5 of those above 13.1 %.
    run_app(
        "task=random_direction",
        "budget=two_hours",
        "goal_frame=thesis",
        "protocol.episode_end=fixed_horizon",
        "task.eval_episodes=1000",
        f"hydra.run.dir={tmp_path}",
        timeout=3000,
    )
    evaluation = json.loads((tmp_path / "evaluation.json").read_text())
    assert evaluation["n_episodes"] == 1000
    assert evaluation["success_rate"] < 0.2
