"""Subnet selection: which weights of the mean network are Bayesian, and where they sit.

The mean network is viewed as one flat vector: per layer the weight rows that produce the
mean (all rows of a hidden layer, the first ``D`` rows of the output layer), then the
matching biases. A subnet is a sorted set of indices into that vector; its layout maps each
index back to a ``(layer, row, column)`` entry, in the order the Jacobian and the samples use.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import torch
from torch import nn

#: Subnet selection rules, see :func:`select_subnet`.
SELECTIONS = ("magnitude", "layer_normalized_magnitude", "saliency")

#: One mean-path parameter tensor: ``(layer, "weight" | "bias", values)``.
Block = tuple[int, str, torch.Tensor]


@dataclasses.dataclass
class LayerSubnet:
    """The subnet entries of one linear layer, in the order of the subnet vector."""

    weight_slice: slice
    weight_rows: torch.Tensor  # output unit i of each selected W_ij
    weight_cols: torch.Tensor  # input feature j
    bias_slice: slice
    bias_rows: torch.Tensor
    # Distinct output units touched, and each entry's position among them: the lowest layer
    # only needs these columns of ∂μ/∂z.
    units: torch.Tensor
    weight_units: torch.Tensor
    bias_units: torch.Tensor

    @property
    def empty(self) -> bool:
        return self.weight_rows.numel() == 0 and self.bias_rows.numel() == 0


@dataclasses.dataclass
class Layout:
    """Where every subnet entry lives, layer by layer."""

    size: int
    layers: list[LayerSubnet]
    lowest: int  # the lowest layer holding subnet entries


def mean_path_size(input_dim: int, hidden_sizes: Sequence[int], output_dim: int, *, include_biases: bool) -> int:
    """Number of mean-path parameters: every hidden layer and the output layer's mean rows."""
    sizes = [input_dim, *hidden_sizes]
    bias = 1 if include_biases else 0
    return sum(o * (i + bias) for i, o in zip(sizes[:-1], sizes[1:])) + output_dim * (sizes[-1] + bias)


def mean_path_blocks(layers: Sequence[nn.Linear], output_dim: int, *, include_biases: bool) -> list[Block]:
    """The mean-path parameter tensors in the order of the flat subnet vector.

    Each entry is ``(layer, "weight" | "bias", values)`` where ``values`` are the mean-path
    rows (all rows for hidden layers, the first ``output_dim`` for the output layer).
    """
    blocks = []
    last = len(layers) - 1
    for l, layer in enumerate(layers):
        rows = slice(None) if l < last else slice(0, output_dim)
        blocks.append((l, "weight", layer.weight[rows]))
        if include_biases:
            blocks.append((l, "bias", layer.bias[rows]))
    return blocks


@torch.no_grad()
def select_subnet(blocks: Sequence[Block], size: int, selection: str, *, curvature: torch.Tensor | None = None) -> torch.Tensor:
    """Sorted flat indices of the ``size`` highest-scoring mean-path entries.

    ``"magnitude"`` scores ``|θ|``; ``"layer_normalized_magnitude"`` scores ``|θ| / rms(θ_tensor)``,
    each tensor normalised by the root mean square of its own mean-path entries;
    ``"saliency"`` scores ``θ² · curvature``, Optimal Brain Damage's saliency with the GGN's
    diagonal (``curvature``, :func:`~torchrl_bmbrl.models.laplace.jacobian.mean_path_ggn_diagonal`):
    a weight the data do not constrain (no curvature) scores 0, however large.

    Raises:
        ValueError: ``"saliency"`` without ``curvature``, or with one of another size.
    """
    if selection == "saliency":
        values = torch.cat([v.detach().reshape(-1) for _, _, v in blocks]).double()
        if curvature is None or curvature.shape != values.shape:
            raise ValueError(
                f"subnet_selection='saliency' needs the GGN diagonal of all {values.numel()} mean-path weights; "
                f"got {None if curvature is None else tuple(curvature.shape)}."
            )
        return torch.topk(values.pow(2) * curvature.to(values.device), size).indices.sort().values
    scores = []
    for _, _, values in blocks:
        score = values.detach().abs().reshape(-1)
        if selection == "layer_normalized_magnitude":
            score = score / score.pow(2).mean().sqrt().clamp_min(torch.finfo(score.dtype).tiny)
        scores.append(score)
    return torch.topk(torch.cat(scores), size).indices.sort().values


def subnet_coordinates(blocks: Sequence[Block], index: torch.Tensor) -> list[tuple[str, torch.Tensor]]:
    """``(parameter name, flat indices)`` per mean-path tensor holding subnet entries, in subnet order."""
    out = []
    offset = 0
    for l, kind, values in blocks:
        size = values.numel()
        local = index[(index >= offset) & (index < offset + size)] - offset
        if local.numel():
            # The output layer's mean rows come first, so their flat indices coincide.
            out.append((f"net.layers.{l}.{kind}", local))
        offset += size
    return out


def subnet_layout(blocks: Sequence[Block], index: torch.Tensor, num_layers: int) -> Layout:
    """The per-layer ``(row, column)`` entries of a sorted subnet ``index``."""
    empty = index.new_empty(0)
    none = {"weight": (slice(0, 0), empty, empty), "bias": (slice(0, 0), empty)}
    per_layer = {l: dict(none) for l in range(num_layers)}
    offset = 0
    for l, kind, values in blocks:
        size = values.numel()
        start, stop = torch.searchsorted(index, torch.tensor([offset, offset + size], device=index.device)).tolist()
        local = index[start:stop] - offset
        if kind == "weight":
            cols = values.shape[1]
            per_layer[l]["weight"] = (slice(start, stop), local // cols, local % cols)
        else:
            per_layer[l]["bias"] = (slice(start, stop), local)
        offset += size
    layers = []
    for l in range(num_layers):
        w_slice, w_rows, w_cols = per_layer[l]["weight"]
        b_slice, b_rows = per_layer[l]["bias"]
        units, inverse = torch.unique(torch.cat([w_rows, b_rows]), return_inverse=True)
        w_units, b_units = inverse[: w_rows.numel()], inverse[w_rows.numel() :]
        layers.append(LayerSubnet(w_slice, w_rows, w_cols, b_slice, b_rows, units, w_units, b_units))
    lowest = min(l for l, ls in enumerate(layers) if not ls.empty)
    return Layout(size=index.numel(), layers=layers, lowest=lowest)


def gather_subnet(layers: Sequence[nn.Linear], layout: Layout) -> torch.Tensor:
    """The layers' current values at the subnet, float64 ``[S]``."""
    values = torch.empty(layout.size, dtype=torch.float64, device=layers[0].weight.device)
    for ls, layer in zip(layout.layers, layers):
        weight = layer.weight.detach()
        values[ls.weight_slice] = weight[ls.weight_rows, ls.weight_cols].double()
        values[ls.bias_slice] = layer.bias.detach()[ls.bias_rows].double()
    return values
