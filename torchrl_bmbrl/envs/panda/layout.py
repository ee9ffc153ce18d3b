"""Layout of the Panda tabletop observation: named slices into the 47-dim state vector.

The robot part follows RLBench's low-dimensional state, in RLBench's order; the task objects
follow. Positions are in metres in the world frame (table centred at the origin, its top at
z = 0.625, the robot base at x = -0.6), velocities in rad/s and m/s, torques in N·m, forces in N.

======================  =======  =========================================================
name                    slice    meaning
======================  =======  =========================================================
``gripper_open``        0        1.0 when the fingers are more than half open, else 0.0
``joint_velocities``    1:8      arm joint velocities (rad/s)
``joint_positions``     8:15     arm joint angles (rad)
``joint_torques``       15:22    torques the arm motors applied in the last substep (N·m)
``tip_position``        22:25    tool tip (``panda_grasptarget``) position
``tip_quaternion``      25:29    tool tip orientation, PyBullet order (x, y, z, w)
``finger_positions``    29:31    the two finger joint positions (0 closed … 0.04 open)
``finger_forces``       31:37    contact force on each finger, world frame (3 + 3)
``button_position``     37:40    centre of the top face of the button cap (moves when pressed)
``button_depth``        40       how far the cap is pressed in (0 at rest, m)
``block_position``      41:44    centre of the red block
``target_position``     44:47    centre of the target region, on the table top
======================  =======  =========================================================

Example:
    >>> import numpy as np
    >>> from torchrl_bmbrl.envs.panda.layout import OBS_DIM, PANDA_LAYOUT
    >>> obs = np.zeros(OBS_DIM, dtype=np.float32)
    >>> obs[PANDA_LAYOUT["block_position"]].shape
    (3,)
"""

from __future__ import annotations

import types

ROBOT_DIM = 37
"""Size of the RLBench-style robot part of the state."""

OBS_DIM = 47
"""Size of the full state: robot part plus task objects."""

PANDA_LAYOUT: types.MappingProxyType = types.MappingProxyType(
    {
        "gripper_open": slice(0, 1),
        "joint_velocities": slice(1, 8),
        "joint_positions": slice(8, 15),
        "joint_torques": slice(15, 22),
        "tip_position": slice(22, 25),
        "tip_quaternion": slice(25, 29),
        "finger_positions": slice(29, 31),
        "finger_forces": slice(31, 37),
        "button_position": slice(37, 40),
        "button_depth": slice(40, 41),
        "block_position": slice(41, 44),
        "target_position": slice(44, 47),
    }
)
"""Read-only mapping from part name to its ``slice`` of the last (feature) dimension.

The slices tile ``range(OBS_DIM)`` in order without overlap; every slice, even a
one-element one, keeps the feature dimension, so ``obs[..., PANDA_LAYOUT[name]]`` works on
batched arrays and tensors alike.
"""
