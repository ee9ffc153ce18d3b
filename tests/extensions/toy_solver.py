"""A toy task solver in one file: the solver, its config beside it, one registration.

Its policy is a constant action ``level`` (a field of its own) on every dimension, and it
counts the observations it acted on, so a test can see the evaluation used it.
"""

from __future__ import annotations

import dataclasses

import torch
from tensordict.nn import TensorDictModule

from torchrl_bmbrl.configs.registry import register_solver
from torchrl_bmbrl.configs.schema import SolverConfig
from torchrl_bmbrl.solvers.base import TaskSolver


class ConstantSolver(TaskSolver):
    uses_model = False
    acted = 0  # observations every policy of this solver acted on

    def __init__(self, *, level: float):
        self.level = level

    def solve(self, model, task, *, action_spec, seed, device="cpu", **unused):
        size = action_spec.shape[-1]

        def act(observation):
            type(self).acted += observation.reshape(-1, observation.shape[-1]).shape[0]
            return torch.full((*observation.shape[:-1], size), self.level, device=observation.device)

        return TensorDictModule(act, ["observation"], ["action"])


@dataclasses.dataclass
class ConstantSolverConfig(SolverConfig):
    kind: str = "constant"
    level: float = 0.5


def constant_solver(*, policy, level: float) -> ConstantSolver:
    return ConstantSolver(level=level)


register_solver("constant", ConstantSolverConfig, constant_solver)
