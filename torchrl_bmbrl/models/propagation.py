"""The one propagation engine: how an imagined state moves one step through a Bayesian world model.

The imagined env (:class:`~torchrl_bmbrl.envs.BayesianModelEnv`, its ``propagation``; the config's
``exploration.policy.sampling`` / ``evaluation.policy.sampling``) and the planner
(:func:`~torchrl_bmbrl.solvers.imagined_returns`, its ``propagation``; the config's
``mpc.propagation`` / ``evaluation.solver.propagation``) both draw their next states from
:func:`propagate`, so a mode means one thing in both and a new mode is written once. The modes
are PETS's (Chua et al. 2018), over the model's ``N`` predicted Gaussians of a step (its
members or posterior samples):

- ``"ts1"``: each row picks a member at random at every step (trajectory sampling, TS1);
- ``"ts_inf"``: each row keeps the member it was given for the whole rollout (TS∞; the caller
  holds the members, and the posterior samples with :meth:`~torchrl_bmbrl.models.BayesianWorldModel.held_draw`);
- ``"mean"``: the predictive mean, no noise;
- ``"moments"``: a draw from the moment-matched Gaussian ``N(loc, epistemic_cov + diag(aleatoric_var))``
  (closed form for linearised Laplace), its diagonal (``covariance="diagonal"``, the authors') or
  the full covariance.

The trajectory-sampling modes draw from the picked member's Gaussian (``member_noise=True``, the
imagined env, as the authors) or follow its mean (``member_noise=False``, the planner: its reward
is a function of the state, and the aleatoric noise would only add variance to the ranking).

Example:
    >>> loc = torch.tensor([[[0.0], [10.0]]])  # one row, N = 2 members, D = 1
    >>> var = torch.ones(1, 2, 1)
    >>> propagate("mean", loc, var)
    tensor([[5.]])
    >>> propagate("ts_inf", loc, var, member=torch.tensor([1]), member_noise=False)
    tensor([[10.]])
"""

from __future__ import annotations

import torch

from torchrl_bmbrl.configs.checks import bad
from torchrl_bmbrl.models.base import PredictiveMoments

__all__ = ["COVARIANCES", "PROPAGATIONS", "assign_members", "check_propagation", "propagate"]

#: How an imagined state is propagated through the model (:func:`propagate`).
PROPAGATIONS = ("ts1", "ts_inf", "mean", "moments")
#: The covariance of ``"moments"``'s draw: the authors' diagonal, or with the epistemic correlations.
COVARIANCES = ("diagonal", "full")


def check_propagation(propagation: str, *, name: str = "propagation", covariance: str = "diagonal") -> None:
    """Raises ``ValueError`` naming ``propagation`` (as option ``name``) unless it is one of
    :data:`PROPAGATIONS`, or ``covariance`` unless it is one of :data:`COVARIANCES`.

    Example:
        >>> check_propagation("ts2", name="sampling")
        Traceback (most recent call last):
        ...
        ValueError: sampling='ts2': expected one of ('ts1', 'ts_inf', 'mean', 'moments').
    """
    if propagation not in PROPAGATIONS:
        bad(name, propagation, f"one of {PROPAGATIONS}")
    if covariance not in COVARIANCES:
        bad("moments_covariance", covariance, f"one of {COVARIANCES}")


def propagate(
    propagation: str,
    loc: torch.Tensor | None = None,
    var: torch.Tensor | None = None,
    *,
    moments: PredictiveMoments | None = None,
    member: torch.Tensor | None = None,
    member_noise: bool = True,
    covariance: str = "diagonal",
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Each row's next state ``[*batch, D]`` from the model's prediction of the step, as
    ``propagation`` says (module docstring).

    Random draws, in this order, from ``generator``: ``"ts1"``'s members (``randint(N, batch)``),
    then the noise (``randn`` of the next state's shape) of a trajectory-sampling mode with
    ``member_noise`` or of ``"moments"``; ``"mean"`` and ``"ts_inf"`` without noise draw nothing.

    Args:
        propagation: one of :data:`PROPAGATIONS`.
        loc: the ``N`` predicted means ``[*batch, N, D]`` (raw next states); ``"mean"`` and
            ``"moments"`` do not need them given ``moments``.
        var: their (aleatoric) variances, same shape; read by ``"moments"`` without ``moments``
            and by the trajectory-sampling modes with ``member_noise``.

    Keyword Args:
        moments: the step's closed-form :class:`~torchrl_bmbrl.models.PredictiveMoments`
            (linearised Laplace); without them ``"mean"`` and ``"moments"`` match the moments
            of the ``N`` Gaussians (:meth:`~torchrl_bmbrl.models.PredictiveMoments.from_samples`).
        member: ``"ts_inf"``'s held member of each row, ``[*batch]`` (an index into ``N``; a
            caller that predicted each row's own member only passes ``N = 1`` and zeros).
        member_noise: the trajectory-sampling modes draw from the member's Gaussian (``True``)
            or follow its mean (``False``).
        covariance: ``"moments"``'s, one of :data:`COVARIANCES`.
        generator: the source of the draws (``None``: torch's global generator).

    Raises:
        ValueError: an unknown ``propagation`` or ``covariance``, or ``"ts_inf"`` without ``member``.

    Example:
        >>> g = torch.Generator().manual_seed(0)
        >>> loc, var = torch.zeros(4, 3, 2), torch.ones(4, 3, 2)  # 4 rows, N = 3, D = 2
        >>> propagate("ts1", loc, var, generator=g).shape
        torch.Size([4, 2])
        >>> propagate("ts_inf", loc, var)
        Traceback (most recent call last):
        ...
        ValueError: member=None: expected each row's held member with propagation='ts_inf'.
    """
    check_propagation(propagation, covariance=covariance)
    if propagation in ("ts1", "ts_inf"):
        if propagation == "ts1":
            member = torch.randint(loc.shape[-2], loc.shape[:-2], generator=generator, device=loc.device)
        elif member is None:
            bad("member", member, "each row's held member with propagation='ts_inf'")
        pick = member.reshape(*loc.shape[:-2], 1, 1).expand(*loc.shape[:-2], 1, loc.shape[-1])
        own = loc.gather(-2, pick).squeeze(-2)
        if not member_noise:
            return own
        return _gaussian_draw(own, var.gather(-2, pick).squeeze(-2).sqrt(), generator)
    if propagation == "mean":
        # The moments' mean alone: no covariance to form.
        return moments.loc if moments is not None else loc.mean(-2)
    if moments is None:
        moments = PredictiveMoments.from_samples(loc, var)
    if covariance == "diagonal":
        std = (moments.epistemic_cov.diagonal(dim1=-2, dim2=-1) + moments.aleatoric_var).clamp_min(0).sqrt()
        return _gaussian_draw(moments.loc, std, generator)
    cov = moments.cov
    eye = torch.eye(cov.shape[-1], device=cov.device, dtype=cov.dtype)
    # A jitter relative to the mean variance, so that a near-singular covariance still factorises.
    chol, _ = torch.linalg.cholesky_ex(cov + 1e-8 * cov.diagonal(dim1=-2, dim2=-1).mean(-1)[..., None, None] * eye)
    noise = torch.randn(moments.loc.shape, generator=generator, device=cov.device, dtype=cov.dtype)
    return moments.loc + (chol @ noise.unsqueeze(-1)).squeeze(-1)


def _gaussian_draw(loc: torch.Tensor, std: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
    noise = torch.randn(loc.shape, generator=generator, device=loc.device, dtype=std.dtype)
    return loc + std * noise


def assign_members(rows: int, n: int, *, particles: int = 1, generator: torch.Generator | None = None,
                   device=None) -> tuple[torch.Tensor, torch.Tensor]:
    """TS∞'s member of each of ``rows`` particles, rows laid out as ``[..., particles]``.

    With ``particles`` a multiple of ``N``, every candidate's particles cover every member
    equally (stratified: its return is then the ensemble's average, not one member's, so the
    planner cannot select candidates for the member that happens to favour them); otherwise a
    random balanced assignment (each member gets ``rows / N`` particles, give or take one).

    Returns:
        ``(member [rows], order [rows])``: ``order[j]`` is the particle at position ``j`` of the
        members' interleaved layout, whose member is ``j % N``.

    Example:
        >>> assign_members(4, 2, particles=2)
        (tensor([0, 1, 0, 1]), tensor([0, 1, 2, 3]))
    """
    if particles % n == 0 and rows % particles == 0:
        member = torch.arange(rows, device=device) % n
        order = torch.argsort(member, stable=True).view(n, -1).T.reshape(-1)
        return member, order
    order = torch.randperm(rows, generator=generator, device=device)
    member = torch.empty(rows, dtype=torch.long, device=device)
    member[order] = torch.arange(rows, device=device) % n
    return member, order
