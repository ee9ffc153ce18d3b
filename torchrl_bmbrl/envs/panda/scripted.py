"""A scripted controller for the Panda tabletop tasks: waypoints, inverse kinematics, velocities.

It shows that both tasks are solvable with the action interface and gives recipes a reference
score. Each step it picks a tool-tip goal from the state (a small per-task state machine),
turns the Cartesian error into a tip twist (proportional, speed-limited, keeping the start
orientation), maps the twist to joint velocities by damped least squares on PyBullet's
Jacobian, ``dq = Jᵀ (J Jᵀ + λ² I)⁻¹ twist``, adds a null-space pull toward the start
configuration, and scales the result into the action box ``[-1, 1]`` (uniformly, so the
direction of motion is kept).

Example:
    >>> from torchrl_bmbrl.envs.panda import PandaTabletopEnv, ScriptedPandaController
    >>> env = PandaTabletopEnv(task="push_button")
    >>> controller = ScriptedPandaController(env, task="push_button")
    >>> obs, _ = env.reset(seed=0)
    >>> controller.reset(obs)
    >>> best = 0.0
    >>> for _ in range(100):
    ...     obs, reward, *_ = env.step(controller(obs))
    ...     best = max(best, reward)
    >>> best
    100.0
    >>> env.close()
"""

from __future__ import annotations

import numpy as np

from torchrl_bmbrl.envs.panda.env import ARM_MAX_VELOCITY, HOME_JOINT_POSITIONS, TASKS
from torchrl_bmbrl.envs.panda.layout import OBS_DIM, PANDA_LAYOUT
from torchrl_bmbrl.envs.panda.rewards import PRESS_DEPTH_SUCCESS

_TIP = PANDA_LAYOUT["tip_position"]
_QUAT = PANDA_LAYOUT["tip_quaternion"]
_Q = PANDA_LAYOUT["joint_positions"]
_BUTTON = PANDA_LAYOUT["button_position"]
_DEPTH = PANDA_LAYOUT["button_depth"].start
_BLOCK = PANDA_LAYOUT["block_position"]
_TARGET = PANDA_LAYOUT["target_position"]


def _quaternion_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a ⊗ b`` of xyzw quaternions."""
    x1, y1, z1, w1 = a
    x2, y2, z2, w2 = b
    return np.array(
        [
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        ]
    )


def _quaternion_error(desired: np.ndarray, current: np.ndarray) -> np.ndarray:
    """Small-angle rotation vector taking ``current`` to ``desired`` (xyzw quaternions)."""
    conjugate = np.array([-current[0], -current[1], -current[2], current[3]])
    error = _quaternion_multiply(desired, conjugate)
    return 2.0 * error[:3] if error[3] >= 0.0 else -2.0 * error[:3]  # the shorter way round


def _yaw_quaternion(angle: float) -> np.ndarray:
    return np.array([0.0, 0.0, np.sin(0.5 * angle), np.cos(0.5 * angle)])


class ScriptedPandaController:
    """Solves PushButton or MoveBlockToTarget from the state with inverse kinematics.

    Args:
        env: the :class:`~torchrl_bmbrl.envs.panda.PandaTabletopEnv` (or a gymnasium wrapper
            of it) being controlled; only its ``tip_jacobian()`` is used.
        task: ``"push_button"`` or ``"move_block"``.
        gain: proportional gain (1/s) from tip position error to tip velocity.
        max_speed: tip speed limit (m/s).
        damping: λ of the damped least-squares inverse (regularises near singularities).
        posture_gain: null-space pull (1/s) toward the start configuration.

    Call :meth:`reset` with the first state of every episode, then ``controller(obs)`` for each
    action. ``phase`` names the current stage of the script: ``"approach"``, ``"press"``,
    ``"hold"`` (button) or ``"approach"``, ``"descend"``, ``"push"``, ``"retreat"`` (block).
    """

    def __init__(
        self,
        env,
        *,
        task: str = "push_button",
        gain: float = 5.0,
        max_speed: float = 0.3,
        damping: float = 0.05,
        posture_gain: float = 0.5,
    ):
        if task not in TASKS:
            raise ValueError(f"task={task!r}, expected one of {TASKS}.")
        for name, value in (("gain", gain), ("max_speed", max_speed), ("damping", damping)):
            if not value > 0:
                raise ValueError(f"{name}={value!r}, expected > 0.")
        if posture_gain < 0:
            raise ValueError(f"posture_gain={posture_gain!r}, expected >= 0.")
        self.env = env.unwrapped
        self.task = task
        self.gain = gain
        self.max_speed = max_speed
        self.damping = damping
        self.posture_gain = posture_gain
        self.phase = "idle"
        self._orientation: np.ndarray | None = None
        self._direction: np.ndarray | None = None

    def reset(self, obs) -> None:
        """Starts a new episode from state ``obs``; the tip keeps the orientation it has now."""
        obs = self._check_obs(obs)
        self._orientation = obs[_QUAT].copy()
        self._direction = None
        self.phase = "approach"

    def __call__(self, obs) -> np.ndarray:
        """The action ``(8,)`` float32 in ``[-1, 1]`` for state ``obs``."""
        if self._orientation is None:
            raise RuntimeError("Call reset(obs) at the start of the episode.")
        obs = self._check_obs(obs)
        if self.task == "push_button":
            goal, orientation = self._push_button_goal(obs), self._orientation
        else:
            goal, orientation = self._move_block_goal(obs)
        # Closed fingers: a compact tip for pressing, a flat face for pushing.
        return self._track(obs, goal, orientation, gripper=-1.0)

    # ---------------------------------------------------------------- scripts
    def _push_button_goal(self, obs) -> np.ndarray:
        tip, button = obs[_TIP], obs[_BUTTON]
        above = button + np.array([0.0, 0.0, 0.06])
        if self.phase == "approach":
            if np.linalg.norm(tip - above) < 0.01:
                self.phase = "press"
            else:
                return above
        if self.phase == "press":
            if obs[_DEPTH] > PRESS_DEPTH_SUCCESS + 0.001:
                self.phase = "hold"
            # The goal stays below the moving cap top, so the tip keeps pressing.
            return button + np.array([0.0, 0.0, -0.02])
        return tip

    def _move_block_goal(self, obs) -> tuple[np.ndarray, np.ndarray]:
        tip, block, target = obs[_TIP], obs[_BLOCK], obs[_TARGET]
        away = block[:2] - target[:2]
        distance = float(np.linalg.norm(away))
        # Close to the target the direction would swing with every small block motion: it is
        # frozen there until the next approach.
        if self._direction is None or (self.phase != "push" or distance > 0.03):
            self._direction = away / max(distance, 1e-9)
        u = np.array([*self._direction, 0.0])
        # Side by side, the closed fingers make a flat face along the axis they open on, world x
        # at the start: turn the hand about z so that this face is square to the push (u along
        # +y needs no turn; the face is symmetric, so no turn exceeds a quarter).
        yaw = float(np.arctan2(u[1], u[0])) - 0.5 * np.pi
        yaw = (yaw + 0.5 * np.pi) % np.pi - 0.5 * np.pi
        orientation = _quaternion_multiply(_yaw_quaternion(yaw), self._orientation)
        behind = block + 0.08 * u
        if self.phase == "approach":
            goal = behind + np.array([0.0, 0.0, 0.10])
            if np.linalg.norm(tip - goal) < 0.015:
                self.phase = "descend"
            return goal, orientation
        if self.phase == "descend":
            if np.linalg.norm(tip - behind) < 0.01:
                self.phase = "push"
            return behind, orientation
        if self.phase == "push":
            offset = tip - block
            along = float(offset @ u)
            lateral = float(np.linalg.norm(offset[:2] - along * u[:2]))
            progress = float(away @ self._direction)  # signed: < 0 once past the target
            if lateral > 0.025 or along > 0.10:
                self.phase = "approach"  # lost the block: go round again
                return behind + np.array([0.0, 0.0, 0.10]), orientation
            if progress < 0.004:
                self.phase = "retreat"
            else:
                # The contact pose is 3 cm behind the block centre (half the block plus the
                # fingers); aim short of it by the remaining distance, so pushing slows down
                # and stops as the block reaches the target.
                return block + (0.03 - min(0.03, progress)) * u, orientation
        # Retreat above the block; if it stopped short of the target or beside it, go round for
        # another push once clear of it.
        goal = np.array([tip[0], tip[1], block[2] + 0.08])
        if distance > 0.01 and tip[2] > block[2] + 0.05:
            self.phase = "approach"
        return goal, orientation

    # ------------------------------------------------------------ kinematics
    def _track(self, obs, goal: np.ndarray, orientation: np.ndarray, *, gripper: float):
        error = goal - obs[_TIP]
        velocity = self.gain * error
        speed = float(np.linalg.norm(velocity))
        if speed > self.max_speed:
            velocity *= self.max_speed / speed
        angular = 2.0 * _quaternion_error(orientation, obs[_QUAT])
        twist = np.concatenate([velocity, angular])
        jacobian = self.env.tip_jacobian()
        jjt = jacobian @ jacobian.T + self.damping**2 * np.eye(6)
        pseudo_inverse = jacobian.T @ np.linalg.solve(jjt, np.eye(6))
        q = obs[_Q].astype(np.float64)
        posture = self.posture_gain * (np.asarray(HOME_JOINT_POSITIONS) - q)
        joint_velocity = pseudo_inverse @ twist + (np.eye(7) - pseudo_inverse @ jacobian) @ posture
        arm = joint_velocity / ARM_MAX_VELOCITY
        peak = float(np.max(np.abs(arm)))
        if peak > 1.0:
            arm /= peak
        return np.concatenate([arm, [gripper]]).astype(np.float32).clip(-1.0, 1.0)

    @staticmethod
    def _check_obs(obs) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float64)
        if obs.shape != (OBS_DIM,):
            raise ValueError(f"obs has shape {obs.shape}, expected ({OBS_DIM},).")
        return obs
