"""MC-dropout: a Gaussian MLP whose dropout stays active at prediction time."""

from __future__ import annotations

from typing import Sequence

import torch
from torch import nn

from torchrl_bmbrl.models.base import BayesianWorldModel, check_hidden_sizes, check_num_samples


class MCDropout(BayesianWorldModel):
    """Monte Carlo dropout over the state change ``Δs``.

    One dropout layer sits after hidden layer ``dropout_after``. A prediction draws
    ``num_samples`` masks in one batched pass: the layers before the dropout are evaluated
    once, their output is repeated along a sample dim and each copy gets its own mask.
    As in PyTorch, :meth:`eval` turns dropout off (every sample then equals the
    deterministic network); a freshly built or fitted model is in training mode, where it
    samples.

    Args:
        observation_dim: size of the state.
        action_dim: size of the action.

    Keyword Args:
        num_samples: ``N`` masks per prediction (default 32).
        dropout: drop probability ``p`` (default 0.25).
        dropout_after: 1-based index of the hidden layer followed by the dropout (default:
            the third, the authors' 0-based ``dropout_layer = 2`` of four, or the last of
            fewer layers).
        hidden_sizes: hidden widths (default 4 × 512).
        activation: hidden activation (default SiLU).
        min_logvar, max_logvar: soft bounds of the log-variance in normalised space.
        **kwargs: keys, device and dtype, see :class:`BayesianWorldModel`.

    Example:
        >>> model = MCDropout(3, 1, num_samples=8, hidden_sizes=(16, 16))
        >>> pred = model.predict(torch.randn(5, 3), torch.randn(5, 1))
        >>> pred.loc.shape, bool((pred.loc[:, 0] != pred.loc[:, 1]).any())
        (torch.Size([5, 8, 3]), True)
    """

    repr_options = ("num_samples", "dropout_after")

    def __init__(
        self,
        observation_dim: int,
        action_dim: int,
        *,
        num_samples: int = 32,
        dropout: float = 0.25,
        dropout_after: int | None = None,
        hidden_sizes: Sequence[int] = (512, 512, 512, 512),
        activation: str = "silu",
        min_logvar: float = -5.0,
        max_logvar: float = -1.0,
        **kwargs,
    ):
        check_num_samples(num_samples)
        hidden_sizes = check_hidden_sizes(hidden_sizes)
        if not 0.0 < dropout < 1.0:
            raise ValueError(f"dropout={dropout!r}: expected a probability in (0, 1).")
        if dropout_after is None:
            dropout_after = min(3, len(hidden_sizes))
        if not isinstance(dropout_after, int) or not 1 <= dropout_after <= len(hidden_sizes):
            raise ValueError(f"dropout_after={dropout_after!r}: expected a hidden layer index in [1, {len(hidden_sizes)}].")
        super().__init__(observation_dim, action_dim, num_samples=num_samples, **kwargs)
        self.net = self._gaussian_mlp(hidden_sizes, activation, min_logvar, max_logvar)
        self.dropout = nn.Dropout(dropout)
        self.dropout_after = dropout_after

    def reset_parameters(self, *, generator: torch.Generator | None = None) -> None:
        self.net.reset_parameters(generator=generator)

    def _forward(self, x: torch.Tensor, num_samples: int | None) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.net.hidden(x, stop=self.dropout_after)
        if num_samples is not None:
            h = h.unsqueeze(-2).expand(*h.shape[:-1], num_samples, h.shape[-1])
        h = self.net.hidden(self._drop(h), start=self.dropout_after)
        return self.net.head(h)

    def _drop(self, h: torch.Tensor) -> torch.Tensor:
        if self.sample_generator is None or not self.training:
            return self.dropout(h)
        # nn.Dropout's mask and scaling, drawn from the model's sample generator.
        keep = 1.0 - self.dropout.p
        mask = torch.empty(h.shape, device=self.sample_generator.device, dtype=h.dtype).bernoulli_(keep, generator=self.sample_generator)
        return h * mask.to(h.device) / keep

    def _sample_normalized(self, x):
        mean, logvar = self._forward(x, self.num_samples)
        return mean, logvar.exp()

    def training_output(self, x):
        return self._forward(x, None)
