"""GGN curvature of the Gaussian likelihood over the subnet, and the posterior precision it gives.

``H = Σ_i J_iᵀ Λ_i J_i / (m σ)² + λ I`` in float64, with ``Λ_i = I`` for a fitted homoscedastic
noise ``σ`` and ``Λ_i = diag(1/σ²_MAP(x_i))`` for the predicted one, ``m`` the noise multiplier.
"""

from __future__ import annotations

import dataclasses
import logging
import math

import torch

from torchrl_bmbrl.models.laplace.jacobian import subnet_jacobian_t
from torchrl_bmbrl.models.laplace.selection import Layout
from torchrl_bmbrl.models.networks import GaussianMLP

logger = logging.getLogger(__name__)

#: Observation-noise models of the GGN, see :func:`curvature`.
NOISES = ("fitted", "predicted")
LOG_2PI = math.log(2 * math.pi)
# Progressive Cholesky jitter: ``jitter · mean(diag H) · 10^k`` for k = 0 .. JITTER_TRIES - 1.
JITTER_TRIES = 8


@dataclasses.dataclass
class Curvature:
    """Sufficient statistics of a data set for the posterior and its hyperparameters."""

    ggn: torch.Tensor  # Σ JᵀΛJ (Λ = I for a fitted homoscedastic noise), float64 [S, S]
    sum_sq_residuals: torch.Tensor
    log_likelihood: torch.Tensor  # under the predicted (MAP) variances
    num_observations: int
    jacobian: torch.Tensor | None = None  # [S, B, D], kept for validation
    mean: torch.Tensor | None = None
    var: torch.Tensor | None = None
    target: torch.Tensor | None = None

    def __add__(self, other: Curvature) -> Curvature:
        """The statistics of both data sets together (without the kept per-point tensors)."""
        return Curvature(
            ggn=self.ggn + other.ggn,
            sum_sq_residuals=self.sum_sq_residuals + other.sum_sq_residuals,
            log_likelihood=self.log_likelihood + other.log_likelihood,
            num_observations=self.num_observations + other.num_observations,
        )


def add_gram_upper(gram: torch.Tensor, rows: torch.Tensor, *, blocks: int = 4) -> None:
    """``gram += rows @ rows.T`` on (a block trapezoid containing) the upper triangle.

    The Gram matrix is symmetric: computing block rows from the diagonal on saves ~40% of
    the flops of the full product, the dominant cost of the GGN. Read only the upper triangle.
    """
    size = rows.shape[0]
    step = -(-size // blocks)
    for start in range(0, size, step):
        stop = min(start + step, size)
        gram[start:stop, start:].addmm_(rows[start:stop], rows[start:].T)


@torch.no_grad()
def curvature(
    net: GaussianMLP,
    layout: Layout,
    x: torch.Tensor,
    t: torch.Tensor,
    *,
    noise: str,
    chunk_size: int,
    keep: bool = False,
) -> Curvature:
    """GGN, residuals and MAP log-likelihood of normalised data ``(x, t)``, in chunks of inputs.

    Args:
        net: the MAP network.
        layout: the subnet, see :func:`~torchrl_bmbrl.models.laplace.selection.subnet_layout`.
        x: normalised inputs ``[B, in]``.
        t: normalised targets ``[B, D]``.

    Keyword Args:
        noise: ``"fitted"`` (``Λ = I``) or ``"predicted"`` (``Λ_i = diag(1/σ²_MAP(x_i))``).
        chunk_size: inputs per Jacobian chunk.
        keep: also keep the Jacobian, MAP means, variances and targets (for validation).
    """
    size = layout.size
    device = x.device
    ggn = torch.zeros(size, size, dtype=torch.float64, device=device)
    ssr = torch.zeros((), dtype=torch.float64, device=device)
    log_lik = torch.zeros((), dtype=torch.float64, device=device)
    kept = []
    for start in range(0, x.shape[0], chunk_size):
        xc, tc = x[start : start + chunk_size], t[start : start + chunk_size]
        jac, mean, logvar = subnet_jacobian_t(net, layout, xc)
        residual = (mean - tc).double()
        ssr += residual.pow(2).sum()
        log_lik -= 0.5 * (residual.pow(2) * torch.exp(-logvar.double()) + logvar.double() + LOG_2PI).sum()
        if noise == "predicted":
            scale = torch.exp(-0.5 * logvar)
            weighted = jac * scale if keep else jac.mul_(scale)
        else:
            weighted = jac
        weighted = weighted.reshape(size, -1).double()
        add_gram_upper(ggn, weighted)
        if keep:
            kept.append((jac, mean, logvar.exp(), tc))
    ggn = ggn.triu() + ggn.triu(1).T
    curv = Curvature(ggn, ssr, log_lik, x.shape[0] * net.out_features)
    if keep:
        curv.jacobian = torch.cat([k[0] for k in kept], 1)
        curv.mean, curv.var, curv.target = (torch.cat([k[i] for k in kept]) for i in (1, 2, 3))
    return curv


def noise_scale(noise_std: float | torch.Tensor | None, noise_multiplier: float):
    """The factor dividing ``Σ JᵀΛJ`` in the posterior precision, before squaring."""
    return (1.0 if noise_std is None else noise_std) * noise_multiplier


def precision_from_ggn(ggn: torch.Tensor, *, prior_precision: float, scale) -> torch.Tensor:
    """``H = ggn / scale² + λ I`` (a new tensor)."""
    precision = ggn / scale**2
    precision.diagonal().add_(prior_precision)
    return precision


def cholesky_with_jitter(matrix: torch.Tensor, jitter: float) -> tuple[torch.Tensor, float]:
    """Cholesky factor of a symmetric matrix, adding a growing diagonal jitter if it fails.

    Returns the factor and the absolute jitter added (0 when none was needed).

    Raises:
        RuntimeError: if the matrix is not positive definite even with the largest jitter.
    """
    scale_tril, info = torch.linalg.cholesky_ex(matrix)
    if not bool(info) and torch.isfinite(scale_tril).all():
        return scale_tril, 0.0
    if not torch.isfinite(matrix).all():
        raise RuntimeError("The posterior precision holds non-finite values: the GGN or the prior precision is broken.")
    scale = matrix.diagonal().abs().mean().item() or 1.0
    added = 0.0
    if jitter > 0:
        for attempt in range(JITTER_TRIES):
            added = jitter * scale * 10**attempt
            eye = torch.eye(matrix.shape[0], dtype=matrix.dtype, device=matrix.device)
            scale_tril, info = torch.linalg.cholesky_ex(matrix + added * eye)
            if not bool(info):
                logger.warning(
                    "The posterior precision is not positive definite; added %.3g to its diagonal "
                    "(a positive prior_precision avoids this).", added,
                )
                return scale_tril, added
    raise RuntimeError(
        f"The posterior precision ({matrix.shape[0]}×{matrix.shape[0]}) is not positive definite"
        + (f" even with a diagonal jitter of {added:.3g}" if jitter > 0 else " and jitter=0 disables retries")
        + "; use a positive prior_precision (the GGN alone is singular when the subnet has dead weights)."
    )


def precision_from_scale_tril(scale_tril: torch.Tensor) -> torch.Tensor:
    """``H = L Lᵀ`` in float64."""
    scale_tril = scale_tril.double()
    return scale_tril @ scale_tril.T


def covariance_from_scale_tril(scale_tril: torch.Tensor) -> torch.Tensor:
    """``H⁻¹`` in float64."""
    return torch.cholesky_inverse(scale_tril.double())
