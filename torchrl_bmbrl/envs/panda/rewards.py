"""Rewards and success flags of the two Panda tabletop tasks, from the state vector alone.

Every function takes a state ``obs`` of shape ``[..., 47]`` (see
:mod:`torchrl_bmbrl.envs.panda.layout`), as a numpy array or a torch tensor, and returns the
batch shape ``[...]`` in the same library: the real environment scores its steps with exactly
the functions that score imagined rollouts. Rewards lie in ``[0, 100]`` and are 100 exactly on
success.

Both backends compute in float64, so that numpy and torch agree to ~1e-12 whatever the input
precision; numpy returns float64, torch casts the result back to a floating input's dtype
(so a float32 rollout keeps float32 rewards, rounded to float32 precision) and device.

Two shapings (keyword ``shaping``):

* ``"linear"`` (default), dense over the whole table:

  - PushButton: ``100`` if the cap is pressed more than 3 mm, else
    ``50·reach(d_tip→button) + 50·min(depth / 3 mm, 1)`` with
    ``reach(d) = max(0, 1 − d / 0.5 m)``.
  - MoveBlockToTarget: ``100`` if the block centre is within 2 cm (in the table plane) of the
    target centre, else ``25·reach(d_tip→push pose) + g·75·max(0, 1 − d_block→target / 0.3 m)``
    where the gate ``g = clip((0.14 − d_tip→push pose) / 0.07, 0, 1)`` is 1 within 7 cm of the
    push pose and fades to 0 at 14 cm, so that moving the block only counts while the robot is
    behind it (a block knocked about by the arm scores little).

* ``"sigmoid"``, the authors' shaping:

  - PushButton: ``100`` if the tip is within 1 cm of the button or the cap is pressed more than
    3 mm, else ``50·sigmoid(−10·d_tip→button)``.
  - MoveBlockToTarget: ``100`` if the block is within 1 cm of the target, else
    ``25·sigmoid(−10·d_tip→push pose) + [d_tip→push pose < 7 cm]·50·sigmoid(−10·d_block→target)``.

The push pose is the point 5 cm behind the block on the line from the target through the
block, at the block's height: where the tool tip must be to push the block onto the target.
Distances to the target are measured in the table plane (the target lies on the table, the
block's centre above it).

The success flags do not depend on the shaping: the button is pressed more than 3 mm (RLBench's
push_button criterion); the block is within 2 cm of the target.

Example:
    >>> import torch
    >>> from torchrl_bmbrl.envs.panda.layout import OBS_DIM, PANDA_LAYOUT
    >>> from torchrl_bmbrl.envs.panda.rewards import push_button_reward
    >>> obs = torch.zeros(4, OBS_DIM)
    >>> obs[..., PANDA_LAYOUT["button_depth"]] = 0.005  # pressed 5 mm
    >>> push_button_reward(obs)
    tensor([100., 100., 100., 100.])
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from torchrl_bmbrl.envs.panda.layout import OBS_DIM, PANDA_LAYOUT

PRESS_DEPTH_SUCCESS = 0.003
"""A press deeper than this (m) counts as pressing the button (RLBench: > 3 mm)."""

BLOCK_SUCCESS_RADIUS = 0.02
"""The block is on the target when its centre is this close (m, table plane) to the target's."""

PUSH_OFFSET = 0.05
"""Distance (m) of the push pose behind the block, away from the target."""

PUSH_GATE_RADIUS = 0.07
"""The block-to-target term counts fully while the tip is this close (m) to the push pose."""

REACH_SCALE = 0.5
"""Linear shaping: the reach term falls from 1 at distance 0 to 0 at this distance (m)."""

BLOCK_TARGET_SCALE = 0.3
"""Linear shaping: the block term falls from 1 at the target to 0 at this distance (m)."""

AUTHORS_REACH_RADIUS = 0.01
"""Sigmoid shaping: the authors give full reward within this distance (m)."""

SHAPINGS = ("linear", "sigmoid")

_TIP = PANDA_LAYOUT["tip_position"]
_BUTTON = PANDA_LAYOUT["button_position"]
_DEPTH = PANDA_LAYOUT["button_depth"].start
_BLOCK = PANDA_LAYOUT["block_position"]
_TARGET = PANDA_LAYOUT["target_position"]


class _Ops:
    """The handful of array operations the rewards need, for one backend."""

    def __init__(self, obs: Any):
        self.is_torch = isinstance(obs, torch.Tensor)
        if self.is_torch:
            self.out_dtype = obs.dtype if obs.is_floating_point() else torch.get_default_dtype()
        elif not isinstance(obs, np.ndarray):
            raise ValueError(
                f"obs must be a numpy array or a torch tensor, got {type(obs).__name__}."
            )
        if obs.ndim < 1 or obs.shape[-1] != OBS_DIM:
            raise ValueError(
                f"obs has shape {tuple(obs.shape)}, expected [..., {OBS_DIM}] (see PANDA_LAYOUT)."
            )

    def cast(self, obs):
        if self.is_torch:
            return obs.to(torch.float64)
        return np.asarray(obs, dtype=np.float64)

    def norm(self, x):
        if self.is_torch:
            return torch.linalg.vector_norm(x, dim=-1)
        return np.sqrt(np.sum(x * x, axis=-1))

    def clip01(self, x):
        if self.is_torch:
            return x.clamp(0.0, 1.0)
        return np.clip(x, 0.0, 1.0)

    def floor(self, x, value: float):
        if self.is_torch:
            return x.clamp_min(value)
        return np.maximum(x, value)

    def sigmoid(self, x):
        if self.is_torch:
            return torch.sigmoid(x)
        return 0.5 * (1.0 + np.tanh(0.5 * x))

    def where(self, cond, a, b):
        if self.is_torch:
            return torch.where(cond, torch.as_tensor(a, dtype=b.dtype, device=b.device), b)
        return np.where(cond, a, b)

    def concat_zero(self, xy):
        # Appends a zero z component: (..., 2) -> (..., 3).
        if self.is_torch:
            return torch.cat([xy, torch.zeros_like(xy[..., :1])], dim=-1)
        return np.concatenate([xy, np.zeros_like(xy[..., :1])], axis=-1)

    def finish(self, reward):
        if self.is_torch:
            return reward.to(self.out_dtype)
        return reward


def _check_shaping(shaping: str) -> None:
    if shaping not in SHAPINGS:
        raise ValueError(f"shaping={shaping!r}, expected one of {SHAPINGS}.")


def _push_geometry(ops: _Ops, x):
    """Distances tip → push pose and block → target (table plane)."""
    block, target = x[..., _BLOCK], x[..., _TARGET]
    away = block[..., :2] - target[..., :2]
    d_block_target = ops.norm(away)
    # On the target the push direction is undefined; any vector will do there because the
    # reward is 100 regardless, the floor only keeps the division finite.
    direction = away / ops.floor(d_block_target, 1e-9)[..., None]
    push_pose = block + PUSH_OFFSET * ops.concat_zero(direction)
    d_tip_push = ops.norm(x[..., _TIP] - push_pose)
    return d_tip_push, d_block_target


def push_button_success(obs):
    """Whether the button is pressed more than :data:`PRESS_DEPTH_SUCCESS` (3 mm).

    Args:
        obs: states ``[..., 47]``, numpy or torch.

    Returns:
        Booleans of shape ``[...]`` in the input's library.
    """
    _Ops(obs)
    return obs[..., _DEPTH] > PRESS_DEPTH_SUCCESS


def move_block_success(obs):
    """Whether the block centre is within :data:`BLOCK_SUCCESS_RADIUS` of the target's.

    Args:
        obs: states ``[..., 47]``, numpy or torch.

    Returns:
        Booleans of shape ``[...]`` in the input's library.
    """
    ops = _Ops(obs)
    x = ops.cast(obs)
    return ops.norm(x[..., _BLOCK][..., :2] - x[..., _TARGET][..., :2]) < BLOCK_SUCCESS_RADIUS


def push_button_reward(obs, *, shaping: str = "linear"):
    """PushButton reward in ``[0, 100]``: reach the button, then press it past 3 mm.

    Args:
        obs: states ``[..., 47]``, numpy or torch (any device).
        shaping: ``"linear"`` (default) or ``"sigmoid"`` (the authors'); see the module doc.

    Returns:
        Rewards of shape ``[...]``: numpy float64, or a tensor of the input's floating dtype.

    Example:
        >>> import numpy as np
        >>> push_button_reward(np.zeros((2, 47)))  # tip on the button, not pressed
        array([50., 50.])
    """
    _check_shaping(shaping)
    ops = _Ops(obs)
    x = ops.cast(obs)
    distance = ops.norm(x[..., _TIP] - x[..., _BUTTON])
    depth = x[..., _DEPTH]
    pressed = depth > PRESS_DEPTH_SUCCESS
    if shaping == "linear":
        shaped = 50.0 * ops.clip01(1.0 - distance / REACH_SCALE) + 50.0 * ops.clip01(
            depth / PRESS_DEPTH_SUCCESS
        )
        return ops.finish(ops.where(pressed, 100.0, shaped))
    shaped = 50.0 * ops.sigmoid(-10.0 * distance)
    return ops.finish(ops.where(pressed | (distance < AUTHORS_REACH_RADIUS), 100.0, shaped))


def move_block_reward(obs, *, shaping: str = "linear"):
    """MoveBlockToTarget reward in ``[0, 100]``: get behind the block, push it onto the target.

    Args:
        obs: states ``[..., 47]``, numpy or torch (any device).
        shaping: ``"linear"`` (default) or ``"sigmoid"`` (the authors'); see the module doc.

    Returns:
        Rewards of shape ``[...]``: numpy float64, or a tensor of the input's floating dtype.

    Example:
        >>> import numpy as np
        >>> obs = np.zeros(47)
        >>> obs[41:44] = [0.1, 0.0, 0.645]  # the block 10 cm from a target at the origin
        >>> obs[22:25] = [0.15, 0.0, 0.645]  # the tip at the push pose, 5 cm behind it
        >>> float(move_block_reward(obs))  # 25 + 75 * (1 - 0.1 / 0.3)
        75.0
    """
    _check_shaping(shaping)
    ops = _Ops(obs)
    x = ops.cast(obs)
    d_tip_push, d_block_target = _push_geometry(ops, x)
    if shaping == "linear":
        gate = ops.clip01((2.0 * PUSH_GATE_RADIUS - d_tip_push) / PUSH_GATE_RADIUS)
        shaped = 25.0 * ops.clip01(1.0 - d_tip_push / REACH_SCALE) + gate * 75.0 * ops.clip01(
            1.0 - d_block_target / BLOCK_TARGET_SCALE
        )
        return ops.finish(ops.where(d_block_target < BLOCK_SUCCESS_RADIUS, 100.0, shaped))
    near = d_tip_push < PUSH_GATE_RADIUS
    shaped = 25.0 * ops.sigmoid(-10.0 * d_tip_push) + near * 50.0 * ops.sigmoid(
        -10.0 * d_block_target
    )
    return ops.finish(ops.where(d_block_target < AUTHORS_REACH_RADIUS, 100.0, shaped))


def push_button_transition_reward(observation, action, next_observation):
    """:func:`push_button_reward` of the state reached, as a task ``reward_fn(s, a, s')``."""
    return push_button_reward(next_observation)


def move_block_transition_reward(observation, action, next_observation):
    """:func:`move_block_reward` of the state reached, as a task ``reward_fn(s, a, s')``."""
    return move_block_reward(next_observation)


def sigmoid_push_button_transition_reward(observation, action, next_observation):
    """The authors' sigmoid-shaped :func:`push_button_reward` of the state reached."""
    return push_button_reward(next_observation, shaping="sigmoid")


def sigmoid_move_block_transition_reward(observation, action, next_observation):
    """The authors' sigmoid-shaped :func:`move_block_reward` of the state reached."""
    return move_block_reward(next_observation, shaping="sigmoid")
