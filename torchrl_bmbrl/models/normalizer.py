"""Standardisation of model inputs ``(s, a)`` and targets ``Δs``, part of the model's state."""

from __future__ import annotations

import torch
from torch import nn


class _RunningMoments(nn.Module):
    """Mean and variance of a feature vector, merged batch by batch (Chan et al.'s update).

    The statistics are buffers, so they travel with ``state_dict()`` and ``.to(device)``.
    """

    def __init__(self, size: int, *, min_std: float, device=None, dtype=None):
        super().__init__()
        factory = {"device": device, "dtype": dtype}
        self.min_std = min_std
        self.register_buffer("count", torch.zeros((), **factory))
        self.register_buffer("mean", torch.zeros(size, **factory))
        self.register_buffer("m2", torch.zeros(size, **factory))
        self._std_cache: tuple | None = None

    def reset(self) -> None:
        self.count.zero_()
        self.mean.zero_()
        self.m2.zero_()

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        x = x.reshape(-1, self.mean.shape[-1]).to(self.mean)
        n = x.shape[0]
        if n == 0:
            return
        batch_mean = x.mean(0)
        batch_m2 = ((x - batch_mean) ** 2).sum(0)
        total = self.count + n
        delta = batch_mean - self.mean
        self.mean += delta * (n / total)
        self.m2 += batch_m2 + delta**2 * (self.count * n / total)
        self.count.copy_(total)

    @property
    def std(self) -> torch.Tensor:
        if torch.compiler.is_compiling():
            return self._std()
        # Kept until the statistics change (an imagined step normalises three times).
        key = (self.m2.data_ptr(), self.m2._version, self.count.data_ptr(), self.count._version)
        if self._std_cache is None or self._std_cache[0] != key:
            self._std_cache = (key, self._std())
        return self._std_cache[1]

    def _std(self) -> torch.Tensor:
        # Tensor ops only, no branch on the count: no host sync per prediction, and the
        # imagined step stays capturable (torch.compile without a graph break, CUDA graphs).
        std = (self.m2 / (self.count - 1).clamp_min(1)).sqrt()
        # A constant feature (e.g. a joint that never moved) would otherwise divide by ~0;
        # fewer than two samples have no spread at all.
        return torch.where((std < self.min_std) | (self.count < 2), torch.ones_like(std), std)


class Normalizer(nn.Module):
    """Input ``(s, a)`` and target ``Δs`` standardisation for a world model.

    Statistics are accumulated with a numerically stable running update, so a model can
    be refitted on a growing buffer with :meth:`fit` (recompute from all data) or
    :meth:`update` (merge a new batch).

    Args:
        input_dim: size of ``concat(s, a)``.
        target_dim: size of ``Δs``.

    Keyword Args:
        min_std: features whose std falls below this are left unscaled (std = 1).
        device, dtype: where the statistics live.

    Example:
        >>> norm = Normalizer(3, 2)
        >>> x, t = torch.randn(100, 3) * 5 + 1, torch.randn(100, 2)
        >>> norm.fit(x, t)
        >>> torch.allclose(norm.normalize_input(x).mean(0), torch.zeros(3), atol=1e-5)
        True
    """

    def __init__(self, input_dim: int, target_dim: int, *, min_std: float = 1e-6, device=None, dtype=None):
        super().__init__()
        self.inputs = _RunningMoments(input_dim, min_std=min_std, device=device, dtype=dtype)
        self.targets = _RunningMoments(target_dim, min_std=min_std, device=device, dtype=dtype)

    @property
    def fitted(self) -> bool:
        """Whether any inputs have been seen (before that, every transform is the identity)."""
        return bool(self.inputs.count > 0)

    def fit(self, inputs: torch.Tensor, targets: torch.Tensor) -> None:
        """Recomputes the statistics from ``inputs`` and ``targets`` alone."""
        self.inputs.reset()
        self.targets.reset()
        self.update(inputs, targets)

    def update(self, inputs: torch.Tensor, targets: torch.Tensor) -> None:
        """Merges a batch of inputs and targets into the running statistics."""
        self.inputs.update(inputs)
        self.targets.update(targets)

    def normalize_input(self, x: torch.Tensor) -> torch.Tensor:
        """The standardised network input ``(x − mean) / std`` of raw ``concat(s, a)``."""
        return (x - self.inputs.mean) / self.inputs.std

    def normalize_target(self, t: torch.Tensor) -> torch.Tensor:
        """The standardised target of a raw state change ``Δs``."""
        return (t - self.targets.mean) / self.targets.std

    def denormalize_target(self, t: torch.Tensor) -> torch.Tensor:
        """The raw ``Δs`` of a standardised target (the inverse of :meth:`normalize_target`)."""
        return t * self.targets.std + self.targets.mean

    @property
    def target_scale(self) -> torch.Tensor:
        """Per-feature std of ``Δs``: raw variance = normalised variance · scale²."""
        return self.targets.std
