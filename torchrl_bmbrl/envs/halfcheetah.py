"""The authors' HalfCheetah: a 19-D observation with the body angle as its sine and cosine, and
its running and flipping tasks. ``env=halfcheetah`` in the recipes.

The authors (a fork of MAX, Shyam et al. 2019) do not observe gymnasium's 17 entries. Their
``MagellanHalfCheetahEnv`` observes 19, which :class:`MagellanHalfCheetah` rebuilds on
gymnasium's ``HalfCheetah-v5`` (registered as :data:`ENV_ID`):

==========  ========================================================================
index       entry
==========  ========================================================================
0           the torso's x velocity averaged over the step: the displacement of
            ``get_body_com("torso")[0]`` over the 5 frames divided by ``dt = 0.05``
            (0 right after a reset); not MuJoCo's instantaneous ``qvel[0]``
1           z position (``qpos[1]``)
2, 3        sin and cos of the body (rooty) angle ``qpos[2]``: bounded, where the raw
            angle grows by 2π per flip
4–9         the 6 joint angles (``qpos[3:]``)
10–18       the 9 velocities (``qvel``); the rooty angular velocity is at 12
==========  ========================================================================

MuJoCo's ``xpos``, which ``get_body_com`` reads, holds the kinematics of the last substep's
start once ``mj_step`` returns, in mujoco-py as here, so ``s[0]`` is not gymnasium's
``info["x_velocity"]`` (the ``qpos[0]`` difference over the whole step): over 300 random steps
the two correlate at 0.96 and differ by 0.14 m/s on average (``tests/test_halfcheetah.py``).

The physics is gymnasium's: the authors' ``envs/assets/half_cheetah.xml`` and gymnasium 1.4's
asset have the same bodies, joints, geoms, actuators, options and defaults; they differ only in
what is drawn (the floor's size, 200 against 40, and its texture repeat; the tracking camera's
pose). Both reset to ``qpos + U(−0.1, 0.1)`` and ``qvel + 0.1·N(0, 1)``, and both step 5 frames
of 0.01 s. Like the authors' ``BoundedActionsEnv``, the env clips actions to ``[−1, 1]``
(MuJoCo clamps the controls to that range anyway). Their ``NoisyEnv`` is
:func:`~torchrl_bmbrl.envs.make_env`'s ``observation_noise_std`` (0.02 on all 19 entries).

Importing this module registers :data:`ENV_ID` with gymnasium and two tasks (see
:mod:`torchrl_bmbrl.envs.tasks`), scored by the sum of an episode's 100 rewards:

- ``"halfcheetah-running"``: ``s'[0] − 0.1‖a‖²``;
- ``"halfcheetah-flipping"``: ``s'[12] − 0.1‖a‖²``.

The same functions reward imagined steps (batched torch) and score real ones (numpy). Gymnasium's
stock 17-D layout and its tasks are :mod:`torchrl_bmbrl.envs.halfcheetah_v5`
(``env=halfcheetah_v5``).

Example:
    >>> from torchrl_bmbrl.envs import make_env
    >>> env = make_env(ENV_ID, seed=0, max_episode_steps=100)
    >>> td = env.rollout(3)
    >>> td["next", "observation"].shape, float(td["observation"][0, 0])
    (torch.Size([3, 19]), 0.0)
"""

from __future__ import annotations

import math

import gymnasium
import numpy as np
import torch

from torchrl_bmbrl.envs.tasks import Task, register_task
from torchrl_bmbrl.metrics.coverage import ExplorationProbe, GridAxis, StateGrid, register_probe

__all__ = [
    "ENV_ID",
    "OBSERVATION_DIM",
    "ACTION_DIM",
    "EPISODE_LENGTH",
    "EXPLORATION_NOISE_STD",
    "CTRL_COST_WEIGHT",
    "DT",
    "X_VELOCITY_INDEX",
    "SIN_INDEX",
    "COS_INDEX",
    "ANGULAR_VELOCITY_INDEX",
    "MagellanHalfCheetah",
    "control_reward",
    "running_reward",
    "flipping_reward",
    "upside_down",
]

ENV_ID = "torchrl_bmbrl/MagellanHalfCheetah-v5"
OBSERVATION_DIM = 19
ACTION_DIM = 6
EPISODE_LENGTH = 100
# MAX and the authors add this noise to what the agent sees, while exploring and while
# evaluating; the Panda runs use 2e-6 while exploring and none at evaluation.
EXPLORATION_NOISE_STD = 0.02
CTRL_COST_WEIGHT = 0.1
# Gymnasium HalfCheetah: 5 substeps of 0.01 s per control step.
DT = 0.05
X_VELOCITY_INDEX = 0
SIN_INDEX, COS_INDEX = 2, 3
ANGULAR_VELOCITY_INDEX = 12


class MagellanHalfCheetah(gymnasium.Wrapper):
    """Gymnasium's ``HalfCheetah-v5`` observed as the authors do (19 entries, module docstring).

    Args:
        env: a ``HalfCheetah-v5`` env (default: a new one made with ``**kwargs``, e.g.
            ``render_mode="rgb_array"``). Its own observation and reward are discarded.

    Example:
        >>> env = MagellanHalfCheetah()
        >>> obs, _ = env.reset(seed=0)
        >>> obs.shape, float(obs[0]), round(float(obs[2] ** 2 + obs[3] ** 2), 12)
        ((19,), 0.0, 1.0)
    """

    def __init__(self, env: gymnasium.Env | None = None, **kwargs):
        if env is None:
            # The class, not gymnasium.make: no inner TimeLimit or checker under the outer ones.
            from gymnasium.envs.mujoco.half_cheetah_v5 import HalfCheetahEnv

            env = HalfCheetahEnv(**kwargs)
        elif kwargs:
            raise ValueError(f"MagellanHalfCheetah: got env= and {sorted(kwargs)}; pass the keywords to the env.")
        super().__init__(env)
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (OBSERVATION_DIM,), np.float64)
        self._torso_x = 0.0

    def _torso(self) -> float:
        # MuJoCo's xpos, as the authors' mujoco-py get_body_com reads it (after mj_step it holds
        # the last substep's kinematics in both).
        return float(self.env.unwrapped.get_body_com("torso")[0])

    def _observation(self, x_velocity: float) -> np.ndarray:
        data = self.env.unwrapped.data
        qpos, qvel = data.qpos, data.qvel
        angle = qpos[2:3]
        return np.concatenate([[x_velocity], qpos[1:2], np.sin(angle), np.cos(angle), qpos[3:], qvel])

    def reset(self, **kwargs):
        _, info = self.env.reset(**kwargs)
        self._torso_x = self._torso()
        return self._observation(0.0), info

    def step(self, action):
        before = self._torso_x
        _, reward, terminated, truncated, info = self.env.step(np.clip(action, -1.0, 1.0))
        self._torso_x = self._torso()
        return self._observation((self._torso_x - before) / self.env.unwrapped.dt), reward, terminated, truncated, info


def _make_magellan(**kwargs) -> MagellanHalfCheetah:
    return MagellanHalfCheetah(**kwargs)


if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point=_make_magellan, max_episode_steps=1000)


def check_dims(observation_dim: int, action, next_observation, name: str) -> None:
    """Raises ``ValueError`` naming ``name`` unless ``next_observation`` is ``[..., observation_dim]``
    and ``action`` is ``[..., 6]``."""
    if next_observation.shape[-1] != observation_dim or action.shape[-1] != ACTION_DIM:
        raise ValueError(
            f"{name}: got next_observation shape {tuple(next_observation.shape)} and action "
            f"shape {tuple(action.shape)}, expected [..., {observation_dim}] and "
            f"[..., {ACTION_DIM}]."
        )


def control_reward(action):
    """Gymnasium's control term ``−0.1‖a‖²`` (numpy array or torch tensor, ``[..., 6]``).

    Computed as ``-(0.1 * Σ a²)`` in the action's dtype, which is bit-identical to
    ``info["reward_ctrl"]`` of a real step.
    """
    return -(CTRL_COST_WEIGHT * (action**2).sum(-1))


def running_reward(observation, action, next_observation):
    """Running: ``s'[0] − 0.1‖a‖²`` (the step-averaged x velocity minus the control cost).

    Args:
        observation: ``[..., 19]`` state before the step (unused; part of the task signature).
        action: ``[..., 6]``.
        next_observation: ``[..., 19]`` state after the step.

    Returns:
        ``[...]`` rewards, numpy or torch like the inputs.

    Example:
        >>> float(running_reward(np.zeros(19), np.ones(6), np.full(19, 2.0)))
        1.4
    """
    check_dims(OBSERVATION_DIM, action, next_observation, "running_reward")
    return next_observation[..., X_VELOCITY_INDEX] + control_reward(action)


def flipping_reward(observation, action, next_observation):
    """Flipping: ``s'[12] − 0.1‖a‖²`` (rooty angular velocity after the step, minus control).

    Args:
        observation: ``[..., 19]`` state before the step (unused; part of the task signature).
        action: ``[..., 6]``.
        next_observation: ``[..., 19]`` state after the step.

    Returns:
        ``[...]`` rewards, numpy or torch like the inputs.

    Example:
        >>> flipping_reward(torch.zeros(2, 19), torch.zeros(2, 6), torch.ones(2, 19))
        tensor([1., 1.])
    """
    check_dims(OBSERVATION_DIM, action, next_observation, "flipping_reward")
    return next_observation[..., ANGULAR_VELOCITY_INDEX] + control_reward(action)


for _name, _reward_fn in (
    ("halfcheetah-running", running_reward),
    ("halfcheetah-flipping", flipping_reward),
):
    register_task(
        Task(_name, env_id=ENV_ID, reward_fn=_reward_fn, episode_length=EPISODE_LENGTH, score="sum"),
        overwrite=True,
    )


def upside_down(observation, next_observation):
    """Whether the torso is upside down after the step: the cosine of the body angle below 0."""
    return torch.as_tensor(next_observation)[..., COS_INDEX] < 0


# Coverage: forward velocity × body angle × angular velocity, the quantities the two tasks
# reward; cells of 1 m/s × 30° × 2 rad/s, as on the 17-D layout.
register_probe(
    ENV_ID,
    ExplorationProbe(
        grid=StateGrid([
            GridAxis("x_velocity", X_VELOCITY_INDEX, -6.0, 14.0, 20),
            GridAxis("body_angle", SIN_INDEX, -math.pi, math.pi, 12, cos_index=COS_INDEX),
            GridAxis("angular_velocity", ANGULAR_VELOCITY_INDEX, -16.0, 16.0, 16),
        ]),
        behaviours={"upside_down_steps": upside_down},
    ),
)
