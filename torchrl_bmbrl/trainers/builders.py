"""From config sections to library objects: world model, utility, SAC agent, policy in the model."""

from __future__ import annotations

import dataclasses
import logging

import torch
from hydra.errors import InstantiationException
from hydra.utils import instantiate
from omegaconf import OmegaConf
from tensordict import TensorDict, TensorDictBase
from torchrl.data import TensorSpec
from torchrl.envs import Compose, ObservationNorm, StepCounter, TransformedEnv

from torchrl_bmbrl.envs.bayesian_model_env import BayesianModelEnv
from torchrl_bmbrl.models import DeepEnsemble, MCDropout
from torchrl_bmbrl.models.base import BayesianWorldModel
from torchrl_bmbrl.models.laplace import SubnetLaplace
from torchrl_bmbrl.trainers.sac import SACAgent, SACConfig, make_sac
from torchrl_bmbrl.trainers.config import ModelConfig, PolicyConfig, UtilityConfig, bind_targets
from torchrl_bmbrl.trainers.policy import train_policy_in_env
from torchrl_bmbrl.utilities import (
    Disagreement,
    GaussianEntropy,
    JensenRenyiDivergence,
    PredictionError,
    UtilityModule,
    UtilityReward,
)

logger = logging.getLogger(__name__)

#: Where the policy reads the normalised state (the raw ``"observation"`` feeds the model).
NORMALIZED_OBSERVATION_KEY = "observation_norm"


def make_model(cfg: ModelConfig, observation_dim: int, action_dim: int, *, device="cpu") -> BayesianWorldModel:
    """Builds the world model described by ``cfg`` (unfitted) with ``hydra.utils.instantiate``.

    Example:
        >>> from torchrl_bmbrl.trainers.config import MODEL_CONFIGS
        >>> make_model(MODEL_CONFIGS["dropout"], 3, 2).num_samples
        32
    """
    node = OmegaConf.structured(cfg)
    bind_targets(node)  # a dataclass built in code carries its default `_target_`, not its kind's
    # Not recursive: a calibration model's section holds its utilities' nodes, built later.
    return _instantiate(node, observation_dim=observation_dim, action_dim=action_dim, device=device, _recursive_=False)


def _instantiate(node, **kwargs):
    try:
        return instantiate(node, **kwargs)
    except InstantiationException as err:
        # Hydra wraps the constructor's own error (e.g. a ValueError naming the setting), which
        # callers and the CLI report as a bad setting.
        raise (err.__cause__ or err) from None


# The model/ group's factories. Each receives every field of the shared ModelConfig: the fit
# settings (epochs, lr, ...) are fit_model's and the other kinds' fields are not this kind's,
# so both pass through ``unused``.
def ensemble_model(observation_dim: int, action_dim: int, *, num_samples: int, hidden_sizes, activation: str,
                   init: str = "authors", device="cpu", **unused) -> DeepEnsemble:
    """A :class:`~torchrl_bmbrl.models.DeepEnsemble` of ``num_samples`` members (``model=ensemble``)."""
    return DeepEnsemble(observation_dim, action_dim, num_members=num_samples, hidden_sizes=tuple(hidden_sizes),
                        activation=activation, init=init, device=device)


def dropout_model(observation_dim: int, action_dim: int, *, num_samples: int, hidden_sizes, activation: str,
                  dropout: float, dropout_after: int | None, init: str = "authors", device="cpu", **unused) -> MCDropout:
    """An :class:`~torchrl_bmbrl.models.MCDropout` network (``model=dropout``)."""
    return MCDropout(observation_dim, action_dim, num_samples=num_samples, dropout=dropout, dropout_after=dropout_after,
                     hidden_sizes=tuple(hidden_sizes), activation=activation, init=init, device=device)


def laplace_model(observation_dim: int, action_dim: int, *, num_samples: int, hidden_sizes, activation: str,
                  subnet_size: int, subnet_selection: str, prior_precision: str, predictive: str,
                  noise_multiplier: float, marglik_prior_init: float, marglik_noise_init: float,
                  marglik_carry_over: bool, objective: str, prior_precision_init: float = 5.0,
                  noise_std_init: float = 1.0, carry_hyperparameters: bool = True, variance_offset: bool = True,
                  init: str = "authors", device="cpu", **unused) -> SubnetLaplace:
    """A :class:`~torchrl_bmbrl.models.laplace.SubnetLaplace` (``model=laplace``); a numeric
    ``prior_precision`` string is a fixed precision."""
    prior = prior_precision if prior_precision in ("marglik", "validation") else float(prior_precision)
    return SubnetLaplace(
        observation_dim, action_dim, num_samples=num_samples, subnet_size=subnet_size,
        subnet_selection=subnet_selection, prior_precision=prior, predictive=predictive,
        noise_multiplier=noise_multiplier, marglik_init=(marglik_prior_init, marglik_noise_init),
        marglik_carry_over=marglik_carry_over, hyperparameters_init=(prior_precision_init, noise_std_init),
        carry_hyperparameters=carry_hyperparameters, variance_offset=variance_offset,
        objective=objective, hidden_sizes=tuple(hidden_sizes),
        activation=activation, init=init, device=device,
    )


def fit_model(model: BayesianWorldModel, data, cfg: ModelConfig, *, seed: int, reinitialize: bool | None = None) -> list[float]:
    """Fits ``model`` on ``data`` as ``cfg`` says (fresh weights or warm start, unless overridden)."""
    return model.fit(
        data, epochs=cfg.epochs, batch_size=cfg.batch_size, lr=cfg.lr, weight_decay=cfg.weight_decay,
        reinitialize=cfg.reinitialize if reinitialize is None else reinitialize, seed=seed,
        train_noise=(cfg.train_noise.state, cfg.train_noise.action, cfg.train_noise.target),
    )


def make_utility_module(cfg: UtilityConfig, model: BayesianWorldModel) -> UtilityModule:
    """The utility module of ``cfg`` for ``model``, built with ``hydra.utils.instantiate``.

    Example:
        >>> from torchrl_bmbrl.trainers.config import MODEL_CONFIGS, UTILITY_CONFIGS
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
    source = {"source": "covariance"} if "delta_epistemic_cov" in {k[-1] for k in model.out_keys} else {}
    return GaussianEntropy(covariance=covariance, **_squash(squash, squash_scale, squash_temperature), **source)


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


def sac_config(cfg: PolicyConfig, *, device) -> SACConfig:
    s = cfg.sac
    return SACConfig(
        hidden_sizes=tuple(s.hidden_sizes), activation=s.activation, lr=s.lr, alpha=s.alpha,
        fixed_alpha=s.fixed_alpha, gamma=s.gamma, tau=s.tau, batch_size=s.batch_size,
        replay_capacity=s.replay_capacity, version=s.version, init=s.init, log_std=s.log_std,
        grad_clip=s.grad_clip, action_penalty=s.action_penalty, fused=s.fused, device=str(device),
        precision=cfg.precision,
    )


def rewarded_transitions(transitions: TensorDictBase, reward: torch.Tensor) -> TensorDictBase:
    """Real transitions with ``reward`` as ``("next", "reward")``, in the keys SAC reads
    (observation, action, next observation, reward, done, terminated), on ``reward``'s device."""
    device = reward.device
    td = transitions.to(device)
    n = td.shape[0]
    # Real episodes are truncated, never terminated: bootstrapping stays on.
    not_done = torch.zeros(n, 1, dtype=torch.bool, device=device)
    return TensorDict(
        {
            "observation": td["observation"],
            "action": td["action"],
            ("next", "observation"): td["next", "observation"],
            ("next", "reward"): reward.reshape(n, 1).to(td["observation"].dtype),
            ("next", "done"): not_done,
            ("next", "terminated"): not_done.clone(),
        },
        [n],
        device=device,
    )


@torch.no_grad()
def relabel(model: BayesianWorldModel, utility, transitions: TensorDictBase, *, chunk: int = 2048) -> TensorDictBase:
    """Real transitions rewarded by the model's utility (see :func:`rewarded_transitions`),
    on the model's device."""
    out = []
    for start in range(0, transitions.shape[0], chunk):
        td = transitions[start : start + chunk].to(model.device)
        pred = model(td.select(model.observation_key, model.action_key, model.next_observation_key))
        reward = utility(pred).get(utility.out_keys[0])
        bad = ~torch.isfinite(reward)
        if bad.any():
            logger.warning("relabel: %d non-finite utility values replaced by 0.", int(bad.sum()))
            reward = torch.where(bad, torch.zeros_like(reward), reward)
        out.append(rewarded_transitions(td, reward))
    return torch.cat(out)


def task_relabel(transitions: TensorDictBase, reward_fn, *, device="cpu") -> TensorDictBase:
    """Real transitions rewarded by a task's ``reward_fn(s, a, s')`` (see
    :func:`rewarded_transitions`): the evaluation's task agent starts from these, as the
    exploration agent starts from :func:`relabel`'s."""
    td = transitions.to(device)
    reward = torch.as_tensor(reward_fn(td["observation"], td["action"], td["next", "observation"]), device=device)
    return rewarded_transitions(td, reward)


def observation_norm(model: BayesianWorldModel) -> ObservationNorm:
    """The policy-input transform: states standardised with the model's input normaliser.

    It writes ``"observation_norm"`` beside the raw ``"observation"`` (which the world model
    keeps reading). The statistics are copied, so a later refit does not change what an
    existing policy sees.
    """
    d = model.observation_dim
    return ObservationNorm(
        loc=model.normalizer.inputs.mean[:d].detach().clone(),
        scale=model.normalizer.inputs.std[:d].detach().clone(),
        in_keys=["observation"],
        out_keys=[NORMALIZED_OBSERVATION_KEY],
        standard_normal=True,
    )


def normalize_transitions(transitions: TensorDictBase, transform: ObservationNorm) -> TensorDictBase:
    """Applies ``transform`` to the root and ``"next"`` observations of a batch of transitions."""
    out = transform(transitions.clone(False))
    out.set("next", transform(out.get("next").clone(False)))
    return out


def make_agent(
    model: BayesianWorldModel, action_spec: TensorSpec, cfg: PolicyConfig, *, device="cpu", capacity: int | None = None
) -> SACAgent:
    """A fresh SAC agent for a policy trained in ``model`` (see :class:`PolicyConfig`).

    With ``cfg.normalize_observations`` the agent reads ``"observation_norm"`` and carries the
    :func:`observation_norm` transform of the model as its policy input, so its deterministic
    policy acts on raw real observations.

    Args:
        capacity: transitions the replay must hold without overwriting (default: the
            configured ``replay_capacity``); the storage is sized to ``min`` of both.
    """
    sac = sac_config(cfg, device=device)
    if capacity is not None:
        sac = dataclasses.replace(sac, replay_capacity=max(1, min(sac.replay_capacity, capacity)))
    if not cfg.normalize_observations:
        return make_sac(model.observation_dim, action_spec, config=sac)
    return make_sac(
        model.observation_dim, action_spec, config=sac, observation_key=NORMALIZED_OBSERVATION_KEY,
        observation_transform=observation_norm(model).to(device),
    )


def make_imagined_env(
    model: BayesianWorldModel,
    start_states: torch.Tensor,
    action_spec: TensorSpec,
    cfg: PolicyConfig,
    *,
    utility=None,
    reward_fn=None,
    observation_transform: ObservationNorm | None = None,
    device="cpu",
    seed: int | None = None,
) -> TransformedEnv:
    """The imagined MDP of ``cfg``: the model, a horizon, a utility or task reward, and the
    policy's observation transform."""
    low, high = action_spec.space.low.reshape(-1, action_spec.shape[-1])[0], action_spec.space.high.reshape(-1, action_spec.shape[-1])[0]
    env = BayesianModelEnv(
        model, start_states, action_low=low, action_high=high, batch_size=cfg.num_actors,
        sampling=cfg.sampling, moments_covariance=cfg.moments_covariance, reward_fn=reward_fn, device=device, seed=seed,
        precision=cfg.precision, compile=cfg.compile, cudagraphs=cfg.cudagraphs,
    )
    transforms = [StepCounter(cfg.horizon)]
    if utility is not None:
        transforms.append(UtilityReward(utility))
    if observation_transform is not None:
        transforms.append(observation_transform.clone())
    return TransformedEnv(env, Compose(*transforms))


def plan_in_model(
    model: BayesianWorldModel,
    start_states: torch.Tensor,
    action_spec: TensorSpec,
    cfg: PolicyConfig,
    *,
    utility=None,
    reward_fn=None,
    prefill: TensorDictBase | None = None,
    device="cpu",
    seed: int | None = None,
    progress: bool = False,
) -> tuple[SACAgent, dict]:
    """Trains a fresh SAC policy inside the model on a utility (exploration) or a task reward.

    The authors' schedule: the replay is pre-filled with ``prefill`` (real
    transitions rewarded by the utility or the task), ``cfg.reactive_updates`` SAC updates run
    on it, the replay is emptied if ``cfg.reset_replay`` (exploration), then
    ``cfg.warmup_episodes`` random and ``cfg.episodes`` policy episodes of ``cfg.horizon``
    imagined steps run from ``start_states`` (the current real state, or a pool of states),
    the updates following each frozen-policy episode (``cfg.update_schedule="episode"``) or
    each step (``"step"``).

    Args:
        start_states: ``[M, obs_dim]`` states the imagined actors start from.

    Returns:
        The trained agent and the statistics of :func:`train_policy_in_env`.
    """
    # The replay never holds more than this run adds, so it never overwrites: allocate only that.
    needed = (cfg.warmup_episodes + cfg.episodes) * cfg.horizon * cfg.num_actors
    if not cfg.reset_replay:
        needed += len(prefill) if prefill is not None else 0
    agent = make_agent(model, action_spec, cfg, device=device, capacity=max(needed, len(prefill) if prefill is not None else 0))
    env = make_imagined_env(
        model, start_states, action_spec, cfg, utility=utility, reward_fn=reward_fn,
        observation_transform=agent.observation_transform, device=device, seed=seed,
    )
    if prefill is not None and agent.observation_transform is not None:
        prefill = normalize_transitions(prefill.to(device), agent.observation_transform)
    stats = train_policy_in_env(
        env, agent, episodes=cfg.episodes, steps_per_episode=cfg.horizon, warmup_episodes=cfg.warmup_episodes,
        updates_per_step=cfg.updates_per_step, update_schedule=cfg.update_schedule, prefill=prefill,
        reactive_updates=cfg.reactive_updates if prefill is not None else 0, reset_replay=cfg.reset_replay,
        progress=progress,
    )
    check_finite_agent(agent)
    return agent, stats


def train_reactive(
    model: BayesianWorldModel, action_spec: TensorSpec, cfg: PolicyConfig, relabelled: TensorDictBase, *, device="cpu"
) -> tuple[SACAgent, dict]:
    """A fresh agent trained only by ``cfg.reactive_updates`` SAC updates on relabelled real
    transitions: the reactive mode (PERX), whose utility needs the true next state."""
    agent = make_agent(model, action_spec, cfg, device=device, capacity=len(relabelled))
    if agent.observation_transform is not None:
        relabelled = normalize_transitions(relabelled.to(device), agent.observation_transform)
    stats = train_policy_in_env(
        None, agent, episodes=0, steps_per_episode=1, warmup_episodes=0, prefill=relabelled,
        reactive_updates=max(cfg.reactive_updates, 1),
    )
    check_finite_agent(agent)
    return agent, stats


def check_finite_agent(agent: SACAgent) -> None:
    """Raises FloatingPointError if SAC training left a non-finite parameter."""
    for name, value in agent.loss.named_parameters():
        if not torch.isfinite(value).all():
            raise FloatingPointError(f"SAC training produced non-finite values in {name!r}.")
