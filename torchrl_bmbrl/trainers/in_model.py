"""Training a fresh SAC policy inside a world model: the one home of in-model training.

A task solver (:class:`~torchrl_bmbrl.solvers.SACSolver`), the explorer
(:class:`~torchrl_bmbrl.solvers.ExplorationSolver`) and studies build it from the same plain
arguments: a model, start states, an action spec, a reward (a utility or a task's
``reward_fn``) and a :class:`PolicyConfig` of numbers (the ``policy`` section of a recipe, or one
built in code). :func:`train_in_model` trains the authors' fresh agent of a re-plan (reactive
updates on relabelled real data, then imagined episodes) with
:func:`~torchrl_bmbrl.trainers.sac.train_policy_in_env`; :func:`train_reactive` is PERX's
reactive-only agent; :func:`relabel` and :func:`task_relabel` reward real transitions with a
utility or a task. What they train is assembled here: the agent (:func:`make_agent`, reading
states standardised by :func:`observation_norm`) and its imagined env (:func:`make_imagined_env`).

Example:
    >>> from torchrl.data import Bounded
    >>> from torchrl_bmbrl.agents.sac import SACConfig
    >>> from torchrl_bmbrl.models import DeepEnsemble
    >>> model = DeepEnsemble(3, 1, num_members=2, hidden_sizes=(8,))
    >>> policy = PolicyConfig(episodes=1, warmup_episodes=0, horizon=3, num_actors=2, reactive_updates=0,
    ...                       sac=SACConfig(hidden_sizes=(8,), batch_size=4))
    >>> agent, stats = train_in_model(model, torch.zeros(1, 3), Bounded(-1.0, 1.0, shape=(1,)), policy,
    ...                               reward_fn=lambda s, a, s2: -(s2**2).sum(-1), seed=0)
    >>> stats["env_steps"], agent.num_updates
    (6, 3)
"""

from __future__ import annotations

import dataclasses
import logging

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict, TensorDictBase
from torchrl.data import TensorSpec
from torchrl.envs import Compose, ObservationNorm, StepCounter, TransformedEnv

from torchrl_bmbrl.agents.sac import SACAgent, SACConfig, make_sac
from torchrl_bmbrl.configs.checks import Checked, check_choice, check_non_negative, check_positive
from torchrl_bmbrl.envs.bayesian_model_env import BayesianModelEnv
from torchrl_bmbrl.envs.real import action_bounds
from torchrl_bmbrl.models.base import BayesianWorldModel
from torchrl_bmbrl.models.precision import PRECISIONS
from torchrl_bmbrl.models.propagation import COVARIANCES, PROPAGATIONS
from torchrl_bmbrl.trainers.sac import UPDATE_SCHEDULES, train_policy_in_env
from torchrl_bmbrl.utilities import UncertaintyPenalty, UtilityReward

logger = logging.getLogger(__name__)

#: Where a policy's imagined actors start (:attr:`PolicyConfig.start_states`).
START_STATES = ("current", "buffer")


@dataclasses.dataclass
class PolicyConfig(Checked):
    """Training a policy inside the model (imagined env + SAC).

    Example:
        >>> policy = PolicyConfig(horizon=10, num_actors=8)
        >>> policy.sampling, policy.sac.alpha
        ('ts1', 0.02)
        >>> PolicyConfig(sampling="ts2")
        Traceback (most recent call last):
            ...
        ValueError: sampling='ts2': expected one of ('ts1', 'ts_inf', 'mean', 'moments').
    """

    episodes: int = 47  # + 3 random warm-up episodes: the authors' 50, the first 3 random
    horizon: int = 50
    num_actors: int = 128
    warmup_episodes: int = 3
    updates_per_step: int = 1
    reactive_updates: int = 100
    # "episode": each imagined episode runs with the policy frozen, then updates_per_step x horizon
    # updates (the authors' SAC.episode); "step": updates_per_step updates after every step.
    update_schedule: str = "episode"
    # "current": every imagined actor starts from the real state the policy is about to act
    # in (exploration) or the real episode's reset state (evaluation), as the authors do;
    # "buffer": from states drawn from the real buffer.
    start_states: str = "current"
    # Empty the replay after the reactive updates, so only imagined data trains the policy
    # (the authors' exploration); evaluation keeps the real transitions.
    reset_replay: bool = True
    # SAC reads states standardised with the world model's input normaliser.
    normalize_observations: bool = True
    # The imagined env's propagation (the one engine the planner's ``mpc.propagation`` uses too,
    # torchrl_bmbrl.models.propagation); the key keeps its old name, which run dirs' configs hold.
    sampling: str = "ts1"
    # sampling="moments": the authors' diagonal predictive, or "full" epistemic covariance.
    moments_covariance: str = "diagonal"
    # "bf16": the imagined model's forward and SAC's forward/backward under bfloat16 autocast
    # (a win where the hardware has bf16 matmuls: AMX CPUs, recent GPUs); the model fit stays fp32.
    precision: str = "fp32"
    # torch.compile the imagined model's forward (compiled on a re-plan's first step).
    compile: bool = False
    # device=cuda only: replay the imagined model's forward as a CUDA graph.
    cudagraphs: bool = False
    # The authors' SAC (MAX's sac.py); TorchRL's SAC v2 as it comes: ``version=2 activation=relu
    # init=torchrl log_std=softplus grad_clip=null action_penalty=0``.
    sac: SACConfig = dataclasses.field(default_factory=SACConfig)

    def check(self) -> None:
        check_positive(self, "horizon", "num_actors")
        check_non_negative(self, "episodes", "warmup_episodes", "updates_per_step", "reactive_updates")
        check_choice(self, "update_schedule", UPDATE_SCHEDULES)
        check_choice(self, "start_states", START_STATES)
        check_choice(self, "sampling", PROPAGATIONS)
        check_choice(self, "moments_covariance", COVARIANCES)
        check_choice(self, "precision", PRECISIONS)



#: Where the policy reads the normalised state (the raw ``"observation"`` feeds the model).
NORMALIZED_OBSERVATION_KEY = "observation_norm"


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


def sac_config(cfg: PolicyConfig) -> SACConfig:
    """The :class:`~torchrl_bmbrl.agents.sac.SACConfig` of a policy section (a config node or the dataclass)."""
    sac = cfg.sac
    return OmegaConf.to_object(sac) if isinstance(sac, DictConfig) else sac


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

    Example:
        >>> from torchrl.data import Bounded
        >>> from torchrl_bmbrl.agents.sac import SACConfig
        >>> from torchrl_bmbrl.models import DeepEnsemble
        >>> model = DeepEnsemble(3, 1, num_members=2, hidden_sizes=(8,))
        >>> agent = make_agent(model, Bounded(-1.0, 1.0, shape=(1,)), PolicyConfig(sac=SACConfig(hidden_sizes=(8,))), capacity=100)
        >>> agent.actor.in_keys, type(agent.observation_transform).__name__, agent.replay_buffer.storage.max_size
        (['observation_norm'], 'ObservationNorm', 100)
    """
    sac = sac_config(cfg)
    if capacity is not None:
        sac = dataclasses.replace(sac, replay_capacity=max(1, min(sac.replay_capacity, capacity)))
    where = {"device": device, "precision": cfg.precision}
    if not cfg.normalize_observations:
        return make_sac(model.observation_dim, action_spec, config=sac, **where)
    return make_sac(
        model.observation_dim, action_spec, config=sac, observation_key=NORMALIZED_OBSERVATION_KEY,
        observation_transform=observation_norm(model).to(device), **where,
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
    penalty: float = 0.0,
) -> TransformedEnv:
    """The imagined MDP of ``cfg``: the model, a horizon, a utility or task reward (minus
    ``penalty ×`` the epistemic std), and the policy's observation transform.

    Example:
        >>> from torchrl.data import Bounded
        >>> from torchrl_bmbrl.models import DeepEnsemble
        >>> from torchrl_bmbrl.utilities import make_utility
        >>> model = DeepEnsemble(3, 1, num_members=2, hidden_sizes=(8,))
        >>> env = make_imagined_env(model, torch.zeros(1, 3), Bounded(-1.0, 1.0, shape=(1,)),
        ...                         PolicyConfig(horizon=5, num_actors=4), utility=make_utility("disagreement"), seed=0)
        >>> [type(t).__name__ for t in env.transform]
        ['StepCounter', 'UtilityReward']
        >>> env.rollout(5, break_when_any_done=False)["next", "reward"].shape  # 4 actors, 5 imagined steps
        torch.Size([4, 5, 1])
    """
    low, high = action_bounds(action_spec)
    env = BayesianModelEnv(
        model, start_states, action_low=low, action_high=high, batch_size=cfg.num_actors,
        propagation=cfg.sampling, moments_covariance=cfg.moments_covariance, reward_fn=reward_fn, device=device, seed=seed,
        precision=cfg.precision, compile=cfg.compile, cudagraphs=cfg.cudagraphs,
    )
    transforms = [StepCounter(cfg.horizon)]
    if utility is not None:
        transforms.append(UtilityReward(utility))
    if penalty:
        transforms.append(UncertaintyPenalty(penalty))
    if observation_transform is not None:
        transforms.append(observation_transform.clone())
    return TransformedEnv(env, Compose(*transforms))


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
    on the model's device.

    Example:
        >>> from torchrl_bmbrl.models import DeepEnsemble
        >>> from torchrl_bmbrl.utilities import make_utility
        >>> model = DeepEnsemble(3, 1, num_members=2, hidden_sizes=(8,))
        >>> real = TensorDict({"observation": torch.zeros(5, 3), "action": torch.zeros(5, 1),
        ...                    ("next", "observation"): torch.ones(5, 3)}, [5])
        >>> rewarded = relabel(model, make_utility("disagreement"), real)
        >>> rewarded["next", "reward"].shape, bool(rewarded["next", "done"].any())  # real episodes never terminate
        (torch.Size([5, 1]), False)
    """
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
    exploration agent starts from :func:`relabel`'s.

    Example:
        >>> real = TensorDict({"observation": torch.zeros(2, 3), "action": torch.zeros(2, 1),
        ...                    ("next", "observation"): torch.ones(2, 3)}, [2])
        >>> task_relabel(real, lambda s, a, s2: s2.sum(-1))["next", "reward"]
        tensor([[3.],
                [3.]])
    """
    td = transitions.to(device)
    reward = torch.as_tensor(reward_fn(td["observation"], td["action"], td["next", "observation"]), device=device)
    return rewarded_transitions(td, reward)


def imagined_start_states(policy: PolicyConfig, current: torch.Tensor, data: TensorDictBase) -> torch.Tensor:
    """Where a policy's imagined actors start (``policy.start_states``): the real state
    ``current`` (``"current"``, the authors'), or every real state of ``data`` (``"buffer"``)."""
    return current.reshape(1, -1) if policy.start_states == "current" else data["observation"]


def train_in_model(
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
    penalty: float = 0.0,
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
        penalty: the imagined reward minus ``penalty ×`` the model's epistemic std
            (:class:`~torchrl_bmbrl.utilities.UncertaintyPenalty`, MOPO); the real prefill is
            not penalised.

    Returns:
        The trained agent and the statistics of :func:`train_policy_in_env`.

    Example:
        >>> from torchrl.data import Bounded
        >>> from torchrl_bmbrl.agents.sac import SACConfig
        >>> from torchrl_bmbrl.models import DeepEnsemble
        >>> model = DeepEnsemble(3, 1, num_members=2, hidden_sizes=(8,))
        >>> cfg = PolicyConfig(episodes=1, warmup_episodes=1, horizon=4, num_actors=4, reactive_updates=0,
        ...                    sac=SACConfig(hidden_sizes=(8,), batch_size=8))
        >>> agent, stats = train_in_model(model, torch.zeros(1, 3), Bounded(-1.0, 1.0, shape=(1,)), cfg,
        ...                               reward_fn=lambda s, a, s2: -(s2**2).sum(-1), seed=0)
        >>> stats["env_steps"], stats["updates"], agent.num_updates  # 2 episodes x 4 actors x 4 steps
        (32, 4, 4)
    """
    # The replay never holds more than this run adds, so it never overwrites: allocate only that.
    needed = (cfg.warmup_episodes + cfg.episodes) * cfg.horizon * cfg.num_actors
    if not cfg.reset_replay:
        needed += len(prefill) if prefill is not None else 0
    agent = make_agent(model, action_spec, cfg, device=device, capacity=max(needed, len(prefill) if prefill is not None else 0))
    env = make_imagined_env(
        model, start_states, action_spec, cfg, utility=utility, reward_fn=reward_fn,
        observation_transform=agent.observation_transform, device=device, seed=seed, penalty=penalty,
    )
    if prefill is not None:
        prefill = agent.normalize(prefill.to(device))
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
    transitions: the reactive mode (PERX), whose utility needs the true next state.

    Example:
        >>> from torchrl.data import Bounded
        >>> from torchrl_bmbrl.agents.sac import SACConfig
        >>> from torchrl_bmbrl.models import DeepEnsemble
        >>> real = TensorDict({"observation": torch.zeros(8, 3), "action": torch.zeros(8, 1),
        ...                    ("next", "observation"): torch.ones(8, 3)}, [8])
        >>> agent, stats = train_reactive(DeepEnsemble(3, 1, num_members=2, hidden_sizes=(8,)), Bounded(-1.0, 1.0, shape=(1,)),
        ...                               PolicyConfig(reactive_updates=3, sac=SACConfig(hidden_sizes=(8,), batch_size=4)),
        ...                               task_relabel(real, lambda s, a, s2: s2.sum(-1)))
        >>> stats["updates"], stats["env_steps"]  # no imagined step
        (3, 0)
    """
    agent = make_agent(model, action_spec, cfg, device=device, capacity=len(relabelled))
    relabelled = agent.normalize(relabelled.to(device))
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
