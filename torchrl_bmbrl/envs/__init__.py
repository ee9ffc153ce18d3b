"""Environments: the imagined MDP, real-env factory (with its non-finite action guard), tasks
and their reward transform (real or imagined envs), observation noise, simulator faults on
demand, clips of real episodes."""

from torchrl_bmbrl.envs.bayesian_model_env import BayesianModelEnv
from torchrl_bmbrl.envs.faults import InjectNonFinite
from torchrl_bmbrl.envs.noise import ObservationNoise
from torchrl_bmbrl.envs.real import FiniteActionGuard, action_bounds, list_envs, make_env, register_env
from torchrl_bmbrl.envs.recording import RenderingVideoRecorder
from torchrl_bmbrl.envs.tasks import ExplorationTask, Task, TaskReward, get_task, list_tasks, register_task

__all__ = [
    "BayesianModelEnv",
    "ExplorationTask",
    "FiniteActionGuard",
    "InjectNonFinite",
    "ObservationNoise",
    "RenderingVideoRecorder",
    "Task",
    "TaskReward",
    "action_bounds",
    "get_task",
    "list_envs",
    "list_tasks",
    "make_env",
    "register_env",
    "register_task",
]
