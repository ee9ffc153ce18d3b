"""Tests of the Panda tabletop scene: API checks, rewards, solvability, determinism, bad input."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch

from torchrl_bmbrl.envs.panda import (
    ENV_ID,
    EPISODE_LENGTH,
    OBS_DIM,
    PANDA_LAYOUT,
    ROBOT_DIM,
    PandaTabletopEnv,
    ScriptedPandaController,
    move_block_reward,
    move_block_success,
    push_button_reward,
    push_button_success,
)
from torchrl_bmbrl.envs.panda import env as panda_env
from torchrl_bmbrl.envs.panda import rewards as panda_rewards
from torchrl_bmbrl.envs.tasks import get_task, list_tasks

L = PANDA_LAYOUT


def run_episode(env, *, seed, actions=None, controller=None, steps=EPISODE_LENGTH):
    """Observations ``[steps + 1, 47]``, actions, rewards and infos of one episode."""
    obs, info = env.reset(seed=seed)
    if controller is not None:
        controller.reset(obs)
    observations, taken, rewards, infos = [obs], [], [], [info]
    for t in range(steps):
        action = controller(obs) if controller is not None else actions[t]
        obs, reward, terminated, truncated, info = env.step(action)
        assert not terminated and not truncated
        observations.append(obs)
        taken.append(np.asarray(action, dtype=np.float32))
        rewards.append(reward)
        infos.append(info)
    return np.stack(observations), np.stack(taken), np.asarray(rewards), infos


@pytest.fixture(scope="module")
def env():
    env = PandaTabletopEnv()
    yield env
    env.close()


@pytest.fixture(scope="module")
def recorded(env):
    """States of scripted and random episodes: pressed buttons, pushed blocks, free motion."""
    episodes = []
    for task in ("push_button", "move_block"):
        controller = ScriptedPandaController(env, task=task)
        episodes.append(run_episode(env, seed=11, controller=controller))
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (EPISODE_LENGTH, 8)).astype(np.float32)
    episodes.append(run_episode(env, seed=12, actions=actions))
    return episodes


# --------------------------------------------------------------------------- layout and API
def test_layout_tiles_the_state_in_rlbench_order():
    names = list(L)
    assert names[:8] == [
        "gripper_open", "joint_velocities", "joint_positions", "joint_torques",
        "tip_position", "tip_quaternion", "finger_positions", "finger_forces",
    ]
    sizes = [L[n].stop - L[n].start for n in names]
    assert sizes == [1, 7, 7, 7, 3, 4, 2, 6, 3, 1, 3, 3]
    assert all(L[a].stop == L[b].start for a, b in zip(names, names[1:]))
    assert L["gripper_open"].start == 0 and L["target_position"].stop == OBS_DIM == 47
    assert L["finger_forces"].stop == ROBOT_DIM == 37
    with pytest.raises(TypeError):
        L["extra"] = slice(0, 1)  # read-only


def test_state_contents_at_reset(env):
    obs, info = env.reset(seed=3)
    assert obs.dtype == np.float32 and obs.shape == (OBS_DIM,)
    np.testing.assert_allclose(obs[L["joint_positions"]], panda_env.HOME_JOINT_POSITIONS, atol=1e-6)
    assert obs[L["gripper_open"]][0] == 1.0
    np.testing.assert_allclose(obs[L["finger_positions"]], [0.04, 0.04], atol=1e-6)
    np.testing.assert_array_equal(obs[L["joint_torques"]], 0.0)
    np.testing.assert_array_equal(obs[L["finger_forces"]], 0.0)
    assert abs(np.linalg.norm(obs[L["tip_quaternion"]]) - 1.0) < 1e-5
    table = panda_env.TABLE_HEIGHT
    block = obs[L["block_position"]]
    assert abs(block[2] - (table + 0.5 * panda_env.BLOCK_SIZE)) < 1e-6
    low, high = np.asarray(panda_env.DEFAULT_BLOCK_XY_RANGE)
    assert np.all(block[:2] >= low - 1e-6) and np.all(block[:2] <= high + 1e-6)
    button = obs[L["button_position"]]
    expected_top = table + panda_env.BUTTON_HOUSING_HEIGHT + panda_env.BUTTON_TRAVEL
    expected_top += panda_env.BUTTON_CAP_HEIGHT
    assert abs(button[2] - expected_top) < 1e-6 and abs(obs[L["button_depth"]][0]) < 1e-6
    low, high = np.asarray(panda_env.DEFAULT_BUTTON_XY_RANGE)
    assert np.all(button[:2] >= low - 1e-6) and np.all(button[:2] <= high + 1e-6)
    np.testing.assert_allclose(obs[L["target_position"]], [*panda_env.DEFAULT_TARGET_XY, table])
    assert info["touched_button"] is False and info["success_push_button"] is False


def test_gymnasium_check_env_passes():
    env = gym.make(ENV_ID)
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=True)
    # The state is unbounded on purpose (contact forces, objects that may fall): that is the
    # only thing the checker may remark on.
    messages = [str(w.message) for w in caught]
    assert all("infinity" in m for m in messages), messages
    assert env.spec.max_episode_steps == EPISODE_LENGTH
    env.close()


def test_torchrl_check_env_specs_passes():
    from torchrl.envs import GymWrapper
    from torchrl.envs.utils import check_env_specs

    env = GymWrapper(gym.make(ENV_ID, task="move_block"))
    check_env_specs(env, seed=0)
    rollout = env.rollout(3)
    assert rollout["next", "observation"].shape == (3, OBS_DIM)
    assert rollout["next", "observation"].dtype == torch.float32
    env.close()


def test_render_rgb_array():
    env = PandaTabletopEnv(render_mode="rgb_array", render_size=(64, 48))
    env.reset(seed=0)
    image = env.render()
    assert image.shape == (48, 64, 3) and image.dtype == np.uint8
    assert image.std() > 5.0  # a scene, not a blank frame
    assert PandaTabletopEnv().render() is None
    env.close()


# ------------------------------------------------------------------------------- rewards
def test_reward_closed_forms():
    obs = np.zeros(OBS_DIM)
    obs[L["button_position"]] = [0.0, 0.0, 0.66]
    obs[L["tip_position"]] = [0.0, 0.3, 0.66]  # 30 cm from the button
    assert push_button_reward(obs) == pytest.approx(50 * (1 - 0.3 / 0.5))
    assert push_button_reward(obs, shaping="sigmoid") == pytest.approx(50 / (1 + math.exp(3.0)))
    obs[L["button_depth"]] = 0.0015  # half-way to the success depth
    assert push_button_reward(obs) == pytest.approx(50 * 0.4 + 25)
    obs[L["button_depth"]] = 0.0031
    assert push_button_reward(obs) == 100.0 and push_button_success(obs)
    obs[L["button_depth"]] = 0.0
    obs[L["tip_position"]] = [0.0, 0.005, 0.66]  # the authors' 1 cm rule
    assert push_button_reward(obs, shaping="sigmoid") == 100.0 and not push_button_success(obs)

    obs = np.zeros(OBS_DIM)
    obs[L["target_position"]] = [0.0, 0.0, 0.625]
    obs[L["block_position"]] = [0.0, 0.2, 0.645]
    obs[L["tip_position"]] = [0.0, 0.25, 0.645]  # exactly at the push pose
    assert move_block_reward(obs) == pytest.approx(25 + 75 * (1 - 0.2 / 0.3))
    sig = lambda x: 1 / (1 + math.exp(-x))  # noqa: E731
    assert move_block_reward(obs, shaping="sigmoid") == pytest.approx(25 * 0.5 + 50 * sig(-2.0))
    obs[L["tip_position"]] = [0.0, 0.25 + 0.105, 0.645]  # 10.5 cm away: the gate is half open
    expected = 25 * (1 - 0.105 / 0.5) + 0.5 * 75 * (1 - 0.2 / 0.3)
    assert move_block_reward(obs) == pytest.approx(expected)
    assert move_block_reward(obs, shaping="sigmoid") == pytest.approx(25 * sig(-1.05))
    obs[L["block_position"]] = [0.015, 0.0, 0.645]
    assert move_block_reward(obs) == 100.0 and move_block_success(obs)
    assert move_block_reward(obs, shaping="sigmoid") < 100.0  # the authors ask for 1 cm
    obs[L["block_position"]] = [0.0, 0.0, 0.645]  # on the target: no push direction, finite
    assert move_block_reward(obs) == 100.0 and move_block_reward(obs, shaping="sigmoid") == 100.0


def test_rewards_bounded_and_batched_on_random_states():
    rng = np.random.default_rng(0)
    obs = rng.normal(0.0, 0.3, (5, 7, OBS_DIM))
    obs[..., L["button_depth"]] = rng.uniform(0, 0.006, (5, 7, 1))
    for fn in (push_button_reward, move_block_reward):
        for shaping in ("linear", "sigmoid"):
            r = fn(obs, shaping=shaping)
            assert r.shape == (5, 7) and np.all((r >= 0) & (r <= 100))
            t = fn(torch.as_tensor(obs), shaping=shaping)
            assert t.shape == (5, 7) and t.dtype == torch.float64
            np.testing.assert_allclose(t.numpy(), r, rtol=0, atol=1e-9)
    assert push_button_success(torch.as_tensor(obs)).dtype == torch.bool


def test_numpy_torch_and_env_rewards_agree_on_recorded_states(recorded):
    for observations, actions, rewards, infos in recorded:
        next_obs = observations[1:]
        info_pb = np.array([i["reward_push_button"] for i in infos[1:]])
        info_mb = np.array([i["reward_move_block"] for i in infos[1:]])
        np.testing.assert_allclose(rewards, info_pb, atol=0)  # the env's task is push_button
        for fn, from_env in ((push_button_reward, info_pb), (move_block_reward, info_mb)):
            r_np = fn(next_obs)
            np.testing.assert_allclose(r_np, from_env, rtol=0, atol=1e-6)
            r64 = fn(torch.as_tensor(next_obs, dtype=torch.float64))
            np.testing.assert_allclose(r64.numpy(), r_np, rtol=0, atol=1e-6)
            # A float32 batch keeps float32: the float64 result rounded to float32 precision.
            r32 = fn(torch.as_tensor(next_obs).reshape(4, -1, OBS_DIM))
            assert r32.dtype == torch.float32 and r32.shape == (4, len(next_obs) // 4)
            np.testing.assert_allclose(r32.reshape(-1).numpy(), r_np, rtol=1e-6, atol=0)
        succ = np.array([i["success_push_button"] for i in infos[1:]])
        np.testing.assert_array_equal(push_button_success(next_obs), succ)
        succ = np.array([i["success_move_block"] for i in infos[1:]])
        np.testing.assert_array_equal(
            move_block_success(torch.as_tensor(next_obs)).numpy(), succ
        )
    # The recorded states include successes of both tasks and free motion.
    assert any(i["success_push_button"] for i in recorded[0][3])
    assert any(i["success_move_block"] for i in recorded[1][3])


def test_env_returns_the_chosen_task_reward_and_the_other_in_info(recorded):
    observations, actions, _, infos = recorded[1]
    for shaping in ("linear", "sigmoid"):
        env = PandaTabletopEnv(task="move_block", shaping=shaping)
        obs, _, rewards, info = run_episode(env, seed=11, actions=actions)
        np.testing.assert_array_equal(obs, observations)  # task and shaping change no physics
        np.testing.assert_allclose(rewards, move_block_reward(obs[1:], shaping=shaping), atol=1e-6)
        np.testing.assert_allclose(
            [i["reward_push_button"] for i in info[1:]],
            push_button_reward(obs[1:], shaping=shaping), atol=1e-6,
        )
        env.close()


def test_tasks_registered_with_transition_rewards(recorded):
    assert {"panda-push-button", "panda-move-block"} <= set(list_tasks())
    observations, actions, _, infos = recorded[1]
    for name, key in (("panda-push-button", "reward_push_button"),
                      ("panda-move-block", "reward_move_block")):
        task = get_task(name)
        assert task.env_id == ENV_ID and task.score == "max"
        assert task.episode_length == EPISODE_LENGTH
        r = task.reward(torch.as_tensor(observations[:-1]), torch.as_tensor(actions),
                        torch.as_tensor(observations[1:], dtype=torch.float64))
        np.testing.assert_allclose(r.numpy(), [i[key] for i in infos[1:]], atol=1e-6)
    sigmoid = get_task("panda-move-block-sigmoid")
    np.testing.assert_allclose(
        sigmoid.reward(None, None, observations[1:]),
        move_block_reward(observations[1:], shaping="sigmoid"),
    )
    env = gym.make(get_task("panda-move-block").env_id, **get_task("panda-move-block").env_kwargs)
    assert env.unwrapped.task == "move_block"
    env.close()


# ---------------------------------------------------------------------- physics, controls
def test_action_scaling_and_joint_limit_clip(env):
    obs, _ = env.reset(seed=0)
    action = np.zeros(8, dtype=np.float32)
    action[6], action[7] = 0.5, -1.0  # wrist at 0.5 rad/s, fingers closing at 0.2 m/s
    obs, *_ = env.step(action)
    assert obs[L["joint_velocities"]][6] == pytest.approx(0.5, rel=0.05)
    np.testing.assert_allclose(obs[L["finger_positions"]], 0.04 - 0.2 * 0.05, atol=1e-3)
    # Turning the wrist toward its URDF limit stops there: the command is clipped, not the
    # joint pushed into PyBullet's limit constraint.
    low = -2.9671  # panda_joint7's lower limit in the URDF
    action[6] = -1.0
    for _ in range(60):
        obs, *_ = env.step(action)
    q = obs[L["joint_positions"]][6]
    assert low - 1e-3 <= q <= low + 0.02, (q, low)
    assert abs(obs[L["joint_velocities"]][6]) < 0.05
    np.testing.assert_allclose(obs[L["finger_positions"]], 0.0, atol=1e-3)
    assert obs[L["gripper_open"]][0] == 0.0


def test_button_spring_returns_the_cap(env):
    controller = ScriptedPandaController(env, task="push_button")
    obs, _ = env.reset(seed=4)
    controller.reset(obs)
    depths = []
    for _ in range(60):
        obs, _, _, _, info = env.step(controller(obs))
        depths.append(obs[L["button_depth"]][0])
        if controller.phase == "hold":
            break
    assert info["success_push_button"] and info["touched_button"]
    lift = np.zeros(8, dtype=np.float32)
    lift[1] = -0.5  # the shoulder leans back: the hand rises off the button
    for action in [lift] * 4 + [0 * lift] * 4:
        obs, _, _, _, info = env.step(action)
        depths.append(obs[L["button_depth"]][0])
    assert not info["touched_button"]
    # The cap stopped on the housing however hard the arm pushed (the limit is 8 mm) ...
    assert 0.7 * panda_env.BUTTON_TRAVEL < max(depths) <= panda_env.BUTTON_TRAVEL + 1e-4
    assert abs(depths[-1]) < 1e-5  # ... and the spring pushed it back up once released


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("task", ["push_button", "move_block"])
def test_scripted_controller_solves_both_tasks(env, task, seed):
    controller = ScriptedPandaController(env, task=task)
    _, actions, _, infos = run_episode(env, seed=100 + seed, controller=controller)
    assert np.all(np.abs(actions) <= 1.0)
    rewards = [i[f"reward_{task}"] for i in infos[1:]]
    assert max(rewards) == 100.0  # the task's score, reached within one episode
    assert any(i[f"success_{task}"] for i in infos)


def test_random_actions_rarely_touch_the_objects(env):
    # Measured on 200 episodes (docs/panda.md): the robot touches the button or the block in
    # 1.5 % of random 100-step episodes. 20 episodes here, against a loose bound.
    rng = np.random.default_rng(1)
    touched, scores = [], {"push_button": [], "move_block": []}
    for episode in range(20):
        actions = rng.uniform(-1, 1, (EPISODE_LENGTH, 8)).astype(np.float32)
        _, _, _, infos = run_episode(env, seed=1000 + episode, actions=actions)
        touched.append(any(i["touched_button"] or i["touched_block"] for i in infos))
        for task, values in scores.items():
            values.append(max(i[f"reward_{task}"] for i in infos))
    assert np.mean(touched) <= 0.2, np.mean(touched)
    # Sparse for exploration: random play scores far below the scripted controller's 100.
    assert np.mean(scores["push_button"]) < 40 and np.mean(scores["move_block"]) < 40, scores


def test_same_seed_same_actions_bitwise_identical():
    rng = np.random.default_rng(5)
    actions = rng.uniform(-1, 1, (60, 8)).astype(np.float32)
    fresh = PandaTabletopEnv()
    reference, *_ = run_episode(fresh, seed=7, actions=actions, steps=60)
    used = PandaTabletopEnv()
    # A history of contacts (a pushed block) must leave no trace after reset.
    run_episode(used, seed=8, controller=ScriptedPandaController(used, task="move_block"))
    again, *_ = run_episode(used, seed=7, actions=actions, steps=60)
    np.testing.assert_array_equal(again, reference)
    # Two instances stepped alternately do not disturb each other.
    a, b = PandaTabletopEnv(), PandaTabletopEnv()
    a.reset(seed=7)
    b.reset(seed=9)
    for action in actions:
        obs_a, *_ = a.step(action)
        b.step(-action)
    np.testing.assert_array_equal(obs_a, reference[-1])
    other, *_ = run_episode(fresh, seed=8, actions=actions, steps=60)
    assert not np.array_equal(other[0], reference[0])  # another seed, another scene
    for e in (fresh, used, a, b):
        e.close()


def test_reset_options_place_objects(env):
    obs, _ = env.reset(seed=0, options={"block_xy": (-0.1, 0.0), "button_xy": (-0.05, 0.2)})
    np.testing.assert_allclose(obs[L["block_position"]][:2], [-0.1, 0.0], atol=1e-6)
    np.testing.assert_allclose(obs[L["button_position"]][:2], [-0.05, 0.2], atol=1e-6)
    with pytest.raises(ValueError, match="block"):
        env.reset(options={"block": (0, 0)})


# ------------------------------------------------------------------------------ bad input
@pytest.mark.parametrize(
    "action, match",
    [
        (np.zeros(7), "shape"),
        (np.zeros((1, 8)), "shape"),
        (np.full(8, 1.01), r"\[-1, 1\]"),
        (np.array([0, 0, 0, -3.0, 0, 0, 0, 0]), r"\[-1, 1\]"),
        (np.array([0, 0, np.nan, 0, 0, 0, 0, 0]), "finite"),
        (np.array([0, 0, 0, 0, 0, 0, 0, np.inf]), "finite"),
        (np.array(["a"] * 8), "dtype"),
    ],
)
def test_bad_actions_raise(env, action, match):
    env.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        env.step(action)


def test_bad_arguments_raise(env):
    fresh = PandaTabletopEnv()
    with pytest.raises(RuntimeError, match="reset"):
        fresh.step(np.zeros(8))
    fresh.close()
    with pytest.raises(ValueError, match="task"):
        PandaTabletopEnv(task="stack_blocks")
    with pytest.raises(ValueError, match="shaping"):
        PandaTabletopEnv(shaping="cubic")
    with pytest.raises(ValueError, match="render_mode"):
        PandaTabletopEnv(render_mode="human")
    with pytest.raises(ValueError, match="block_xy_range"):
        PandaTabletopEnv(block_xy_range=((0.1, 0.0), (0.0, 0.1)))
    with pytest.raises(ValueError, match="shape"):
        push_button_reward(np.zeros((3, 46)))
    with pytest.raises(ValueError, match="shaping"):
        move_block_reward(np.zeros(47), shaping="cubic")
    with pytest.raises(ValueError, match="numpy array or a torch tensor"):
        push_button_reward([0.0] * 47)
    with pytest.raises(ValueError, match="task"):
        ScriptedPandaController(env, task="stack")
    assert panda_rewards.PRESS_DEPTH_SUCCESS == 0.003


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_rewards_on_cuda_match_cpu(recorded):
    observations = torch.as_tensor(recorded[1][0])
    for fn in (push_button_reward, move_block_reward):
        for shaping in ("linear", "sigmoid"):
            on_gpu = fn(observations.cuda(), shaping=shaping)
            assert on_gpu.device.type == "cuda" and on_gpu.dtype == torch.float32
            torch.testing.assert_close(on_gpu.cpu(), fn(observations, shaping=shaping))
