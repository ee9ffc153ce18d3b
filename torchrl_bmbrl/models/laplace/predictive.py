"""Predictive distributions of the subnet posterior ``N(θ_MAP, H⁻¹)``, ``H = L Lᵀ``.

``"mc"`` evaluates posterior samples of the subnet in one vectorised pass; ``"linearized"``
draws from (or gives the moments of) the linearised network ``μ_MAP + J (θ_sub − θ_MAP)``.
All functions work on one chunk of normalised inputs.
"""

from __future__ import annotations

import torch

from torchrl_bmbrl.models.laplace.jacobian import subnet_jacobian_t
from torchrl_bmbrl.models.laplace.selection import Layout
from torchrl_bmbrl.models.networks import GaussianMLP

#: Predictive modes of :class:`~torchrl_bmbrl.models.laplace.SubnetLaplace`.
PREDICTIVES = ("mc", "linearized")


def posterior_offsets(
    scale_tril: torch.Tensor,
    mean_offset: torch.Tensor,
    num_samples: int,
    *,
    dtype: torch.dtype,
) -> torch.Tensor:
    """``θ_sub^(n) − θ_current`` for ``n`` fresh posterior samples (global RNG), ``[S, n]`` in ``dtype``.

    Args:
        scale_tril: ``L`` of the posterior precision ``H = L Lᵀ``, ``[S, S]``.
        mean_offset: ``θ_MAP − θ_current`` at the subnet, float64 ``[S]``.
    """
    scale_tril = scale_tril.double()
    # Standard normals drawn in float32 (a quarter of float64's cost) and solved in float64.
    eps = torch.randn(scale_tril.shape[0], num_samples, device=scale_tril.device).double()
    # L⁻ᵀ ε has covariance (L Lᵀ)⁻¹ = H⁻¹.
    draws = torch.linalg.solve_triangular(scale_tril.T, eps, upper=True)
    return (draws + mean_offset.unsqueeze(-1)).to(dtype)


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
        per_sample = sum(layer.weight.numel() for layer, ls in zip(net.layers, layout.layers) if not ls.empty)
        path = "dense" if per_sample * offsets.shape[1] <= DENSE_MC_LIMIT else "sparse"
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
    layers = net.layers
    last = len(layers) - 1
    num = offsets.shape[1]
    h = x  # [B, in], shared by every sample until the first Bayesian layer
    for l, (layer, ls) in enumerate(zip(layers, layout.layers)):
        if ls.empty:
            y = torch.nn.functional.linear(h, layer.weight, layer.bias)
        else:
            weight, bias = layer.weight.detach(), layer.bias.detach()
            out_features, in_features = weight.shape
            # Each sample's weights as W + ΔW_n, ΔW_n zero but at the subnet's (distinct)
            # entries: one index_copy_ into zeros, a third of an indexed add's cost.
            if ls.weight_rows.numel():
                delta = weight.new_zeros(num, out_features * in_features)
                delta.index_copy_(1, ls.weight_rows * in_features + ls.weight_cols, offsets[ls.weight_slice].T.to(weight.dtype))
                weight = delta.view(num, out_features, in_features) + weight
            else:
                weight = weight.expand(num, out_features, in_features)
            if ls.bias_rows.numel():
                delta = bias.new_zeros(num, out_features)
                delta.index_copy_(1, ls.bias_rows, offsets[ls.bias_slice].T.to(bias.dtype))
                bias = delta + bias
            else:
                bias = bias.expand(num, out_features)
            if h.dim() == 2:
                h = h.expand(num, *h.shape)
            y = torch.baddbmm(bias.unsqueeze(1), h, weight.transpose(1, 2))
        h = net.activation(y) if l < last else y
    if h.dim() == 2:
        h = h.expand(num, *h.shape)
    # Means of the samples; the variance head of the MAP network (the zero offset) alone.
    mean = h[1:, :, : net.out_features].transpose(0, 1)  # [B, n − 1, D]
    logvar = net.split(h[:1])[1]
    return mean, logvar.exp().transpose(0, 1).expand_as(mean)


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
