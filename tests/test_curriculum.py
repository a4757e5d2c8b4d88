"""The goal curriculum (curriculum.goal_scale): training goals pulled toward the start, the
test episodes on the task's own goals, and the scale raised by the curriculum's own test."""

from __future__ import annotations

import numpy as np
from conftest import TINY

from octosweep.config import compose
from octosweep.distributed import LocalComm
from octosweep.trainer import Trainer

# WallNear: start (-7.5, 0, 0), goal (7.5, 0, 0), both fixed; a quarter of the way is (-3.75, 0, 0).
START, GOAL = np.array([-7.5, 0.0, 0.0]), np.array([7.5, 0.0, 0.0])


def test_training_goals_are_pulled_and_test_goals_are_the_tasks(monkeypatch):
    cfg = compose(
        *TINY,
        "task=wall_near",
        "task.max_episode_steps=10",
        "curriculum.goal_scale=0.25",
        "curriculum.step=0.5",
        "curriculum.success=0",
    )
    trainer = Trainer(cfg, LocalComm(), seed=0)
    seen: list[tuple[bool, float, np.ndarray]] = []  # (train, goal_scale, goals) of every rollout
    rollout = Trainer.rollout

    def recording(self, env, reset_seed, train):
        result = rollout(self, env, reset_seed, train)
        seen.append((train, env.octree.task.goal_scale, env.octree.goals[0].copy()))
        return result

    monkeypatch.setattr(Trainer, "rollout", recording)
    records = [trainer.run_epoch() for _ in range(3)]

    # success 0 raises the scale after every epoch trained below 1: 0.25, 0.75, then 1 (capped).
    assert [r.goal_scale for r in records] == [0.25, 0.75, 1.0]
    assert all(0 <= r.curriculum_success <= 1 for r in records[:2]) and records[2].curriculum_success is None
    # Each epoch: 2 training cycles, the test, then (below 1) the curriculum test at the epoch's scale.
    pulled = {scale: START + scale * (GOAL - START) for scale in (0.25, 0.75)}
    expected = [(True, 0.25, pulled[0.25])] * 2 + [(False, 1.0, GOAL), (False, 0.25, pulled[0.25])]
    expected += [(True, 0.75, pulled[0.75])] * 2 + [(False, 1.0, GOAL), (False, 0.75, pulled[0.75])]
    expected += [(True, 1.0, GOAL)] * 2 + [(False, 1.0, GOAL)]
    assert [(train, scale) for train, scale, _ in seen] == [(train, scale) for train, scale, _ in expected]
    for (_, _, goal), (_, _, want) in zip(seen, expected, strict=True):
        np.testing.assert_allclose(goal, want)
    assert trainer.test_env.octree.task.goal_scale == 1.0


def test_the_scale_stays_until_the_curriculum_test_reaches_success():
    cfg = compose(*TINY, "curriculum.goal_scale=0.5", "curriculum.success=1")
    trainer = Trainer(cfg, LocalComm(), seed=0)
    for _ in range(3):
        before = trainer.goal_scale
        record = trainer.run_epoch()
        assert record.goal_scale == before
        assert trainer.goal_scale == (min(1.0, before + 0.25) if record.curriculum_success >= 1 else before)
