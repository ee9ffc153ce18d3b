"""Tasks: reward functions of ``(observation, action, next_observation)`` and a registry.

A task names the real environment it runs in and a reward that depends on the transition only,
so that the same function scores real steps (numpy, unbatched) and imagined rollouts (batched
torch tensors). Users add their own with :func:`register_task`.

Example:
    >>> import torch
    >>> from torchrl_bmbrl.envs.tasks import Task, register_task, get_task
    >>> def stay_still(obs, action, next_obs):
    ...     return -((next_obs - obs) ** 2).sum(-1)
    >>> _ = register_task(Task("toy-still", env_id="Pendulum-v1", reward_fn=stay_still))
    >>> get_task("toy-still").reward(torch.zeros(4, 3), torch.zeros(4, 1), torch.ones(4, 3))
    tensor([-3., -3., -3., -3.])
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Literal

import torch
from tensordict import TensorDictBase
from torchrl.envs import Transform

RewardFn = Callable[[Any, Any, Any], Any]


@dataclasses.dataclass(frozen=True)
class Task:
    """A task: a reward over transitions in a named environment.

    Args:
        name: registry key, e.g. ``"halfcheetah-running"``.
        env_id: id of the real environment the task runs in (a gymnasium id or a name
            registered with :func:`torchrl_bmbrl.envs.make_env`).
        reward_fn: ``reward_fn(observation, action, next_observation)`` returning the reward
            with the batch shape of its inputs (no trailing singleton). It must accept numpy
            arrays and torch tensors alike.
        episode_length: number of real steps of one evaluation episode.
        score: how an episode's rewards become its score: ``"sum"`` (HalfCheetah) or
            ``"max"``, the best reward of the episode (Panda).
        env_kwargs: keyword arguments for the environment constructor.

    Example:
        >>> import numpy as np
        >>> task = Task("reach-origin", env_id="Pendulum-v1", reward_fn=lambda s, a, s2: -(s2**2).sum(-1))
        >>> task.reward(torch.ones(2, 3), torch.zeros(2, 1), torch.ones(2, 3))  # a batch of imagined steps
        tensor([-3., -3.])
        >>> float(task.reward(np.ones(3), np.zeros(1), np.ones(3)))  # one real step
        -3.0
        >>> task.episode_length, task.score
        (100, 'sum')
    """

    name: str
    env_id: str
    reward_fn: RewardFn
    episode_length: int = 100
    score: Literal["sum", "max"] = "sum"
    env_kwargs: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        if self.score not in ("sum", "max"):
            raise ValueError(f"Task {self.name!r}: score={self.score!r}, expected 'sum' or 'max'.")
        if self.episode_length < 1:
            raise ValueError(
                f"Task {self.name!r}: episode_length={self.episode_length}, expected >= 1."
            )

    def reward(self, observation, action, next_observation):
        """Evaluates the reward of a (batch of) transition(s)."""
        return self.reward_fn(observation, action, next_observation)


@dataclasses.dataclass(frozen=True)
class ExplorationTask:
    """The exploration's task at a re-plan: the utility under the current model, at a real step.

    What an :class:`~torchrl_bmbrl.solvers.exploration.ExplorationSolver` solves as a
    :class:`~torchrl_bmbrl.solvers.TaskSolver` solves a :class:`Task`: its reward is the
    utility's (a module of the model's predictive, not a function of the transition), and its
    step names the draws of the solve (:mod:`torchrl_bmbrl.seeding`'s streams at that step).

    Args:
        utility: the utility module (:mod:`torchrl_bmbrl.utilities.modules`).
        step: the real step of the re-plan.

    Example:
        >>> from torchrl_bmbrl.utilities.modules import Disagreement
        >>> task = ExplorationTask(Disagreement(), step=256)
        >>> type(task.utility).__name__, task.step
        ('Disagreement', 256)
    """

    utility: Any
    step: int


_TASKS: dict[str, Task] = {}


def register_task(task: Task, *, overwrite: bool = False) -> Task:
    """Adds ``task`` to the registry and returns it.

    Raises:
        ValueError: if a task of that name exists and ``overwrite`` is False.

    Example:
        >>> task = register_task(Task("pendulum-balance", env_id="Pendulum-v1", reward_fn=lambda s, a, s2: s2[..., 0]))
        >>> get_task("pendulum-balance") is task
        True
        >>> register_task(task)
        Traceback (most recent call last):
            ...
        ValueError: A task named 'pendulum-balance' is already registered.
        >>> _ = register_task(task, overwrite=True)
    """
    if task.name in _TASKS and not overwrite:
        raise ValueError(f"A task named {task.name!r} is already registered.")
    _TASKS[task.name] = task
    return task


def get_task(name: str) -> Task:
    """Returns the registered task ``name``.

    Raises:
        ValueError: for an unknown name, listing the registered ones.

    Example:
        >>> task = get_task("halfcheetah_v5-running")
        >>> task.env_id, task.episode_length, task.score
        ('HalfCheetah-v5', 100, 'sum')
    """
    load_builtin_envs()
    try:
        return _TASKS[name]
    except KeyError:
        raise ValueError(f"Unknown task {name!r}; registered tasks: {sorted(_TASKS)}.") from None


def list_tasks() -> list[str]:
    """Names of all registered tasks, the built-in ones included.

    Example:
        >>> {"halfcheetah_v5-running", "halfcheetah_v5-flipping", "panda-push-button"} <= set(list_tasks())
        True
    """
    load_builtin_envs()
    return sorted(_TASKS)


def load_builtin_envs() -> None:
    """Imports the built-in environment modules (HalfCheetah, HalfCheetah v5, Panda), which
    register their tasks and their exploration probes
    (:func:`~torchrl_bmbrl.metrics.coverage.register_probe`) on import; one whose simulator is
    not installed is skipped.

    Example:
        >>> load_builtin_envs()
        >>> "halfcheetah-running" in list_tasks()
        True
    """
    # Imported here, not at the top: `import torchrl_bmbrl.envs.tasks` stays free of mujoco/pybullet.
    from torchrl_bmbrl.envs.real import BUILTIN_ENV_MODULES, import_builtin_env

    for module in BUILTIN_ENV_MODULES:
        import_builtin_env(module)


class TaskReward(Transform):
    """Writes a task's reward of each step, ``task.reward(s, a, s')``, as ``("next", "reward")``.

    On a real env, a policy then trains on the task (the model-free baseline) with whatever
    reward the env itself returned replaced. On an imagined env
    (:class:`~torchrl_bmbrl.envs.BayesianModelEnv`) it gives the reward that the env's
    ``reward_fn=task.reward`` would, of the sampled transition, so a model env built without a
    reward can be pointed at any task. The reward spec keeps its shape and dtype.

    Args:
        task: the :class:`Task` (its ``reward_fn`` must accept batched torch tensors), or the
            name of a registered one (:func:`get_task`).

    Raises:
        ValueError: for a name no task is registered under (the registered ones listed).
        TypeError: for anything that is neither a :class:`Task` nor a name.

    Example:
        >>> from torchrl.envs import GymEnv, TransformedEnv
        >>> task = Task("toy-still", env_id="Pendulum-v1",
        ...             reward_fn=lambda s, a, s2: -((s2 - s) ** 2).sum(-1))
        >>> env = TransformedEnv(GymEnv("Pendulum-v1"), TaskReward(task))
        >>> step = env.rand_step(env.reset())
        >>> torch.allclose(step["next", "reward"].squeeze(-1),
        ...                task.reward(step["observation"], step["action"], step["next", "observation"]))
        True
        >>> _ = register_task(task, overwrite=True)
        >>> TaskReward("toy-still").task is task
        True
    """

    def __init__(self, task: Task | str):
        # Checked here, not at the first step: a wrong value would otherwise surface as an
        # AttributeError deep inside a rollout, far from where it was passed.
        if isinstance(task, str):
            task = get_task(task)
        elif not isinstance(task, Task):
            raise TypeError(f"TaskReward(task={task!r}): expected a Task or the name of a registered task "
                            f"(registered: {list_tasks()}).")
        super().__init__(in_keys=[], out_keys=["reward"])
        self.task = task

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        reward = next_tensordict.get("reward")
        value = self.task.reward(tensordict.get("observation"), tensordict.get("action"), next_tensordict.get("observation"))
        next_tensordict.set("reward", torch.as_tensor(value, device=reward.device).to(reward.dtype).reshape(reward.shape))
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return tensordict_reset
