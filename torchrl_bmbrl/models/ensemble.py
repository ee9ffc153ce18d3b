"""Deep ensemble: ``N`` independently initialised networks as one stacked parameter set."""

from __future__ import annotations

import warnings
from typing import Sequence

import torch

from torchrl_bmbrl.models.base import BayesianWorldModel, GaussianPrediction, check_num_samples, minibatches


class DeepEnsemble(BayesianWorldModel):
    """A deep ensemble of Gaussian MLPs predicting the state change ``Δs``.

    All members live in one set of stacked weights ``(N, in, out)`` per layer, so a forward
    pass is one batched matmul per layer, never a Python loop over members. Each member is
    trained on its own permutation of the data, drawn once per :meth:`fit` and kept across
    epochs (drawing fresh shared batches would make the members see the same data, the
    mbrl-lib pitfall noted in the reference).

    Args:
        observation_dim: size of the state.
        action_dim: size of the action.

    Keyword Args:
        num_members: ``N`` (default 32).
        hidden_sizes: hidden widths (default 4 × 512).
        activation: hidden activation (default SiLU).
        min_logvar, max_logvar: soft bounds of the log-variance in normalised space.
        num_samples: a deprecated spelling of ``num_members`` (the config key's), with a
            ``FutureWarning``.
        **kwargs: keys, device and dtype, see :class:`BayesianWorldModel`.

    Example:
        >>> from tensordict import TensorDict
        >>> model = DeepEnsemble(3, 1, num_members=4, hidden_sizes=(16, 16))
        >>> data = TensorDict({"observation": torch.randn(64, 3), "action": torch.randn(64, 1),
        ...                    ("next", "observation"): torch.randn(64, 3)}, [64])
        >>> losses = model.fit(data, epochs=2, batch_size=32)
        >>> model.predict(torch.randn(5, 3), torch.randn(5, 1)).loc.shape
        torch.Size([5, 4, 3])
    """

    repr_options = ("num_members",)

    def __init__(
        self,
        observation_dim: int,
        action_dim: int,
        *,
        num_members: int = 32,
        hidden_sizes: Sequence[int] = (512, 512, 512, 512),
        activation: str = "silu",
        min_logvar: float = -5.0,
        max_logvar: float = -1.0,
        num_samples: int | None = None,
        **kwargs,
    ):
        if num_samples is not None:
            # The config key of every model kind is `num_samples`; an ensemble's samples are its members.
            warnings.warn(f"DeepEnsemble(num_samples={num_samples!r}) is deprecated: pass num_members={num_samples!r}.",
                          FutureWarning, stacklevel=2)
            num_members = num_samples
        check_num_samples(num_members)
        super().__init__(observation_dim, action_dim, num_samples=num_members, **kwargs)
        self.net = self._gaussian_mlp(hidden_sizes, activation, min_logvar, max_logvar, num_members=num_members)

    @property
    def num_members(self) -> int:
        """``N``, the ensemble's members (its :attr:`num_samples`)."""
        return self.num_samples

    def reset_parameters(self, *, generator: torch.Generator | None = None) -> None:
        self.net.reset_parameters(generator=generator)

    def _sample_normalized(self, x):
        mean, logvar = self.net(x)  # [N, B, D]
        return mean.transpose(0, 1), logvar.exp().transpose(0, 1)

    def training_output(self, x):
        return self.net(x)

    def predict_members(self, observation: torch.Tensor, action: torch.Tensor) -> GaussianPrediction:
        """Member ``i``'s Gaussian for its own inputs ``[N, B, ·]`` (one batched matmul per
        layer, each member on its ``B`` rows: ``N`` times cheaper than :meth:`predict`)."""
        n = self.num_members
        if observation.shape[0] != n or action.shape[0] != n:
            raise ValueError(f"predict_members: leading dims {observation.shape[0]}, {action.shape[0]}; expected N={n}.")
        self._check_features(observation, self.observation_dim, "observation")
        self._check_features(action, self.action_dim, "action")
        obs = observation.to(self.device, self.dtype)
        x = self.normalizer.normalize_input(torch.cat([obs, action.to(self.device, self.dtype)], -1))
        mean, logvar = self.net(x)
        loc = obs + self.normalizer.denormalize_target(mean)
        var = logvar.exp() * self.normalizer.target_scale**2
        return GaussianPrediction(loc=loc, var=var, batch_size=loc.shape[:-1])

    @property
    def independent_members(self) -> int:
        return self.num_members

    @classmethod
    def holds_draws(cls, settings) -> bool:
        """Always: the members are the samples, and they persist."""
        return True

    def fit_epoch(self, trainer, x, t, context, *, batch_size, generator):
        """One epoch in which every member sees its own fresh permutation of the data."""
        n = x.shape[0]
        member_order = torch.stack([torch.randperm(n, generator=generator) for _ in range(self.num_members)]).to(x.device)
        num_batches = minibatches(n, batch_size)
        total = 0.0
        for b in range(num_batches):
            idx = member_order[:, b * batch_size : (b + 1) * batch_size]  # [N, batch]
            total += trainer.step(trainer.loss_module.normalized_loss(x[idx], t[idx]))
        return total / num_batches / self.num_members
