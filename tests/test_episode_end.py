"""What ends an episode and how its success counts (``protocol.episode_end``), on real envs:
``terminate`` (octosweep's default: the first success ends the episode and counts) against
``fixed_horizon`` (OpenAI baselines' HER, which the thesis ran: every episode runs T steps and
counts ``is_success`` at the last one).

The scripted policies play RandomDirection (T = 2, start at the origin, goal uniform in
[-2, 2]^3, max step 1 m per axis) in the absolute frame, where the achieved goal is the
position and the desired goal is the goal (both in units of the 1 m max step).
"""

from __future__ import annotations

import json
from dataclasses import asdict

import gymnasium as gym
import numpy as np
import pytest
from conftest import TINY

import envs  # noqa: F401  (registers the octree/ ids)
from octosweep.config import compose, validate
from octosweep.distributed import LocalComm
from octosweep.evaluate import episode_success, run_episodes, write_episodes
from octosweep.rundir import RunDir
from octosweep.trainer import ReplayRecorder, Trainer, run_rollout

TASK = "octree/RandomDirectionSparseContinuous-v0"
THRESHOLD = 0.5  # every task's distance_threshold, metres
T = 2


class Scripted:
    """A policy that knows the goal (absolute frame): ``leave`` reaches it at step 1 and goes back
    to the origin at step 2; otherwise it goes half way at step 1 and arrives at step 2."""

    def __init__(self, leave: bool) -> None:
        self.leave = leave

    def act(self, obs: dict[str, np.ndarray], deterministic: bool = True) -> np.ndarray:
        position, goal = obs["achieved_goal"].astype(np.float64), obs["desired_goal"].astype(np.float64)
        at_start = np.all(position == 0.0, axis=1, keepdims=True)  # every episode starts at the origin
        if self.leave:
            actions = np.where(at_start, goal - position, -position)
        else:
            actions = np.where(at_start, (goal - position) / 2, goal - position)
        return np.clip(actions, -1.0, 1.0).astype(np.float32)


def goals_of(seeds: range) -> np.ndarray:
    env = gym.make(TASK)
    goals = []
    for seed in seeds:
        env.reset(seed=seed)
        goals.append(env.unwrapped.goal)
    env.close()
    return np.array(goals)


def seeds_where(keep, n: int) -> list[int]:
    """The first n reset seeds whose goal passes ``keep``."""
    goals = goals_of(range(400))
    found = [seed for seed, goal in enumerate(goals) if keep(goal)]
    assert len(found) >= n
    return found[:n]


def reach_then_leave_seeds(n: int) -> list[int]:
    # The goal is one step away (reached exactly at step 1) and, back at the origin, out of reach.
    return seeds_where(lambda g: np.all(np.abs(g) <= 1.0) and np.linalg.norm(g) > THRESHOLD + 0.1, n)


def arrive_last_seeds(n: int) -> list[int]:
    # Half way the goal is still out of reach, so the episode's only success is at step 2.
    return seeds_where(lambda g: np.linalg.norm(g) / 2 > THRESHOLD + 0.1, n)


def make_trainer(episode_end: str, goal_frame: str = "absolute") -> Trainer:
    cfg = compose(*TINY, f"goal_frame={goal_frame}", f"protocol.episode_end={episode_end}")
    validate(cfg)
    return Trainer(cfg, LocalComm(), seed=0)


def test_success_does_not_end_the_episode_without_terminate_on_success():
    env = gym.make(TASK, terminate_on_success=False)  # TimeLimit(T) around it
    [seed] = reach_then_leave_seeds(1)
    obs, _ = env.reset(seed=seed)
    policy = Scripted(leave=True)
    obs, reward, terminated, truncated, info = env.step(policy.act({k: v[None] for k, v in obs.items()})[0])
    assert info["is_success"] and reward == 0.0 and not (terminated or truncated)
    obs, reward, terminated, truncated, info = env.step(policy.act({k: v[None] for k, v in obs.items()})[0])
    assert not info["is_success"] and not terminated and truncated  # the time limit ends it at T
    with pytest.raises(ValueError, match="terminate_on_success"):
        gym.make(TASK, terminate_on_success="false")


@pytest.mark.parametrize("mode", ["SameStep", "NextStep"])
def test_vector_autoreset_waits_for_the_time_limit(mode):
    seeds = reach_then_leave_seeds(3)
    vector = gym.make_vec(
        TASK, num_envs=3, vectorization_mode="vector_entry_point", autoreset_mode=mode, terminate_on_success=False
    )
    obs, _ = vector.reset(seed=seeds)
    policy = Scripted(leave=True)
    obs, _, terminated, truncated, infos = vector.step(policy.act(obs))
    assert infos["is_success"].all() and not (terminated | truncated).any() and "final_obs" not in infos
    np.testing.assert_allclose(vector.unwrapped.positions, vector.unwrapped.goals, atol=1e-6)  # kept, not reset
    obs, _, terminated, truncated, infos = vector.step(policy.act(obs))
    assert truncated.all() and not terminated.any()
    vector.close()


@pytest.mark.parametrize(
    "episode_end, leave, success",
    [
        ("fixed_horizon", True, 0.0),  # at the goal at step 1, gone at step 2: baselines counts a failure
        ("fixed_horizon", False, 1.0),  # arrives at the last step
        ("terminate", True, 1.0),  # the first success ends the episode and counts
        ("terminate", False, 1.0),
    ],
)
def test_trainer_counts_success_as_its_episode_end_says(episode_end, leave, success):
    trainer = make_trainer(episode_end)
    n = trainer.test_env.num_envs
    seeds = reach_then_leave_seeds(n) if leave else arrive_last_seeds(n)
    result = run_rollout(Scripted(leave), trainer.test_env, trainer.T, seeds)
    trainer.close()
    assert result.successes == [success] * n


def test_fixed_horizon_stores_whole_episodes_for_her():
    trainer = make_trainer("fixed_horizon")
    buffer = trainer.agent.replay_buffer
    seeds = reach_then_leave_seeds(trainer.train_env.num_envs)
    run_rollout(Scripted(leave=True), trainer.train_env, trainer.T, seeds, recorder=ReplayRecorder(trainer))
    # Every episode is the whole T steps, ended by the time limit, so HER's future goals are
    # drawn from both steps; under terminate these episodes would have ended at step 1.
    assert buffer.pos == T and (buffer.ep_length[:T] == T).all()
    assert not buffer.timeouts[0].any() and buffer.timeouts[T - 1].all()
    # Step 1 reached the goal (achieved = desired), and the episode went on from there.
    np.testing.assert_allclose(
        buffer.next_observations["achieved_goal"][0], buffer.observations["desired_goal"][0], atol=1e-5
    )
    np.testing.assert_allclose(buffer.observations["achieved_goal"][1], buffer.next_observations["achieved_goal"][0])
    trainer.close()


def test_evaluation_follows_the_episode_end(tmp_path):
    policy = Scripted(leave=True)
    n = 60
    rates = {}
    for episode_end in ("fixed_horizon", "terminate"):
        cfg = compose(*TINY, "goal_frame=absolute", f"protocol.episode_end={episode_end}")
        frame, _ = run_episodes(policy, cfg, n, seed=0)
        steps = frame.groupby("episode").t.count()
        goal = frame.groupby("episode")[["goal_x", "goal_y", "goal_z"]].first().to_numpy()
        first_success = frame[frame.t == 0].set_index("episode").success
        assert first_success.sum() >= 5  # enough episodes reach the goal at step 1
        if episode_end == "fixed_horizon":
            assert (steps == T).all()  # every episode runs T steps, success or not
            # The success column stays per step: step 1's success, then none back at the origin.
            back_home = np.linalg.norm(goal, axis=1) <= THRESHOLD
            assert (frame[frame.t == 1].set_index("episode").success == back_home).all()
            expected = frame[frame.t == T - 1].set_index("episode").success
        else:
            assert (steps[first_success] == 1).all()  # ended at its first success
            expected = frame.groupby("episode").success.any()
        assert (episode_success(frame) == expected).all()
        run_dir = RunDir(tmp_path / episode_end)
        rate = write_episodes(run_dir.path, policy, cfg, seed=0, n_episodes=n)
        evaluation = json.loads((run_dir.path / "evaluation.json").read_text())
        assert rate == evaluation["success_rate"] == expected.mean()
        rates[episode_end] = rate
        assert evaluation["env_kwargs"].get("terminate_on_success", True) == (episode_end == "terminate")
    # The same episodes (same seeds and policy): reaching the goal and leaving it fails only under fixed_horizon.
    assert rates["fixed_horizon"] < rates["terminate"]


def test_fixed_horizon_training_is_deterministic():
    rows = []
    for _ in range(2):
        trainer = make_trainer("fixed_horizon", goal_frame="thesis")
        # Everything but the clock readings (seconds), which no seed fixes.
        rows.append([{k: v for k, v in asdict(trainer.run_epoch()).items() if not k.endswith("_s")} for _ in range(2)])
        trainer.close()
    assert rows[0] == rows[1]


@pytest.mark.parametrize(
    "overrides, message",
    [
        (("+task.kwargs.terminate_on_success=false",), "task.kwargs.terminate_on_success must not be set"),
        (
            ("protocol.episode_end=fixed_horizon", "+task.kwargs.end_on_collision=true"),
            "task.kwargs.end_on_collision must be false with protocol.episode_end=fixed_horizon",
        ),
    ],
)
def test_contradicting_env_kwargs_are_refused(overrides, message):
    with pytest.raises(ValueError, match=message) as info:
        validate(compose(*TINY, *overrides))
    assert "\n" not in str(info.value)


def test_bad_episode_end_names_the_key():
    with pytest.raises(Exception, match="episode_end"):
        compose("protocol.episode_end=first_success")


def test_a_rollout_share_cuts_the_cycles_episodes_as_time_limit_ends():
    cfg = compose(*TINY, "task=empty_randomized", "task.max_episode_steps=7", "protocol.rollout_share=0.4")
    trainer = Trainer(cfg, LocalComm(), seed=0)
    buffer = trainer.agent.replay_buffer
    result = trainer.rollout(trainer.train_env, reset_seed=0, train=True)
    n_envs = trainer.train_env.num_envs
    assert len(result.successes) == n_envs  # a first episode cut unfinished counts as failed
    assert buffer.pos == 3 and trainer.env_steps == 3 * n_envs
    # Every episode ended within the 3 steps: those still open at the cut as time-limit ends.
    assert (buffer.ep_length[:3] > 0).all()
    # (A success at the last step ends its episode itself: reward 0, a done that is no timeout.)
    assert (buffer.dones[2] == 1).all() and np.array_equal(buffer.timeouts[2], buffer.rewards[2] != 0)
    trainer.close()


@pytest.mark.parametrize("share, T, steps", [(1.0, 7, 7), (0.5, 7, 4), (0.01, 7, 2), (0.01, 1, 1)])
def test_a_rollout_share_is_rounded_to_at_least_two_steps(share, T, steps):
    cfg = compose(*TINY, "task=empty_randomized", f"task.max_episode_steps={T}", f"protocol.rollout_share={share}")
    trainer = Trainer(cfg, LocalComm(), seed=0)
    assert trainer.rollout_steps == steps
    trainer.close()
