"""Solving a task with a SAC agent trained inside the model (the authors' protocol)."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import TensorSpec

from torchrl_bmbrl.configs.schema import PolicyConfig
from torchrl_bmbrl.envs.tasks import Task
from torchrl_bmbrl.models.base import BayesianWorldModel
from torchrl_bmbrl.seeding import drawing_from, generator_of
from torchrl_bmbrl.solvers.base import TaskSolver


class SACSolver(TaskSolver):
    """A fresh SAC task agent per real episode, trained in the model; its deterministic policy acts.

    The authors' schedule (:func:`~torchrl_bmbrl.pipelines.training.train_in_model`): the replay
    is pre-filled with the real transitions rewarded by the task, ``policy.reactive_updates``
    updates run on them, then imagined episodes from the episode's reset state
    (``policy.start_states="current"``) or from buffer states, rewarded by
    ``task.reward(s, a, s')``, minus ``penalty × u`` with ``penalty > 0``
    (:class:`~torchrl_bmbrl.utilities.UncertaintyPenalty`, MOPO's pessimism).

    Args:
        policy: the agent, imagined env and schedule (``evaluation.policy``).

    Keyword Args:
        penalty: ``λ`` of the uncertainty penalty on imagined rewards (0: none, the authors').
    """

    def __init__(self, policy: PolicyConfig, *, penalty: float = 0.0):
        if not penalty >= 0:
            raise ValueError(f"penalty={penalty!r}: expected a non-negative coefficient.")
        self.policy, self.penalty = policy, penalty
        self.last_stats: dict | None = None

    def solve(self, model: BayesianWorldModel, task: Task, *, start_state: torch.Tensor, data: TensorDictBase,
              action_spec: TensorSpec, seed: int, device: torch.device | str = "cpu") -> TensorDictModuleBase:
        from torchrl_bmbrl.pipelines.training import imagined_start_states, task_relabel, train_in_model

        device = torch.device(device)
        prefill = task_relabel(data, task.reward, device=device)
        # TorchRL's SAC draws from torch's default generator: here, from this solve's stream.
        with drawing_from(generator_of(seed, device=device)):
            agent, self.last_stats = train_in_model(
                model, imagined_start_states(self.policy, start_state, data), action_spec, self.policy, reward_fn=task.reward, prefill=prefill,
                device=device, seed=seed, progress=False, penalty=self.penalty,
            )
        return agent.policy(deterministic=True)
