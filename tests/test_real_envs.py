"""Real environments and the tasks of gymnasium's stock HalfCheetah-v5 layout (17-D, env=halfcheetah_v5).

The task rewards are checked term by term against gymnasium's own ``HalfCheetah-v5`` step:

- the control term is bit-identical to ``info["reward_ctrl"]`` (``−0.1‖a‖²``);
- the velocity terms are MuJoCo's velocities after the step: ``s'[8] == data.qvel[0]``
  (running) and ``s'[10] == data.qvel[2]`` (flipping, rooty angular velocity).

Measured here (300 random steps, seed 0): ``s'[8]`` (instantaneous x velocity at the end of the
step) and gymnasium's ``info["x_velocity"]`` (finite difference of the x position over the step,
``dt = 0.05``) have correlation 0.92, mean absolute difference 0.23 (std of ``x_velocity``
0.66) and mean difference −0.005: the running task rewards the same motion as gymnasium's
reward on average, not step by step. The step-averaged variant with the x position in the state
reproduces gymnasium's reward exactly.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import GymEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs, step_mdp

from torchrl_bmbrl.envs import halfcheetah_v5
from torchrl_bmbrl.envs.noise import ObservationNoise
from torchrl_bmbrl.envs.real import make_env, register_env
from torchrl_bmbrl.envs.tasks import get_task, list_tasks


def _random_steps(n_steps: int, seed: int, **make_kwargs):
    """Runs gymnasium's HalfCheetah with random actions; yields (s, a, s', info, env)."""
    env = gym.make(halfcheetah_v5.ENV_ID, **make_kwargs)
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    for _ in range(n_steps):
        action = env.action_space.sample()
        next_obs, reward, _, _, info = env.step(action)
        yield obs, action, next_obs, reward, info, env
        obs = next_obs
    env.close()


def test_tasks_are_registered():
    assert {"halfcheetah_v5-running", "halfcheetah_v5-flipping"} <= set(list_tasks())
    for name in ("halfcheetah_v5-running", "halfcheetah_v5-flipping"):
        task = get_task(name)
        assert task.env_id == "HalfCheetah-v5"
        assert task.episode_length == 100
        assert task.score == "sum"


@pytest.mark.parametrize(
    "task_name, qvel_index",
    [("halfcheetah_v5-running", 0), ("halfcheetah_v5-flipping", 2)],
)
def test_task_rewards_match_gymnasium_terms(task_name, qvel_index):
    task = get_task(task_name)
    for obs, action, next_obs, _, info, env in _random_steps(30, seed=1):
        assert obs.shape == (17,) and action.shape == (6,)
        control = halfcheetah_v5.control_reward(action)
        assert control == info["reward_ctrl"]  # bit-identical, not approximately
        velocity = env.unwrapped.data.qvel[qvel_index]
        assert task.reward(obs, action, next_obs) == velocity + info["reward_ctrl"]


def test_running_velocity_vs_gymnasium_finite_difference():
    instantaneous, averaged = [], []
    for _, _, next_obs, _, info, _ in _random_steps(300, seed=0):
        instantaneous.append(next_obs[halfcheetah_v5.X_VELOCITY_INDEX])
        averaged.append(info["x_velocity"])
    instantaneous, averaged = np.array(instantaneous), np.array(averaged)
    # Same signal (strongly correlated, no bias) but not the same number step by step.
    assert np.corrcoef(instantaneous, averaged)[0, 1] > 0.85
    assert abs((instantaneous - averaged).mean()) < 0.05 * averaged.std()
    assert np.abs(instantaneous - averaged).mean() > 0.1 * averaged.std()


def test_step_averaged_running_reward_is_gymnasium_reward():
    steps = _random_steps(30, seed=2, exclude_current_positions_from_observation=False)
    for obs, action, next_obs, reward, info, env in steps:
        assert obs.shape == (18,)
        averaged = halfcheetah_v5.running_reward_step_averaged(
            obs, action, next_obs, dt=env.unwrapped.dt
        )
        np.testing.assert_allclose(averaged, reward, rtol=0, atol=1e-9)


@pytest.mark.parametrize("reward_fn", [halfcheetah_v5.running_reward, halfcheetah_v5.flipping_reward])
def test_numpy_and_batched_torch_rewards_agree(reward_fn):
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(4, 5, 17)).astype(np.float32)
    action = rng.uniform(-1, 1, size=(4, 5, 6)).astype(np.float32)
    next_obs = rng.normal(size=(4, 5, 17)).astype(np.float32)
    batched = reward_fn(torch.from_numpy(obs), torch.from_numpy(action), torch.from_numpy(next_obs))
    assert batched.shape == (4, 5)
    # Unbatched numpy, one transition at a time: the real-step path.
    for i in range(4):
        for j in range(5):
            single = reward_fn(obs[i, j], action[i, j], next_obs[i, j])
            assert np.ndim(single) == 0
            np.testing.assert_allclose(batched[i, j].item(), single, rtol=1e-6, atol=1e-6)


def test_reward_rejects_wrong_dims():
    with pytest.raises(ValueError, match="expected"):
        halfcheetah_v5.running_reward(torch.zeros(3, 17), torch.zeros(3, 5), torch.zeros(3, 17))
    with pytest.raises(ValueError, match="x position"):
        halfcheetah_v5.running_reward_step_averaged(np.zeros(17), np.zeros(6), np.zeros(18))


def test_make_env_halfcheetah_specs_and_dtype():
    env = make_env("HalfCheetah-v5", seed=0, max_episode_steps=100, observation_noise_std=0.02)
    check_env_specs(env)
    assert env.observation_spec["observation"].dtype == torch.float32
    assert env.observation_spec["observation"].shape == (17,)
    assert env.action_spec.shape == (6,)
    rollout = env.rollout(120, break_when_any_done=True)
    assert rollout["observation"].dtype == torch.float32
    # Truncated after exactly max_episode_steps.
    assert rollout.shape == (100,)
    assert rollout["next", "truncated"][-1].item()
    assert rollout["next", "step_count"][-1].item() == 100
    env.close()


def test_make_env_torch_rewards_match_numpy_on_real_steps():
    env = make_env("HalfCheetah-v5", seed=3, max_episode_steps=20)
    rollout = env.rollout(20)
    obs, action = rollout["observation"], rollout["action"]
    next_obs = rollout["next", "observation"]
    for name in ("halfcheetah_v5-running", "halfcheetah_v5-flipping"):
        task = get_task(name)
        batched = task.reward(obs, action, next_obs)
        rows = zip(obs.numpy(), action.numpy(), next_obs.numpy())
        single = [task.reward(o, a, n) for o, a, n in rows]
        torch.testing.assert_close(batched, torch.tensor(np.array(single)))
    env.close()


def test_make_env_seed_reproducible():
    first = make_env("HalfCheetah-v5", seed=5, observation_noise_std=0.02).reset()["observation"]
    second = make_env("HalfCheetah-v5", seed=5, observation_noise_std=0.02).reset()["observation"]
    other = make_env("HalfCheetah-v5", seed=6, observation_noise_std=0.02).reset()["observation"]
    torch.testing.assert_close(first, second, rtol=0, atol=0)
    assert not torch.equal(first, other)


def test_make_env_noise_perturbs_what_the_agent_sees():
    clean = make_env("HalfCheetah-v5", seed=0)
    noisy = make_env("HalfCheetah-v5", seed=0, observation_noise_std=0.5)
    torch.manual_seed(0)
    actions = torch.rand(60, 6) * 2 - 1
    observed = {}
    for name, env in (("clean", clean), ("noisy", noisy)):
        td = env.reset()
        seen = [td["observation"]]
        for a in actions:
            td["action"] = a
            td = step_mdp(env.step(td))
            seen.append(td["observation"])
        observed[name] = torch.stack(seen)
    diff = observed["noisy"] - observed["clean"]
    # The simulator is untouched (same actions, same trajectory): the difference is exactly
    # the transform's noise stream, one 17-vector per reset/step, scaled by the std.
    (noise,) = [t for t in noisy.transform if isinstance(t, ObservationNoise)]
    generator = torch.Generator().manual_seed(noise.seed)
    expected = torch.stack([0.5 * torch.randn(17, generator=generator) for _ in range(len(diff))])
    torch.testing.assert_close(diff, expected, rtol=0, atol=2e-6)
    assert noise.seed != 0  # derived from, not equal to, the env seed (see make_env)


def test_observation_noise_reproducible_and_zero_std_identity():
    td = TensorDict({"observation": torch.arange(6.0).reshape(2, 3)}, [2])
    a = ObservationNoise(0.1, seed=7)._call(td.clone())["observation"]
    b = ObservationNoise(0.1, seed=7)._call(td.clone())["observation"]
    c = ObservationNoise(0.1, seed=8)._call(td.clone())["observation"]
    torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert not torch.equal(a, c)
    assert not torch.equal(a, td["observation"])
    identity = ObservationNoise(0.0, seed=7)._call(td.clone())["observation"]
    assert torch.equal(identity, td["observation"])


def test_observation_noise_on_reset_and_step_in_env():
    base = GymEnv("Pendulum-v1")
    env = TransformedEnv(base, ObservationNoise(1.0, seed=0))
    env.set_seed(0)
    reset = env.reset()
    base.set_seed(0)
    clean_reset = base.reset()
    assert not torch.allclose(reset["observation"], clean_reset["observation"])
    step = env.rand_step(reset)
    assert step["next", "observation"].shape == (3,)
    with pytest.raises(ValueError, match="std"):
        ObservationNoise(-0.1)
    with pytest.raises(ValueError, match="generator and seed"):
        ObservationNoise(0.1, seed=0, generator=torch.Generator())


def test_make_env_unknown_id_and_bad_options():
    with pytest.raises(ValueError, match="Unknown environment 'HalfCheetah-v99'.*HalfCheetah-v5"):
        make_env("HalfCheetah-v99")
    with pytest.raises(ValueError, match="observation_noise_std"):
        make_env("HalfCheetah-v5", observation_noise_std=-1.0)
    with pytest.raises(ValueError, match="max_episode_steps"):
        make_env("HalfCheetah-v5", max_episode_steps=0)


def test_registered_factory_takes_precedence_and_gets_transforms():
    calls = []

    def factory(**kwargs):
        calls.append(kwargs)
        return gym.make("Pendulum-v1")

    register_env("test-pendulum-double", factory, overwrite=True)
    env = make_env("test-pendulum-double", seed=0, max_episode_steps=7, g=9.81)
    assert calls == [{"g": 9.81}]
    check_env_specs(env)
    assert env.rollout(10).shape == (7,)
    with pytest.raises(ValueError, match="already registered"):
        register_env("test-pendulum-double", factory)


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_make_env_on_cuda_with_noise():
    env = make_env("HalfCheetah-v5", device="cuda", seed=0, max_episode_steps=5,
                   observation_noise_std=0.02)
    check_env_specs(env)
    rollout = env.rollout(5)
    assert rollout["next", "observation"].device.type == "cuda"
    assert rollout["next", "observation"].dtype == torch.float32
    reward = get_task("halfcheetah_v5-running").reward(
        rollout["observation"], rollout["action"], rollout["next", "observation"]
    )
    assert reward.shape == (5,) and reward.device.type == "cuda"


@pytest.mark.skipif(
    importlib.util.find_spec("torchrl_bmbrl.envs.panda") is None, reason="no Panda module"
)
@pytest.mark.slow  # a fresh interpreter
def test_own_gymnasium_ids_are_imported_lazily():
    # A fresh interpreter: in this one another test may already have imported the module.
    code = (
        "import sys\n"
        "from torchrl_bmbrl.envs.real import make_env\n"
        "assert 'torchrl_bmbrl.envs.panda' not in sys.modules\n"
        "env = make_env('torchrl_bmbrl/PandaTabletop-v0', seed=0, max_episode_steps=2)\n"
        "assert 'torchrl_bmbrl.envs.panda' in sys.modules\n"
        "print(env.rollout(5).shape)\n"
        "assert 'torchrl_bmbrl.envs.halfcheetah' not in sys.modules\n"
        "print(make_env('torchrl_bmbrl/MagellanHalfCheetah-v5', seed=0).rollout(3)['next', 'observation'].shape)\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert "torch.Size([2])" in result.stdout and "torch.Size([3, 19])" in result.stdout


def test_mujoco_warnings_go_to_logging_not_the_console(capfd, caplog):
    import logging

    import mujoco

    from torchrl_bmbrl.envs.real import route_mujoco_warnings

    with caplog.at_level(logging.DEBUG, logger="torchrl_bmbrl.envs.real"):
        make_env("HalfCheetah-v5", seed=0)
        # gymnasium's XML sets the deprecated settotalmass: logged at debug level, not printed.
        printed = capfd.readouterr()
        assert "settotalmass" not in printed.out + printed.err
        handler = mujoco.get_mju_user_warning()
        assert handler is not None
        handler("something else went wrong")
    levels = {r.getMessage(): r.levelno for r in caplog.records if r.getMessage().startswith("MuJoCo: ")}
    assert levels["MuJoCo: something else went wrong"] == logging.WARNING
    assert any("settotalmass" in m and level == logging.DEBUG for m, level in levels.items())
    route_mujoco_warnings()  # a handler is installed already: left alone
    assert mujoco.get_mju_user_warning() is handler


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_a_non_finite_action_never_reaches_the_simulator(bad):
    env = make_env("HalfCheetah-v5", seed=0, max_episode_steps=10)
    td = env.reset()
    for _ in range(3):
        td = env.rand_step(td)
        td = td["next"].clone()
    qpos = env.base_env._env.unwrapped.data.qpos.copy()
    action = torch.zeros(6)
    action[2] = bad
    with pytest.raises(ValueError, match=r"HalfCheetah-v5: non-finite action at step 3: \[0.0, 0.0, (nan|inf), 0.0"):
        env.step(td.set("action", action))
    assert (env.base_env._env.unwrapped.data.qpos == qpos).all()  # the simulator never stepped


_ROLLOUT = """
import hashlib, sys, torch
from torchrl_bmbrl.envs.real import make_env

def digest(t):
    return hashlib.sha256(t.numpy().tobytes()).hexdigest()

# The same actions, whatever torch's generator holds.
torch.manual_seed(int(sys.argv[1]))
env = make_env("HalfCheetah-v5", seed=3, observation_noise_std=0.02, max_episode_steps=100)
td, steps = env.reset(), []
for a in torch.linspace(-1, 1, 50 * 6).reshape(50, 6).sin():
    td["action"] = a
    td = env.step(td)
    steps.append(td["next", "observation"].clone())
    td = td["next"]
print(digest(torch.stack(steps)))
# A random rollout: make_env's seed leaves the action spec's draws to torch's generator.
env = make_env("HalfCheetah-v5", seed=3, observation_noise_std=0.02, max_episode_steps=100)
torch.manual_seed(3)
td = env.rollout(50)
print(digest(torch.cat([td["action"], td["next", "observation"]], -1)))
"""


@pytest.mark.slow  # subprocesses
def test_make_env_seed_covers_the_episode_and_torch_seed_the_random_actions():
    """Two processes: ``make_env(seed=3)`` with fixed actions gives the same observations
    whatever torch's generator holds; with ``torch.manual_seed(3)`` a random rollout repeats too."""
    def run(torch_seed):
        out = subprocess.run([sys.executable, "-c", _ROLLOUT, str(torch_seed)], capture_output=True, text=True, check=True)
        return out.stdout.strip().splitlines()[-2:]

    assert run(0) == run(1)


def test_the_one_builtin_env_list_names_every_namespace_the_modules_register():
    import gymnasium

    from torchrl_bmbrl.envs.real import BUILTIN_ENV_MODULES
    from torchrl_bmbrl.envs.tasks import load_builtin_envs

    load_builtin_envs()
    loaded = {module: prefix for module, prefix in BUILTIN_ENV_MODULES.items() if module in sys.modules}
    assert "torchrl_bmbrl.envs.halfcheetah_v5" in loaded
    # Every own gymnasium id lies under a listed namespace, and every listed namespace has ids.
    own = [env_id for env_id in gymnasium.registry if env_id.startswith("torchrl_bmbrl/")]
    prefixes = [prefix for prefix in loaded.values() if prefix is not None]
    assert all(any(env_id.startswith(prefix) for prefix in prefixes) for env_id in own), own
    assert all(any(env_id.startswith(prefix) for env_id in own) for prefix in prefixes), prefixes


def test_one_action_bounds_helper_for_the_imagined_env_and_the_warm_up():
    from torchrl.data import Bounded

    from torchrl_bmbrl.envs.real import action_bounds
    from torchrl_bmbrl.models import DeepEnsemble
    from torchrl_bmbrl.trainers.in_model import PolicyConfig, make_imagined_env

    low, high = torch.tensor([-1.0, -2.0]), torch.tensor([1.0, 0.5])
    batched = Bounded(low.expand(3, 2), high.expand(3, 2), shape=(3, 2))  # a batched env's spec
    assert all(torch.equal(a, b) for a, b in zip(action_bounds(batched), (low, high)))
    env = make_imagined_env(DeepEnsemble(3, 2, num_members=2, hidden_sizes=(8,)), torch.zeros(1, 3), batched,
                            PolicyConfig(horizon=2, num_actors=4), reward_fn=lambda s, a, s2: s2.sum(-1))
    space = env.action_spec.space
    assert torch.equal(space.low.reshape(-1, 2)[0], low) and torch.equal(space.high.reshape(-1, 2)[0], high)
