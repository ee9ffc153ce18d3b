"""Building blocks of the world models: activations, a member-stacked linear layer, the MLP."""

from __future__ import annotations

import math
from typing import Callable, Sequence

import torch
from torch import nn

#: Activations by name, for the world models and the SAC networks alike.
ACTIVATIONS: dict[str, type[nn.Module]] = {
    "silu": nn.SiLU,
    "swish": nn.SiLU,
    "relu": nn.ReLU,
    "tanh": nn.Tanh,
    "elu": nn.ELU,
    "gelu": nn.GELU,
    "leaky_relu": nn.LeakyReLU,
}


#: Weight initialisations of :class:`GaussianMLP`.
INITS = ("authors", "torch")
# The authors' hidden-layer rule (their models.py): Xavier-uniform for swish, Kaiming-normal
# (fan-in, gain √2) for the rectifiers and tanh.
_XAVIER_HIDDEN = {"silu", "swish"}


def make_activation(activation: str | type[nn.Module] | Callable[[], nn.Module]) -> nn.Module:
    """Returns an activation module from a name (``"silu"``, ``"relu"``, ...) or a class.

    Raises:
        ValueError: for an unknown name.
    """
    if isinstance(activation, str):
        try:
            return ACTIVATIONS[activation.lower()]()
        except KeyError:
            raise ValueError(
                f"Unknown activation {activation!r}; expected one of {sorted(ACTIVATIONS)} "
                "or an nn.Module class."
            ) from None
    return activation()


class EnsembleLinear(nn.Module):
    """``E`` independent linear layers held as one stacked parameter set.

    ``weight`` has shape ``(E, in_features, out_features)``, so the whole ensemble is one
    batched matmul (``baddbmm``) instead of ``E`` separate kernels.

    Args:
        num_members: ``E``.
        in_features, out_features: as in :class:`torch.nn.Linear`.

    Keyword Args:
        device, dtype: where the parameters live.
        generator: the initial weights' source (``None``: torch's global generator).

    Inputs are ``(E, B, in)`` (one batch per member) or ``(B, in)`` (shared by all members);
    the output is ``(E, B, out)``.

    Example:
        >>> layer = EnsembleLinear(4, 3, 2)
        >>> layer(torch.randn(10, 3)).shape
        torch.Size([4, 10, 2])
    """

    def __init__(self, num_members: int, in_features: int, out_features: int, *, device=None, dtype=None,
                 generator: torch.Generator | None = None):
        super().__init__()
        factory = {"device": device, "dtype": dtype}
        self.num_members = num_members
        self.in_features = in_features
        self.out_features = out_features
        self.weight = nn.Parameter(torch.empty(num_members, in_features, out_features, **factory))
        self.bias = nn.Parameter(torch.empty(num_members, 1, out_features, **factory))
        self.reset_parameters(generator=generator)

    @torch.no_grad()
    def reset_parameters(self, *, generator: torch.Generator | None = None) -> None:
        """Draws fresh weights and biases for every member from ``generator`` (``None``:
        torch's global generator)."""
        # Same distribution as nn.Linear's default init, drawn independently per member.
        bound = 1.0 / math.sqrt(self.in_features)
        self.weight.uniform_(-bound, bound, generator=generator)
        self.bias.uniform_(-bound, bound, generator=generator)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() == 2:
            # One (B, in) @ (in, E·out) matmul serves every member.
            out = x @ self.weight.transpose(0, 1).reshape(self.in_features, -1)
            out = out.reshape(x.shape[0], self.num_members, self.out_features).transpose(0, 1)
            return out + self.bias
        return torch.baddbmm(self.bias, x, self.weight)

    def extra_repr(self) -> str:
        return f"num_members={self.num_members}, in_features={self.in_features}, out_features={self.out_features}"


class GaussianMLP(nn.Module):
    """An MLP whose output is split into a mean and a soft-bounded log-variance.

    ``logvar = min_logvar + (max_logvar - min_logvar) · sigmoid(raw + logvar_offset)``, which
    keeps the variance in ``[e^min, e^max]`` while staying differentiable everywhere. The
    ``logvar_offset`` buffer is 0 unless a model sets it (the authors' Laplace model adds
    ``log σ²`` of its observation noise there).

    Args:
        in_features: input size.
        out_features: size of the mean (the layer emits ``2 · out_features`` values).

    Keyword Args:
        hidden_sizes: widths of the hidden layers.
        activation: activation name or class applied after every hidden layer.
        min_logvar, max_logvar: bounds of the log-variance.
        num_members: if set, every layer is an :class:`EnsembleLinear` with that many members.
        init: ``"authors"`` (default): zero biases, hidden weights Xavier-uniform after SiLU
            and Kaiming-normal (fan-in, gain √2) after the other activations, the mean and
            log-variance heads Xavier-normal, each head with its own fan-out (the authors'
            separate head layers); ``"torch"``: :class:`torch.nn.Linear`'s default. Every
            ensemble member is drawn independently.
        device, dtype: where the parameters live.
        generator: the initial weights' source (``None``: torch's global generator).

    Example:
        >>> net = GaussianMLP(5, 2, hidden_sizes=(8, 8))
        >>> mean, logvar = net(torch.randn(3, 5))
        >>> mean.shape, bool(((logvar >= -5) & (logvar <= -1)).all())
        (torch.Size([3, 2]), True)
    """

    def __init__(
        self,
        in_features: int,
        out_features: int,
        *,
        hidden_sizes: Sequence[int],
        activation: str | type[nn.Module] = "silu",
        min_logvar: float = -5.0,
        max_logvar: float = -1.0,
        num_members: int | None = None,
        init: str = "authors",
        device=None,
        dtype=None,
        generator: torch.Generator | None = None,
    ):
        super().__init__()
        if init not in INITS:
            raise ValueError(f"init={init!r}: expected one of {INITS}.")
        sizes = [in_features, *hidden_sizes, 2 * out_features]
        factory = {"device": device, "dtype": dtype}
        if num_members is None:
            # Built without drawing: reset_parameters draws every weight from `generator`.
            at = {"device": torch.get_default_device() if device is None else device, "dtype": dtype}
            layers = [nn.utils.skip_init(nn.Linear, i, o, **at) for i, o in zip(sizes[:-1], sizes[1:])]
        else:
            layers = [EnsembleLinear(num_members, i, o, **factory, generator=generator) for i, o in zip(sizes[:-1], sizes[1:])]
        self.layers = nn.ModuleList(layers)
        self.activation = make_activation(activation)
        self.out_features = out_features
        self.min_logvar = float(min_logvar)
        self.max_logvar = float(max_logvar)
        self.init = init
        self.register_buffer("logvar_offset", torch.zeros((), **factory))
        self._xavier_hidden = isinstance(activation, str) and activation.lower() in _XAVIER_HIDDEN
        self.reset_parameters(generator=generator)

    @property
    def num_hidden(self) -> int:
        """The number of hidden layers."""
        return len(self.layers) - 1

    @torch.no_grad()
    def reset_parameters(self, *, generator: torch.Generator | None = None) -> None:
        """Draws fresh weights (and biases) with the ``init`` rule from ``generator`` (``None``:
        torch's global generator)."""
        if self.init == "torch":
            for layer in self.layers:
                if isinstance(layer, EnsembleLinear):
                    layer.reset_parameters(generator=generator)
                else:  # nn.Linear.reset_parameters, from `generator`
                    nn.init.kaiming_uniform_(layer.weight, a=math.sqrt(5), generator=generator)
                    bound = 1.0 / math.sqrt(layer.in_features)
                    layer.bias.uniform_(-bound, bound, generator=generator)
            return
        for index, layer in enumerate(self.layers):
            # nn.Linear stores (out, in), EnsembleLinear (E, in, out): one (in, out) view per matrix.
            weights = layer.weight.unsqueeze(0).transpose(-1, -2) if isinstance(layer, nn.Linear) else layer.weight
            fan_in = weights.shape[-2]
            if index == self.num_hidden:  # the heads: each of mean and log-variance its own fan-out
                weights.normal_(generator=generator).mul_(math.sqrt(2.0 / (fan_in + self.out_features)))
            elif self._xavier_hidden:
                bound = math.sqrt(6.0 / (fan_in + weights.shape[-1]))
                weights.uniform_(-bound, bound, generator=generator)
            else:
                weights.normal_(generator=generator).mul_(math.sqrt(2.0 / fan_in))
            layer.bias.zero_()

    def hidden(self, x: torch.Tensor, *, start: int = 0, stop: int | None = None) -> torch.Tensor:
        """Applies hidden layers ``start .. stop-1``, each followed by the activation."""
        stop = self.num_hidden if stop is None else stop
        for layer in self.layers[start:stop]:
            x = self.activation(layer(x))
        return x

    def head(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Output layer: ``(mean, logvar)`` from the last hidden features."""
        out = self.layers[-1](h)
        return self.split(out)

    def split(self, out: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Splits raw outputs into the mean and the soft-bounded log-variance."""
        mean, raw = out.split(self.out_features, dim=-1)
        logvar = self.min_logvar + (self.max_logvar - self.min_logvar) * torch.sigmoid(raw + self.logvar_offset)
        return mean, logvar

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.head(self.hidden(x))
