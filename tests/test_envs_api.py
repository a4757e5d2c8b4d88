"""Registration, gymnasium/SB3 validation, the env's attributes, goal frames and bad input."""

import gymnasium as gym
import numpy as np
import octomap
import pytest
from conftest import bt_bytes
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import envs

ROOM = {"type": "room", "resolution": 1.0, "size": [20.0, 10.0, 10.0], "origin": [0.0, 0.0, 0.0]}
KW = dict(map=ROOM, start_range=[-7.5, 0, 0], goal_range=[7.5, 0, 0])

EXPECTED = {f"octree/RandomDirection{r}{o}-v0" for r in ("Sparse", "Dense") for o in ("Discrete", "Continuous")} | {
    f"octree/{n}-v0"
    for n in (
        "EmptyDeterministic",
        "EmptyRandomized",
        "WallBlind",
        "WallNear",
        "WallFar",
        "Office",
        "OfficeRandomized",
        "Building",
        "Map",
    )
}


def test_all_ids_registered_with_plain_kwargs():
    assert set(envs.TASK_IDS) == EXPECTED
    for task_id in EXPECTED:
        spec = gym.spec(task_id)
        assert spec.vector_entry_point is not None

        def plain(v):
            return (
                v is None
                or isinstance(v, (int, float, str, bool))
                or (isinstance(v, (list, tuple)) and all(map(plain, v)))
                or (isinstance(v, dict) and all(map(plain, v.values())))
            )

        assert plain(spec.kwargs), task_id


@pytest.mark.parametrize("task_id", sorted(EXPECTED))
def test_check_env_gymnasium_and_sb3(task_id):
    env = gym.make(task_id)
    gym_check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(env.unwrapped, warn=False)
    env.close()


@pytest.mark.parametrize("goal_frame", ["thesis", "relative", "absolute", "start"])
def test_check_env_in_every_goal_frame(goal_frame):
    env = gym.make("octree/EmptyRandomized-v0", goal_frame=goal_frame)
    gym_check_env(env.unwrapped, skip_render_check=True)


def test_contract_attributes():
    env = gym.make("octree/Office-v0").unwrapped
    env.reset(seed=0)
    assert env.position.dtype == np.float64 and env.position.shape == (3,)
    assert env.goal.dtype == np.float64 and env.goal.shape == (3,)
    assert isinstance(env.max_step_size, float) and env.max_step_size == 1.0
    assert env.depth == 14 and env.voxel_size == pytest.approx(0.32)
    assert isinstance(env.tree, octomap.OcTree) and env.bounds.shape == (2, 3)
    assert env.is_free(np.stack([env.position, env.goal])).all()
    assert not env.collides(env.position, env.position)
    assert env.collides(env.position, env.position + [0, 0, 10.0])
    room = gym.make("octree/EmptyDeterministic-v0").unwrapped
    assert room.max_step_size == 3.5 and room.voxel_size == 1.0  # r * ((2 << 1) - 0.5)
    assert gym.make("octree/WallFar-v0").unwrapped.max_step_size == 15.5


def test_observation_layout_in_empty_room():
    env = envs.OctreeEnv(map=ROOM, start_range=[-8.6, 0, 0], goal_range=[7.5, 0, 0], visual_range=2)
    obs, _ = env.reset(seed=0)
    assert obs["observation"].shape == (52,)
    miss = np.float32(env.tree.getProbMiss())  # the inside saw one miss per voxel
    near, far = obs["observation"][:26], obs["observation"][26:]
    dx = envs.world.DIRECTIONS[:, 0]
    # Layer 0 (1 m out) is free everywhere; layer 1 (2.5 m out, 2 m voxels) reaches the x wall.
    np.testing.assert_allclose(near, miss, rtol=1e-6)
    assert (far[dx < 0] > 0.5).all() and np.allclose(far[dx > 0], miss, rtol=1e-6)


def test_goal_frames_and_rewards():
    for frame in ("thesis", "relative", "absolute", "start"):
        env = envs.OctreeEnv(**KW, goal_frame=frame)
        obs, _ = env.reset(seed=0)
        mss = env.max_step_size
        first = obs["desired_goal"].copy()
        obs, reward, *_, info = env.step(np.array([1.0, 0, 0]))
        assert not info["collision"] and env.position[0] == pytest.approx(-4.0)
        if frame == "thesis":
            np.testing.assert_array_equal(obs["desired_goal"], first)  # frozen
            np.testing.assert_allclose(obs["achieved_goal"], [1, 0, 0])
        elif frame == "relative":
            np.testing.assert_allclose(obs["desired_goal"], (env.goal - env.position) / mss, rtol=1e-6)
        elif frame == "start":  # from the episode's start, [-7.5, 0, 0]
            np.testing.assert_allclose(obs["achieved_goal"], [1, 0, 0], rtol=1e-6)
            np.testing.assert_allclose(obs["desired_goal"], first, rtol=1e-6)
            np.testing.assert_allclose(first, (env.goal - [-7.5, 0, 0]) / mss, rtol=1e-6)
        else:
            np.testing.assert_allclose(obs["achieved_goal"], env.position / mss, rtol=1e-6)
            np.testing.assert_allclose(obs["desired_goal"], env.goal / mss, rtol=1e-6)
        assert reward == -1.0


def test_start_frame_goals_are_the_same_in_every_map_translation():
    """The start frame sees offsets from the episode's start: the same episode shifted
    anywhere in the map gives the same goals and rewards, and a later achieved goal taken as
    the desired one (HER's relabelling) is rewarded where the agent reached it."""
    traces = []
    for shift in (0.0, 3.0):
        start, goal = [-7.5 + shift, 0, 0], [2.5 + shift, 1, 0]
        env = envs.OctreeEnv(map=ROOM, start_range=start, goal_range=goal, goal_frame="start")
        obs, _ = env.reset(seed=0)
        trace = [obs]
        for action in ([1.0, 0, 0], [0.5, 0.2, 0], [1.0, 0, 0]):
            obs, reward, *_ = env.step(np.array(action))
            trace.append({**obs, "reward": reward})
        traces.append(trace)
    for a, b in zip(*traces, strict=True):
        for key in ("achieved_goal", "desired_goal"):
            np.testing.assert_allclose(a[key], b[key], atol=1e-6)
        assert a.get("reward") == b.get("reward")
    first, last = traces[0][1]["achieved_goal"], traces[0][-1]["achieved_goal"]
    assert env.compute_reward(last, last, {}) == 0.0 and env.compute_reward(first, last, {}) == -1.0


def test_scale_invariant_step_grows_where_the_tree_is_free():
    """step_levels=2 (thesis 5.4.2): where the room's node two depths up (a 4 m cube) is free,
    a step reaches 4 max steps and the observation is the pattern 4x larger, read 2 depths
    coarser, ending with 1/4; goals stay in max steps; next to a wall the scale shrinks."""
    env = envs.OctreeEnv(map=ROOM, start_range=[1.0, 1.0, 1.0], goal_range=[7.5, 0, 0], step_levels=2)
    obs, _ = env.reset(seed=0)
    assert env.step_size == 4 * env.max_step_size == 14.0 and obs["observation"][-1] == 0.25
    np.testing.assert_array_equal(obs["observation"][:-1], env.world.observe(env.position[None], "continuous", 2)[0])
    obs, _, _, _, info = env.step(np.array([0.5, 0, 0]))  # 7 m along x
    assert not info["collision"] and env.position[0] == pytest.approx(8.0)
    np.testing.assert_allclose(obs["achieved_goal"], env.position / env.max_step_size, rtol=1e-6)
    level = int(env.world.scale_levels(env.position[None])[0])
    assert level < 2 and env.step_size == 2**level * env.max_step_size and obs["observation"][-1] == 0.5**level
    relative = envs.OctreeEnv(map=ROOM, start_range=[1.0, 1.0, 1.0], goal_range=[7.5, 0, 0], step_levels=2,
                              goal_frame="relative")  # fmt: skip
    relative.reset(seed=0)
    obs, *_ = relative.step(np.array([0.5, 0, 0]))
    np.testing.assert_allclose(obs["achieved_goal"], [2.0, 0, 0])  # the step, in max steps
    assert relative.observation_space["achieved_goal"].high.tolist() == [4.0] * 3


def test_success_terminates_and_sparse_reward_is_zero():
    env = envs.OctreeEnv(map=ROOM, start_range=[-7.5, 0, 0], goal_range=[-5.0, 0, 0], goal_frame="thesis")
    env.reset(seed=0)
    _, reward, terminated, truncated, info = env.step(np.array([2.5 / 3.5, 0, 0]))
    assert info["is_success"] and terminated and not truncated and reward == 0.0
    assert info["distance"] == pytest.approx(0.0, abs=1e-9)


def test_collision_keeps_position_and_zeroes_step():
    env = envs.OctreeEnv(
        map=ROOM, start_range=[-9.2, 0, 0], goal_range=[7.5, 0, 0], goal_frame="thesis", end_on_collision=True
    )
    env.reset(seed=0)
    obs, reward, terminated, _, info = env.step(np.array([-1.0, 0, 0]))
    assert info["collision"] and terminated and reward == -1.0
    np.testing.assert_array_equal(env.position, [-9.2, 0, 0])
    np.testing.assert_array_equal(obs["achieved_goal"], 0)


@pytest.mark.parametrize("mode", ["advance", "slide"])
def test_blocked_move_advances_to_what_it_hit_and_slides_along_it(mode):
    """A move into the room's -x end (at x = -10) stops just before it; slide keeps the y part."""
    env = envs.OctreeEnv(
        map=ROOM, start_range=[-9.2, 0, 0], goal_range=[7.5, 0, 0], goal_frame="relative", collision=mode
    )
    env.reset(seed=0)
    step = env.max_step_size
    obs, _, terminated, _, info = env.step(np.array([-1.0, 0.5, 0]))
    x, y, z = env.position
    assert info["collision"] and not terminated
    assert -10.0 < x < -10.0 + step / 2**9 and z == 0.0  # within the bisection's resolution
    assert env.unwrapped.collides(env.position, env.position + [-step / 2**9, 0, 0])
    # advance: the y part in proportion to the x part done; slide: all of it, along the face
    assert y == (pytest.approx(0.5 * (x + 9.2) / -1.0) if mode == "advance" else 0.5 * step)
    np.testing.assert_allclose(obs["achieved_goal"], (env.position - [-9.2, 0, 0]) / step, rtol=1e-6)


def test_compute_reward_is_batched():
    for frame, reward_type in (("thesis", "sparse"), ("absolute", "sparse"), ("thesis", "dense")):
        env = envs.OctreeEnv(**KW, goal_frame=frame, reward_type=reward_type)
        achieved = np.array([[0.0, 0, 0], [1.0, 0, 0], [1.0, 0.1, 0]])
        desired = np.array([[0.0, 0, 0], [1.0, 0, 0], [0.0, 0, 0]])
        rewards = env.compute_reward(achieved, desired, {})
        assert rewards.shape == (3,)
        if reward_type == "dense":
            np.testing.assert_allclose(rewards, [0, 0, -np.hypot(1, 0.1) * 3.5])
        else:
            # A zero step never counts in the step frames; in the absolute frame it is a position.
            assert list(rewards) == ([-1, 0, -1] if frame == "thesis" else [0, 0, -1])


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(goal_frame="world"), "goal_frame"),
        (dict(reward_type="shaped"), "reward_type"),
        (dict(observation_type="binary"), "observation_type"),
        (dict(visual_range=-1), "visual_range"),
        (dict(depth=0), "depth"),
        (dict(depth=17), "depth"),
        (dict(backend="gpu"), "backend"),
        (dict(collision="bounce"), "collision"),
        (dict(max_step_size=-1.0), "max_step_size"),
        (dict(observation_type="raycast", ray_range=0.0), "ray_range"),
        (dict(start_range="auto", goal_range="auto", components="most"), "components"),
        (dict(frame_stack=0), "frame_stack"),
        (dict(frame_stack=2.5), "frame_stack"),
        (dict(step_levels=-1), "step_levels"),
        (dict(step_levels=True), "step_levels"),
        (dict(step_levels=16), "step_levels"),  # the tree is 16 deep: nothing to read above it
        (dict(observation_type="raycast", ray_range="far"), "ray_range"),
        (dict(observation_type="raycast", ray_range=True), "ray_range"),
        (dict(start_range=[[0, 0], [1, 1]]), "start_range"),
        (dict(goal_range=[7.5, 0]), "goal_range"),
        (dict(start_range=[-50.0, 0, 0]), "start_range"),
        (dict(goal_range=[[5, -4, -4], [12, 4, 4]]), "goal_range"),
        (dict(map="/nonexistent/map.bt"), "map"),
        (dict(map=42), "map"),
    ],
)
def test_bad_input_is_one_line_value_error(kwargs, name):
    with pytest.raises(ValueError, match=name) as info:
        envs.OctreeEnv(**{**KW, **kwargs})
    assert "\n" not in str(info.value)


def test_start_inside_wall_or_unknown_is_rejected():
    wall = {**ROOM, "wall_range": [[-1.0, -4.0, -4.0], [1.0, 4.0, 4.0]]}
    with pytest.raises(ValueError, match="start_range"):
        envs.OctreeEnv(map=wall, start_range=[0.0, 0, 0], goal_range=[7.5, 0, 0])
    with pytest.raises(ValueError, match="goal_range"):  # the + x wall layer (the thesis's room is free to x = 11)
        envs.OctreeEnv(map=ROOM, start_range=[0.0, 0, 0], goal_range=[11.5, 0, 0])


def test_bad_action_is_value_error():
    env = envs.OctreeEnv(**KW)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(np.zeros(2))
    with pytest.raises(ValueError, match="action"):
        env.step(np.array([np.nan, 0, 0]))


def test_corrupt_map_file(tmp_path):
    bad = tmp_path / "bad.bt"
    bad.write_bytes(b"not an octree at all")
    with pytest.raises(ValueError, match="map"):
        envs.OctreeEnv(**{**KW, "map": str(bad)})
    truncated = tmp_path / "cut.bt"
    truncated.write_bytes(bt_bytes(envs.resolve_map(ROOM), tmp_path)[:60])
    with pytest.raises(ValueError, match="map"):
        envs.OctreeEnv(**{**KW, "map": str(truncated)})
