"""The :class:`SubnetLaplace` world model: a MAP Gaussian MLP plus a subnet Laplace posterior.

The pieces are plain functions in the sibling modules: :mod:`.selection` (which weights),
:mod:`.jacobian` (``∂μ/∂θ_sub``), :mod:`.curvature` (GGN, precision, Cholesky),
:mod:`.hyperparameters` (``λ`` and ``σ``) and :mod:`.predictive` (MC and linearised). This
module holds the configuration and the posterior buffers and wires them together.
"""

from __future__ import annotations

import logging
import math
import warnings
from typing import Sequence

import torch

from torchrl_bmbrl.models.base import (
    BayesianWorldModel,
    FitPlan,
    check_hidden_sizes,
    check_num_samples,
)
from torchrl_bmbrl.models.laplace.curvature import (
    NOISES,
    cholesky_with_jitter,
    covariance_from_scale_tril,
    curvature,
    noise_scale,
    precision_from_ggn,
    precision_from_scale_tril,
)
from torchrl_bmbrl.models.laplace.hyperparameters import (
    PRIOR_MODES,
    fit_marglik,
    select_prior_by_validation,
    validation_split,
)
from torchrl_bmbrl.models.laplace.jacobian import mean_path_ggn_diagonal, subnet_jacobian_t
from torchrl_bmbrl.models.laplace.predictive import (
    PREDICTIVES,
    PosteriorDrawPool,
    covariance_factor,
    dense_forward,
    linearized_moments,
    linearized_samples,
    mc_forward,
    posterior_offsets,
)
from torchrl_bmbrl.models.laplace.selection import (
    SELECTIONS,
    Layout,
    gather_subnet,
    mean_path_blocks,
    mean_path_size,
    select_subnet,
    subnet_coordinates,
    subnet_layout,
)
from torchrl_bmbrl.objectives.world_model import OBJECTIVES, check_objective

logger = logging.getLogger(__name__)


class TensorStamp:
    """Identifies the state of some tensors: the same tensor objects at the same versions.

    A cache keyed by ``data_ptr()`` can be fooled: a new posterior allocated where the freed
    previous one lived, at the same version, reads as unchanged, and the stale value would be
    used (which then depends on the allocator's history). A stamp holds the tensors themselves,
    so their memory cannot be reused while it lives, and compares them by identity.
    """

    __slots__ = ("tensors", "versions", "extra")

    def __init__(self, tensors, *extra):
        self.tensors = tuple(tensors)
        self.versions = tuple(x._version for x in self.tensors)
        self.extra = extra

    def __eq__(self, other) -> bool:
        return (
            isinstance(other, TensorStamp) and self.extra == other.extra and len(self.tensors) == len(other.tensors)
            and all(a is b for a, b in zip(self.tensors, other.tensors)) and self.versions == other.versions
        )

    __hash__ = None


_POSTERIOR_BUFFERS = ("subnet_index", "posterior_mean", "posterior_scale_tril")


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
    (``"layer_normalized_magnitude"``), or the largest ``θ² · diag(Σ JᵀJ)`` over the training
    data (``"saliency"``, Optimal Brain Damage's), which leaves out the weights the data do not
    constrain. Global magnitude tends to put most of the subnet in
    the first layer, whose fan-in is small and weights large; normalising spreads it over the
    layers roughly in proportion to their size.

    Noise: ``"fitted"`` (default, the authors' laplace-torch route) uses a homoscedastic
    ``Λ = I/σ²`` with ``σ`` fitted by the Laplace marginal likelihood (always; jointly with ``λ``
    when ``prior_precision="marglik"``); ``"predicted"`` uses the MAP variance head,
    ``Λ_i = diag(1/σ²_MAP(x_i))``. ``noise_multiplier`` ``m`` scales that noise when forming the
    posterior, ``H = Σ JᵀΛJ / m² + λ I``, after the fit: the authors' code multiplies the fitted
    ``σ`` by 5, which widens the posterior.

    Hyperparameters carried between fits (the authors' ``set_hyperparameters``): the model
    holds a prior precision and a noise std, :attr:`hyperparameters`, ``(5, 1)`` at
    construction (``hyperparameters_init``). They feed the MAP objective's ``λ`` and, with
    ``variance_offset``, the variance head, whose raw output is shifted by ``log σ²`` inside
    its soft bound. After each posterior fit they become the fitted ``λ`` and
    ``noise_multiplier · σ`` (``carry_hyperparameters``), so the next fit (a fresh model at a
    refit, or the evaluation model, :meth:`set_hyperparameters`) starts from them, and this
    model's variance head already predicts with the new offset (as the authors' does).

    Prior precision ``λ``: a float (fixed), ``"marglik"`` (Adam on ``log λ``, ``log σ`` for
    ``marglik_steps`` steps at ``marglik_lr``, each step ``O(S)`` given the GGN eigenvalues,
    starting from ``(marglik_prior_init, marglik_noise_init) = (λ₀, σ₀)``, the authors' ``(e, e)`` at every fit, their
    laplace-torch idiom ``log λ = log σ = 1``; the values kept are those of the last evaluated
    step, one Adam step behind the optimiser, as laplace-torch's ``log_marginal_likelihood``
    stores them; with ``marglik_carry_over`` every later fit starts from the values the
    previous one found instead), or ``"validation"``: :meth:`fit` holds a random
    ``validation_fraction`` of the data out of the MAP training, builds the GGN on the rest,
    and keeps the value of ``prior_precision_grid`` with the lowest held-out linearised
    predictive NLL (``N(μ_MAP, J H⁻¹ Jᵀ + diag σ²_MAP)``; one eigendecomposition serves the
    whole grid); the final posterior's GGN then uses all the data. Held-out points must be
    unseen by the MAP: on training points the variance head already explains the residuals
    and the NLL would always prefer the strongest prior.

    Predictive: ``"mc"`` (default) draws ``num_samples`` subnet samples
    ``θ_sub = θ_MAP + L⁻ᵀ ε`` (fresh ``ε`` at every call, from :attr:`sample_generator` or the global RNG) and evaluates them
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
    model; ``"map"`` with the authors' LapMCRenyi loss (:func:`~torchrl_bmbrl.objectives.world_model.map_objective`), the summed NLL
    of the minibatch plus the whole Gaussian prior over every parameter at the carried prior
    precision (:attr:`hyperparameters`).
    Both are :class:`~torchrl_bmbrl.objectives.WorldModelLoss` objectives, which :meth:`fit`
    trains with; a custom loop on that loss calls :meth:`fit_posterior` afterwards.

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
        subnet_selection: ``"magnitude"``, ``"layer_normalized_magnitude"`` or ``"saliency"``.
        include_biases: whether biases may enter the subnet.
        prior_precision: a non-negative float, ``"marglik"`` (default) or ``"validation"``.
        predictive: ``"mc"`` or ``"linearized"``.
        noise: ``"fitted"`` or ``"predicted"``.
        noise_multiplier: ``m > 0`` applied to the noise in the posterior (default 1).
        jitter: relative diagonal jitter tried when the Cholesky of ``H`` fails, grown ×10
            per attempt; 0 disables the retries.
        marglik_steps, marglik_lr: the Adam schedule of the marginal-likelihood fit.
        marglik_prior_init, marglik_noise_init: ``λ₀`` and ``σ₀``, where the marginal-likelihood
            fit starts (default ``e`` and ``e``, the authors').
        marglik_carry_over: start each later marginal-likelihood fit from the last fitted
            ``(λ, σ)`` instead of ``(λ₀, σ₀)`` (default False, the authors').
        prior_precision_init, noise_std_init: the carried ``λ`` and ``σ`` before any fit
            (default 5 and 1).
        marglik_init, hyperparameters_init: deprecated spellings of the pairs above, as
            ``(λ, σ)`` tuples; they warn and name the new keywords (the config keys').
        carry_hyperparameters: after each fit, set :attr:`hyperparameters` to the fitted ``λ``
            and ``noise_multiplier · σ`` (default True, the authors').
        variance_offset: shift the variance head by ``log σ²`` of the carried ``σ`` (default
            True, the authors' ``_propagate_network``).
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

    objectives = OBJECTIVES
    repr_options = ("num_samples", "subnet_size", "subnet_selection", "prior_precision", "predictive", "noise",
                    "noise_multiplier", "objective")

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
        marglik_prior_init: float = math.e,
        marglik_noise_init: float = math.e,
        marglik_carry_over: bool = False,
        prior_precision_init: float = 5.0,
        noise_std_init: float = 1.0,
        carry_hyperparameters: bool = True,
        variance_offset: bool = True,
        objective: str = "nll",
        prior_precision_grid: Sequence[float] = tuple(10.0 ** (k / 2) for k in range(-6, 11)),
        validation_fraction: float = 0.1,
        chunk_size: int = 1024,
        marglik_init: Sequence[float] | None = None,
        hyperparameters_init: Sequence[float] | None = None,
        **kwargs,
    ):
        for old, pair, new in (("marglik_init", marglik_init, ("marglik_prior_init", "marglik_noise_init")),
                               ("hyperparameters_init", hyperparameters_init, ("prior_precision_init", "noise_std_init"))):
            if pair is not None:
                warnings.warn(f"SubnetLaplace({old}={tuple(pair)!r}) is deprecated: pass {new[0]}= and {new[1]}=.",
                              FutureWarning, stacklevel=2)
        if marglik_init is not None:
            marglik_prior_init, marglik_noise_init = tuple(marglik_init)
        if hyperparameters_init is not None:
            prior_precision_init, noise_std_init = tuple(hyperparameters_init)
        check_num_samples(num_samples)
        hidden_sizes = check_hidden_sizes(hidden_sizes)
        if not isinstance(subnet_size, int) or isinstance(subnet_size, bool) or subnet_size < 1:
            raise ValueError(f"subnet_size={subnet_size!r}: expected a positive integer.")
        if subnet_selection not in SELECTIONS:
            raise ValueError(f"subnet_selection={subnet_selection!r}: expected one of {SELECTIONS}.")
        if noise not in NOISES:
            raise ValueError(f"noise={noise!r}: expected one of {NOISES}.")
        if isinstance(prior_precision, str):
            if prior_precision not in PRIOR_MODES:
                raise ValueError(
                    f"prior_precision={prior_precision!r}: expected a float >= 0 or one of {PRIOR_MODES}."
                )
        elif isinstance(prior_precision, bool) or not (
            isinstance(prior_precision, (int, float)) and math.isfinite(prior_precision) and prior_precision >= 0
        ):
            raise ValueError(
                f"prior_precision={prior_precision!r}: expected a finite float >= 0 or one of {PRIOR_MODES}."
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
        starts = {"marglik_prior_init": marglik_prior_init, "marglik_noise_init": marglik_noise_init,
                  "prior_precision_init": prior_precision_init, "noise_std_init": noise_std_init}
        for name, value in starts.items():
            if isinstance(value, bool) or not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name}={value!r}: expected a finite float > 0.")
        init = (float(marglik_prior_init), float(marglik_noise_init))
        carried = (float(prior_precision_init), float(noise_std_init))
        check_objective(objective, OBJECTIVES, owner=type(self).__name__)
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
        mean_path = mean_path_size(
            observation_dim + action_dim, hidden_sizes, observation_dim, include_biases=include_biases
        )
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
        self.marglik_init = init
        self.carry_hyperparameters = bool(carry_hyperparameters)
        self.variance_offset = bool(variance_offset)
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
        # The carried (λ, σ): the MAP prior and the variance head's offset; survive re-initialisation.
        self.register_buffer("carried_hyperparameters", torch.tensor(carried, dtype=torch.float64, device=self.device))
        self._apply_variance_offset()
        #: Diagnostics of the last posterior fit: marginal-likelihood history, validation NLLs, jitter.
        self.fit_diagnostics: dict = {}
        prefix = self.prediction_keys["loc"][:-1]
        self._cov_key = (*prefix, "delta_epistemic_cov")
        self._base_out_keys = list(self.out_keys)
        # A memo of the subnet layout, keyed by the identity and version of subnet_index.
        self._layout_cache: tuple | None = None
        self._mean_offset_cache: tuple | None = None
        self._draw_pool: PosteriorDrawPool | None = None
        self._cov_factor_cache: tuple | None = None
        self._parameter_list: tuple | None = None
        self.predictive = predictive

    # --- configuration -------------------------------------------------------------
    @property
    def predictive(self) -> str:
        """``"mc"`` or ``"linearized"``; may be switched on a fitted model."""
        return self._predictive

    @predictive.setter
    def predictive(self, value: str) -> None:
        if value not in PREDICTIVES:
            raise ValueError(f"predictive={value!r}: expected one of {PREDICTIVES}.")
        self._predictive = value
        self.out_keys = self._base_out_keys + ([self._cov_key] if value == "linearized" else [])

    @property
    def closed_form_moments(self) -> bool:
        return self.predictive == "linearized"

    @property
    def posterior_fitted(self) -> bool:
        """Whether a posterior has been fitted (a subnet selected), so that predictions can sample it."""
        return self.subnet_index.numel() > 0

    def reset_parameters(self, *, generator: torch.Generator | None = None) -> None:
        self.net.reset_parameters(generator=generator)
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

    def authors_parameter_count(self) -> int:
        """The network weights plus laplace-torch's full ``S × S`` posterior matrix (``θ_MAP``
        is part of the weights)."""
        s = self.subnet_index.numel() if self.posterior_fitted else self.subnet_size
        return sum(p.numel() for p in self.parameters()) + s * s

    # --- the mean network as a vector -------------------------------------------------
    def _blocks(self):
        return mean_path_blocks(self.net.layers, self.observation_dim, include_biases=self.include_biases)

    def subnet_coordinates(self) -> list[tuple[str, torch.Tensor]]:
        """Where the subnet weights live: ``(parameter name, flat indices)`` in subnet order.

        Names are those of :meth:`named_parameters` (e.g. ``"net.layers.0.weight"``); the
        indices index the flattened parameter. Concatenating ``param.flatten()[indices]`` over
        the list gives ``θ_sub``.
        """
        self._require_posterior()
        return subnet_coordinates(self._blocks(), self.subnet_index)

    def _layout(self) -> Layout:
        index = self.subnet_index
        key = TensorStamp([index])
        if self._layout_cache is not None and self._layout_cache[0] == key:
            return self._layout_cache[1]
        layout = subnet_layout(self._blocks(), index, len(self.net.layers))
        self._layout_cache = (key, layout)
        return layout

    def _current_subnet(self) -> torch.Tensor:
        """The network's current values at the subnet, float64 ``[S]``."""
        return gather_subnet(self.net.layers, self._layout())

    def subnet_jacobian(self, x: torch.Tensor) -> torch.Tensor:
        """``∂μ/∂θ_sub`` at normalised inputs ``x [B, in]``: ``[B, D, S]`` (model dtype).

        Columns are in the order of :meth:`subnet_coordinates`.
        """
        self._require_posterior()
        return subnet_jacobian_t(self.net, self._layout(), x.to(self.device, self.dtype))[0].permute(1, 2, 0)

    # --- carried hyperparameters and the MAP objective --------------------------------------
    @property
    def hyperparameters(self) -> tuple[float, float]:
        """The carried ``(prior precision, noise std)``: the MAP prior and the variance offset."""
        prior, noise = self.carried_hyperparameters.tolist()
        return prior, noise

    def carried_values(self) -> dict[str, float]:
        """The carried ``{prior_precision, noise_std}`` (:attr:`hyperparameters`)."""
        prior, noise = self.hyperparameters
        return {"prior_precision": prior, "noise_std": noise}

    def set_carried_values(self, **values: float) -> None:
        """:meth:`set_hyperparameters`: both ``prior_precision`` and ``noise_std``."""
        self.set_hyperparameters(**values)

    @classmethod
    def holds_draws(cls, settings) -> bool:
        """With ``predictive="mc"``: its posterior samples are drawn from a pool that can be held."""
        return settings.predictive == "mc"

    def set_hyperparameters(self, *, prior_precision: float, noise_std: float) -> None:
        """Sets the carried ``(λ, σ)``, e.g. those an exploration's last fit left, before a fit.

        Raises:
            ValueError: unless both are finite and > 0.
        """
        for name, value in (("prior_precision", prior_precision), ("noise_std", noise_std)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name}={value!r}: expected a finite value > 0.")
        self.carried_hyperparameters.copy_(torch.tensor([prior_precision, noise_std], dtype=torch.float64))
        self._apply_variance_offset()

    def _apply_variance_offset(self) -> None:
        offset = 2 * math.log(self.hyperparameters[1]) if self.variance_offset else 0.0
        self.net.logvar_offset.fill_(offset)

    @property
    def current_prior_precision(self) -> float:
        """``λ`` of the MAP objective: a fixed prior precision, else the carried one."""
        if isinstance(self.prior_precision, float):
            return self.prior_precision
        return self.hyperparameters[0]

    def training_output(self, x):
        return self.net(x)

    def prior_terms(self) -> tuple[torch.Tensor, int, float]:
        """``(‖θ‖², P, λ)`` of the ``"map"`` objective's Gaussian prior: every network parameter
        at :attr:`current_prior_precision` (see :func:`~torchrl_bmbrl.objectives.world_model.map_objective`)."""
        params = list(self.net.parameters())
        return sum(p.pow(2).sum() for p in params), sum(p.numel() for p in params), self.current_prior_precision

    # --- fitting -----------------------------------------------------------------------
    def before_fit(self, x, t, *, generator) -> FitPlan:
        if self.prior_precision != "validation":
            return FitPlan()
        # "validation" holds its share out of the MAP training: residuals of points the
        # network was fitted to are as small as its variance head expects, and would always
        # favour the strongest prior.
        split = validation_split(x.shape[0], self.validation_fraction, generator, device=self.device)
        return FitPlan(train_index=split[0], context=split)

    def after_fit(self, x, t, context, *, generator) -> None:
        self._fit_posterior(x, t, split=context)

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
        x, t = self.normalized_batch(*self.training_tensors(data))
        generator = torch.Generator()
        generator.manual_seed(int(torch.randint(2**62, ()).item()) if seed is None else seed)
        split = None
        if self.prior_precision == "validation":
            split = validation_split(x.shape[0], self.validation_fraction, generator, device=self.device)
        self._fit_posterior(x, t, split=split)

    def _fit_posterior(self, x: torch.Tensor, t: torch.Tensor, *, split=None) -> None:
        try:
            self._fit_posterior_unguarded(x, t, split=split)
        except BaseException:
            # Never leave a half-written posterior (a new subnet with the old factor) behind.
            self._forget_posterior()
            raise

    def _curvature(self, x: torch.Tensor, t: torch.Tensor, *, keep: bool = False):
        return curvature(self.net, self._layout(), x, t, noise=self.noise, chunk_size=self.chunk_size, keep=keep)

    def _fit_marglik(self, eig, curv, sq_norm, *, prior: float | None):
        start = tuple(self.marglik_start.tolist()) if self.marglik_carry_over else self.marglik_init
        return fit_marglik(
            eig, curv, sq_norm, prior=prior, fitted_noise=self.noise == "fitted",
            start=start, steps=self.marglik_steps, lr=self.marglik_lr,
        )

    @torch.no_grad()
    def _fit_posterior_unguarded(self, x: torch.Tensor, t: torch.Tensor, *, split) -> None:
        curvature = None
        if self.subnet_selection == "saliency":
            curvature = mean_path_ggn_diagonal(self.net, x, include_biases=self.include_biases, chunk_size=self.chunk_size)
        self.subnet_index = select_subnet(self._blocks(), self.subnet_size, self.subnet_selection, curvature=curvature)
        theta = self._current_subnet()
        sq_norm = theta.pow(2).sum()
        diagnostics: dict = {}
        if self.prior_precision == "validation":
            train, val = split
            curv_train = self._curvature(x[train], t[train])
            curv_val = self._curvature(x[val], t[val], keep=True)

            def noise_std_at(eig, prior):
                if self.noise != "fitted":
                    return None
                return self._fit_marglik(eig, curv_train, sq_norm, prior=prior)[1]

            prior, nll = select_prior_by_validation(
                curv_train, curv_val, grid=self.prior_precision_grid, noise_std_at=noise_std_at,
                noise_multiplier=self.noise_multiplier,
            )
            diagnostics["validation_nll"] = nll
            diagnostics["held_out"] = val
            curv = curv_train + curv_val
        else:
            curv = self._curvature(x, t)
            prior = None if self.prior_precision == "marglik" else self.prior_precision
        noise_std = None
        if self.noise == "fitted" or prior is None:
            eig = torch.linalg.eigvalsh(curv.ggn)
            prior, noise_std, history = self._fit_marglik(eig, curv, sq_norm, prior=prior)
            diagnostics["log_marginal_likelihood"] = history
        scale = noise_scale(noise_std, self.noise_multiplier)
        precision = precision_from_ggn(curv.ggn, prior_precision=prior, scale=scale)
        scale_tril, jitter = cholesky_with_jitter(precision, self.jitter)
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
        if self.carry_hyperparameters:
            carried_prior, carried_noise = self.hyperparameters
            self.set_hyperparameters(
                prior_precision=prior if prior > 0 else carried_prior,
                noise_std=noise_std * self.noise_multiplier if noise_std else carried_noise,
            )
        self.fit_diagnostics = diagnostics
        logger.debug(
            "SubnetLaplace posterior: S=%d, prior precision %.4g, noise std %s, jitter %g",
            theta.numel(), prior, noise_std, jitter,
        )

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
        return precision_from_scale_tril(self.posterior_scale_tril)

    def posterior_covariance(self) -> torch.Tensor:
        """``H⁻¹`` (float64 ``[S, S]``)."""
        self._require_posterior()
        return covariance_from_scale_tril(self.posterior_scale_tril)

    def posterior_shrinkage(self) -> float:
        """``mean_k λ · (H⁻¹)_kk``: the posterior variance of each subnet weight over the prior's
        ``1/λ``, averaged over the subnet (NaN for ``λ = 0``, an improper prior).

        Example:
            >>> from tensordict import TensorDict
            >>> model = SubnetLaplace(2, 1, hidden_sizes=(8,), subnet_size=10, prior_precision=1.0)
            >>> losses = model.fit(TensorDict({"observation": torch.randn(32, 2), "action": torch.randn(32, 1),
            ...     ("next", "observation"): torch.randn(32, 2)}, [32]), epochs=1)
            >>> 0 < model.posterior_shrinkage() < 1
            True
        """
        self._require_posterior()
        prior = self.fitted_prior_precision.item()
        if not prior > 0:
            return math.nan
        # diag(H⁻¹) = row norms² of L⁻ᵀ, the factor the samples are drawn with.
        variance = self._covariance_factor().double().pow(2).sum(1)
        return (prior * variance).mean().item()

    def _posterior_offsets(self, num_samples: int) -> torch.Tensor:
        """``θ_sub^(n) − θ_current`` for ``n`` fresh posterior samples, ``[S, n]`` in the model dtype."""
        return posterior_offsets(self._covariance_factor(), self._mean_offset(), num_samples, generator=self.sample_generator)

    def _state_key(self) -> tuple:
        """Changes whenever the posterior or the network does (a refit, a loaded state)."""
        if self._parameter_list is None or self._parameter_list[0] is not self.net:
            self._parameter_list = (self.net, *self.net.parameters())
        tensors = (self.posterior_mean, self.posterior_scale_tril, self.subnet_index, *self._parameter_list[1:])
        return TensorStamp(tensors, self.num_samples, self.dtype)

    def _covariance_factor(self) -> torch.Tensor:
        """:func:`~torchrl_bmbrl.models.laplace.predictive.covariance_factor` of the posterior,
        recomputed only after the posterior changed."""
        tril = self.posterior_scale_tril
        key = TensorStamp([tril], self.dtype)
        if self._cov_factor_cache is None or self._cov_factor_cache[0] != key:
            self._cov_factor_cache = (key, covariance_factor(tril, dtype=self.dtype))
        return self._cov_factor_cache[1]

    def _mean_offset(self) -> torch.Tensor:
        """``θ_MAP − θ_current`` at the subnet (float64 ``[S]``), recomputed only after the
        posterior or the network changed (an imagined rollout asks for it every step)."""
        key = self._state_key()
        if self._mean_offset_cache is None or self._mean_offset_cache[0] != key:
            offset = self.posterior_mean.double() - self._current_subnet()
            self._mean_offset_cache = (key, offset)
        return self._mean_offset_cache[1]

    def _chunks(self, x: torch.Tensor) -> list[torch.Tensor]:
        return [x[i : i + self.chunk_size] for i in range(0, x.shape[0], self.chunk_size)]

    @torch.no_grad()
    def _sample_normalized(self, x):
        mean, var, _ = self._draw_normalized(x, with_covariance=False)
        return mean, var

    @torch.no_grad()
    def _sample_for_forward(self, x):
        if self.predictive != "linearized":
            return super()._sample_for_forward(x)
        # The covariance reuses the Jacobians of the samples.
        mean, var, cov = self._draw_normalized(x, with_covariance=True)
        return mean, var, {self._cov_key: cov}

    def _draw_normalized(self, x: torch.Tensor, *, with_covariance: bool):
        """``(mean, var, epistemic_cov or None)`` of ``N`` fresh samples, in chunks of inputs."""
        self._require_posterior()
        layout = self._layout()
        chunks = self._chunks(x)
        if self.predictive == "mc" and self._draw_pool is not None:
            # One draw per forward, whatever the number of chunks (a planner's thousands of particles).
            draw = self._draw_pool.take()
            outs = [dense_forward(self.net, draw, xc) if isinstance(draw, list) else mc_forward(self.net, layout, xc, draw) for xc in chunks]
            return _cat([o[0] for o in outs]), _cat([o[1] for o in outs]), None
        offsets = self._posterior_offsets(self.num_samples)
        if self.predictive == "mc":
            # A zero offset first: that column is the MAP network, whose variance every sample carries.
            offsets = torch.cat([offsets.new_zeros(offsets.shape[0], 1), offsets], 1)
            outs = [mc_forward(self.net, layout, xc, offsets) for xc in chunks]
        else:
            scale_tril = self.posterior_scale_tril if with_covariance else None
            outs = [linearized_samples(self.net, layout, xc, offsets, scale_tril=scale_tril) for xc in chunks]
        mean, var = (_cat([o[i] for o in outs]) for i in (0, 1))
        cov = _cat([o[2] for o in outs]) if with_covariance and self.predictive == "linearized" else None
        return mean, var, cov

    def draw_pool(self, size: int, *, generator: torch.Generator | None = None) -> PosteriorDrawPool | None:
        """With ``predictive="mc"``, a :class:`~torchrl_bmbrl.models.laplace.predictive.PosteriorDrawPool`
        that forwards inside :meth:`drawing_from` take their samples from; ``None`` for the
        linearised predictive (its samples are cheap)."""
        return PosteriorDrawPool(self, size, generator=generator) if self.predictive == "mc" else None

    @torch.no_grad()
    def _moments_normalized(self, x):
        if self.predictive == "mc":
            return super()._moments_normalized(x)
        self._require_posterior()
        layout = self._layout()
        offset = self._mean_offset().to(self.dtype)
        outs = [linearized_moments(self.net, layout, xc, offset, self.posterior_scale_tril) for xc in self._chunks(x)]
        return tuple(torch.cat([o[i] for o in outs]) for i in (0, 1, 2))

    # --- state ---------------------------------------------------------------------------
    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # The posterior's size is only known once fitted: take the incoming shapes.
        for name in _POSTERIOR_BUFFERS:
            incoming = state_dict.get(prefix + name)
            current = getattr(self, name)
            if isinstance(incoming, torch.Tensor) and incoming.shape != current.shape:
                setattr(self, name, current.new_empty(incoming.shape))
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)


def _cat(chunks: list[torch.Tensor]) -> torch.Tensor:
    # One chunk (the usual imagined batch) needs no copy.
    return chunks[0] if len(chunks) == 1 else torch.cat(chunks)
