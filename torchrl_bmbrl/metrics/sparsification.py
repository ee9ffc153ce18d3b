"""Sparsification curves and the area under the sparsification error (AUSE).

A model's uncertainty is well calibrated, in the sparsification sense, when removing the
points it is most uncertain about removes the points with the largest error. The
sparsification curve tracks the error of the points kept as more and more of the most
uncertain ones are removed; the *oracle* curve removes by the true error instead and is the
best any ranking can do. AUSE is the area between the two: 0 for a perfect ranking, larger
for worse ones.

Two definitions are offered (name the variant in every report: their values differ):

``"gustafsson"`` (Gustafsson et al. 2020, *Evaluating scalable Bayesian deep learning methods
for robust computer vision*): fractions ``f_k = k / K``, ``k = 0..K−1`` (``K = 100``:
0, 0.01, …, 0.99). For each, remove the ``r_k = ⌊k·n / K⌋`` most uncertain points and take
the RMSE of the kept ones, ``RMSE_k = sqrt( Σ_{kept} e_i² / (n − r_k) )``; divide by the
full-set RMSE (``RMSE_0``). The oracle does the same removing the largest errors first. Then
``AUSE = ∫ (model − oracle) df`` by the trapezoid rule over ``f_0..f_{K−1}``. (Their code
keeps ``int((1 − f)·n)`` points, i.e. removes ``⌈f·n⌉`` up to float rounding; the two agree
when ``n`` is a multiple of ``K``, e.g. 2000 test transitions, and the floor used here keeps
at least one point for any ``n``.)

``"authors"`` (the code behind the paper's table): rescale the errors to sum 1,
``w_i = e_i / Σ_j e_j``; for every ``k = 0..n−1`` the curve is the weight left after removing
the ``k`` most uncertain points, ``S_k = Σ_{kept} w_i``; the area is taken as their code's
``np.trapz(S, dx=1/n)`` does, by the trapezoid rule, ``A = (1/n) (Σ_k S_k − (S_0 + S_{n−1})/2)``,
and ``AUSE = |A_oracle − A_model|``.

Ties are broken deterministically by a stable sort: among points of equal uncertainty (or
equal error, for the oracle) the one listed first is removed first. Ties in the error do not
change the oracle curve's values; ties in the uncertainty do change the model curve. With a
constant uncertainty the model removes points in input order (a warning is issued), which is
as good as a random ranking and tells nothing about calibration.

Example:
    >>> import torch
    >>> from torchrl_bmbrl.metrics import ause
    >>> errors = torch.tensor([0.1, 0.4, 0.2, 0.5, 0.3])
    >>> ause(errors, errors)  # uncertainty ranks exactly like the error
    0.0
    >>> round(ause(errors, torch.tensor([0.3, 0.1, 0.2, 0.5, 0.4]), variant="authors"), 6)
    0.073333
"""

from __future__ import annotations

import dataclasses
import warnings
from typing import Literal

import numpy as np
import torch

__all__ = ["SparsificationCurves", "ause", "sparsification_curves"]

Variant = Literal["gustafsson", "authors"]
_VARIANTS = ("gustafsson", "authors")
GUSTAFSSON_NUM_FRACTIONS = 100


@dataclasses.dataclass(frozen=True)
class SparsificationCurves:
    """The sparsification curves of one model, as returned by :func:`sparsification_curves`.

    Attributes:
        fractions: the fraction of points removed at each entry, shape ``[K]`` (``K`` =
            ``num_fractions`` for ``"gustafsson"``, ``n`` for ``"authors"``).
        model: the error of the kept points when removing by uncertainty, shape ``[K]``
            (normalised RMSE for ``"gustafsson"``, remaining error share for ``"authors"``).
        oracle: the same when removing by the true error, shape ``[K]``.
        variant: ``"gustafsson"`` or ``"authors"``.

    Example:
        >>> curves = SparsificationCurves(fractions=torch.tensor([0.0, 0.5]), model=torch.tensor([1.0, 0.5]),
        ...                               oracle=torch.tensor([1.0, 0.25]), variant="gustafsson")
        >>> curves.ause  # the area between the model's curve and the oracle's
        0.0625
    """

    fractions: torch.Tensor
    model: torch.Tensor
    oracle: torch.Tensor
    variant: Variant

    @property
    def ause(self) -> float:
        """The area under the sparsification error, as defined by :attr:`variant`."""
        if self.variant == "gustafsson":
            return float(torch.trapezoid(self.model - self.oracle, self.fractions))
        dx = 1.0 / self.fractions.numel()
        return float(abs(torch.trapezoid(self.oracle, dx=dx) - torch.trapezoid(self.model, dx=dx)))


def _as_1d(name: str, values) -> torch.Tensor:
    if isinstance(values, torch.Tensor):
        tensor = values.detach()
    elif isinstance(values, np.ndarray):
        tensor = torch.from_numpy(np.ascontiguousarray(values))
    else:
        raise TypeError(
            f"{name} must be a torch.Tensor or a numpy array, got {type(values).__name__}."
        )
    if tensor.ndim != 1:
        raise ValueError(
            f"{name} must be 1-D (one value per point), got shape {tuple(tensor.shape)}; "
            "squeeze a trailing singleton dimension first."
        )
    if tensor.dtype == torch.bool or tensor.is_complex():
        raise ValueError(f"{name} must be real numbers, got dtype {tensor.dtype}.")
    tensor = tensor.to(torch.float64)
    finite = torch.isfinite(tensor)
    if not bool(finite.all()):
        raise ValueError(
            f"{name} contains {int((~finite).sum())} non-finite value(s) (NaN or inf) out of "
            f"{tensor.numel()}; expected finite values."
        )
    return tensor


def _suffix_sums(values: torch.Tensor) -> torch.Tensor:
    """``out[r] = Σ_{t >= r} values[t]``, summed from the end so it never goes below 0."""
    return torch.flip(torch.cumsum(torch.flip(values, (0,)), 0), (0,))


def _descending_order(values: torch.Tensor) -> torch.Tensor:
    return torch.sort(values, descending=True, stable=True).indices


def sparsification_curves(
    errors,
    uncertainties,
    *,
    variant: Variant = "gustafsson",
    num_fractions: int | None = None,
) -> SparsificationCurves:
    """Sparsification curves of a model and of the oracle (see the module docstring).

    Args:
        errors: per-point errors ``e_i >= 0`` (e.g. the MAE of the mean prediction of each
            test transition), a 1-D tensor or numpy array of length ``n >= 2``.
        uncertainties: per-point uncertainties (e.g. the utility), same length; larger
            means more uncertain.

    Keyword Args:
        variant: ``"gustafsson"`` (default) or ``"authors"``.
        num_fractions: ``K``, the number of fractions ``0, 1/K, …, (K−1)/K`` of the
            ``"gustafsson"`` curves (default 100). The ``"authors"`` variant uses every
            ``k = 0..n−1`` and accepts no ``num_fractions``.

    Returns:
        A :class:`SparsificationCurves` in float64, on the device of ``errors``.

    Raises:
        ValueError: for lengths that differ, fewer than 2 points, non-finite values,
            negative errors, errors that are all zero (the curves are normalised by the
            total error), an unknown ``variant`` or a bad ``num_fractions``.

    Example:
        >>> curves = sparsification_curves(torch.tensor([1.0, 3.0]), torch.tensor([0.0, 1.0]),
        ...                                variant="authors")
        >>> curves.model.tolist(), curves.oracle.tolist()
        ([1.0, 0.25], [1.0, 0.25])
    """
    if variant not in _VARIANTS:
        raise ValueError(f"variant={variant!r}, expected one of {_VARIANTS}.")
    if variant == "authors" and num_fractions is not None:
        raise ValueError(
            f"num_fractions={num_fractions!r} was given, but the 'authors' variant uses every "
            "k = 0..n-1; leave num_fractions=None."
        )
    if variant == "gustafsson":
        num_fractions = GUSTAFSSON_NUM_FRACTIONS if num_fractions is None else num_fractions
        if isinstance(num_fractions, bool) or not isinstance(num_fractions, int) or (
            num_fractions < 2
        ):
            raise ValueError(f"num_fractions={num_fractions!r}, expected an int >= 2.")

    errors = _as_1d("errors", errors)
    uncertainties = _as_1d("uncertainties", uncertainties).to(errors.device)
    n = errors.numel()
    if uncertainties.numel() != n:
        raise ValueError(
            f"errors and uncertainties must have the same length, got {n} and "
            f"{uncertainties.numel()}."
        )
    if n < 2:
        raise ValueError(f"need at least 2 points, got n={n}.")
    if bool((errors < 0).any()):
        raise ValueError(
            f"errors must be >= 0 (error magnitudes), got minimum {float(errors.min()):.6g}."
        )
    if not bool((errors > 0).any()):
        raise ValueError(
            "errors are all zero: the curves are normalised by the total error, so they are "
            "undefined."
        )
    if bool((uncertainties == uncertainties[0]).all()):
        warnings.warn(
            "uncertainties are constant: the model curve removes points in input order "
            "(stable tie-breaking), so its AUSE says nothing about calibration.",
            stacklevel=2,
        )

    model_order = _descending_order(uncertainties)
    oracle_order = _descending_order(errors)
    if variant == "gustafsson":
        steps = torch.arange(num_fractions, device=errors.device)
        # Exact integer floor(k·n/K): a float fraction·n can round k·n/K just below an integer.
        removed = (steps * n) // num_fractions
        kept = (n - removed).to(torch.float64)
        squared = errors.square()

        def curve(order: torch.Tensor) -> torch.Tensor:
            return torch.sqrt(_suffix_sums(squared[order])[removed] / kept)

        full = torch.sqrt(squared.mean())
        fractions = steps.to(torch.float64) / num_fractions
        model, oracle = curve(model_order) / full, curve(oracle_order) / full
    else:
        weights = errors / errors.sum()
        fractions = torch.arange(n, device=errors.device, dtype=torch.float64) / n
        model, oracle = _suffix_sums(weights[model_order]), _suffix_sums(weights[oracle_order])
    return SparsificationCurves(fractions=fractions, model=model, oracle=oracle, variant=variant)


def ause(
    errors,
    uncertainties,
    *,
    variant: Variant = "gustafsson",
    num_fractions: int | None = None,
) -> float:
    """Area under the sparsification error: 0 for a perfect ranking, larger is worse.

    ``"gustafsson"``: ``∫ (RMSE_model(f) − RMSE_oracle(f)) / RMSE_0 df`` over
    ``f = 0, 1/K, …, (K−1)/K`` by the trapezoid rule (``K = num_fractions``, default 100).
    ``"authors"``: ``|area(S_oracle) − area(S_model)|`` by the trapezoid rule with ``dx = 1/n``
    (``np.trapz``), with ``S(k)`` the share of the total error left after removing ``k``
    points, ``k = 0..n−1``. Details and tie-breaking:
    :mod:`torchrl_bmbrl.metrics.sparsification`; arguments and errors:
    :func:`sparsification_curves`.

    Both are >= 0: the oracle keeps, at every step, the points with the smallest errors, so
    its curve is never above the model's.

    Example:
        >>> round(ause(torch.tensor([1.0, 2.0, 3.0]), torch.tensor([3.0, 2.0, 1.0]),
        ...            variant="authors"), 6)
        0.166667
    """
    return sparsification_curves(
        errors, uncertainties, variant=variant, num_fractions=num_fractions
    ).ause
