"""The parts of a training rollout alone (octosweep.rollout): a step's transitions into the
replay buffer, the recorder that feeds buffer and normaliser, the exploration."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np

from octosweep.rollout import Exploration, ReplayRecorder, store_transitions


class AddedBuffer:
    """Stands in for the replay buffer: keeps what every ``add`` was given."""

    def __init__(self) -> None:
        self.added: list[tuple[Any, ...]] = []

    def add(self, *args: Any) -> None:
        self.added.append(args)


def step(n: int = 3) -> dict[str, Any]:
    """One step of ``n`` envs in SB3's VecEnv dialect; env 0's episode ended (env 1's too,
    by its time limit), env 2's goes on."""
    obs = {"observation": np.zeros((n, 2)), "achieved_goal": np.zeros((n, 1))}
    new_obs = {"observation": np.ones((n, 2)), "achieved_goal": np.ones((n, 1))}  # env 0's, 1's: reset ones
    final = {key: np.full(value.shape[1:], 5.0) for key, value in new_obs.items()}
    infos: list[dict[str, Any]] = [
        {"terminal_observation": final, "TimeLimit.truncated": False},
        {"terminal_observation": final, "TimeLimit.truncated": True},
        {},
    ]
    return dict(
        obs=obs,
        new_obs=new_obs,
        actions=np.zeros((n, 3), dtype=np.float32),
        rewards=np.array([0.0, -1.0, -1.0], dtype=np.float32),
        dones=np.array([True, True, False]),
        infos=infos,
    )


def test_a_transition_that_ends_an_episode_ends_in_its_final_observation():
    buffer, s = AddedBuffer(), step()
    store_transitions(buffer, **s, last=False)  # type: ignore[arg-type]
    ((obs, next_obs, _, _, dones, infos),) = buffer.added
    assert obs is s["obs"] and dones is s["dones"]
    for key in next_obs:
        assert (next_obs[key][:2] == 5.0).all() and (next_obs[key][2] == 1.0).all()
        assert (s["new_obs"][key] == 1.0).all()  # the next step starts from the reset ones
    assert infos[2] == {}


def test_the_cycles_last_step_closes_every_open_episode_as_a_time_limit_end():
    buffer, s = AddedBuffer(), step()
    store_transitions(buffer, **s, last=True)  # type: ignore[arg-type]
    ((_, _, _, _, dones, infos),) = buffer.added
    assert dones.all()
    assert [info.get("TimeLimit.truncated") for info in infos] == [False, True, True]  # ended ones keep theirs


def test_the_replay_recorder_stores_every_step_and_updates_the_normaliser_at_the_end():
    updates: list[dict[str, np.ndarray]] = []
    target = SimpleNamespace(
        replay_buffer=AddedBuffer(), normalizer=SimpleNamespace(update=updates.append), rollout_steps=2
    )
    recorder = ReplayRecorder(target)  # type: ignore[arg-type]  # a stand-in for a Trainer
    for t in range(2):
        s = step()
        recorder.after_step(t, s["obs"], s["actions"], s["new_obs"], s["rewards"], s["dones"], s["infos"], None)
    assert recorder.stored == 6 and len(target.replay_buffer.added) == 2
    assert target.replay_buffer.added[-1][4].all()  # step 2 of 2 ends the cycle
    assert updates == []  # not before the rollout's end
    recorder.end()
    (seen,) = updates
    assert {key: value.shape for key, value in seen.items()} == {"observation": (6, 2), "achieved_goal": (6, 1)}


def test_exploration_draws_from_its_generator():
    actions = np.zeros((1000, 3), dtype=np.float32)
    explored = [Exploration(0.2, 0.3, np.random.default_rng(7))(actions) for _ in range(2)]
    assert np.array_equal(*explored) and explored[0].dtype == np.float32
    assert np.abs(explored[0]).max() <= 1.0
    assert Exploration(0.0, 0.0, np.random.default_rng(0))(actions + 0.5).tolist() == (actions + 0.5).tolist()
