"""Predictive distributions of the subnet posterior ``N(θ_MAP, H⁻¹)``, ``H = L Lᵀ``.

``"mc"`` evaluates posterior samples of the subnet in one vectorised pass; ``"linearized"``
draws from (or gives the moments of) the linearised network ``μ_MAP + J (θ_sub − θ_MAP)``.
All functions work on one chunk of normalised inputs.
"""

from __future__ import annotations

from typing import Sequence

import torch

from torchrl_bmbrl.models.laplace.jacobian import subnet_jacobian_t
from torchrl_bmbrl.models.laplace.selection import Layout
from torchrl_bmbrl.models.networks import GaussianMLP

#: Predictive modes of :class:`~torchrl_bmbrl.models.laplace.SubnetLaplace`.
PREDICTIVES = ("mc", "linearized")


def covariance_factor(scale_tril: torch.Tensor, *, dtype: torch.dtype) -> torch.Tensor:
    """``L⁻ᵀ`` (upper triangular ``[S, S]`` in ``dtype``), whose product with standard normals
    has covariance ``(L Lᵀ)⁻¹ = H⁻¹``: solved once in float64, so that every later draw is
    one matmul."""
    scale_tril = scale_tril.double()
    eye = torch.eye(scale_tril.shape[0], dtype=scale_tril.dtype, device=scale_tril.device)
    return torch.linalg.solve_triangular(scale_tril.T, eye, upper=True).to(dtype)


def posterior_offsets(
    cov_factor: torch.Tensor,
    mean_offset: torch.Tensor,
    num_samples: int,
    *,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """``θ_sub^(n) − θ_current`` for ``n`` fresh posterior samples, ``[S, n]`` in ``cov_factor``'s dtype.

    Args:
        cov_factor: :func:`covariance_factor` of the posterior.
        mean_offset: ``θ_MAP − θ_current`` at the subnet, ``[S]``.
        generator: the draws' source (``None``: the global RNG).
    """
    eps = torch.randn(cov_factor.shape[0], num_samples, device=cov_factor.device, dtype=cov_factor.dtype, generator=generator)
    return torch.addmm(mean_offset.to(cov_factor.dtype).unsqueeze(-1), cov_factor, eps)


#: :func:`mc_forward` materialises every sample's weights (``"dense"``) while they number at
#: most this many entries: one batched matmul per layer then beats the sparse corrections,
#: whose scatter costs more per entry than a matmul's multiply-add (``benchmarks/step_overhead.py``).
DENSE_MC_LIMIT = 1 << 20


def mc_forward(
    net: GaussianMLP, layout: Layout, x: torch.Tensor, offsets: torch.Tensor, *, path: str = "auto"
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(mean, var)`` ``[B, n − 1, D]`` of the network with each column of ``offsets [S, n]`` added
    to the subnet, the first column being the zero offset whose variance head every sample carries.

    Args:
        path: ``"dense"``: every sample's weights of the subnet's layers, one batched matmul per
            layer; ``"sparse"``: one pass feature-major ``[units, B, n]``, the subnet's entries as
            contiguous row updates (``index_add_`` over output units), no per-sample weights;
            ``"auto"``: dense while the per-sample weights number at most
            :data:`DENSE_MC_LIMIT`. Both give the same numbers up to float rounding.
    """
    if path == "auto":
        path = "dense" if uses_dense_path(net, layout, offsets.shape[1]) else "sparse"
    if path == "dense":
        return _mc_forward_dense(net, layout, x, offsets)
    if path != "sparse":
        raise ValueError(f"mc_forward: path={path!r}, expected 'auto', 'dense' or 'sparse'.")
    layers = net.layers
    last = len(layers) - 1
    num = offsets.shape[1]
    h = x.T  # [in, B], shared by every sample until the first Bayesian layer
    for l, (layer, ls) in enumerate(zip(layers, layout.layers)):
        if h.dim() == 2:
            y = torch.addmm(layer.bias.unsqueeze(-1), layer.weight, h)
        else:
            y = torch.addmm(layer.bias.unsqueeze(-1), layer.weight, h.reshape(h.shape[0], -1))
            y = y.reshape(-1, h.shape[1], num)
        if not ls.empty:
            if y.dim() == 2:
                y = y.unsqueeze(-1).repeat(1, 1, num)
            if ls.bias_rows.numel():
                bias = offsets.new_zeros(y.shape[0], num).index_add_(0, ls.bias_rows, offsets[ls.bias_slice])
                y += bias.unsqueeze(1)
            if ls.weight_rows.numel():
                features = h[ls.weight_cols]
                features = features.unsqueeze(-1) if features.dim() == 2 else features
                # In the matmul's dtype: bfloat16 under autocast.
                y.index_add_(0, ls.weight_rows, (features * offsets[ls.weight_slice].unsqueeze(1)).to(y.dtype))
        h = net.activation(y) if l < last else y
    if h.dim() == 2:
        h = h.unsqueeze(-1).expand(*h.shape, num)
    mean, logvar = net.split(h.permute(1, 2, 0))  # [B, n, D]
    return mean[:, 1:], logvar[:, :1].exp().expand_as(mean[:, 1:])


def _mc_forward_dense(net: GaussianMLP, layout: Layout, x: torch.Tensor, offsets: torch.Tensor):
    """:func:`mc_forward` sample-major ``[n, B, units]``, each Bayesian layer's weights per sample."""
    return dense_forward(net, dense_sample_weights(net, layout, offsets), x)


def uses_dense_path(net: GaussianMLP, layout: Layout, num_columns: int) -> bool:
    """Whether :func:`mc_forward`'s ``"auto"`` path materialises ``num_columns`` samples' weights."""
    per_sample = sum(layer.weight.numel() for layer, ls in zip(net.layers, layout.layers) if not ls.empty)
    return per_sample * num_columns <= DENSE_MC_LIMIT


def dense_sample_weights(
    net: GaussianMLP, layout: Layout, offsets: torch.Tensor, *, out: list | None = None
) -> list[tuple[torch.Tensor, torch.Tensor] | None]:
    """Per layer, each sample's ``(weight [n, out, in], bias [n, out])`` with the columns of
    ``offsets [S, n]`` added at the subnet, or ``None`` for a layer without subnet entries.

    Args:
        out: an earlier result for the same network, layout and ``n``: only its subnet entries
            are rewritten (every other entry is the network's own and has not changed).
    """
    num = offsets.shape[1]
    weights = []
    for l, (layer, ls) in enumerate(zip(net.layers, layout.layers)):
        if ls.empty:
            weights.append(None)
            continue
        weight, bias = layer.weight.detach(), layer.bias.detach()
        out_features, in_features = weight.shape
        if out is not None:
            sample_weight, sample_bias = out[l]
        else:
            sample_weight = weight.repeat(num, 1, 1) if ls.weight_rows.numel() else weight.expand(num, out_features, in_features)
            sample_bias = bias.repeat(num, 1) if ls.bias_rows.numel() else bias.expand(num, out_features)
        # The subnet's entries are distinct: an index_copy_ of W + Δ writes each once.
        if ls.weight_rows.numel():
            flat = ls.weight_rows * in_features + ls.weight_cols
            values = weight.reshape(-1)[flat].unsqueeze(0) + offsets[ls.weight_slice].T.to(weight.dtype)
            sample_weight.view(num, -1).index_copy_(1, flat, values)
        if ls.bias_rows.numel():
            values = bias[ls.bias_rows].unsqueeze(0) + offsets[ls.bias_slice].T.to(bias.dtype)
            sample_bias.index_copy_(1, ls.bias_rows, values)
        weights.append((sample_weight, sample_bias))
    return weights


def dense_forward(
    net: GaussianMLP, weights: Sequence[tuple[torch.Tensor, torch.Tensor] | None], x: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`mc_forward`'s ``(mean, var)`` from :func:`dense_sample_weights`' per-sample weights."""
    layers = net.layers
    last = len(layers) - 1
    h = x  # [B, in], shared by every sample until the first Bayesian layer
    for l, (layer, sample) in enumerate(zip(layers, weights)):
        if sample is None:
            y = torch.nn.functional.linear(h, layer.weight, layer.bias)
        else:
            weight, bias = sample
            if h.dim() == 2:
                h = h.expand(weight.shape[0], *h.shape)
            y = torch.baddbmm(bias.unsqueeze(1), h, weight.transpose(1, 2))
        h = net.activation(y) if l < last else y
    num = next(sample[0].shape[0] for sample in weights if sample is not None)
    if h.dim() == 2:
        h = h.expand(num, *h.shape)
    # Means of the samples; the variance head of the MAP network (the zero offset) alone.
    mean = h[1:, :, : net.out_features].transpose(0, 1)  # [B, n − 1, D]
    logvar = net.split(h[:1])[1]
    return mean, logvar.exp().transpose(0, 1).expand_as(mean)


class PosteriorDrawPool:
    """Fresh posterior samples for the next ``size`` MC forwards, drawn together.

    An imagined rollout draws ``N`` new subnet samples at every step. Drawing them for ``size``
    steps at once shares one triangular solve and, on the dense path, one construction of the
    per-sample weights among those steps. Each forward still gets its own independent draw
    from ``N(θ_MAP, H⁻¹)``. The pool refills when it is used up, and starts over when the
    posterior or the network changed (a refit).

    Args:
        model: the fitted :class:`~torchrl_bmbrl.models.laplace.SubnetLaplace`.
        size: forwards per refill.
        generator: the draws' source (``None``: the global RNG).
    """

    def __init__(self, model, size: int, *, generator: torch.Generator | None = None):
        if not isinstance(size, int) or size < 1:
            raise ValueError(f"PosteriorDrawPool: size={size!r}, expected a positive integer.")
        self.model, self.size, self.generator = model, size, generator
        self._key = None
        self._draws: list = []
        self._weights: list | None = None  # the dense path's per-sample weights, rewritten in place
        self._next = 0

    def clear(self) -> None:
        """Drops the draws not taken yet (e.g. after reseeding the generator)."""
        self._key, self._weights = None, None

    def take(self):
        """The next forward's draw: per-layer weights (dense path) or ``offsets [S, N + 1]``
        (sparse), the first column being the MAP network's zero offset."""
        key = self.model._state_key()
        if key != self._key or self._next == self.size:
            self._refill(key)
        draw = self._draws[self._next]
        self._next += 1
        return draw

    def _refill(self, key) -> None:
        model = self.model
        n, size = model.num_samples, self.size
        offsets = posterior_offsets(model._covariance_factor(), model._mean_offset(), size * n, generator=self.generator)
        offsets = offsets.view(-1, size, n)
        # [S, size, N + 1]: each draw's zero (MAP) column first.
        offsets = torch.cat([offsets.new_zeros(offsets.shape[0], size, 1), offsets], -1).view(offsets.shape[0], -1)
        layout = model._layout()
        if not uses_dense_path(model.net, layout, n + 1):
            self._draws = list(offsets.view(offsets.shape[0], size, n + 1).unbind(1))
        elif key == self._key and self._weights is not None:
            # The same network: only the subnet's entries of the weights change.
            dense_sample_weights(model.net, layout, offsets, out=self._weights)
        else:
            self._weights = dense_sample_weights(model.net, layout, offsets)
            self._draws = [
                [None if w is None else (w[0].view(size, n + 1, *w[0].shape[1:])[i], w[1].view(size, n + 1, -1)[i]) for w in self._weights]
                for i in range(size)
            ]
        self._key, self._next = key, 0


def linearized_cov(scale_tril: torch.Tensor, flat_jac: torch.Tensor, batch: int, *, dtype: torch.dtype) -> torch.Tensor:
    """``J H⁻¹ Jᵀ`` per input from a parameter-major ``[S, B·D]`` Jacobian, via ``V = L⁻¹ Jᵀ``."""
    v = torch.linalg.solve_triangular(scale_tril.double(), flat_jac.double(), upper=False)
    v = v.reshape(v.shape[0], batch, -1)
    return torch.einsum("sbd,sbe->bde", v, v).to(dtype)


def linearized_samples(
    net: GaussianMLP,
    layout: Layout,
    x: torch.Tensor,
    offsets: torch.Tensor,
    *,
    scale_tril: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """``(samples, var, cov)``: the linearised network at each column of ``offsets [S, n]``,
    ``[B, n, D]``, the MAP variance, and ``J H⁻¹ Jᵀ [B, D, D]`` from the same Jacobian when
    ``scale_tril`` is given (else ``None``)."""
    jac, mean, logvar = subnet_jacobian_t(net, layout, x)
    size, batch, d = jac.shape
    flat = jac.reshape(size, -1)
    samples = mean.unsqueeze(1) + (flat.T @ offsets).reshape(batch, d, -1).transpose(1, 2)
    var = logvar.exp().unsqueeze(1).expand_as(samples)
    cov = None if scale_tril is None else linearized_cov(scale_tril, flat, batch, dtype=x.dtype)
    return samples, var, cov


def linearized_moments(
    net: GaussianMLP, layout: Layout, x: torch.Tensor, offset: torch.Tensor, scale_tril: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Closed-form ``(loc, epistemic_cov, aleatoric_var)`` of the linearised predictive at the
    posterior mean, ``offset = θ_MAP − θ_current`` over the subnet (model dtype)."""
    jac, mean, logvar = subnet_jacobian_t(net, layout, x)
    flat = jac.reshape(jac.shape[0], -1)
    loc = mean + (offset @ flat).reshape(mean.shape)
    return loc, linearized_cov(scale_tril, flat, mean.shape[0], dtype=x.dtype), logvar.exp()
