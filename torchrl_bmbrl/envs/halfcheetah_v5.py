"""Gymnasium's stock ``HalfCheetah-v5`` observation (17-D) and its running and flipping tasks:
``env=halfcheetah_v5`` in the recipes.

The recipes' ``env=halfcheetah`` runs the authors' 19-D observation instead
(:mod:`torchrl_bmbrl.envs.halfcheetah`); this module keeps gymnasium's layout for users of the
stock environment, and for run dirs saved before that became the default (their tasks were
named ``halfcheetah-running`` / ``halfcheetah-flipping``: :data:`LEGACY_TASK_NAMES`).

Importing this module registers two tasks (see :mod:`torchrl_bmbrl.envs.tasks`):

- ``"halfcheetah_v5-running"``: ``s'[8] − 0.1‖a‖²``, the forward (x) velocity of the torso
  after the step minus gymnasium's control cost;
- ``"halfcheetah_v5-flipping"``: ``s'[10] − 0.1‖a‖²``, the angular velocity of the torso about
  the y axis (the back-flip direction is positive) minus the same control cost.

Both score an episode by the sum of its 100 rewards, and read only ``(s, a, s')``.

Observation layout (17 entries, gymnasium's default ``exclude_current_positions_from_observation
=True``): ``[0:8]`` = ``qpos[1:]`` (rootz height, rooty angle, 6 joint angles), ``[8:17]`` =
``qvel`` (x velocity at 8, z velocity at 9, rooty angular velocity at 10, 6 joint velocities).

Caveats:

- ``s'[8]`` is MuJoCo's instantaneous x velocity at the end of the step, not gymnasium's
  ``info["x_velocity"]`` (the position difference over the 5 physics substeps divided by
  ``dt = 0.05``), so the running reward is not gymnasium's reward: it equals
  ``qvel[0] + info["reward_ctrl"]``. The two velocities agree on average but differ step to
  step (tests/test_real_envs.py measures it). :func:`running_reward_step_averaged` with
  ``exclude_current_positions_from_observation=False`` (18 entries) reproduces gymnasium's
  reward exactly.
- While flipping, the raw body angle ``s[1]`` grows without bound (one turn adds 2π). A world
  model trained on a few flips has to extrapolate in that coordinate; the authors' layout holds
  its sine and cosine instead.

Example:
    >>> import torch
    >>> from torchrl_bmbrl.envs.tasks import get_task
    >>> task = get_task("halfcheetah_v5-running")
    >>> s, a, s_next = torch.zeros(128, 17), torch.zeros(128, 6), torch.ones(128, 17)
    >>> task.reward(s, a, s_next).shape
    torch.Size([128])
"""

from __future__ import annotations

import math

import torch

from torchrl_bmbrl.envs.halfcheetah import DT, EPISODE_LENGTH, check_dims, control_reward
from torchrl_bmbrl.envs.tasks import Task, register_task
from torchrl_bmbrl.metrics.coverage import ExplorationProbe, GridAxis, StateGrid, register_probe, wrap_angle

__all__ = [
    "ENV_ID",
    "OBSERVATION_DIM",
    "X_VELOCITY_INDEX",
    "ANGULAR_VELOCITY_INDEX",
    "BODY_ANGLE_INDEX",
    "LEGACY_TASK_NAMES",
    "running_reward",
    "flipping_reward",
    "running_reward_step_averaged",
    "upside_down",
]

ENV_ID = "HalfCheetah-v5"
OBSERVATION_DIM = 17
X_VELOCITY_INDEX = 8
ANGULAR_VELOCITY_INDEX = 10
#: Index of the raw body (rooty) angle; it grows without bound while flipping.
BODY_ANGLE_INDEX = 1
#: The names this layout's tasks had before the authors' 19-D layout became ``env=halfcheetah``;
#: a run dir of ``HalfCheetah-v5`` that lists them is read with today's names.
LEGACY_TASK_NAMES = {
    "halfcheetah-running": "halfcheetah_v5-running",
    "halfcheetah-flipping": "halfcheetah_v5-flipping",
}


def running_reward(observation, action, next_observation):
    """Running: ``s'[8] − 0.1‖a‖²`` (x velocity after the step minus the control cost).

    Args:
        observation: ``[..., 17]`` state before the step (unused; part of the task signature).
        action: ``[..., 6]``.
        next_observation: ``[..., 17]`` state after the step.

    Returns:
        ``[...]`` rewards, numpy or torch like the inputs.

    Example:
        >>> import numpy as np
        >>> float(running_reward(np.zeros(17), np.ones(6), np.full(17, 2.0)))
        1.4
    """
    check_dims(OBSERVATION_DIM, action, next_observation, "running_reward")
    return next_observation[..., X_VELOCITY_INDEX] + control_reward(action)


def flipping_reward(observation, action, next_observation):
    """Flipping: ``s'[10] − 0.1‖a‖²`` (rooty angular velocity after the step, minus control).

    Args:
        observation: ``[..., 17]`` state before the step (unused; part of the task signature).
        action: ``[..., 6]``.
        next_observation: ``[..., 17]`` state after the step.

    Returns:
        ``[...]`` rewards, numpy or torch like the inputs.

    Example:
        >>> import torch
        >>> flipping_reward(torch.zeros(2, 17), torch.zeros(2, 6), torch.ones(2, 17))
        tensor([1., 1.])
    """
    check_dims(OBSERVATION_DIM, action, next_observation, "flipping_reward")
    return next_observation[..., ANGULAR_VELOCITY_INDEX] + control_reward(action)


def running_reward_step_averaged(observation, action, next_observation, *, dt: float = DT):
    """MAX's running reward: step-averaged x velocity ``(x' − x) / dt − 0.1‖a‖²``.

    Needs the x position in the state, i.e. the environment made with
    ``exclude_current_positions_from_observation=False`` (18 entries, x at index 0); it then
    equals gymnasium's own reward. Observation noise of std σ becomes velocity noise of std
    ``√2 σ / dt`` (0.57 for σ = 0.02), which is why it is not the default. Register it as a
    task with :func:`torchrl_bmbrl.envs.tasks.register_task` if wanted:

    Example:
        >>> from torchrl_bmbrl.envs.tasks import Task, register_task
        >>> _ = register_task(Task(
        ...     "halfcheetah_v5-running-averaged", env_id=ENV_ID,
        ...     reward_fn=running_reward_step_averaged,
        ...     env_kwargs={"exclude_current_positions_from_observation": False}))
    """
    check_dims(OBSERVATION_DIM + 1, action, next_observation, "running_reward_step_averaged")
    if observation.shape[-1] != OBSERVATION_DIM + 1:
        raise ValueError(
            f"running_reward_step_averaged: observation shape {tuple(observation.shape)}, "
            f"expected [..., {OBSERVATION_DIM + 1}] (x position included)."
        )
    return (next_observation[..., 0] - observation[..., 0]) / dt + control_reward(action)


for _name, _reward_fn in (
    ("halfcheetah_v5-running", running_reward),
    ("halfcheetah_v5-flipping", flipping_reward),
):
    register_task(
        Task(
            _name,
            env_id=ENV_ID,
            reward_fn=_reward_fn,
            episode_length=EPISODE_LENGTH,
            score="sum",
        ),
        overwrite=True,
    )


def upside_down(observation, next_observation):
    """Whether the torso is upside down after the step: the wrapped body angle beyond ±π/2."""
    return wrap_angle(torch.as_tensor(next_observation)[..., BODY_ANGLE_INDEX]).abs() > math.pi / 2


# Coverage: forward velocity × body angle (wrapped) × angular velocity, the quantities the two
# tasks reward; cells of 1 m/s × 30° × 2 rad/s.
register_probe(
    ENV_ID,
    ExplorationProbe(
        grid=StateGrid([
            GridAxis("x_velocity", X_VELOCITY_INDEX, -6.0, 14.0, 20),
            GridAxis("body_angle", BODY_ANGLE_INDEX, -math.pi, math.pi, 12, wrap=True),
            GridAxis("angular_velocity", ANGULAR_VELOCITY_INDEX, -16.0, 16.0, 16),
        ]),
        behaviours={"upside_down_steps": upside_down},
    ),
)
