"""Subnetwork Laplace: a full-covariance Gaussian posterior over a few weights of the mean network.

The network is trained to its MAP estimate like any other model; afterwards a Gaussian
``N(θ_MAP, H⁻¹)`` is fitted over a subnetwork ``θ_sub`` of the weights that produce the mean
(the trunk and the mean rows of the output layer), with ``H`` the generalised Gauss–Newton
(GGN) curvature ``Σ_i J_iᵀ Λ_i J_i + λ I`` of the Gaussian likelihood and ``J_i = ∂μ/∂θ_sub``.

One module per step, each a set of plain functions on tensors:

- :mod:`.selection`: which mean-path weights form the subnet, and where they sit;
- :mod:`.jacobian`: the per-sample subnet Jacobian, without the full-parameter Jacobian;
- :mod:`.curvature`: the GGN, the posterior precision and its (jittered) Cholesky factor;
- :mod:`.hyperparameters`: prior precision and noise by marginal likelihood or validation;
- :mod:`.predictive`: the MC and linearised predictives;
- :mod:`.model`: :class:`SubnetLaplace`, the world model assembling them.
"""

from torchrl_bmbrl.models.laplace.hyperparameters import laplace_log_marginal_likelihood
from torchrl_bmbrl.models.laplace.model import SubnetLaplace

__all__ = ["SubnetLaplace", "laplace_log_marginal_likelihood"]
