"""Subnetwork Laplace: a full-covariance Gaussian posterior over a few weights of the mean network.

The network is trained to its MAP estimate like any other model; afterwards a Gaussian
``N(θ_MAP, H⁻¹)`` is fitted over a subnetwork ``θ_sub`` of the weights that produce the mean
(the trunk and the mean rows of the output layer), with ``H`` the generalised Gauss–Newton
(GGN) curvature ``Σ_i J_iᵀ Λ_i J_i + λ I`` of the Gaussian likelihood and ``J_i = ∂μ/∂θ_sub``.

The subnet Jacobian never goes through the full-parameter Jacobian. For a linear layer
``z = W x + b``, ``∂μ/∂W_ij = (∂μ/∂z_i) · x_j``: one forward pass records every layer's input
and activation derivative, one analytic backward pass propagates ``G_l = ∂μ/∂z_l`` layer by
layer (``G_l = (G_{l+1} W_{l+1}) ⊙ act'(z_l)``), and each selected weight's column is a product
of one column of ``G_l`` with one recorded input feature.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from typing import Sequence

import torch
from tensordict import TensorDictBase
from torch import nn

from torchrl_bmbrl.models.base import BayesianWorldModel, check_hidden_sizes, check_num_samples, gaussian_nll

logger = logging.getLogger(__name__)

_SELECTIONS = ("magnitude", "layer_normalized_magnitude")
_PREDICTIVES = ("mc", "linearized")
_NOISES = ("fitted", "predicted")
_PRIOR_MODES = ("marglik", "validation")
_OBJECTIVES = ("nll", "map")
_LOG_2PI = math.log(2 * math.pi)
# Progressive Cholesky jitter: ``jitter · mean(diag H) · 10^k`` for k = 0 .. _JITTER_TRIES - 1.
_JITTER_TRIES = 8
_POSTERIOR_BUFFERS = ("subnet_index", "posterior_mean", "posterior_scale_tril")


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
        log_lik = -0.5 * num_observations * (_LOG_2PI + torch.log(sigma2)) - 0.5 * sum_sq_residuals / sigma2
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


@dataclasses.dataclass
class _LayerSubnet:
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
class _Layout:
    size: int
    layers: list[_LayerSubnet]
    lowest: int  # the lowest layer holding subnet entries


@dataclasses.dataclass
class _Curvature:
    """Sufficient statistics of a data set for the posterior and its hyperparameters."""

    ggn: torch.Tensor  # Σ JᵀΛJ (Λ = I for a fitted homoscedastic noise), float64 [S, S]
    sum_sq_residuals: torch.Tensor
    log_likelihood: torch.Tensor  # under the predicted (MAP) variances
    num_observations: int
    jacobian: torch.Tensor | None = None  # [S, B, D], kept for validation
    mean: torch.Tensor | None = None
    var: torch.Tensor | None = None
    target: torch.Tensor | None = None


class SubnetLaplace(BayesianWorldModel):
    """Subnetwork Laplace approximation over the state change ``Δs``.

    One :class:`GaussianMLP` is trained to its MAP estimate with the Gaussian NLL. After the
    MAP epochs, :meth:`fit` fits a Gaussian posterior ``N(θ_MAP, H⁻¹)`` over ``subnet_size``
    weights of the **mean** network (the hidden layers and the output rows producing the
    mean; the log-variance rows stay at MAP), with the GGN precision
    ``H = Σ_i J_iᵀ Λ_i J_i + λ I`` in float64 and its Cholesky factor. Only the subnet
    weights are Bayesian; every other weight stays at its MAP value.

    Subnet choice: the ``subnet_size`` largest ``|θ_MAP|`` over the mean network
    (``"magnitude"``, the authors' choice), or the largest ``|θ| / rms(θ_tensor)``, each weight
    and bias tensor normalised by the root mean square of its own mean-path entries
    (``"layer_normalized_magnitude"``). Global magnitude tends to put most of the subnet in
    the first layer, whose fan-in is small and weights large; normalising spreads it over the
    layers roughly in proportion to their size.

    Noise: ``"fitted"`` (default, the authors' laplace-torch route) uses a homoscedastic
    ``Λ = I/σ²`` with ``σ`` fitted by the Laplace marginal likelihood (always; jointly with ``λ``
    when ``prior_precision="marglik"``); ``"predicted"`` uses the MAP variance head,
    ``Λ_i = diag(1/σ²_MAP(x_i))``. ``noise_multiplier`` ``m`` scales that noise when forming the
    posterior, ``H = Σ JᵀΛJ / m² + λ I``, after the fit: the authors' code multiplies the fitted
    ``σ`` by 5, which widens the posterior.

    Prior precision ``λ``: a float (fixed), ``"marglik"`` (Adam on ``log λ``, ``log σ`` for
    ``marglik_steps`` steps at ``marglik_lr``, each step ``O(S)`` given the GGN eigenvalues,
    starting from ``marglik_init = (λ₀, σ₀)``, the authors' ``(5, 1)``; with
    ``marglik_carry_over`` every later fit starts from the values the previous one found, as
    the authors' refits do), or ``"validation"``: :meth:`fit` holds a random
    ``validation_fraction`` of the data out of the MAP training, builds the GGN on the rest,
    and keeps the value of ``prior_precision_grid`` with the lowest held-out linearised
    predictive NLL (``N(μ_MAP, J H⁻¹ Jᵀ + diag σ²_MAP)``; one eigendecomposition serves the
    whole grid); the final posterior's GGN then uses all the data. Held-out points must be
    unseen by the MAP: on training points the variance head already explains the residuals
    and the NLL would always prefer the strongest prior.

    Predictive: ``"mc"`` (default) draws ``num_samples`` subnet samples
    ``θ_sub = θ_MAP + L⁻ᵀ ε`` (fresh ``ε`` from the global RNG at every call) and evaluates them
    all in one vectorised pass, each layer adding a sparse correction for the sampled weights
    to the shared MAP matmul. The variance head is evaluated on the MAP trunk, so every sample
    carries the MAP variance: the posterior is over the mean function only, as in the GGN and
    the linearised predictive. ``"linearized"`` gives the closed form in
    :meth:`predict_moments` (loc = MAP mean, ``epistemic_cov = J H⁻¹ Jᵀ``, aleatoric = MAP
    variance) and, for sample-based consumers, ``num_samples`` draws of the linearised network
    ``μ_MAP + J (θ_sub − θ_MAP)``, whose marginals are exactly ``N(μ_MAP, J H⁻¹ Jᵀ)``;
    :meth:`forward` then also writes ``(prediction_key, "delta_epistemic_cov")``. The
    predictive can be switched on a fitted model (``model.predictive = "linearized"``).

    Objective: ``"nll"`` (default) trains the MAP network with the mean Gaussian NLL of every
    model; ``"map"`` with the log joint of the authors' LapMCRenyi, per minibatch of ``B`` out
    of ``n`` transitions ``Σ_batch ½((μ − t)²/σ² + log σ²) + (B/n) · λ/2 · ‖θ‖²``, with ``λ``
    the current prior precision (the carried-over fitted value, or ``λ₀`` before any fit).

    Predictions before a posterior exists raise a ``RuntimeError`` rather than silently
    returning a MAP network with no epistemic uncertainty. Predictions do not track gradients.
    The posterior (subnet indices, ``θ_MAP`` over it, the Cholesky factor, ``λ`` and ``σ``) is held
    in buffers, so ``state_dict()`` / ``load_state_dict()`` round-trip it, also into a fresh model.

    Args:
        observation_dim: size of the state.
        action_dim: size of the action.

    Keyword Args:
        num_samples: ``N`` samples per prediction (default 32).
        hidden_sizes: hidden widths (default 4 × 512).
        activation: hidden activation, applied elementwise (default SiLU).
        min_logvar, max_logvar: soft bounds of the log-variance in normalised space.
        subnet_size: ``S``, the number of Bayesian weights (default 1000).
        subnet_selection: ``"magnitude"`` or ``"layer_normalized_magnitude"``.
        include_biases: whether biases may enter the subnet.
        prior_precision: a non-negative float, ``"marglik"`` (default) or ``"validation"``.
        predictive: ``"mc"`` or ``"linearized"``.
        noise: ``"fitted"`` or ``"predicted"``.
        noise_multiplier: ``m > 0`` applied to the noise in the posterior (default 1).
        jitter: relative diagonal jitter tried when the Cholesky of ``H`` fails, grown ×10
            per attempt; 0 disables the retries.
        marglik_steps, marglik_lr: the Adam schedule of the marginal-likelihood fit.
        marglik_init: ``(λ₀, σ₀)``, where the marginal-likelihood fit starts (default ``(5, 1)``).
        marglik_carry_over: start each later fit from the last fitted ``(λ, σ)`` (default True).
        objective: ``"nll"`` or ``"map"``, the MAP training loss (see above).
        prior_precision_grid: the candidates of ``prior_precision="validation"``.
        validation_fraction: the held-out share of ``prior_precision="validation"``.
        chunk_size: inputs per Jacobian chunk (bounds the memory, ``S · chunk · D`` floats).
        **kwargs: keys, device and dtype, see :class:`BayesianWorldModel`.

    Example:
        >>> from tensordict import TensorDict
        >>> model = SubnetLaplace(3, 1, num_samples=8, hidden_sizes=(16, 16), subnet_size=50)
        >>> data = TensorDict({"observation": torch.randn(64, 3), "action": torch.randn(64, 1),
        ...                    ("next", "observation"): torch.randn(64, 3)}, [64])
        >>> losses = model.fit(data, epochs=2, batch_size=32)
        >>> model.predict(torch.randn(5, 3), torch.randn(5, 1)).loc.shape
        torch.Size([5, 8, 3])
        >>> model.predictive = "linearized"
        >>> model.predict_moments(torch.randn(5, 3), torch.randn(5, 1)).epistemic_cov.shape
        torch.Size([5, 3, 3])
    """

    def __init__(
        self,
        observation_dim: int,
        action_dim: int,
        *,
        num_samples: int = 32,
        hidden_sizes: Sequence[int] = (512, 512, 512, 512),
        activation: str = "silu",
        min_logvar: float = -5.0,
        max_logvar: float = -1.0,
        subnet_size: int = 1000,
        subnet_selection: str = "magnitude",
        include_biases: bool = True,
        prior_precision: float | str = "marglik",
        predictive: str = "mc",
        noise: str = "fitted",
        noise_multiplier: float = 1.0,
        jitter: float = 1e-10,
        marglik_steps: int = 50,
        marglik_lr: float = 0.1,
        marglik_init: Sequence[float] = (5.0, 1.0),
        marglik_carry_over: bool = True,
        objective: str = "nll",
        prior_precision_grid: Sequence[float] = tuple(10.0 ** (k / 2) for k in range(-6, 11)),
        validation_fraction: float = 0.1,
        chunk_size: int = 1024,
        **kwargs,
    ):
        check_num_samples(num_samples)
        hidden_sizes = check_hidden_sizes(hidden_sizes)
        if not isinstance(subnet_size, int) or isinstance(subnet_size, bool) or subnet_size < 1:
            raise ValueError(f"subnet_size={subnet_size!r}: expected a positive integer.")
        if subnet_selection not in _SELECTIONS:
            raise ValueError(f"subnet_selection={subnet_selection!r}: expected one of {_SELECTIONS}.")
        if noise not in _NOISES:
            raise ValueError(f"noise={noise!r}: expected one of {_NOISES}.")
        if isinstance(prior_precision, str):
            if prior_precision not in _PRIOR_MODES:
                raise ValueError(
                    f"prior_precision={prior_precision!r}: expected a float >= 0 or one of {_PRIOR_MODES}."
                )
        elif isinstance(prior_precision, bool) or not (
            isinstance(prior_precision, (int, float)) and math.isfinite(prior_precision) and prior_precision >= 0
        ):
            raise ValueError(
                f"prior_precision={prior_precision!r}: expected a finite float >= 0 or one of {_PRIOR_MODES}."
            )
        finite = isinstance(noise_multiplier, (int, float)) and math.isfinite(noise_multiplier)
        if not finite or noise_multiplier <= 0:
            raise ValueError(f"noise_multiplier={noise_multiplier!r}: expected a finite float > 0.")
        if not (isinstance(jitter, (int, float)) and math.isfinite(jitter) and jitter >= 0):
            raise ValueError(f"jitter={jitter!r}: expected a finite float >= 0.")
        if not isinstance(marglik_steps, int) or marglik_steps < 0:
            raise ValueError(f"marglik_steps={marglik_steps!r}: expected a non-negative integer.")
        if not marglik_lr > 0:
            raise ValueError(f"marglik_lr={marglik_lr!r}: expected a positive learning rate.")
        init = tuple(float(v) for v in marglik_init)
        if len(init) != 2 or not all(math.isfinite(v) and v > 0 for v in init):
            raise ValueError(f"marglik_init={tuple(marglik_init)!r}: expected (prior precision, noise std), both finite and > 0.")
        if objective not in _OBJECTIVES:
            raise ValueError(f"objective={objective!r}: expected one of {_OBJECTIVES}.")
        grid = tuple(float(v) for v in prior_precision_grid)
        if not grid or any(not (math.isfinite(v) and v > 0) for v in grid):
            raise ValueError(
                f"prior_precision_grid={prior_precision_grid!r}: expected a non-empty sequence of floats > 0."
            )
        if not 0.0 < validation_fraction < 1.0:
            raise ValueError(f"validation_fraction={validation_fraction!r}: expected a fraction in (0, 1).")
        if not isinstance(chunk_size, int) or chunk_size < 1:
            raise ValueError(f"chunk_size={chunk_size!r}: expected a positive integer.")
        super().__init__(observation_dim, action_dim, num_samples=num_samples, **kwargs)
        sizes = [observation_dim + action_dim, *hidden_sizes]
        bias = 1 if include_biases else 0
        mean_path = sum(o * (i + bias) for i, o in zip(sizes[:-1], sizes[1:])) + observation_dim * (sizes[-1] + bias)
        if subnet_size > mean_path:
            raise ValueError(
                f"subnet_size={subnet_size} exceeds the {mean_path} parameters of the mean network "
                f"(include_biases={include_biases}); expected subnet_size <= {mean_path}."
            )
        self.net = self._gaussian_mlp(hidden_sizes, activation, min_logvar, max_logvar)
        self.subnet_size = subnet_size
        self.subnet_selection = subnet_selection
        self.include_biases = include_biases
        self.prior_precision = prior_precision if isinstance(prior_precision, str) else float(prior_precision)
        self.noise = noise
        self.noise_multiplier = float(noise_multiplier)
        self.jitter = float(jitter)
        self.marglik_steps = marglik_steps
        self.marglik_lr = float(marglik_lr)
        self.marglik_carry_over = bool(marglik_carry_over)
        self.objective = objective
        self.prior_precision_grid = grid
        self.validation_fraction = float(validation_fraction)
        self.chunk_size = chunk_size
        self.num_mean_path_parameters = mean_path
        # Sized at fit time; _load_from_state_dict resizes them to what is loaded.
        self.register_buffer("subnet_index", torch.empty(0, dtype=torch.long, device=self.device))
        self.register_buffer("posterior_mean", torch.empty(0, dtype=torch.float64, device=self.device))
        self.register_buffer("posterior_scale_tril", torch.empty(0, 0, dtype=torch.float64, device=self.device))
        for name in ("fitted_prior_precision", "fitted_noise_std"):
            self.register_buffer(name, torch.full((), math.nan, dtype=torch.float64, device=self.device))
        # (λ, σ) the next marginal-likelihood fit starts from; survives re-initialisation.
        self.register_buffer("marglik_start", torch.tensor(init, dtype=torch.float64, device=self.device))
        self._num_train = 1
        #: Diagnostics of the last posterior fit: marginal-likelihood history, validation NLLs, jitter.
        self.fit_diagnostics: dict = {}
        prefix = self.prediction_keys["loc"][:-1]
        self._cov_key = (*prefix, "delta_epistemic_cov")
        self._base_out_keys = list(self.out_keys)
        self._layout_cache: tuple | None = None
        self._stash: dict | None = None
        self._split: tuple[torch.Tensor, torch.Tensor] | None = None
        self.predictive = predictive

    # --- configuration -------------------------------------------------------------
    @property
    def predictive(self) -> str:
        """``"mc"`` or ``"linearized"``; may be switched on a fitted model."""
        return self._predictive

    @predictive.setter
    def predictive(self, value: str) -> None:
        if value not in _PREDICTIVES:
            raise ValueError(f"predictive={value!r}: expected one of {_PREDICTIVES}.")
        self._predictive = value
        self.out_keys = self._base_out_keys + ([self._cov_key] if value == "linearized" else [])

    @property
    def posterior_fitted(self) -> bool:
        return self.subnet_index.numel() > 0

    def reset_parameters(self) -> None:
        self.net.reset_parameters()
        self._forget_posterior()

    def _forget_posterior(self) -> None:
        self.subnet_index = self.subnet_index.new_empty(0)
        self.posterior_mean = self.posterior_mean.new_empty(0)
        self.posterior_scale_tril = self.posterior_scale_tril.new_empty(0, 0)
        self.fitted_prior_precision.fill_(math.nan)
        self.fitted_noise_std.fill_(math.nan)
        self.fit_diagnostics = {}

    def num_stored_parameters(self) -> int:
        """Network weights plus ``θ_MAP`` over the subnet and its Cholesky factor: ``S + S(S+1)/2``."""
        s = self.subnet_index.numel() if self.posterior_fitted else self.subnet_size
        return super().num_stored_parameters() + s + s * (s + 1) // 2

    # --- the mean network as a vector -------------------------------------------------
    def _blocks(self) -> list[tuple[int, str, torch.Tensor]]:
        """The mean-path parameter tensors in the order of the flat subnet vector.

        Each entry is ``(layer, "weight" | "bias", values)`` where ``values`` are the mean-path
        rows (all rows for hidden layers, the first ``D`` for the output layer).
        """
        blocks = []
        last = len(self.net.layers) - 1
        d = self.observation_dim
        for l, layer in enumerate(self.net.layers):
            rows = slice(None) if l < last else slice(0, d)
            blocks.append((l, "weight", layer.weight[rows]))
            if self.include_biases:
                blocks.append((l, "bias", layer.bias[rows]))
        return blocks

    def subnet_coordinates(self) -> list[tuple[str, torch.Tensor]]:
        """Where the subnet weights live: ``(parameter name, flat indices)`` in subnet order.

        Names are those of :meth:`named_parameters` (e.g. ``"net.layers.0.weight"``); the
        indices index the flattened parameter. Concatenating ``param.flatten()[indices]`` over
        the list gives ``θ_sub``.
        """
        self._require_posterior()
        out = []
        offset = 0
        index = self.subnet_index
        for l, kind, values in self._blocks():
            size = values.numel()
            local = index[(index >= offset) & (index < offset + size)] - offset
            if local.numel():
                # The output layer's mean rows come first, so their flat indices coincide.
                out.append((f"net.layers.{l}.{kind}", local))
            offset += size
        return out

    def _layout(self) -> _Layout:
        index = self.subnet_index
        key = (index.data_ptr(), index._version, index.device, index.numel())
        if self._layout_cache is not None and self._layout_cache[0] == key:
            return self._layout_cache[1]
        num_layers = len(self.net.layers)
        empty = index.new_empty(0)
        none = {"weight": (slice(0, 0), empty, empty), "bias": (slice(0, 0), empty)}
        per_layer = {l: dict(none) for l in range(num_layers)}
        offset = 0
        for l, kind, values in self._blocks():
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
            layers.append(_LayerSubnet(w_slice, w_rows, w_cols, b_slice, b_rows, units, w_units, b_units))
        lowest = min(l for l, ls in enumerate(layers) if not ls.empty)
        layout = _Layout(size=index.numel(), layers=layers, lowest=lowest)
        self._layout_cache = (key, layout)
        return layout

    def _current_subnet(self) -> torch.Tensor:
        """The network's current values at the subnet, float64 ``[S]``."""
        layout = self._layout()
        values = torch.empty(layout.size, dtype=torch.float64, device=self.device)
        for l, (ls, layer) in enumerate(zip(layout.layers, self.net.layers)):
            weight = layer.weight.detach()
            values[ls.weight_slice] = weight[ls.weight_rows, ls.weight_cols].double()
            values[ls.bias_slice] = layer.bias.detach()[ls.bias_rows].double()
        return values

    @torch.no_grad()
    def _select_subnet(self) -> torch.Tensor:
        scores = []
        for _, _, values in self._blocks():
            score = values.detach().abs().reshape(-1)
            if self.subnet_selection == "layer_normalized_magnitude":
                score = score / score.pow(2).mean().sqrt().clamp_min(torch.finfo(score.dtype).tiny)
            scores.append(score)
        return torch.topk(torch.cat(scores), self.subnet_size).indices.sort().values

    # --- the subnet Jacobian -----------------------------------------------------------
    @torch.no_grad()
    def _jacobian_t(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(∂μ/∂θ_sub [S, B, D], μ [B, D], logvar [B, D])`` at normalised inputs ``x [B, in]``.

        Parameter-major, so that ``JᵀJ`` and ``L⁻¹ Jᵀ`` are plain matmuls on ``[S, B·D]``.
        """
        layout = self._layout()
        layers = self.net.layers
        last = len(layers) - 1
        d = self.observation_dim
        # Forward pass, recording each layer's input and activation derivative feature-major:
        # the backward pass gathers rows (units, features) of them.
        inputs, derivs = [], []
        h = x
        for layer in layers[:-1]:
            inputs.append(h.T)
            h, deriv = _activation_and_derivative(self.net.activation, layer(h))
            derivs.append(deriv.T)
        inputs.append(h.T)
        mean, logvar = self.net.split(layers[-1](h))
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

    def subnet_jacobian(self, x: torch.Tensor) -> torch.Tensor:
        """``∂μ/∂θ_sub`` at normalised inputs ``x [B, in]``: ``[B, D, S]`` (model dtype).

        Columns are in the order of :meth:`subnet_coordinates`.
        """
        self._require_posterior()
        return self._jacobian_t(x.to(self.device, self.dtype))[0].permute(1, 2, 0)

    # --- fitting -----------------------------------------------------------------------
    @property
    def current_prior_precision(self) -> float:
        """``λ`` of the MAP objective: the last fitted prior precision, or the marglik start."""
        if isinstance(self.prior_precision, float):
            return self.prior_precision
        return float(self.marglik_start[0])

    def _map_loss(self, x, t):
        mean, logvar = self.net(x)
        if self.objective == "nll":
            return gaussian_nll(mean, logvar, t)
        nll = 0.5 * ((mean - t) ** 2 * torch.exp(-logvar) + logvar).sum()
        sq_norm = sum(p.pow(2).sum() for p in self.net.parameters())
        return nll + x.shape[0] / self._num_train * 0.5 * self.current_prior_precision * sq_norm

    def _before_fit(self, x, t, *, generator):
        # "validation" holds its share out of the MAP training: residuals of points the
        # network was fitted to are as small as its variance head expects, and would always
        # favour the strongest prior.
        self._split = self._validation_split(x.shape[0], generator) if self.prior_precision == "validation" else None
        self._num_train = x.shape[0] if self._split is None else self._split[0].numel()

    def _fit_epoch(self, x, t, **kwargs):
        if self._split is not None:
            x, t = x[self._split[0]], t[self._split[0]]
        return super()._fit_epoch(x, t, **kwargs)

    def _after_fit(self, x, t, *, generator):
        try:
            self._fit_posterior(x, t, split=self._split)
        finally:
            self._split = None

    def _validation_split(self, n: int, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """``(train, held_out)`` indices for ``prior_precision="validation"``."""
        n_val = max(1, round(self.validation_fraction * n))
        if n - n_val < 1:
            raise ValueError(f"prior_precision='validation' needs at least 2 transitions to hold some out; got {n}.")
        order = torch.randperm(n, generator=generator).to(self.device)
        return order[n_val:], order[:n_val]

    def fit_posterior(self, data, *, seed: int | None = None) -> None:
        """Fits the posterior at the current weights, without MAP epochs or refitting the normaliser.

        With ``prior_precision="validation"`` the held-out share is drawn here, among points
        the network may have been trained on (:meth:`fit` holds it out of the MAP training
        instead), which biases the choice towards strong priors.

        Args:
            data: a TensorDict or TorchRL replay buffer, as in :meth:`fit`.

        Keyword Args:
            seed: seeds the validation split of ``prior_precision="validation"``.

        Raises:
            ValueError: on bad data (see :meth:`fit`).
        """
        obs, act, next_obs = self._training_tensors(data)
        x = self.normalizer.normalize_input(torch.cat([obs, act], -1))
        t = self.normalizer.normalize_target(next_obs - obs)
        generator = torch.Generator()
        generator.manual_seed(int(torch.randint(2**62, ()).item()) if seed is None else seed)
        split = self._validation_split(x.shape[0], generator) if self.prior_precision == "validation" else None
        self._fit_posterior(x, t, split=split)

    def _fit_posterior(self, x: torch.Tensor, t: torch.Tensor, *, split=None) -> None:
        try:
            self._fit_posterior_unguarded(x, t, split=split)
        except BaseException:
            # Never leave a half-written posterior (a new subnet with the old factor) behind.
            self._forget_posterior()
            raise

    @torch.no_grad()
    def _fit_posterior_unguarded(self, x: torch.Tensor, t: torch.Tensor, *, split) -> None:
        self.subnet_index = self._select_subnet()
        theta = self._current_subnet()
        sq_norm = theta.pow(2).sum()
        diagnostics: dict = {}
        if self.prior_precision == "validation":
            train, val = split
            curv_train = self._curvature(x[train], t[train])
            curv_val = self._curvature(x[val], t[val], keep=True)
            prior, nll = self._select_prior_by_validation(curv_train, curv_val, sq_norm)
            diagnostics["validation_nll"] = nll
            diagnostics["held_out"] = val
            curv = _Curvature(
                ggn=curv_train.ggn + curv_val.ggn,
                sum_sq_residuals=curv_train.sum_sq_residuals + curv_val.sum_sq_residuals,
                log_likelihood=curv_train.log_likelihood + curv_val.log_likelihood,
                num_observations=curv_train.num_observations + curv_val.num_observations,
            )
        else:
            curv = self._curvature(x, t)
            prior = None if self.prior_precision == "marglik" else self.prior_precision
        noise_std = None
        if self.noise == "fitted" or prior is None:
            eig = torch.linalg.eigvalsh(curv.ggn)
            prior, noise_std, history = self._fit_marglik(eig, curv, sq_norm, prior=prior)
            diagnostics["log_marginal_likelihood"] = history
        precision = curv.ggn / self._noise_scale(noise_std) ** 2
        precision.diagonal().add_(prior)
        scale_tril, jitter = _cholesky_with_jitter(precision, self.jitter)
        diagnostics["jitter"] = jitter
        self.posterior_mean = theta
        self.posterior_scale_tril = scale_tril
        self.fitted_prior_precision.fill_(prior)
        self.fitted_noise_std.fill_(math.nan if noise_std is None else noise_std)
        if self.marglik_carry_over:
            if self.prior_precision == "marglik" and prior > 0:
                self.marglik_start[0] = prior
            if noise_std is not None and noise_std > 0:
                self.marglik_start[1] = noise_std
        self.fit_diagnostics = diagnostics
        logger.debug(
            "SubnetLaplace posterior: S=%d, prior precision %.4g, noise std %s, jitter %g",
            theta.numel(), prior, noise_std, jitter,
        )

    def _noise_scale(self, noise_std: float | torch.Tensor | None):
        """The factor dividing ``Σ JᵀΛJ`` in the posterior precision, before squaring."""
        return (1.0 if noise_std is None else noise_std) * self.noise_multiplier

    def _curvature(self, x: torch.Tensor, t: torch.Tensor, *, keep: bool = False) -> _Curvature:
        size = self.subnet_index.numel()
        ggn = torch.zeros(size, size, dtype=torch.float64, device=self.device)
        ssr = torch.zeros((), dtype=torch.float64, device=self.device)
        log_lik = torch.zeros((), dtype=torch.float64, device=self.device)
        kept = []
        for start in range(0, x.shape[0], self.chunk_size):
            xc, tc = x[start : start + self.chunk_size], t[start : start + self.chunk_size]
            jac, mean, logvar = self._jacobian_t(xc)
            residual = (mean - tc).double()
            ssr += residual.pow(2).sum()
            log_lik -= 0.5 * (residual.pow(2) * torch.exp(-logvar.double()) + logvar.double() + _LOG_2PI).sum()
            if self.noise == "predicted":
                scale = torch.exp(-0.5 * logvar)
                weighted = jac * scale if keep else jac.mul_(scale)
            else:
                weighted = jac
            weighted = weighted.reshape(size, -1).double()
            _add_gram_upper(ggn, weighted)
            if keep:
                kept.append((jac, mean, logvar.exp(), tc))
        ggn = ggn.triu() + ggn.triu(1).T
        curv = _Curvature(ggn, ssr, log_lik, x.shape[0] * self.observation_dim)
        if keep:
            curv.jacobian = torch.cat([k[0] for k in kept], 1)
            curv.mean, curv.var, curv.target = (torch.cat([k[i] for k in kept]) for i in (1, 2, 3))
        return curv

    def _fit_marglik(self, eig, curv: _Curvature, sq_norm, *, prior: float | None):
        """Maximises the Laplace evidence over ``log λ`` (unless ``prior`` is fixed) and ``log σ``
        (for a fitted noise) with Adam. Returns ``(λ, σ or None, history of log Z)``."""
        fitted_noise = self.noise == "fitted"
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
            start_prior, start_noise = self.marglik_start.tolist()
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
            if free:
                optimizer = torch.optim.Adam(free, lr=self.marglik_lr)
                for _ in range(self.marglik_steps):
                    optimizer.zero_grad()
                    value = evidence()
                    history.append(value.item())
                    (-value).backward()
                    optimizer.step()
            with torch.no_grad():
                history.append(evidence().item())
        final_prior = math.exp(log_prior.item()) if prior is None else prior
        return final_prior, (math.exp(log_sigma.item()) if fitted_noise else None), history

    def _select_prior_by_validation(self, train: _Curvature, val: _Curvature, sq_norm):
        """The grid value of ``λ`` with the lowest held-out linearised predictive NLL.

        One eigendecomposition ``G = Q E Qᵀ`` of the training GGN serves every candidate:
        ``H⁻¹ = Q diag(1/(E/s² + λ)) Qᵀ``, so ``J H⁻¹ Jᵀ = (JQ) diag(·) (JQ)ᵀ``.
        """
        eig, q = torch.linalg.eigh(train.ggn)
        eig = eig.clamp_min(0)
        size, num_val, d = val.jacobian.shape
        projected = (val.jacobian.reshape(size, -1).double().T @ q).reshape(num_val, d, size)
        residual = (val.target - val.mean).double()
        aleatoric = torch.diag_embed(val.var.double())
        results = {}
        for prior in self.prior_precision_grid:
            noise_std = self._fit_marglik(eig, train, sq_norm, prior=prior)[1] if self.noise == "fitted" else None
            weights = 1.0 / (eig / self._noise_scale(noise_std) ** 2 + prior)
            cov = (projected * weights) @ projected.mT + aleatoric
            chol = torch.linalg.cholesky(cov)
            white = torch.linalg.solve_triangular(chol, residual.unsqueeze(-1), upper=False).squeeze(-1)
            logdet = 2 * chol.diagonal(dim1=-2, dim2=-1).log().sum(-1)
            nll = 0.5 * (white.pow(2).sum(-1) + logdet + d * _LOG_2PI)
            results[prior] = nll.mean().item()
        best = min(results, key=results.get)
        return best, results

    # --- prediction --------------------------------------------------------------------
    def _require_posterior(self) -> None:
        if not self.posterior_fitted:
            raise RuntimeError(
                "SubnetLaplace has no posterior yet: call fit(data, epochs=...) (or fit_posterior(data) "
                "on trained weights) before predicting."
            )
        s = self.subnet_index.numel()
        if self.posterior_mean.shape != (s,) or self.posterior_scale_tril.shape != (s, s):
            raise RuntimeError(
                f"Inconsistent posterior: {s} subnet indices, posterior_mean {tuple(self.posterior_mean.shape)}, "
                f"posterior_scale_tril {tuple(self.posterior_scale_tril.shape)}."
            )

    def posterior_precision(self) -> torch.Tensor:
        """``H = L Lᵀ`` (float64 ``[S, S]``), including any jitter the Cholesky needed."""
        self._require_posterior()
        scale_tril = self.posterior_scale_tril.double()
        return scale_tril @ scale_tril.T

    def posterior_covariance(self) -> torch.Tensor:
        """``H⁻¹`` (float64 ``[S, S]``)."""
        self._require_posterior()
        return torch.cholesky_inverse(self.posterior_scale_tril.double())

    def _posterior_offsets(self, num_samples: int) -> torch.Tensor:
        """``θ_sub^(n) − θ_current`` for ``n`` fresh posterior samples, ``[S, n]`` in the model dtype."""
        scale_tril = self.posterior_scale_tril.double()
        eps = torch.randn(scale_tril.shape[0], num_samples, dtype=torch.float64, device=self.device)
        # L⁻ᵀ ε has covariance (L Lᵀ)⁻¹ = H⁻¹.
        draws = torch.linalg.solve_triangular(scale_tril.T, eps, upper=True)
        offsets = draws + (self.posterior_mean.double() - self._current_subnet()).unsqueeze(-1)
        return offsets.to(self.dtype)

    @torch.no_grad()
    def _sample_normalized(self, x):
        self._require_posterior()
        offsets = self._posterior_offsets(self.num_samples)
        chunks = [x[i : i + self.chunk_size] for i in range(0, x.shape[0], self.chunk_size)]
        if self.predictive == "mc":
            # A zero offset first: that column is the MAP network, whose variance every sample carries.
            offsets = torch.cat([offsets.new_zeros(offsets.shape[0], 1), offsets], 1)
            outs = [self._mc_forward(xc, offsets) for xc in chunks]
        else:
            outs = [self._linearized_samples(xc, offsets) for xc in chunks]
        mean, var = (torch.cat([o[i] for o in outs]) for i in (0, 1))
        if self._stash is not None and self.predictive == "linearized":
            self._stash["epistemic_cov"] = torch.cat([o[2] for o in outs])
        return mean, var

    def _mc_forward(self, x: torch.Tensor, offsets: torch.Tensor):
        """All samples in one pass, feature-major ``[units, B, n]`` so the sparse corrections
        are contiguous row updates (``index_add_`` over output units)."""
        layout = self._layout()
        layers = self.net.layers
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
                    y.index_add_(0, ls.weight_rows, features * offsets[ls.weight_slice].unsqueeze(1))
            h = self.net.activation(y) if l < last else y
        if h.dim() == 2:
            h = h.unsqueeze(-1).expand(*h.shape, num)
        mean, logvar = self.net.split(h.permute(1, 2, 0))  # [B, n, D]
        return mean[:, 1:], logvar[:, :1].exp().expand_as(mean[:, 1:])

    def _linearized_samples(self, x: torch.Tensor, offsets: torch.Tensor):
        jac, mean, logvar = self._jacobian_t(x)
        size, batch, d = jac.shape
        flat = jac.reshape(size, -1)
        samples = mean.unsqueeze(1) + (flat.T @ offsets).reshape(batch, d, -1).transpose(1, 2)
        var = logvar.exp().unsqueeze(1).expand_as(samples)
        cov = self._linearized_cov(flat, batch) if self._stash is not None else None
        return samples, var, cov

    def _linearized_cov(self, flat_jac: torch.Tensor, batch: int) -> torch.Tensor:
        """``J H⁻¹ Jᵀ`` per input from a parameter-major ``[S, B·D]`` Jacobian, via ``V = L⁻¹ Jᵀ``."""
        scale_tril = self.posterior_scale_tril.double()
        v = torch.linalg.solve_triangular(scale_tril, flat_jac.double(), upper=False)
        v = v.reshape(v.shape[0], batch, -1)
        return torch.einsum("sbd,sbe->bde", v, v).to(self.dtype)

    @torch.no_grad()
    def _moments_normalized(self, x):
        if self.predictive == "mc":
            return super()._moments_normalized(x)
        self._require_posterior()
        offset = (self.posterior_mean.double() - self._current_subnet()).to(self.dtype)
        locs, covs, variances = [], [], []
        for start in range(0, x.shape[0], self.chunk_size):
            jac, mean, logvar = self._jacobian_t(x[start : start + self.chunk_size])
            flat = jac.reshape(jac.shape[0], -1)
            locs.append(mean + (offset @ flat).reshape(mean.shape))
            covs.append(self._linearized_cov(flat, mean.shape[0]))
            variances.append(logvar.exp())
        return torch.cat(locs), torch.cat(covs), torch.cat(variances)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.predictive != "linearized":
            return super().forward(tensordict)
        # The base forward draws the samples; the covariance reuses the same Jacobians.
        self._stash = {}
        try:
            tensordict = super().forward(tensordict)
            cov = self._stash["epistemic_cov"]
        finally:
            self._stash = None
        batch = tensordict.get(self.observation_key).shape[:-1]
        d = self.observation_dim
        tensordict.set(self._cov_key, cov.reshape(*batch, d, d))
        return tensordict

    # --- state ---------------------------------------------------------------------------
    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # The posterior's size is only known once fitted: take the incoming shapes.
        for name in _POSTERIOR_BUFFERS:
            incoming = state_dict.get(prefix + name)
            current = getattr(self, name)
            if isinstance(incoming, torch.Tensor) and incoming.shape != current.shape:
                setattr(self, name, current.new_empty(incoming.shape))
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)


def _activation_and_derivative(activation: nn.Module, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(act(z), act'(z))`` for an elementwise activation, by autograd on ``z`` alone."""
    with torch.inference_mode(False), torch.enable_grad():
        # Inference tensors cannot enter autograd; a clone made here is a normal tensor.
        z = (z.clone() if z.is_inference() else z.detach()).requires_grad_(True)
        y = activation(z)
        # Elementwise, so the gradient of the sum is the derivative at every entry.
        (deriv,) = torch.autograd.grad(y, z, torch.ones_like(y))
    return y.detach(), deriv


def _add_gram_upper(gram: torch.Tensor, rows: torch.Tensor, *, blocks: int = 4) -> None:
    """``gram += rows @ rows.T`` on (a block trapezoid containing) the upper triangle.

    The Gram matrix is symmetric: computing block rows from the diagonal on saves ~40% of
    the flops of the full product, the dominant cost of the GGN. Read only the upper triangle.
    """
    size = rows.shape[0]
    step = -(-size // blocks)
    for start in range(0, size, step):
        stop = min(start + step, size)
        gram[start:stop, start:].addmm_(rows[start:stop], rows[start:].T)


def _cholesky_with_jitter(matrix: torch.Tensor, jitter: float) -> tuple[torch.Tensor, float]:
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
        for attempt in range(_JITTER_TRIES):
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
