"""Gaussian observation noise as a TorchRL transform.

MAX and the authors explore HalfCheetah with noisy observations (std 0.02): the agent, its
world model and its replay buffer only ever see ``s + ε``, while the simulator keeps the true
state. :class:`ObservationNoise` does exactly that on the observations returned by ``reset``
and ``step``.

Example:
    >>> from torchrl.envs import GymEnv, TransformedEnv
    >>> from torchrl_bmbrl.envs.noise import ObservationNoise
    >>> env = TransformedEnv(GymEnv("Pendulum-v1"), ObservationNoise(0.02, seed=0))
    >>> env.reset()["observation"].shape
    torch.Size([3])
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.envs.transforms import Transform
from torchrl.envs.transforms.utils import _set_missing_tolerance

__all__ = ["ObservationNoise"]


class ObservationNoise(Transform):
    """Adds i.i.d. Gaussian noise ``N(0, std²)`` to observations after ``reset`` and ``step``.

    The noise is drawn from the transform's own generator, so a seeded transform produces the
    same noise sequence whatever else consumes torch's global random state. The underlying
    environment is untouched: only what the agent sees is perturbed. ``std=0`` is the
    identity. Specs are unchanged (noise is unbounded, so it only makes sense on continuous,
    unbounded observations such as MuJoCo states).

    Args:
        std: standard deviation of the noise, ``>= 0``.
        in_keys: observation entries to perturb (in place). Defaults to ``("observation",)``.
        generator: a :class:`torch.Generator` to draw from; it must live on the observations'
            device. Mutually exclusive with ``seed``.
        seed: seed of a private generator created on the observations' device at first use.
            Neither ``generator`` nor ``seed``: torch's global generator is used.

    Raises:
        ValueError: if ``std`` is negative or both ``generator`` and ``seed`` are given.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> noise = ObservationNoise(0.1, seed=0)
        >>> td = TensorDict({"observation": torch.zeros(3)}, [])
        >>> noise._call(td)["observation"].abs().sum() > 0
        tensor(True)
    """

    def __init__(
        self,
        std: float,
        *,
        in_keys: Sequence[NestedKey] = ("observation",),
        generator: torch.Generator | None = None,
        seed: int | None = None,
    ):
        std = float(std)
        if not std >= 0.0:
            raise ValueError(f"ObservationNoise: std={std}, expected a number >= 0.")
        if generator is not None and seed is not None:
            raise ValueError(
                "ObservationNoise: got both generator and seed; pass one of them (or neither)."
            )
        in_keys = list(in_keys)
        super().__init__(in_keys=in_keys, out_keys=in_keys)
        self.std = std
        self.seed = seed
        self._generator = generator

    def _get_generator(self, device: torch.device) -> torch.Generator | None:
        if self._generator is None and self.seed is not None:
            self._generator = torch.Generator(device=device)
            self._generator.manual_seed(self.seed)
        return self._generator

    def _apply_transform(self, observation: torch.Tensor) -> torch.Tensor:
        if self.std == 0.0:
            return observation
        noise = torch.randn(
            observation.shape,
            generator=self._get_generator(observation.device),
            device=observation.device,
            dtype=observation.dtype,
        )
        return observation + self.std * noise

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        # Reset observations are what the agent sees first: they are perturbed too.
        with _set_missing_tolerance(self, True):
            tensordict_reset = self._call(tensordict_reset)
        return tensordict_reset

    def __repr__(self) -> str:
        return f"{type(self).__name__}(std={self.std}, in_keys={self.in_keys}, seed={self.seed})"
