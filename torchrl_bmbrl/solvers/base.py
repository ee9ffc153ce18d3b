"""The task-solver interface: from a fitted world model to a policy for one task."""

from __future__ import annotations

import abc

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import TensorSpec

# action_bounds lives with the envs; solvers.action_bounds keeps naming it.
from torchrl_bmbrl.envs.real import action_bounds  # noqa: F401
from torchrl_bmbrl.envs.tasks import Task
from torchrl_bmbrl.models.base import BayesianWorldModel


class TaskSolver(abc.ABC):
    """Turns a fitted world model into a policy for one task.

    :meth:`solve` returns a TorchRL policy, a tensordict module that reads ``"observation"``
    and writes ``"action"``, which a real rollout (``env.rollout(n, policy)``) or
    :func:`~torchrl_bmbrl.pipelines.evaluation.run_real_episode` runs unchanged. The
    solvers: :class:`~torchrl_bmbrl.solvers.SACSolver` (a SAC agent trained inside the model,
    the authors' protocol), :class:`~torchrl_bmbrl.solvers.MPCSolver` (model-predictive
    control, planning at every real step) and :class:`~torchrl_bmbrl.solvers.OfflineSolver`
    (no model: offline RL on the task-relabelled real data).

    Example:
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl.data import Bounded
        >>> class ZeroAction(TaskSolver):  # a do-nothing baseline: the model and task are ignored
        ...     def solve(self, model, task, *, action_spec, seed, device="cpu", **unused):
        ...         size = action_spec.shape[-1]
        ...         return TensorDictModule(lambda obs: torch.zeros(*obs.shape[:-1], size), ["observation"], ["action"])
        >>> policy = ZeroAction().solve(None, None, start_state=torch.zeros(4), data=None,
        ...                             action_spec=Bounded(-1.0, 1.0, shape=(2,)), seed=0)
        >>> policy(TensorDict({"observation": torch.zeros(3, 4)}, [3]))["action"].shape
        torch.Size([3, 2])
    """

    #: Whether :meth:`solve` reads its ``model``: where not, the evaluation fits none and
    #: passes ``None``.
    uses_model: bool = True
    #: Whether one policy serves every real episode of a (step, task): the evaluation then
    #: passes every episode of it the ``seed`` of its first, so the solver can train once and a
    #: resumed evaluation gets the policy that an uninterrupted one did.
    shares_across_episodes: bool = False

    @abc.abstractmethod
    def solve(
        self,
        model: BayesianWorldModel,
        task: Task,
        *,
        start_state: torch.Tensor,
        data: TensorDictBase,
        action_spec: TensorSpec,
        seed: int,
        device: torch.device | str = "cpu",
    ) -> TensorDictModuleBase:
        """A policy for ``task`` in ``model``.

        Args:
            model: the fitted world model.
            task: its ``reward(s, a, s')`` is what the policy maximises.

        Keyword Args:
            start_state: ``[obs_dim]``, the real episode's reset state.
            data: the real transitions the model was fitted on (``observation``, ``action``,
                ``("next", "observation")``).
            action_spec: the real env's action spec (bounds).
            seed: the seed of every draw the solver makes (a named stream of
                :mod:`torchrl_bmbrl.seeding`).
            device: where the policy computes.
        """

