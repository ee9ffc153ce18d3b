"""The prior precision ``λ`` and noise ``σ`` of the Laplace posterior: evidence fit or validation.

``"marglik"`` maximises the Laplace log marginal likelihood over ``(log λ, log σ)`` with Adam,
each step ``O(S)`` given the eigenvalues of the GGN; ``"validation"`` keeps the grid value of
``λ`` with the lowest held-out linearised predictive NLL.
"""

from __future__ import annotations

import math
from typing import Sequence

import torch

from torchrl_bmbrl.models.laplace.curvature import LOG_2PI, Curvature, noise_scale

#: The non-numeric ``prior_precision`` modes.
PRIOR_MODES = ("marglik", "validation")


def laplace_log_marginal_likelihood(
    ggn_eigenvalues: torch.Tensor,
    *,
    prior_precision: torch.Tensor | float,
    subnet_sq_norm: torch.Tensor | float,
    noise_std: torch.Tensor | float | None = None,
    sum_sq_residuals: torch.Tensor | float | None = None,
    num_observations: int | None = None,
    log_likelihood: torch.Tensor | float | None = None,
) -> torch.Tensor:
    """Laplace approximation of the log evidence, from the eigenvalues of the GGN.

    With a prior ``N(0, λ⁻¹ I)`` over the ``S`` subnet weights and the posterior precision
    ``H = G/σ² + λ I``::

        log Z ≈ log p(D | θ_MAP) + (S/2) log λ − (λ/2) ‖θ_MAP‖² − ½ Σ_k log(e_k/σ² + λ)

    where ``e_k`` are the eigenvalues of ``G``. Given the eigenvalues once, every evaluation
    is ``O(S)``, which makes gradient steps on ``(λ, σ)`` cheap.

    Args:
        ggn_eigenvalues: eigenvalues ``e_k`` of the curvature without prior, ``[S]``: of
            ``Σ JᵀJ`` for a homoscedastic noise ``noise_std``, of ``Σ JᵀΛJ`` otherwise.

    Keyword Args:
        prior_precision: ``λ`` (a tensor to differentiate through it).
        subnet_sq_norm: ``‖θ_MAP‖²`` over the subnet.
        noise_std: homoscedastic observation noise ``σ``; then the likelihood term is
            computed from ``sum_sq_residuals`` and ``num_observations``.
        sum_sq_residuals: ``Σ (μ − t)²`` over all data and outputs (with ``noise_std``).
        num_observations: number of scalar observations, data × outputs (with ``noise_std``).
        log_likelihood: ``log p(D | θ_MAP)`` when the noise is not fitted here.

    Returns:
        The scalar log marginal likelihood.

    Example:
        >>> e = torch.tensor([4.0, 1.0, 0.0], dtype=torch.float64)
        >>> z = laplace_log_marginal_likelihood(e, prior_precision=2.0, subnet_sq_norm=0.5,
        ...     noise_std=1.0, sum_sq_residuals=3.0, num_observations=10)
        >>> bool(torch.isfinite(z))
        True
    """
    eig = ggn_eigenvalues.clamp_min(0)
    prior = torch.as_tensor(prior_precision, dtype=eig.dtype, device=eig.device)
    if noise_std is not None:
        if sum_sq_residuals is None or num_observations is None:
            raise ValueError("noise_std given without sum_sq_residuals and num_observations: expected all three.")
        sigma2 = torch.as_tensor(noise_std, dtype=eig.dtype, device=eig.device) ** 2
        log_lik = -0.5 * num_observations * (LOG_2PI + torch.log(sigma2)) - 0.5 * sum_sq_residuals / sigma2
        curvature = eig / sigma2
    else:
        if log_likelihood is None:
            raise ValueError("Neither noise_std nor log_likelihood given: expected one of them.")
        log_lik = torch.as_tensor(log_likelihood, dtype=eig.dtype, device=eig.device)
        curvature = eig
    s = eig.numel()
    return (
        log_lik
        + 0.5 * s * torch.log(prior)
        - 0.5 * prior * subnet_sq_norm
        - 0.5 * torch.log(curvature + prior).sum()
    )


def fit_marglik(
    eig: torch.Tensor,
    curv: Curvature,
    sq_norm: torch.Tensor,
    *,
    prior: float | None,
    fitted_noise: bool,
    start: tuple[float, float],
    steps: int,
    lr: float,
) -> tuple[float, float | None, list[float]]:
    """Maximises the Laplace evidence over ``log λ`` and, for a fitted noise, ``log σ`` with Adam.

    Args:
        eig: eigenvalues of ``curv.ggn``.
        curv: the curvature statistics of the data.
        sq_norm: ``‖θ_MAP‖²`` over the subnet.

    Keyword Args:
        prior: a fixed ``λ`` (only ``σ`` is fitted), or ``None`` to fit it.
        fitted_noise: fit a homoscedastic ``σ`` (else the MAP variances form the likelihood).
        start: ``(λ₀, σ₀)``, where Adam starts.
        steps, lr: the Adam schedule.

    Returns:
        ``(λ, σ or None, history of log Z)``: the values of the last step's evaluation, one
        Adam step behind the optimiser (laplace-torch's ``log_marginal_likelihood(λ, σ)``
        stores the values it is evaluated at, which the authors' loop then keeps); with
        ``steps=0``, the start. ``history`` holds ``log Z`` at each evaluated point.
    """
    if prior == 0:
        # The evidence is improper without a prior; take σ at its maximum-likelihood value.
        sigma = math.sqrt(curv.sum_sq_residuals.item() / curv.num_observations) if fitted_noise else None
        return 0.0, sigma, []
    # Guards let the fit run under no_grad/inference_mode callers; clones leave inference tensors behind.
    with torch.inference_mode(False), torch.enable_grad():
        eig = eig.clone()
        stats = {
            "ggn_eigenvalues": eig,
            "subnet_sq_norm": sq_norm.clone(),
            "sum_sq_residuals": curv.sum_sq_residuals.clone(),
            "num_observations": curv.num_observations,
            "log_likelihood": curv.log_likelihood.clone(),
        }
        factory = {"dtype": torch.float64, "device": eig.device}
        start_prior, start_noise = start
        log_prior = torch.tensor(math.log(start_prior if prior is None else prior), **factory)
        log_sigma = torch.tensor(math.log(start_noise), **factory)
        free = ([log_prior] if prior is None else []) + ([log_sigma] if fitted_noise else [])
        for p in free:
            p.requires_grad_(True)

        def evidence():
            lam = torch.exp(log_prior)
            if fitted_noise:
                return laplace_log_marginal_likelihood(
                    stats["ggn_eigenvalues"], prior_precision=lam, subnet_sq_norm=stats["subnet_sq_norm"],
                    noise_std=torch.exp(log_sigma), sum_sq_residuals=stats["sum_sq_residuals"],
                    num_observations=stats["num_observations"],
                )
            return laplace_log_marginal_likelihood(
                stats["ggn_eigenvalues"], prior_precision=lam, subnet_sq_norm=stats["subnet_sq_norm"],
                log_likelihood=stats["log_likelihood"],
            )

        history = []
        kept = (log_prior.item(), log_sigma.item())
        if free:
            optimizer = torch.optim.Adam(free, lr=lr)
            for _ in range(steps):
                optimizer.zero_grad()
                kept = (log_prior.item(), log_sigma.item())
                value = evidence()
                history.append(value.item())
                (-value).backward()
                optimizer.step()
        if not history:
            with torch.no_grad():
                history.append(evidence().item())
    final_prior = math.exp(kept[0]) if prior is None else prior
    return final_prior, (math.exp(kept[1]) if fitted_noise else None), history


def validation_split(
    n: int, fraction: float, generator: torch.Generator, *, device: torch.device
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(train, held_out)`` indices of a random split holding out ``fraction`` of ``n`` rows.

    Raises:
        ValueError: if fewer than 2 rows leave nothing to train on.
    """
    n_val = max(1, round(fraction * n))
    if n - n_val < 1:
        raise ValueError(f"prior_precision='validation' needs at least 2 transitions to hold some out; got {n}.")
    order = torch.randperm(n, generator=generator).to(device)
    return order[n_val:], order[:n_val]


def select_prior_by_validation(
    train: Curvature,
    val: Curvature,
    *,
    grid: Sequence[float],
    noise_std_at,
    noise_multiplier: float,
) -> tuple[float, dict[float, float]]:
    """The grid value of ``λ`` with the lowest held-out linearised predictive NLL.

    One eigendecomposition ``G = Q E Qᵀ`` of the training GGN serves every candidate:
    ``H⁻¹ = Q diag(1/(E/s² + λ)) Qᵀ``, so ``J H⁻¹ Jᵀ = (JQ) diag(·) (JQ)ᵀ``.

    Args:
        train: curvature of the training share.
        val: curvature of the held-out share, with its kept Jacobian, means, variances and targets.

    Keyword Args:
        grid: the candidate prior precisions.
        noise_std_at: ``(eigenvalues of train.ggn, λ) -> σ or None``, the noise std to use at ``λ``.
        noise_multiplier: ``m`` of the posterior.

    Returns:
        ``(best λ, {λ: mean held-out NLL})``.
    """
    eig, q = torch.linalg.eigh(train.ggn)
    eig = eig.clamp_min(0)
    size, num_val, d = val.jacobian.shape
    projected = (val.jacobian.reshape(size, -1).double().T @ q).reshape(num_val, d, size)
    residual = (val.target - val.mean).double()
    aleatoric = torch.diag_embed(val.var.double())
    results = {}
    for prior in grid:
        noise_std = noise_std_at(eig, prior)
        weights = 1.0 / (eig / noise_scale(noise_std, noise_multiplier) ** 2 + prior)
        cov = (projected * weights) @ projected.mT + aleatoric
        chol = torch.linalg.cholesky(cov)
        white = torch.linalg.solve_triangular(chol, residual.unsqueeze(-1), upper=False).squeeze(-1)
        logdet = 2 * chol.diagonal(dim1=-2, dim2=-1).log().sum(-1)
        nll = 0.5 * (white.pow(2).sum(-1) + logdet + d * LOG_2PI)
        results[prior] = nll.mean().item()
    best = min(results, key=results.get)
    return best, results
