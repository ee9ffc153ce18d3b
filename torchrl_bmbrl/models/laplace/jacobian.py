"""The per-sample subnet Jacobian ``∂μ/∂θ_sub``, without the full-parameter Jacobian.

For a linear layer ``z = W x + b``, ``∂μ/∂W_ij = (∂μ/∂z_i) · x_j``: one forward pass records
every layer's input and activation derivative, one analytic backward pass propagates
``G_l = ∂μ/∂z_l`` layer by layer (``G_l = (G_{l+1} W_{l+1}) ⊙ act'(z_l)``), and each selected
weight's column is a product of one column of ``G_l`` with one recorded input feature.
"""

from __future__ import annotations

import torch
from torch import nn

from torchrl_bmbrl.models.laplace.selection import Layout
from torchrl_bmbrl.models.networks import GaussianMLP


def activation_and_derivative(activation: nn.Module, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(act(z), act'(z))`` for an elementwise activation, by autograd on ``z`` alone."""
    with torch.inference_mode(False), torch.enable_grad():
        # Inference tensors cannot enter autograd; a clone made here is a normal tensor.
        z = (z.clone() if z.is_inference() else z.detach()).requires_grad_(True)
        y = activation(z)
        # Elementwise, so the gradient of the sum is the derivative at every entry.
        (deriv,) = torch.autograd.grad(y, z, torch.ones_like(y))
    return y.detach(), deriv


@torch.no_grad()
def subnet_jacobian_t(
    net: GaussianMLP, layout: Layout, x: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(∂μ/∂θ_sub [S, B, D], μ [B, D], logvar [B, D])`` at normalised inputs ``x [B, in]``.

    Parameter-major, so that ``JᵀJ`` and ``L⁻¹ Jᵀ`` are plain matmuls on ``[S, B·D]``.
    Always in the network's dtype, also under autocast: the Jacobian feeds float64 solves.
    """
    if torch.is_autocast_enabled(x.device.type):
        with torch.autocast(x.device.type, enabled=False):
            return subnet_jacobian_t(net, layout, x)
    layers = net.layers
    last = len(layers) - 1
    d = net.out_features
    # Forward pass, recording each layer's input and activation derivative feature-major:
    # the backward pass gathers rows (units, features) of them.
    inputs, derivs = [], []
    h = x
    for layer in layers[:-1]:
        inputs.append(h.T)
        h, deriv = activation_and_derivative(net.activation, layer(h))
        derivs.append(deriv.T)
    inputs.append(h.T)
    mean, logvar = net.split(layers[-1](h))
    batch = x.shape[0]
    jac = x.new_empty(layout.size, batch, d)
    # Output layer: ∂μ_k/∂W_ij = [k = i] h_j and ∂μ_k/∂b_i = [k = i].
    ls = layout.layers[last]
    entries = ((ls.weight_rows, inputs[last][ls.weight_cols], ls.weight_slice), (ls.bias_rows, 1.0, ls.bias_slice))
    for rows, values, sl in entries:
        if rows.numel():
            block = jac[sl]
            block.zero_()
            block[torch.arange(rows.numel(), device=x.device), :, rows] = values
    grad = None  # ∂μ/∂z_l for the current l, [units, B, D]
    for l in range(last - 1, layout.lowest - 1, -1):
        ls = layout.layers[l]
        # The lowest Bayesian layer only needs the columns of its own units; above it the
        # full ∂μ/∂z_l is needed to keep propagating down.
        restrict = l == layout.lowest
        w_next_t = layers[l + 1].weight.T  # [h_l, h_{l+1}]
        deriv = derivs[l]
        if restrict:
            w_next_t, deriv = w_next_t[ls.units], deriv[ls.units]
        if l + 1 == last:
            grad = w_next_t[:, :d].unsqueeze(1) * deriv.unsqueeze(-1)
        else:
            grad = (w_next_t @ grad.reshape(grad.shape[0], -1)).reshape(-1, batch, d)
            grad.mul_(deriv.unsqueeze(-1))
        w_idx, b_idx = (ls.weight_units, ls.bias_units) if restrict else (ls.weight_rows, ls.bias_rows)
        # Gathered straight into the Jacobian: these memory-bound steps are a third of its cost.
        if ls.weight_rows.numel():
            block = torch.index_select(grad, 0, w_idx, out=jac[ls.weight_slice])
            block.mul_(inputs[l][ls.weight_cols].unsqueeze(-1))
        if ls.bias_rows.numel():
            torch.index_select(grad, 0, b_idx, out=jac[ls.bias_slice])
    return jac, mean, logvar


@torch.no_grad()
def mean_path_ggn_diagonal(net: GaussianMLP, x: torch.Tensor, *, include_biases: bool, chunk_size: int = 1024) -> torch.Tensor:
    """``Σ_i Σ_d (∂μ_d(x_i)/∂θ_k)²`` for every mean-path weight ``θ_k``: the diagonal of the GGN
    ``Σ JᵀJ`` over the whole mean network, float64, in the order of the flat subnet vector
    (:func:`~torchrl_bmbrl.models.laplace.selection.mean_path_blocks`).

    Per layer it is one matmul, ``(Σ_d G_l²) (x_l²)ᵀ`` for the weights (``G_l = ∂μ/∂z_l``), and
    ``Σ_d G_l²`` summed over the inputs for the biases; no Jacobian is formed.

    Args:
        net: the MAP network.
        x: normalised inputs ``[B, in]``.

    Keyword Args:
        include_biases: whether the vector holds the biases (as the subnet vector does).
        chunk_size: inputs per pass.
    """
    layers = net.layers
    last = len(layers) - 1
    d = net.out_features
    weights = [torch.zeros(layer.weight[:d].shape if l == last else layer.weight.shape, dtype=torch.float64, device=x.device)
               for l, layer in enumerate(layers)]
    biases = [torch.zeros(w.shape[0], dtype=torch.float64, device=x.device) for w in weights]
    for start in range(0, x.shape[0], chunk_size):
        h, inputs, derivs = x[start : start + chunk_size], [], []
        for layer in layers[:-1]:
            inputs.append(h)
            h, deriv = activation_and_derivative(net.activation, layer(h))
            derivs.append(deriv)
        inputs.append(h)
        # Output layer: ∂μ_k/∂W_kj = h_j, ∂μ_k/∂b_k = 1, for the mean rows k < D.
        weights[last] += inputs[last].double().pow(2).sum(0).expand(d, -1)
        biases[last] += inputs[last].shape[0]
        grad = layers[last].weight[:d].T.unsqueeze(0) * derivs[-1].unsqueeze(-1) if last else None  # [B, h, D]
        for l in range(last - 1, -1, -1):
            if l < last - 1:
                grad = torch.einsum("bjd,ji->bid", grad, layers[l + 1].weight) * derivs[l].unsqueeze(-1)
            energy = grad.double().pow(2).sum(-1)  # Σ_d G², [B, h_l]
            weights[l] += energy.T @ inputs[l].double().pow(2)
            biases[l] += energy.sum(0)
    parts = []
    for w, b in zip(weights, biases):
        parts += [w.reshape(-1), b] if include_biases else [w.reshape(-1)]
    return torch.cat(parts)
