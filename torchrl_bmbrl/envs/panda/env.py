"""A Franka Panda on a table with a push button and a block to slide onto a target (PyBullet).

One scene serves both tasks (PushButton and MoveBlockToTarget), so one exploration buffer can
be scored for either: the environment returns the reward of the task it was built for and the
other task's reward in ``info``. Both rewards are functions of the state alone
(:mod:`torchrl_bmbrl.envs.panda.rewards`).

Scene (world frame, metres): PyBullet's ``table/table.urdf`` centred at the origin, its top at
z = 0.625; the Panda (``franka_panda/panda.urdf``, fixed base) on the table at (-0.6, 0); a
push button built from primitives (a static housing and a cap on a prismatic joint, 8 mm of
travel down to the housing, held up by a preloaded spring); a 4 cm red block; a green target
disc (visual only). At every reset the block and the button are placed uniformly at random within
``block_xy_range`` and ``button_xy_range`` using the environment's ``np_random``.

Action (``Box(-1, 1, (8,), float32)``): seven arm joint velocities scaled by
:data:`ARM_MAX_VELOCITY` (1 rad/s) and one finger velocity scaled by
:data:`FINGER_MAX_VELOCITY` (0.2 m/s) applied to both fingers, held for one control step of
0.05 s (12 substeps at 240 Hz). Actions outside ``[-1, 1]``, of the wrong shape or not finite
raise ``ValueError``; nothing is clipped silently. The one documented clip: a joint velocity
that would carry a joint past its URDF limit within the control step is reduced so that the
joint stops at the limit (the fingers, whose limits PyBullet enforces, are not clipped).

Observation: 47 float32 values, see :mod:`torchrl_bmbrl.envs.panda.layout`. Episodes never
terminate; the registered gymnasium id truncates them after 100 steps.

Example:
    >>> import gymnasium as gym
    >>> import torchrl_bmbrl.envs.panda  # registers the gymnasium id
    >>> env = gym.make("torchrl_bmbrl/PandaTabletop-v0", task="move_block")
    >>> obs, info = env.reset(seed=0)
    >>> obs.shape, sorted(info)[:2]
    ((47,), ['reward_move_block', 'reward_push_button'])
    >>> env.close()
"""

from __future__ import annotations

import logging
from typing import Any

import gymnasium as gym
import numpy as np
import pybullet as p
import pybullet_data

from torchrl_bmbrl.envs.panda.layout import OBS_DIM, PANDA_LAYOUT
from torchrl_bmbrl.envs.panda.rewards import (
    SHAPINGS,
    move_block_reward,
    move_block_success,
    push_button_reward,
    push_button_success,
)

logger = logging.getLogger(__name__)

TASKS = ("push_button", "move_block")

TABLE_HEIGHT = 0.625
"""z of the table top (m)."""

ROBOT_BASE_POSITION = (-0.6, 0.0, TABLE_HEIGHT)
HOME_JOINT_POSITIONS = (0.0, -0.3, 0.0, -2.3, 0.0, 2.0, -0.785)
"""Start configuration: the tip 36 cm above the table, pointing down, the hand across the
robot's x axis so that its wide side faces neither the block nor the button."""

ARM_JOINTS = (0, 1, 2, 3, 4, 5, 6)
FINGER_JOINTS = (9, 10)
TIP_LINK = 11
"""``panda_grasptarget``: the point between the fingers, about 8 mm above their ends."""

ARM_MAX_VELOCITY = 1.0
"""rad/s for an arm action of 1 (the URDF allows 2.175–2.61 rad/s)."""

FINGER_MAX_VELOCITY = 0.2
"""m/s for a gripper action of 1 (the URDF limit)."""

FINGER_OPEN = 0.04
SIMULATION_FREQUENCY = 240.0
SUBSTEPS = 12
CONTROL_DT = SUBSTEPS / SIMULATION_FREQUENCY  # 0.05 s

BLOCK_SIZE = 0.04
BLOCK_MASS = 0.1
TARGET_RADIUS = 0.03
BUTTON_HOUSING_RADIUS = 0.035
BUTTON_HOUSING_HEIGHT = 0.02
BUTTON_CAP_RADIUS = 0.02
BUTTON_CAP_HEIGHT = 0.015
BUTTON_CAP_MASS = 0.05
BUTTON_TRAVEL = 0.008
"""The cap's prismatic joint runs from -8 mm (fully pressed, on the housing) to 0 (rest)."""
BUTTON_SPRING_PRELOAD = 2.0
"""N pushing the cap up at rest: a press needs more than this."""
BUTTON_SPRING_STIFFNESS = 300.0
"""N/m: 2.9 N at the 3 mm success depth, 4.4 N fully pressed."""
BUTTON_SPRING_DAMPING = 1.0
"""N·s/m; well below the 2·m/dt = 24 N·s/m where the explicit damper would go unstable."""

DEFAULT_BLOCK_XY_RANGE = ((-0.20, -0.06), (0.00, 0.06))
DEFAULT_BUTTON_XY_RANGE = ((-0.20, 0.18), (0.00, 0.26))
DEFAULT_TARGET_XY = (-0.10, -0.22)


def _check_range(name: str, value) -> tuple[np.ndarray, np.ndarray]:
    try:
        low, high = (np.asarray(v, dtype=np.float64) for v in value)
    except (TypeError, ValueError):
        raise ValueError(
            f"{name}={value!r}, expected ((x_low, y_low), (x_high, y_high))."
        ) from None
    if low.shape != (2,) or high.shape != (2,) or not np.all(low <= high):
        raise ValueError(
            f"{name}={value!r}, expected ((x_low, y_low), (x_high, y_high)) with low <= high."
        )
    if np.any(np.abs(np.concatenate([low, high])) > 0.5):
        raise ValueError(f"{name}={value!r} leaves the table, expected |x|, |y| <= 0.5.")
    return low, high


class PandaTabletopEnv(gym.Env):
    """Franka Panda tabletop scene with a push button, a block and a target (PyBullet).

    Args:
        task: whose reward ``step`` returns: ``"push_button"`` (default) or ``"move_block"``.
            The other task's reward is in ``info`` either way.
        shaping: reward shaping, ``"linear"`` (default) or ``"sigmoid"`` (the authors').
        render_mode: ``None`` or ``"rgb_array"`` (``render()`` returns an ``(H, W, 3)`` uint8
            image from PyBullet's CPU renderer).
        render_size: ``(width, height)`` of rendered images.
        block_xy_range: ``((x_low, y_low), (x_high, y_high))`` of the block's start.
        button_xy_range: the same for the button.
        target_xy: the target's centre on the table.

    The simulation runs in a private headless (``DIRECT``) PyBullet client, so any number of
    instances coexist in one process. Identical seeds and actions give bit-identical
    trajectories, across instances and within one (a reset leaves no contact of the previous
    episode behind).

    ``info`` after ``reset`` and ``step``: ``reward_push_button``, ``reward_move_block``
    (floats), ``success_push_button``, ``success_move_block``, ``touched_button``,
    ``touched_block`` (bools; touched: a robot link was in contact with the object in any
    substep of the step).

    Example:
        >>> env = PandaTabletopEnv(task="push_button")
        >>> obs, _ = env.reset(seed=1)
        >>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        >>> 0.0 <= reward <= 100.0, terminated
        (True, False)
        >>> env.close()
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": round(1.0 / CONTROL_DT)}

    def __init__(
        self,
        *,
        task: str = "push_button",
        shaping: str = "linear",
        render_mode: str | None = None,
        render_size: tuple[int, int] = (320, 240),
        block_xy_range=DEFAULT_BLOCK_XY_RANGE,
        button_xy_range=DEFAULT_BUTTON_XY_RANGE,
        target_xy=DEFAULT_TARGET_XY,
    ):
        if task not in TASKS:
            raise ValueError(f"task={task!r}, expected one of {TASKS}.")
        if shaping not in SHAPINGS:
            raise ValueError(f"shaping={shaping!r}, expected one of {SHAPINGS}.")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode={render_mode!r}, expected None or 'rgb_array'.")
        if len(render_size) != 2 or min(render_size) < 1:
            raise ValueError(f"render_size={render_size!r}, expected (width, height) >= 1.")
        self._block_low, self._block_high = _check_range("block_xy_range", block_xy_range)
        self._button_low, self._button_high = _check_range("button_xy_range", button_xy_range)
        target_xy = np.asarray(target_xy, dtype=np.float64)
        if target_xy.shape != (2,) or np.any(np.abs(target_xy) > 0.5):
            raise ValueError(
                f"target_xy={target_xy.tolist()!r}, expected (x, y) on the table, |x|, |y| <= 0.5."
            )
        self.task = task
        self.shaping = shaping
        self.render_mode = render_mode
        self.render_size = (int(render_size[0]), int(render_size[1]))

        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(8,), dtype=np.float32)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(OBS_DIM,), dtype=np.float32)

        self._client = p.connect(p.DIRECT)
        self._target_position = np.array([*target_xy, TABLE_HEIGHT], dtype=np.float64)
        self._build_scene()
        self._obs: np.ndarray | None = None

    # ------------------------------------------------------------------ scene
    def _build_scene(self) -> None:
        c = self._client
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=c)
        p.setGravity(0.0, 0.0, -9.81, physicsClientId=c)
        p.setTimeStep(1.0 / SIMULATION_FREQUENCY, physicsClientId=c)
        p.loadURDF("plane.urdf", physicsClientId=c)
        self._table = p.loadURDF("table/table.urdf", useFixedBase=True, physicsClientId=c)
        self._robot = p.loadURDF(
            "franka_panda/panda.urdf", ROBOT_BASE_POSITION, useFixedBase=True, physicsClientId=c
        )
        info = [p.getJointInfo(self._robot, j, physicsClientId=c) for j in ARM_JOINTS]
        self._joint_low = np.array([i[8] for i in info])
        self._joint_high = np.array([i[9] for i in info])
        self._arm_forces = [i[10] for i in info]
        self._finger_forces = [
            p.getJointInfo(self._robot, j, physicsClientId=c)[10] for j in FINGER_JOINTS
        ]
        for j, q in zip(ARM_JOINTS, HOME_JOINT_POSITIONS):
            p.resetJointState(self._robot, j, q, physicsClientId=c)
        for j in FINGER_JOINTS:
            p.resetJointState(self._robot, j, FINGER_OPEN, physicsClientId=c)

        # The button: a static housing, and the cap on a prismatic joint along +z of a massless
        # base that has no shape of its own. The housing is a body of its own because PyBullet
        # does not collide a body with itself: a fully pressed cap lands on it, a hard stop
        # that holds whatever the arm's force (the joint limit gives way above ~100 N).
        housing = p.createCollisionShape(
            p.GEOM_CYLINDER, radius=BUTTON_HOUSING_RADIUS, height=BUTTON_HOUSING_HEIGHT,
            physicsClientId=c,
        )
        housing_vis = p.createVisualShape(
            p.GEOM_CYLINDER, radius=BUTTON_HOUSING_RADIUS, length=BUTTON_HOUSING_HEIGHT,
            rgbaColor=[0.3, 0.3, 0.3, 1.0], physicsClientId=c,
        )
        cap = p.createCollisionShape(
            p.GEOM_CYLINDER, radius=BUTTON_CAP_RADIUS, height=BUTTON_CAP_HEIGHT, physicsClientId=c
        )
        cap_vis = p.createVisualShape(
            p.GEOM_CYLINDER, radius=BUTTON_CAP_RADIUS, length=BUTTON_CAP_HEIGHT,
            rgbaColor=[0.9, 0.6, 0.1, 1.0], physicsClientId=c,
        )
        housing_position, cap_position = self._button_positions(self._button_low)
        self._housing = p.createMultiBody(
            baseMass=0.0,
            baseCollisionShapeIndex=housing,
            baseVisualShapeIndex=housing_vis,
            basePosition=housing_position,
            physicsClientId=c,
        )
        self._button = p.createMultiBody(
            baseMass=0.0,
            baseCollisionShapeIndex=-1,
            baseVisualShapeIndex=-1,
            basePosition=cap_position,
            linkMasses=[BUTTON_CAP_MASS],
            linkCollisionShapeIndices=[cap],
            linkVisualShapeIndices=[cap_vis],
            linkPositions=[[0.0, 0.0, 0.0]],
            linkOrientations=[[0.0, 0.0, 0.0, 1.0]],
            linkInertialFramePositions=[[0.0, 0.0, 0.0]],
            linkInertialFrameOrientations=[[0.0, 0.0, 0.0, 1.0]],
            linkParentIndices=[0],
            linkJointTypes=[p.JOINT_PRISMATIC],
            linkJointAxis=[[0.0, 0.0, 1.0]],
            physicsClientId=c,
        )
        p.changeDynamics(
            self._button, 0, jointLowerLimit=-BUTTON_TRAVEL, jointUpperLimit=0.0, physicsClientId=c
        )
        # Free the cap from PyBullet's default velocity motor: the spring force is applied as a
        # joint force at every substep instead.
        p.setJointMotorControl2(self._button, 0, p.VELOCITY_CONTROL, force=0.0, physicsClientId=c)

        half = 0.5 * BLOCK_SIZE
        self._block_shapes = (
            p.createCollisionShape(p.GEOM_BOX, halfExtents=[half] * 3, physicsClientId=c),
            p.createVisualShape(
                p.GEOM_BOX, halfExtents=[half] * 3, rgbaColor=[0.85, 0.1, 0.1, 1.0],
                physicsClientId=c,
            ),
        )
        self._block = None
        self._spawn_block(self._block_low)
        target_vis = p.createVisualShape(
            p.GEOM_CYLINDER, radius=TARGET_RADIUS, length=0.001,
            rgbaColor=[0.1, 0.8, 0.2, 1.0], physicsClientId=c,
        )
        p.createMultiBody(
            baseMass=0.0,
            baseCollisionShapeIndex=-1,
            baseVisualShapeIndex=target_vis,
            basePosition=self._target_position + [0.0, 0.0, 0.0005],
            physicsClientId=c,
        )
        p.setPhysicsEngineParameter(deterministicOverlappingPairs=1, physicsClientId=c)

    def _spawn_block(self, xy) -> None:
        # A new body rather than a teleported one: the block's contact caches (warm-started
        # impulses) go with it, so a reset does not depend on the previous episode.
        c = self._client
        if self._block is not None:
            p.removeBody(self._block, physicsClientId=c)
        collision, visual = self._block_shapes
        self._block = p.createMultiBody(
            baseMass=BLOCK_MASS,
            baseCollisionShapeIndex=collision,
            baseVisualShapeIndex=visual,
            basePosition=self._block_position(xy),
            physicsClientId=c,
        )
        p.changeDynamics(self._block, -1, lateralFriction=0.5, physicsClientId=c)

    @staticmethod
    def _button_positions(xy) -> tuple[list[float], list[float]]:
        """Centres of the housing and of the cap at rest, the cap BUTTON_TRAVEL above it."""
        x, y = float(xy[0]), float(xy[1])
        housing_top = TABLE_HEIGHT + BUTTON_HOUSING_HEIGHT
        return (
            [x, y, housing_top - 0.5 * BUTTON_HOUSING_HEIGHT],
            [x, y, housing_top + BUTTON_TRAVEL + 0.5 * BUTTON_CAP_HEIGHT],
        )

    @staticmethod
    def _block_position(xy) -> list[float]:
        return [float(xy[0]), float(xy[1]), TABLE_HEIGHT + 0.5 * BLOCK_SIZE]

    # --------------------------------------------------------------- gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Restores the start configuration and places the block and button at random.

        Args:
            seed: seeds ``np_random`` (gymnasium semantics).
            options: ``{"block_xy": (x, y), "button_xy": (x, y)}`` to place either object
                explicitly instead of at random (each optional).
        """
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - {"block_xy", "button_xy"}
        if unknown:
            raise ValueError(
                f"Unknown reset options {sorted(unknown)}, expected 'block_xy' and/or 'button_xy'."
            )
        # Draw both positions whatever the options, so that options do not shift the stream.
        block_xy = self.np_random.uniform(self._block_low, self._block_high)
        button_xy = self.np_random.uniform(self._button_low, self._button_high)
        for key, value in (("block_xy", block_xy), ("button_xy", button_xy)):
            if key in options:
                value[:] = np.asarray(options[key], dtype=np.float64).reshape(2)
        c = self._client
        for j, q in zip(ARM_JOINTS, HOME_JOINT_POSITIONS):
            p.resetJointState(self._robot, j, q, 0.0, physicsClientId=c)
        for j in FINGER_JOINTS:
            p.resetJointState(self._robot, j, FINGER_OPEN, 0.0, physicsClientId=c)
        housing_position, cap_position = self._button_positions(button_xy)
        for body, position in ((self._housing, housing_position), (self._button, cap_position)):
            p.resetBasePositionAndOrientation(
                body, position, [0.0, 0.0, 0.0, 1.0], physicsClientId=c
            )
        p.resetJointState(self._button, 0, 0.0, 0.0, physicsClientId=c)
        self._spawn_block(block_xy)
        # Nothing has acted yet: no motor torques, no contact forces (PyBullet would report the
        # last episode's).
        self._obs = self._observe(at_reset=True)
        return self._obs.copy(), self._info(self._obs, False, False)

    def step(self, action):
        if self._obs is None:
            raise RuntimeError("Call reset() before step().")
        action = self._check_action(action)
        c = self._client
        q = self._obs[PANDA_LAYOUT["joint_positions"]].astype(np.float64)
        arm_velocity = np.clip(
            ARM_MAX_VELOCITY * action[:7],
            (self._joint_low - q) / CONTROL_DT,
            (self._joint_high - q) / CONTROL_DT,
        )
        p.setJointMotorControlArray(
            self._robot, ARM_JOINTS, p.VELOCITY_CONTROL,
            targetVelocities=arm_velocity.tolist(), forces=self._arm_forces, physicsClientId=c,
        )
        finger_velocity = FINGER_MAX_VELOCITY * float(action[7])
        p.setJointMotorControlArray(
            self._robot, FINGER_JOINTS, p.VELOCITY_CONTROL,
            targetVelocities=[finger_velocity, finger_velocity], forces=self._finger_forces,
            physicsClientId=c,
        )
        touched_button = touched_block = False
        for _ in range(SUBSTEPS):
            position, velocity = p.getJointState(self._button, 0, physicsClientId=c)[:2]
            spring = (
                BUTTON_SPRING_PRELOAD
                - BUTTON_SPRING_STIFFNESS * position
                - BUTTON_SPRING_DAMPING * velocity
            )
            p.setJointMotorControl2(
                self._button, 0, p.TORQUE_CONTROL, force=spring, physicsClientId=c
            )
            p.stepSimulation(physicsClientId=c)
            touched_button = touched_button or bool(
                p.getContactPoints(self._robot, self._button, physicsClientId=c)
                or p.getContactPoints(self._robot, self._housing, physicsClientId=c)
            )
            touched_block = touched_block or bool(
                p.getContactPoints(self._robot, self._block, physicsClientId=c)
            )
        self._obs = self._observe()
        info = self._info(self._obs, touched_button, touched_block)
        reward = info[f"reward_{self.task}"]
        return self._obs.copy(), reward, False, False, info

    def render(self):
        """An ``(H, W, 3)`` uint8 image of the scene, or ``None`` without ``render_mode``."""
        if self.render_mode is None:
            return None
        width, height = self.render_size
        view = p.computeViewMatrixFromYawPitchRoll(
            cameraTargetPosition=[-0.25, 0.0, TABLE_HEIGHT + 0.2], distance=1.5, yaw=50.0,
            pitch=-30.0, roll=0.0, upAxisIndex=2, physicsClientId=self._client,
        )
        projection = p.computeProjectionMatrixFOV(
            fov=50.0, aspect=width / height, nearVal=0.05, farVal=5.0, physicsClientId=self._client
        )
        _, _, rgba, _, _ = p.getCameraImage(
            width, height, view, projection, renderer=p.ER_TINY_RENDERER,
            physicsClientId=self._client,
        )
        return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[..., :3].copy()

    def close(self):
        if getattr(self, "_client", None) is not None:
            try:
                p.disconnect(physicsClientId=self._client)
            except p.error:  # already gone, e.g. the interpreter is shutting down
                pass
            self._client = None

    def __del__(self):
        self.close()

    # ------------------------------------------------------------- helpers
    def tip_jacobian(self) -> np.ndarray:
        """Jacobian ``(6, 7)`` of the tip (linear rows, then angular) w.r.t. the arm joints.

        Evaluated at the current configuration; used by the scripted controller.
        """
        if self._obs is None:
            raise RuntimeError("Call reset() before tip_jacobian().")
        joints = [*ARM_JOINTS, *FINGER_JOINTS]
        states = p.getJointStates(self._robot, joints, physicsClientId=self._client)
        positions = [s[0] for s in states]
        zeros = [0.0] * len(joints)
        linear, angular = p.calculateJacobian(
            self._robot, TIP_LINK, [0.0, 0.0, 0.0], positions, zeros, zeros,
            physicsClientId=self._client,
        )
        return np.concatenate([np.asarray(linear), np.asarray(angular)])[:, : len(ARM_JOINTS)]

    def _check_action(self, action) -> np.ndarray:
        array = np.asarray(action)
        if array.shape != (8,):
            raise ValueError(f"action has shape {array.shape}, expected (8,).")
        if not (np.issubdtype(array.dtype, np.integer) or np.issubdtype(array.dtype, np.floating)):
            raise ValueError(f"action has dtype {array.dtype}, expected real numbers.")
        array = array.astype(np.float64)
        if not np.all(np.isfinite(array)):
            raise ValueError(f"action {array.tolist()} is not finite, expected values in [-1, 1].")
        if np.any(np.abs(array) > 1.0):
            raise ValueError(f"action {array.tolist()} leaves [-1, 1]; it is not clipped.")
        return array

    def _observe(self, *, at_reset: bool = False) -> np.ndarray:
        c = self._client
        arm = p.getJointStates(self._robot, ARM_JOINTS, physicsClientId=c)
        fingers = p.getJointStates(self._robot, FINGER_JOINTS, physicsClientId=c)
        tip = p.getLinkState(
            self._robot, TIP_LINK, computeForwardKinematics=True, physicsClientId=c
        )
        finger_positions = [s[0] for s in fingers]
        forces = np.zeros((2, 3))
        # Each finger's link index equals its joint index.
        for i, link in enumerate(() if at_reset else FINGER_JOINTS):
            contacts = p.getContactPoints(bodyA=self._robot, linkIndexA=link, physicsClientId=c)
            for contact in contacts:
                # Normal force along the normal on B, which points from B to the finger, plus
                # the two friction forces.
                forces[i] += contact[9] * np.asarray(contact[7])
                forces[i] += contact[10] * np.asarray(contact[11])
                forces[i] += contact[12] * np.asarray(contact[13])
        cap_position = p.getLinkState(
            self._button, 0, computeForwardKinematics=True, physicsClientId=c
        )[4]
        depth = -p.getJointState(self._button, 0, physicsClientId=c)[0]
        block_position = p.getBasePositionAndOrientation(self._block, physicsClientId=c)[0]
        obs = np.concatenate(
            [
                [1.0 if np.mean(finger_positions) > 0.5 * FINGER_OPEN else 0.0],
                [s[1] for s in arm],
                [s[0] for s in arm],
                [0.0] * len(ARM_JOINTS) if at_reset else [s[3] for s in arm],
                tip[4],
                tip[5],
                finger_positions,
                forces.reshape(-1),
                [cap_position[0], cap_position[1], cap_position[2] + 0.5 * BUTTON_CAP_HEIGHT],
                [depth],
                block_position,
                self._target_position,
            ]
        )
        return obs.astype(np.float32)

    def _info(self, obs: np.ndarray, touched_button: bool, touched_block: bool) -> dict[str, Any]:
        return {
            "reward_push_button": float(push_button_reward(obs, shaping=self.shaping)),
            "reward_move_block": float(move_block_reward(obs, shaping=self.shaping)),
            "success_push_button": bool(push_button_success(obs)),
            "success_move_block": bool(move_block_success(obs)),
            "touched_button": touched_button,
            "touched_block": touched_block,
        }
