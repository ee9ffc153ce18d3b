"""Simulator faults on demand: a transform that makes chosen real steps return non-finite values.

A simulator that blows up (MuJoCo's ``Nan, Inf or huge value in QACC`` instability) returns a
NaN or infinite observation or reward. :class:`InjectNonFinite` does the same at the steps it is
told, so that a test or a study can check what a run does about it (the exploration refuses
the step, ends the episode and goes on from a reset: ``docs/reliability.md``) without waiting
for a real instability.

Example:
    >>> from torchrl_bmbrl.envs.real import make_env
    >>> env = make_env("Pendulum-v1", seed=0).append_transform(InjectNonFinite([2]))
    >>> env.rollout(4, break_when_any_done=False)["next", "observation"].isnan().any(-1).tolist()
    [False, False, True, False]
"""

from __future__ import annotations

from typing import Iterable, Sequence

import torch
from tensordict import TensorDictBase
from torchrl.envs import Transform

__all__ = ["InjectNonFinite"]


class InjectNonFinite(Transform):
    """Sets the chosen entries of chosen steps to a non-finite value: a simulator fault on demand.

    The transform counts the steps of the env it is appended to, over every episode, from 0 at
    its construction (a reset does not restart the count: a run that resets after a fault meets
    the next fault where the schedule says). At each step index in ``at_steps`` it sets every
    element of ``keys`` in the step's output to ``value``. Append it last (after
    :func:`~torchrl_bmbrl.envs.real.make_env`'s own transforms), so that nothing downstream
    sees the clean value.

    Args:
        at_steps: the 0-based step indices that return the fault.

    Keyword Args:
        keys: the entries of the step's output to spoil (``"observation"``, ``"reward"``).
        value: what they become (NaN; ``float("inf")`` for an overflow).

    Attributes:
        steps: the steps taken so far.
        injected: the step indices at which a fault was returned.

    Raises:
        ValueError: for a negative step index, no keys, or a finite ``value``.

    Example:
        >>> from torchrl_bmbrl.envs.real import make_env
        >>> env = make_env("Pendulum-v1", seed=0)
        >>> _ = env.append_transform(InjectNonFinite([1], keys=("reward",), value=float("inf")))
        >>> env.rollout(3)["next", "reward"].isinf().squeeze(-1).tolist()
        [False, True, False]
    """

    def __init__(self, at_steps: Iterable[int], *, keys: Sequence = ("observation",), value: float = float("nan")):
        at_steps = sorted({int(s) for s in at_steps})
        if at_steps and at_steps[0] < 0:
            raise ValueError(f"InjectNonFinite(at_steps={at_steps}): expected step indices >= 0.")
        if not keys:
            raise ValueError("InjectNonFinite(keys=()): expected at least one entry to spoil, e.g. ('observation',).")
        if torch.isfinite(torch.tensor(float(value))):
            raise ValueError(f"InjectNonFinite(value={value!r}): expected a non-finite value (nan, inf or -inf).")
        # No in_keys: TorchRL would otherwise route the entries through _apply_transform on
        # resets too, and a reset is not a step of the schedule.
        super().__init__(in_keys=[], out_keys=[])
        self.at_steps, self.keys, self.value = frozenset(at_steps), tuple(keys), float(value)
        self.steps = 0
        self.injected: list[int] = []

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        step, self.steps = self.steps, self.steps + 1
        if step in self.at_steps:
            for key in self.keys:
                entry = next_tensordict.get(key)
                next_tensordict.set(key, torch.full_like(entry, self.value))
            self.injected.append(step)
        return next_tensordict

    def __repr__(self) -> str:
        return f"{type(self).__name__}(at_steps={sorted(self.at_steps)}, keys={list(self.keys)}, value={self.value})"
