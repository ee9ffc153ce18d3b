"""From config sections to library objects: the world model (built and fitted) and its utility.

The runtime a pipeline assembles from them (the SAC agent, the imagined env) is built where it
runs: :mod:`torchrl_bmbrl.trainers.in_model`.
"""

from __future__ import annotations

import torch
from hydra.errors import InstantiationException
from hydra.utils import instantiate
from omegaconf import OmegaConf

from torchrl_bmbrl.configs.recipes import bind_targets
from torchrl_bmbrl.configs.schema import ModelConfig, UtilityConfig
from torchrl_bmbrl.models import DeepEnsemble, MCDropout
from torchrl_bmbrl.models.base import BayesianWorldModel
from torchrl_bmbrl.models.laplace import SubnetLaplace
from torchrl_bmbrl.utilities import (
    Disagreement,
    GaussianEntropy,
    JensenRenyiDivergence,
    MutualInformation,
    PredictionError,
    UtilityModule,
)


def make_model(cfg: ModelConfig, observation_dim: int, action_dim: int, *, device="cpu",
               generator: torch.Generator | None = None) -> BayesianWorldModel:
    """Builds the world model described by ``cfg`` (unfitted) with ``hydra.utils.instantiate``:
    its kind's ``_target_`` (:func:`~torchrl_bmbrl.configs.registry.register_model_kind`) is
    called with the dims, ``device``, ``generator`` and the section's fields but
    :data:`FIT_FIELDS` and ``kind``.

    ``generator`` draws its initial weights (``None``: torch's global generator).

    Example:
        >>> from torchrl_bmbrl.configs.schema import MODEL_CONFIGS
        >>> make_model(MODEL_CONFIGS["dropout"], 3, 2).num_samples
        32
    """
    node = OmegaConf.structured(cfg)
    bind_targets(node)  # a dataclass built in code carries its default `_target_`, not its kind's
    # The fit's settings are fit_model's; the kind has chosen the `_target_`.
    node = OmegaConf.masked_copy(node, [key for key in node if key not in (*FIT_FIELDS, "kind")])
    # Not recursive: a calibration model's section holds its utilities' nodes, built later.
    return _instantiate(node, observation_dim=observation_dim, action_dim=action_dim, device=device, generator=generator,
                        _recursive_=False)


#: The fields of a model section that :func:`fit_model` reads: :func:`make_model` passes the
#: others (but ``kind``) to the section's ``_target_``.
FIT_FIELDS = ("epochs", "max_updates", "min_updates", "batch_size", "lr", "weight_decay", "reinitialize", "train_noise")


def _instantiate(node, **kwargs):
    try:
        return instantiate(node, **kwargs)
    except InstantiationException as err:
        # Hydra wraps the constructor's own error (e.g. a ValueError naming the setting), which
        # callers and the CLI report as a bad setting.
        raise (err.__cause__ or err) from None


def fit_model(model: BayesianWorldModel, data, cfg: ModelConfig, *, seed: int, reinitialize: bool | None = None) -> list[float]:
    """Fits ``model`` on ``data`` as ``cfg`` says (fresh weights or warm start, unless overridden).

    Returns:
        The mean training loss of each epoch (:meth:`~torchrl_bmbrl.models.base.BayesianWorldModel.fit`).

    Example:
        >>> from tensordict import TensorDict
        >>> from torchrl_bmbrl.configs.schema import EnsembleConfig
        >>> cfg = EnsembleConfig(num_samples=2, hidden_sizes=[8], epochs=3, batch_size=16)
        >>> model = make_model(cfg, 3, 1)
        >>> data = TensorDict({"observation": torch.randn(32, 3), "action": torch.randn(32, 1),
        ...                    ("next", "observation"): torch.randn(32, 3)}, [32])
        >>> len(fit_model(model, data, cfg, seed=0))  # one loss per epoch
        3
    """
    return model.fit(
        data, epochs=cfg.epochs, batch_size=cfg.batch_size, lr=cfg.lr, weight_decay=cfg.weight_decay,
        reinitialize=cfg.reinitialize if reinitialize is None else reinitialize, seed=seed,
        train_noise=(cfg.train_noise.state, cfg.train_noise.action, cfg.train_noise.target),
        max_updates=cfg.max_updates, min_updates=cfg.min_updates,
    )


# The built-in kinds' builders (their `_target_`). Each receives the section's fields but the
# fit's; a calibration model's utilities and (for a section not narrowed) the other kinds'
# fields pass through ``unused``.
def ensemble_model(observation_dim: int, action_dim: int, *, num_samples: int, hidden_sizes, activation: str,
                   init: str = "authors", device="cpu", generator=None, **unused) -> DeepEnsemble:
    """A :class:`~torchrl_bmbrl.models.DeepEnsemble` of ``num_samples`` members (``model=ensemble``)."""
    return DeepEnsemble(observation_dim, action_dim, num_members=num_samples, hidden_sizes=tuple(hidden_sizes),
                        activation=activation, init=init, device=device, generator=generator)


def dropout_model(observation_dim: int, action_dim: int, *, num_samples: int, hidden_sizes, activation: str,
                  dropout: float, dropout_after: int | None, init: str = "authors", device="cpu", generator=None, **unused) -> MCDropout:
    """An :class:`~torchrl_bmbrl.models.MCDropout` network (``model=dropout``)."""
    return MCDropout(observation_dim, action_dim, num_samples=num_samples, dropout=dropout, dropout_after=dropout_after,
                     hidden_sizes=tuple(hidden_sizes), activation=activation, init=init, device=device, generator=generator)


def laplace_model(observation_dim: int, action_dim: int, *, num_samples: int, hidden_sizes, activation: str,
                  subnet_size: int, subnet_selection: str, prior_precision: str, predictive: str,
                  noise_multiplier: float, marglik_prior_init: float, marglik_noise_init: float,
                  marglik_carry_over: bool, objective: str, prior_precision_init: float = 5.0,
                  noise_std_init: float = 1.0, carry_hyperparameters: bool = True, variance_offset: bool = True,
                  init: str = "authors", device="cpu", generator=None, **unused) -> SubnetLaplace:
    """A :class:`~torchrl_bmbrl.models.laplace.SubnetLaplace` (``model=laplace``); a numeric
    ``prior_precision`` string is a fixed precision."""
    prior = prior_precision if prior_precision in ("marglik", "validation") else float(prior_precision)
    return SubnetLaplace(
        observation_dim, action_dim, num_samples=num_samples, subnet_size=subnet_size,
        subnet_selection=subnet_selection, prior_precision=prior, predictive=predictive,
        noise_multiplier=noise_multiplier, marglik_prior_init=marglik_prior_init, marglik_noise_init=marglik_noise_init,
        marglik_carry_over=marglik_carry_over, prior_precision_init=prior_precision_init, noise_std_init=noise_std_init,
        carry_hyperparameters=carry_hyperparameters, variance_offset=variance_offset,
        objective=objective, hidden_sizes=tuple(hidden_sizes),
        activation=activation, init=init, device=device, generator=generator,
    )


def make_utility_module(cfg: UtilityConfig, model: BayesianWorldModel) -> UtilityModule:
    """The utility module of ``cfg`` for ``model``, built with ``hydra.utils.instantiate``.

    Example:
        >>> from torchrl_bmbrl.configs.schema import MODEL_CONFIGS, UTILITY_CONFIGS
        >>> type(make_utility_module(UTILITY_CONFIGS["jrd"], make_model(MODEL_CONFIGS["ensemble"], 3, 2))).__name__
        'JensenRenyiDivergence'
    """
    node = OmegaConf.structured(cfg)
    bind_targets(node)
    return _instantiate(node, model=model, _recursive_=False)


# The utility/ group's factories; ``unused``: the shared UtilityConfig's fields of other utilities.
def _squash(squash: bool, squash_scale: float = 3.5, squash_temperature: float = 100.0) -> dict:
    return {"squash": squash, "squash_scale": squash_scale, "squash_temperature": squash_temperature}


def entropy_utility(model: BayesianWorldModel, *, squash: bool, covariance: str, squash_scale: float = 3.5,
                    squash_temperature: float = 100.0, **unused) -> GaussianEntropy:
    """Gaussian entropy; of the closed-form epistemic covariance when the model predicts one
    (linearised Laplace)."""
    return GaussianEntropy(covariance=covariance, **_squash(squash, squash_scale, squash_temperature), **_source(model))


def mutual_information_utility(model: BayesianWorldModel, *, squash: bool, covariance: str, squash_scale: float = 3.5,
                               squash_temperature: float = 100.0, **unused) -> MutualInformation:
    """BALD; of the closed-form epistemic covariance when the model predicts one (linearised Laplace)."""
    return MutualInformation(covariance=covariance, **_squash(squash, squash_scale, squash_temperature), **_source(model))


def _source(model: BayesianWorldModel) -> dict:
    # A model that writes a closed-form epistemic covariance (linearised Laplace) is read from it.
    return {"source": "covariance"} if "delta_epistemic_cov" in {k[-1] for k in model.out_keys} else {}


def jrd_utility(model: BayesianWorldModel, *, squash: bool, decay: float | None, squash_scale: float = 3.5,
                squash_temperature: float = 100.0, **unused) -> JensenRenyiDivergence:
    """The Jensen-Rényi divergence (MAX), with the variance ``decay`` if given."""
    return JensenRenyiDivergence(decay=decay, **_squash(squash, squash_scale, squash_temperature))


def disagreement_utility(model: BayesianWorldModel, *, squash: bool, squash_scale: float = 3.5,
                         squash_temperature: float = 100.0, **unused) -> Disagreement:
    """The members' disagreement on the mean."""
    return Disagreement(**_squash(squash, squash_scale, squash_temperature))


def prediction_error_utility(model: BayesianWorldModel, *, squash: bool, error_space: str = "state", squash_scale: float = 3.5,
                             squash_temperature: float = 100.0, **unused) -> PredictionError:
    """The prediction error; ``error_space="state"``: the authors' PERX error of the next state."""
    keys = {}
    if error_space == "state":
        keys = {"loc_key": model.prediction_keys["state_loc"], "target_key": model.prediction_keys["state_target"]}
    return PredictionError(**_squash(squash, squash_scale, squash_temperature), **keys)
