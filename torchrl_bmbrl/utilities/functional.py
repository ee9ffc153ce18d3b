"""Exploration utilities as plain tensor functions.

Every function takes the predictions of a Bayesian world model for a batch of ``(s, a)``
pairs: ``N`` diagonal Gaussians over the state change ``Δs`` (in the model's normalised
space), given by their means ``loc`` and variances ``var`` of shape ``[*batch, N, D]``.
The member/sample dimension is ``-2`` and the feature dimension ``-1``, as in TorchRL. Each
function returns one utility per ``(s, a)``, of shape ``[*batch]``.

Example:
    >>> import torch
    >>> from torchrl_bmbrl.utilities.functional import disagreement, jensen_renyi_divergence
    >>> loc = torch.tensor([[[0.0, 0.0], [2.0, 0.0]]])  # one (s, a), N = 2, D = 2
    >>> disagreement(loc)
    tensor([0.5000])
    >>> jensen_renyi_divergence(loc, torch.ones_like(loc))  # log 2 - log(1 + e^-1)
    tensor([0.3799])
"""

from __future__ import annotations

import contextlib
import math
import warnings
from typing import Literal

import torch

__all__ = [
    "disagreement",
    "epistemic_std",
    "gaussian_entropy",
    "jensen_renyi_divergence",
    "mutual_information",
    "prediction_error",
    "squash",
]


def _check_tensor(name: str, value) -> torch.Tensor:
    if not isinstance(value, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(value).__name__}.")
    if not value.is_floating_point():
        raise ValueError(f"{name} must be a floating-point tensor, got dtype {value.dtype}.")
    return value


_FINITE_CHECKS = [True]


@contextlib.contextmanager
def without_finite_checks():
    """A context in which the utilities take non-finite inputs without raising.

    :class:`~torchrl_bmbrl.utilities.transforms.UtilityReward` computes inside it: in an
    imagined step a diverged prediction becomes a non-finite utility, which the policy
    trainer drops with its transition (``DropNonFinite``) instead of ending the run, and no
    step pays the check's host synchronisation.
    """
    _FINITE_CHECKS.append(False)
    try:
        yield
    finally:
        _FINITE_CHECKS.pop()


def _check_finite(name: str, value: torch.Tensor) -> None:
    if not _FINITE_CHECKS[-1]:
        return
    finite = torch.isfinite(value)
    if not bool(finite.all()):
        num_bad = int((~finite).sum())
        raise ValueError(
            f"{name} contains {num_bad} non-finite value(s) (NaN or inf) out of "
            f"{value.numel()}; expected finite values."
        )


def _check_members(name: str, value, *, min_members: int) -> torch.Tensor:
    """Validates a ``[*batch, N, D]`` tensor of per-member predictions."""
    value = _check_tensor(name, value)
    if value.ndim < 2:
        raise ValueError(
            f"{name} must have shape [*batch, N, D] (members at dim -2, features at dim -1), "
            f"got shape {tuple(value.shape)}."
        )
    if value.shape[-2] < min_members:
        raise ValueError(
            f"{name} has N={value.shape[-2]} member(s)/sample(s) at dim -2 "
            f"(shape {tuple(value.shape)}); expected N >= {min_members}."
        )
    if value.shape[-1] < 1:
        raise ValueError(f"{name} has no features at dim -1 (shape {tuple(value.shape)}).")
    _check_finite(name, value)
    return value


def _check_same_shape(name: str, value: torch.Tensor, ref_name: str, ref: torch.Tensor):
    if value.shape != ref.shape:
        raise ValueError(
            f"{name} has shape {tuple(value.shape)}, expected the shape of {ref_name}, "
            f"{tuple(ref.shape)}."
        )


def _check_positive(name: str, value: torch.Tensor, *, strict: bool) -> None:
    bad = value <= 0 if strict else value < 0
    if bool(bad.any()):
        bound = "> 0" if strict else ">= 0"
        raise ValueError(
            f"{name} must be {bound} everywhere, got minimum {float(value.min()):.6g}."
        )


def jensen_renyi_divergence(
    loc: torch.Tensor,
    var: torch.Tensor,
    *,
    decay: float | None = None,
    max_logvar: float = -1.0,
) -> torch.Tensor:
    r"""Jensen–Rényi divergence (α = 2) of an equal-weight mixture of diagonal Gaussians.

    The utility of MAX (Shyam et al. 2019). With ``p = (1/N) Σ_i N(μ_i, Σ_i)``, the order-2
    Rényi entropy ``H₂(p) = −log ∫ p²`` has a closed form for Gaussian mixtures:

    .. math::

        H_2(p) = -\log \frac{1}{N^2} \sum_{i,j} \mathcal{N}(\mu_i; \mu_j, \Sigma_i + \Sigma_j),
        \qquad H_2(\mathcal{N}_i) = \tfrac{D}{2}\log 4\pi + \tfrac12 \log|\Sigma_i|,

    and ``JRD = H₂(p) − (1/N) Σ_i H₂(N_i)``. The ``N²`` pair terms are combined with
    log-sum-exp, so far-apart members do not underflow. Memory is ``O(batch · N² · D)``.

    The divergence is 0 for identical members and ≥ 0 whenever the members share one
    covariance. It is *not* non-negative in general: a very narrow member next to a wide one
    (same mean) gives a negative value, because ``H₂`` with α > 1 is not concave. The
    ``decay`` option, which pulls all variances towards one value, limits this.

    Args:
        loc: member means ``μ_i``, shape ``[*batch, N, D]``, N >= 2.
        var: member variances (diagonal of ``Σ_i``), same shape, > 0.

    Keyword Args:
        decay: if given, MAX's variance shrinkage
            ``var ← e^{max_logvar} − decay · (e^{max_logvar} − var)`` is applied first
            (MAX uses 0.1), a value in ``[0, 1]``; ``None`` (default) uses ``var`` as is.
        max_logvar: the log-variance the shrinkage pulls towards (default −1, the upper
            soft bound of the models' log-variance). Only used with ``decay``.

    Returns:
        The divergence, shape ``[*batch]``, in nats.

    Raises:
        ValueError: for N < 2, mismatched shapes, non-finite or non-positive variances, or
            ``decay`` outside ``[0, 1]``.

    Example:
        >>> loc = torch.zeros(4, 8, 3)  # 4 inputs, 8 identical members, D = 3
        >>> jensen_renyi_divergence(loc, torch.ones_like(loc)).abs().max() < 1e-6
        tensor(True)
    """
    loc = _check_members("loc", loc, min_members=2)
    var = _check_tensor("var", var)
    _check_same_shape("var", var, "loc", loc)
    _check_finite("var", var)
    if decay is not None:
        if not 0.0 <= decay <= 1.0:
            raise ValueError(f"decay={decay!r}, expected a value in [0, 1] or None.")
        if not math.isfinite(max_logvar):
            raise ValueError(f"max_logvar={max_logvar!r}, expected a finite value.")
        var_max = math.exp(max_logvar)
        var = var_max - decay * (var_max - var)
    _check_positive("var" if decay is None else "the decayed var", var, strict=True)

    num_members, dim = loc.shape[-2], loc.shape[-1]
    # Pair (i, j) on dims (-3, -2): [*batch, N, N, D].
    diff = loc.unsqueeze(-2) - loc.unsqueeze(-3)
    pair_var = var.unsqueeze(-2) + var.unsqueeze(-3)
    # Two separate reductions and the 2π constant outside: half the passes over N²·D floats.
    log_pair = -0.5 * (
        (diff.square() / pair_var).sum(-1) + pair_var.log().sum(-1) + dim * math.log(2 * math.pi)
    )
    log_integral = torch.logsumexp(log_pair.flatten(-2), dim=-1) - 2 * math.log(num_members)
    mixture_entropy = -log_integral
    member_entropy = 0.5 * dim * math.log(4 * math.pi) + 0.5 * torch.log(var).sum(-1)
    return mixture_entropy - member_entropy.mean(-1)


def _log_det(matrix: torch.Tensor, jitter: float) -> torch.Tensor:
    """``log|matrix + jitter·I|`` of symmetric PSD matrices, robust to rounding.

    Computed in float64 (the input is cast back), because with jitter 1e-6 the condition
    number can reach ~1e6, where float32 loses the small eigenvalues. Cholesky first; the
    matrices it rejects (rounding made them slightly indefinite) fall back to eigenvalues
    clamped at ``jitter``.
    """
    work = matrix.to(torch.float64)
    eye = torch.eye(work.shape[-1], dtype=work.dtype, device=work.device)
    work = 0.5 * (work + work.transpose(-1, -2)) + jitter * eye
    chol, info = torch.linalg.cholesky_ex(work)
    log_det = 2 * chol.diagonal(dim1=-2, dim2=-1).log().sum(-1)
    failed = info != 0
    if bool(failed.any()):
        eigvals = torch.linalg.eigvalsh(work[failed]).clamp_min(max(jitter, 1e-300))
        log_det = log_det.clone()
        log_det[failed] = eigvals.log().sum(-1)
    return log_det.to(matrix.dtype)


def gaussian_entropy(
    loc: torch.Tensor | None = None,
    var: torch.Tensor | None = None,
    *,
    cov: torch.Tensor | None = None,
    covariance: Literal["diagonal", "full"] = "diagonal",
    include_aleatoric: bool = False,
    jitter: float = 1e-6,
    form: Literal["entropy", "logdet"] = "entropy",
    unbiased: bool = True,
) -> torch.Tensor:
    r"""Entropy of the moment-matched Gaussian of a model's predictions (the paper's utility).

    From samples (``loc``, ensembles / MC-dropout / Laplace MC): the members are replaced by
    one Gaussian with the mixture's mean ``μ_M = (1/N) Σ_i μ_i`` and covariance

    .. math::

        \Sigma_M = \frac1N \sum_i \mu_i \mu_i^\top - \mu_M \mu_M^\top
        \;\Big[ + \operatorname{diag}\big(\tfrac1N \textstyle\sum_i \sigma_i^2\big)
        \text{ if include\_aleatoric} \Big]

    (the epistemic part uses the biased ``1/N`` estimator, as a moment match does). From a
    given covariance (``cov``, e.g. the linearised Laplace ``J H⁻¹ Jᵀ``) that matrix is
    used directly, plus ``diag(mean_i var_i)`` if ``include_aleatoric``.

    ``covariance="diagonal"`` keeps only the diagonal: ``log|Σ| = Σ_d log Σ_dd`` (the
    authors' code, cheap, no coupling between dimensions). ``"full"`` takes the log-det of
    the whole matrix. A jitter is added to the diagonal in both cases, so identical members
    give a finite (very negative) value and both variants agree on diagonal matrices.

    Sign: the entropy grows with ``+log|Σ|`` (the paper prints ``−log|·|``, a typo);
    exploration maximises it.

    Singular covariances: the sample covariance of N members has rank ≤ N − 1, so with
    ``covariance="full"`` and ``N <= D`` it is singular; the result is then
    ``≈ (D − N + 1) · log(jitter)`` plus the log-volume of the span of the members, i.e.
    dominated by the jitter (it still ranks inputs by their spread within that span). A
    warning is issued. Use ``"diagonal"`` or more members in that case.

    Args:
        loc: member/sample means ``[*batch, N, D]``, N >= 2. Not with ``cov``.
        var: member/sample variances, the shape of ``loc``; only with
            ``include_aleatoric=True``. With ``cov`` it may also be ``[*batch, D]``, or
            ``[*batch, N, D]`` with any N >= 1 (averaged over dim -2).

    Keyword Args:
        cov: a covariance ``[*batch, D, D]`` (closed-form predictive), instead of ``loc``.
        covariance: ``"diagonal"`` (default) or ``"full"``.
        include_aleatoric: add the mean aleatoric variance to the diagonal (default False:
            epistemic only, the paper's homoscedastic-noise utility).
        jitter: added to the diagonal before the logarithm, >= 0 (default 1e-6).
        form: ``"entropy"`` (default) returns the differential entropy
            ``½ log|2πe Σ| = (D/2) log(2πe) + ½ log|Σ|`` in nats, which with the diagonal
            covariance is the authors' utility ``½ (D (1 + log 2π) + Σ_d log var_d)`` before
            their squash; ``"logdet"`` returns ``log|Σ|``, the paper's printed
            ``log|J H⁻¹ Jᵀ|`` (an affine map of the entropy, same ranking, but a different
            scale for :func:`squash`).
        unbiased: divide the samples' epistemic (co)variance by ``N − 1`` (default, the
            authors') rather than ``N``.

    Returns:
        Shape ``[*batch]``.

    Raises:
        ValueError: for missing/duplicate inputs, N < 2, mismatched shapes, non-finite
            values, negative variances or jitter, or unknown ``covariance``/``form``.

    Example:
        >>> cov = torch.diag(torch.tensor([1.0, 4.0]))
        >>> gaussian_entropy(cov=cov, covariance="full", jitter=0.0, form="logdet")
        tensor(1.3863)
    """
    if covariance not in ("diagonal", "full"):
        raise ValueError(f"covariance={covariance!r}, expected 'diagonal' or 'full'.")
    if form not in ("entropy", "logdet"):
        raise ValueError(f"form={form!r}, expected 'entropy' or 'logdet'.")
    if not (math.isfinite(jitter) and jitter >= 0):
        raise ValueError(f"jitter={jitter!r}, expected a finite value >= 0.")
    if (loc is None) == (cov is None):
        raise ValueError(
            "gaussian_entropy needs exactly one of loc (samples) and cov (a covariance), got "
            f"loc={'None' if loc is None else 'a tensor'}, "
            f"cov={'None' if cov is None else 'a tensor'}."
        )
    if var is not None and not include_aleatoric:
        raise ValueError(
            "var was given but include_aleatoric=False, so it would be ignored: pass "
            "include_aleatoric=True to add the aleatoric variance, or drop var."
        )
    if include_aleatoric and var is None:
        raise ValueError("include_aleatoric=True needs var, got var=None.")

    if cov is not None:
        cov = _check_tensor("cov", cov)
        if cov.ndim < 2 or cov.shape[-1] != cov.shape[-2] or cov.shape[-1] < 1:
            raise ValueError(f"cov must have shape [*batch, D, D], got {tuple(cov.shape)}.")
        _check_finite("cov", cov)
        batch_shape, dim = cov.shape[:-2], cov.shape[-1]
        if covariance == "full":
            full_cov, diag_var = cov, None
        else:
            full_cov, diag_var = None, cov.diagonal(0, -2, -1)
    else:
        loc = _check_members("loc", loc, min_members=2)
        batch_shape, dim = loc.shape[:-2], loc.shape[-1]
        dev = loc - loc.mean(-2, keepdim=True)
        count = loc.shape[-2] - 1 if unbiased else loc.shape[-2]
        # Centred deviations rather than E[μμᵀ] − μ_M μ_Mᵀ: same value, no cancellation.
        if covariance == "full":
            full_cov, diag_var = dev.transpose(-1, -2) @ dev / count, None
            if loc.shape[-2] <= dim:
                warnings.warn(
                    f"gaussian_entropy(covariance='full'): N={loc.shape[-2]} samples for "
                    f"D={dim} features, so the sample covariance (rank <= N - 1) is singular "
                    "and its log-det is dominated by the jitter.",
                    stacklevel=2,
                )
        else:
            full_cov, diag_var = None, dev.square().sum(-2) / count

    if include_aleatoric:
        var = _check_tensor("var", var)
        if loc is not None:
            _check_same_shape("var", var, "loc", loc)
            aleatoric = var.mean(-2)
        elif var.shape == (*batch_shape, dim):
            aleatoric = var
        elif var.ndim == len(batch_shape) + 2 and var.shape[:-2] == batch_shape and (
            var.shape[-1] == dim
        ):
            aleatoric = var.mean(-2)
        else:
            raise ValueError(
                f"var has shape {tuple(var.shape)}, expected [*batch, D] = "
                f"{(*batch_shape, dim)} or [*batch, N, D] to go with cov of shape "
                f"{tuple(cov.shape)}."
            )
        _check_finite("var", var)
        _check_positive("var", var, strict=False)
        if full_cov is not None:
            full_cov = full_cov + torch.diag_embed(aleatoric)
        else:
            diag_var = diag_var + aleatoric

    if full_cov is not None:
        log_det = _log_det(full_cov, jitter)
    else:
        # A covariance's diagonal is >= 0; clamp only the rounding of a given cov.
        log_det = torch.log(diag_var.clamp_min(0) + jitter).sum(-1)
    if form == "logdet":
        return log_det
    return 0.5 * (dim * math.log(2 * math.pi * math.e) + log_det)


def mutual_information(
    loc: torch.Tensor | None = None,
    var: torch.Tensor | None = None,
    *,
    cov: torch.Tensor | None = None,
    covariance: Literal["diagonal", "full"] = "diagonal",
    unbiased: bool = True,
) -> torch.Tensor:
    r"""BALD: the information the next state carries about the model, ``H[p(Δs)] − E_θ H[p(Δs | θ)]``.

    The predictive entropy is that of the moment-matched Gaussian (epistemic plus mean
    aleatoric covariance), the expected conditional entropy the mean entropy of the members'
    own Gaussians, so that noise the model predicts does not count as novelty:

    .. math::

        I = 	frac12 \logig|\Sigma_{epi} + \operatorname{diag}(ar\sigma^2)ig|
            - 	frac1N \sum_i 	frac12 \sum_d \log \sigma^2_{i,d}

    With equal member variances and ``covariance="diagonal"`` it is
    ``½ Σ_d log(1 + Σ_epi,dd / σ²_d)``: the epistemic variance relative to the noise, where
    :func:`gaussian_entropy` (epistemic only) takes it in absolute units. It is ``≥ 0`` and ``0``
    for members that agree. The moment match bounds the mixture's entropy from above, so this is
    an upper bound of the mixture's mutual information.

    Args:
        loc: member/sample means ``[*batch, N, D]``, N >= 2. Not with ``cov``.
        var: the members' (aleatoric) variances ``[*batch, N, D]``; with ``cov``, ``[*batch, D]``
            or ``[*batch, N, D]`` (any N >= 1). Required, > 0.

    Keyword Args:
        cov: a closed-form epistemic covariance ``[*batch, D, D]`` (linearised Laplace),
            instead of ``loc``.
        covariance: ``"diagonal"`` (default) or ``"full"`` (the log-det of the whole matrix).
        unbiased: the samples' epistemic (co)variance over ``N − 1`` (default) or ``N``.

    Returns:
        Shape ``[*batch]``, in nats.

    Raises:
        ValueError: for missing inputs, both ``loc`` and ``cov``, N < 2, mismatched shapes,
            non-finite values or non-positive variances.

    Example:
        >>> loc = torch.tensor([[0.0], [2.0]])  # two members, 1-D: epistemic variance 2 (unbiased)
        >>> mutual_information(loc, torch.ones_like(loc))  # ½ log(1 + 2 / 1)
        tensor(0.5493)
    """
    if covariance not in ("diagonal", "full"):
        raise ValueError(f"covariance={covariance!r}, expected 'diagonal' or 'full'.")
    if (loc is None) == (cov is None):
        raise ValueError(
            "mutual_information needs exactly one of loc (samples) and cov (a covariance), got "
            f"loc={'None' if loc is None else 'a tensor'}, cov={'None' if cov is None else 'a tensor'}."
        )
    if var is None:
        raise ValueError("mutual_information needs the members' variances var, got var=None.")
    var = _check_tensor("var", var)
    _check_finite("var", var)
    _check_positive("var", var, strict=True)
    if cov is not None:
        cov = _check_tensor("cov", cov)
        if cov.ndim < 2 or cov.shape[-1] != cov.shape[-2]:
            raise ValueError(f"cov must have shape [*batch, D, D], got {tuple(cov.shape)}.")
        _check_finite("cov", cov)
        batch_shape, dim = cov.shape[:-2], cov.shape[-1]
        if var.shape == (*batch_shape, dim):
            var = var.unsqueeze(-2)
        elif not (var.ndim == len(batch_shape) + 2 and var.shape[:-2] == batch_shape and var.shape[-1] == dim):
            raise ValueError(
                f"var has shape {tuple(var.shape)}, expected [*batch, D] = {(*batch_shape, dim)} or "
                f"[*batch, N, D] to go with cov of shape {tuple(cov.shape)}."
            )
        epistemic = cov if covariance == "full" else cov.diagonal(0, -2, -1)
    else:
        loc = _check_members("loc", loc, min_members=2)
        _check_same_shape("var", var, "loc", loc)
        dev = loc - loc.mean(-2, keepdim=True)
        count = loc.shape[-2] - 1 if unbiased else loc.shape[-2]
        epistemic = dev.transpose(-1, -2) @ dev / count if covariance == "full" else dev.square().sum(-2) / count
    aleatoric = var.mean(-2)
    conditional = var.double().log().sum(-1).mean(-1)
    if covariance == "full":
        total = _log_det(epistemic + torch.diag_embed(aleatoric), 0.0).double()
    else:
        total = torch.log(epistemic.double().clamp_min(0) + aleatoric.double()).sum(-1)
    return (0.5 * (total - conditional)).to(var.dtype)


def disagreement(loc: torch.Tensor) -> torch.Tensor:
    """Ensemble disagreement (Pathak et al. 2019): ``mean_d Var_i μ_{i,d}``.

    The variance over members uses ``1/N`` (the moment-matched epistemic variance, as in
    :func:`gaussian_entropy`); multiply by ``N / (N − 1)`` for the unbiased estimator.

    Args:
        loc: member/sample means ``[*batch, N, D]``, N >= 2.

    Returns:
        Shape ``[*batch]``.

    Raises:
        ValueError: for N < 2 or non-finite values.

    Example:
        >>> disagreement(torch.tensor([[1.0, 0.0], [3.0, 0.0]]))
        tensor(0.5000)
    """
    loc = _check_members("loc", loc, min_members=2)
    return (loc - loc.mean(-2, keepdim=True)).square().mean(-2).mean(-1)


def epistemic_std(loc: torch.Tensor | None = None, *, var: torch.Tensor | None = None) -> torch.Tensor:
    """The epistemic std of a prediction: the RMS over dims of the std of the ``N`` means,
    ``sqrt(mean_d Var_i μ_{i,d})`` (``1/N`` variance: the square root of :func:`disagreement`).

    The one definition of the uncertainty that pessimistic solvers subtract (MOPO's ``u``):
    :class:`~torchrl_bmbrl.utilities.UncertaintyPenalty` on an imagined step's normalised
    state changes, and :func:`~torchrl_bmbrl.solvers.mpc.epistemic_std` in a planner's
    rollouts. Unchecked, so that a rollout gone non-finite is penalised, not stopped.

    Args:
        loc: member/sample means ``[*batch, N, D]``.

    Keyword Args:
        var: instead of ``loc``, the per-dim epistemic variance ``[*batch, D]`` (a closed-form
            predictive's diagonal).

    Returns:
        Shape ``[*batch]``.

    Example:
        >>> epistemic_std(torch.tensor([[1.0, 0.0], [3.0, 0.0]]))  # sqrt(mean(1, 0))
        tensor(0.7071)
        >>> epistemic_std(var=torch.tensor([1.0, 0.0]))
        tensor(0.7071)
    """
    if (loc is None) == (var is None):
        raise ValueError("epistemic_std: expected exactly one of loc (the N means) and var (their variance).")
    if var is None:
        var = (loc - loc.mean(-2, keepdim=True)).square().mean(-2)
    return var.mean(-1).clamp_min(0).sqrt()


def prediction_error(loc: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Prediction error of the mean prediction (PERX): ``Σ_d (mean_i μ_{i,d} − target_d)²``.

    A reactive utility: it needs the observed next state. Both arguments are in the model's
    normalised ``Δs`` space.

    Args:
        loc: member/sample means ``[*batch, N, D]``, N >= 1 (a deterministic model is fine).
        target: the normalised true ``Δs``, ``[*batch, D]``.

    Returns:
        Shape ``[*batch]``.

    Raises:
        ValueError: for mismatched shapes or non-finite values.

    Example:
        >>> prediction_error(torch.tensor([[1.0, 0.0], [3.0, 0.0]]), torch.tensor([0.0, 1.0]))
        tensor(5.)
    """
    loc = _check_members("loc", loc, min_members=1)
    target = _check_tensor("target", target)
    expected = (*loc.shape[:-2], loc.shape[-1])
    if target.shape != expected:
        raise ValueError(
            f"target has shape {tuple(target.shape)}, expected [*batch, D] = {expected} to go "
            f"with loc of shape {tuple(loc.shape)}."
        )
    _check_finite("target", target)
    return (loc.mean(-2) - target).square().sum(-1)


def squash(u: torch.Tensor, *, scale: float = 3.5, temperature: float = 100.0) -> torch.Tensor:
    """Squashes a utility into ``(0, scale)``: ``scale · sigmoid(u / temperature)``.

    The authors' transform of the entropy utility, which keeps SAC's rewards bounded. It is
    monotone, so it does not change how inputs rank.

    Args:
        u: utilities, any shape.

    Keyword Args:
        scale: the upper bound, > 0 (default 3.5).
        temperature: the input scale, > 0 (default 100).

    Raises:
        ValueError: for a non-positive or non-finite ``scale`` or ``temperature``.

    Example:
        >>> squash(torch.tensor([0.0]))
        tensor([1.7500])
    """
    check_squash_args(scale=scale, temperature=temperature)
    return scale * torch.sigmoid(u / temperature)


def check_squash_args(*, scale: float, temperature: float) -> None:
    """Raises ``ValueError`` unless ``scale`` and ``temperature`` are finite and > 0."""
    for name, value in (("scale", scale), ("temperature", temperature)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ValueError(f"squash {name}={value!r}, expected a finite number > 0.")
