"""Soft actor-critic, assembled from TorchRL parts with the authors' defaults.

The defaults are the authors' SAC (MAX's ``sac.py``): SAC v1 with a state-value network,
LeakyReLU networks with orthogonal weights and zero biases, a log-std squashed into
``[−20, 2]``, a small actor regulariser and gradients clipped by value at 5; TorchRL's own SAC
v2 is ``SACConfig(version=2, activation="relu", init="torchrl", log_std="softplus",
grad_clip=None, action_penalty=0)``.

:func:`make_sac` builds a tanh-Gaussian :class:`~torchrl.modules.ProbabilisticActor` scaled to
the action bounds, a Q network (TorchRL's :class:`~torchrl.objectives.SACLoss` keeps two
independent copies and their target copies), the loss with a TD(0) value estimator,
:class:`~torchrl.objectives.SoftUpdate` for the targets, Adam optimisers and a
``TensorDictReplayBuffer``. Nothing here is specific to imagined environments: the same agent
trains on any TensorDict of transitions with ``observation``, ``action`` and
``("next", observation | <reward key> | done | terminated)``.

One agent class serves both jobs of the pipeline: an exploration policy and a task policy both
learn from ``("next", "reward")``, which the pipelines fill with the exploration utility or the
task's reward (the key can be changed: :meth:`SACAgent.set_reward_key`).

Example:
    >>> import torch
    >>> from torchrl.data import Bounded
    >>> from torchrl_bmbrl.agents.sac import SACConfig, make_sac
    >>> spec = Bounded(-1.0, 1.0, shape=(6,))
    >>> agent = make_sac(17, spec, config=SACConfig(hidden_sizes=(32, 32), batch_size=8))
    >>> from tensordict import TensorDict
    >>> batch = TensorDict({
    ...     "observation": torch.randn(8, 17), "action": spec.rand((8,)),
    ...     ("next", "observation"): torch.randn(8, 17), ("next", "reward"): torch.randn(8, 1),
    ...     ("next", "done"): torch.zeros(8, 1, dtype=torch.bool),
    ...     ("next", "terminated"): torch.zeros(8, 1, dtype=torch.bool)}, [8])
    >>> sorted(agent.update(batch))
    ['alpha', 'entropy', 'loss_actor', 'loss_alpha', 'loss_qvalue', 'loss_value']
"""

from __future__ import annotations

import dataclasses
import logging
import time
import warnings
from typing import List, Optional, Union

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictModuleBase
from tensordict.utils import NestedKey, unravel_key
from torch import nn
from torchrl.data import Bounded, LazyTensorStorage, TensorDictReplayBuffer, TensorSpec
from torchrl.envs import Transform
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import SACLoss

from torchrl_bmbrl.configs.checks import Checked, bad, check_choice, check_non_negative, check_positive
from torchrl_bmbrl.models.networks import ACTIVATIONS
from torchrl_bmbrl.models.precision import autocast, check_precision
from torchrl_bmbrl.objectives.fused_sac import FusedSACv1Loss
from torchrl_bmbrl.objectives.optim import make_adam
from torchrl_bmbrl.objectives.sac import ForeachSoftUpdate, PenalizedSACLoss

logger = logging.getLogger(__name__)

#: Weight initialisations of :class:`SACConfig` (``init``).
INITS = ("orthogonal", "torchrl")
#: Actor log-std mappings of :class:`SACConfig` (``log_std``).
LOG_STD_MAPPINGS = ("tanh_range", "softplus")
#: The authors' log-std range (MAX's SAC).
LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0



@dataclasses.dataclass
class SACConfig(Checked):
    """Hyperparameters of :func:`make_sac` (defaults: the authors' SAC).

    Args:
        hidden_sizes: widths of the hidden layers of the actor and of each Q network.
        activation: a name of :data:`~torchrl_bmbrl.models.networks.ACTIVATIONS` (``"relu"``,
            ``"silu"``, ``"leaky_relu"``, ...).
        lr: Adam learning rate of the actor, the critics and (if tuned) the temperature.
        alpha: entropy temperature α (its initial value when ``fixed_alpha=False``). The
            authors use 0.02 for exploration and 0.4 for the task policies on HalfCheetah.
        fixed_alpha: keep α constant (authors); False tunes it towards ``target_entropy``.
        target_entropy: ``"auto"`` (−|A|) or a number; used only when α is tuned.
        gamma: discount factor.
        tau: target smoothing, ``θ' ← (1 − τ) θ' + τ θ`` after every update.
        batch_size: transitions per update, sampled with replacement from the replay.
        replay_capacity: transitions the replay holds (the oldest are overwritten); the
            authors' 10⁷ never overwrites. Its CPU storage is allocated untouched, so rows
            never written cost no memory; on CUDA it is real memory: size it to the data
            (the pipelines size it to what a re-plan adds).
        loss_function: critic regression loss, ``"l2"``, ``"l1"`` or ``"smooth_l1"``.
        version: ``1`` (default, the authors' code, a fork of MAX): the original SAC with a
            state-value network ``V(s)`` and its Polyak target, the Q networks regressing on
            ``r + γ V'(s')`` and ``V`` on ``min Q(s, π(s)) − α log π`` of the live Q networks
            (TorchRL's ``SACLoss(value_network=..., delay_qvalue=False)``: no Q targets); ``2``:
            TorchRL's twin-Q SAC with Q targets and no value network.
        init: ``"orthogonal"`` (default, the authors'): orthogonal weights (gain 1) and zero
            biases in every layer of actor, critics and value network; ``"torchrl"``: the
            layers' default init (and TorchRL's resampling of the second Q network).
        log_std: how the actor's second head becomes a log-std: ``"tanh_range"`` (default,
            the authors') ``−20 + 11 (tanh(x) + 1)``, in ``[−20, 2]`` and −9 at ``x = 0``, so a
            fresh policy is almost deterministic; ``"softplus"``: TorchRL's
            ``NormalParamExtractor`` (a biased softplus scale, ≈ 1 at ``x = 0``).
        grad_clip: clip every gradient of actor, critics and value network by value to
            ``[−grad_clip, grad_clip]`` before the step (authors: 5); ``None`` disables.
        action_penalty: ``c`` of the authors' actor regulariser
            ``c · mean(tanh(μ)²) + c · mean(log σ²)`` (pre-squash mean ``μ``, log-std after its
            squash) added to the actor loss (authors: 0.001); 0 disables.
        fused: compute SAC v1's losses with
            :class:`~torchrl_bmbrl.objectives.fused_sac.FusedSACv1Loss` (the same losses from
            the same draws as the ``SACLoss``, in one pass over plain tensors: 2.3× faster at
            2 × 64 / batch 256, 1.4× at 2 × 256 / 4096, ``benchmarks/sac_update.py``); ``False`` calls the
            ``SACLoss`` itself. SAC v2 always calls the ``SACLoss``.

    It is also the ``policy.sac`` section of a run's config
    (:class:`~torchrl_bmbrl.configs.schema.PolicyConfig`): a recipe reaches every field.
    Where the agent runs (``device``, ``precision``) is :func:`make_sac`'s to say.

    Raises:
        ValueError: on an out-of-range value, naming the field.

    Example:
        >>> config = SACConfig(hidden_sizes=(64, 64), alpha=0.4)
        >>> config.hidden_sizes, config.version, config.fixed_alpha
        ([64, 64], 1, True)
        >>> SACConfig(gamma=2.0)
        Traceback (most recent call last):
            ...
        ValueError: gamma=2.0: expected in [0, 1].
    """

    hidden_sizes: List[int] = dataclasses.field(default_factory=lambda: [256, 256])
    activation: str = "leaky_relu"
    lr: float = 1e-3
    alpha: float = 0.02
    fixed_alpha: bool = True
    target_entropy: Union[str, float] = "auto"
    gamma: float = 0.99
    tau: float = 0.005
    batch_size: int = 4096
    replay_capacity: int = 10_000_000
    loss_function: str = "l2"
    version: int = 1
    init: str = "orthogonal"
    log_std: str = "tanh_range"
    grad_clip: Optional[float] = 5.0
    action_penalty: float = 0.001
    fused: bool = True

    def __post_init__(self):
        if isinstance(self.hidden_sizes, tuple):
            self.hidden_sizes = list(self.hidden_sizes)
        super().__post_init__()

    def check(self) -> None:
        if not all(h >= 1 for h in self.hidden_sizes):
            bad("hidden_sizes", self.hidden_sizes, "positive integers")
        if self.activation not in ACTIVATIONS:
            bad("activation", self.activation, f"one of {sorted(ACTIVATIONS)}")
        check_positive(self, "lr", "alpha", what="> 0")
        if self.target_entropy != "auto" and isinstance(self.target_entropy, str):
            bad("target_entropy", self.target_entropy, "'auto' or a number")
        if not 0 <= self.gamma <= 1:
            bad("gamma", self.gamma, "in [0, 1]")
        if not 0 < self.tau <= 1:
            bad("tau", self.tau, "in (0, 1]")
        check_positive(self, "batch_size", "replay_capacity", what=">= 1")
        check_choice(self, "loss_function", ("l2", "l1", "smooth_l1"))
        check_choice(self, "version", (1, 2))
        check_choice(self, "init", INITS)
        check_choice(self, "log_std", LOG_STD_MAPPINGS)
        if self.grad_clip is not None and not self.grad_clip > 0:
            bad("grad_clip", self.grad_clip, "> 0 or None")
        check_non_negative(self, "action_penalty", what=">= 0")


class _FixedExplorationPolicy(TensorDictModuleBase):
    """Runs ``actor`` under a fixed exploration type, whatever the caller's context, after the
    optional ``observation_transform`` (a TorchRL transform writing the actor's input)."""

    def __init__(
        self,
        actor: TensorDictModuleBase,
        exploration_type: ExplorationType,
        observation_transform: Transform | None = None,
    ):
        super().__init__()
        self.actor = actor
        self.exploration_type = exploration_type
        self.observation_transform = observation_transform
        source = actor if observation_transform is None else observation_transform
        self.in_keys = list(source.in_keys)
        self.out_keys = list(actor.out_keys)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.observation_transform is not None:
            tensordict = self.observation_transform(tensordict)
        with set_exploration_type(self.exploration_type):
            return self.actor(tensordict)


class SACAgent:
    """The pieces of one SAC learner, built by :func:`make_sac`.

    Attributes:
        config: the :class:`SACConfig` it was built with.
        actor: ``ProbabilisticActor`` reading ``observation_key``, writing ``action`` (and
            the ``loc``/``scale`` of its tanh-Gaussian).
        qvalue: ``ValueOperator`` ``(observation, action) -> state_action_value``; the loss
            holds two independent parameter sets of it.
        loss: the TorchRL :class:`~torchrl.objectives.SACLoss`.
        target_updater: :class:`ForeachSoftUpdate` on the targets (of V in v1, of Q in v2).
        optimizer: one Adam over actor, critics, the value network (v1) and α (when tuned).
        replay_buffer: ``TensorDictReplayBuffer`` over a ``LazyTensorStorage`` on
            ``device``, sampling ``config.batch_size`` transitions.
        observation_transform: a TorchRL transform that writes ``observation_key`` from what
            an env emits (e.g. an ``ObservationNorm``), applied by :meth:`policy`; ``None``
            when the actor reads the env's observation directly.
        num_updates: number of gradient steps (:meth:`optimize`) so far.
        update_time_s: their wall time, with the replay sampling of their batches when a
            trainer of :mod:`~torchrl_bmbrl.trainers.sac` draws them (on CUDA, launch time:
            kernels run asynchronously).

    Example:
        >>> agent = make_sac(3, Bounded(-1.0, 1.0, shape=(2,)), config=SACConfig(hidden_sizes=(8,), batch_size=16))
        >>> agent.transition_keys
        ['observation', 'action', ('next', 'observation'), ('next', 'reward'), ('next', 'done'), ('next', 'terminated')]
        >>> no = torch.zeros(16, 1, dtype=torch.bool)
        >>> batch = TensorDict({"observation": torch.randn(16, 3), "action": torch.rand(16, 2) * 2 - 1,
        ...                     ("next", "observation"): torch.randn(16, 3), ("next", "reward"): torch.randn(16, 1),
        ...                     ("next", "done"): no, ("next", "terminated"): no}, [16])
        >>> sorted(agent.update(batch)), agent.num_updates
        (['alpha', 'entropy', 'loss_actor', 'loss_alpha', 'loss_qvalue', 'loss_value'], 1)
        >>> agent.policy(deterministic=True)(TensorDict({"observation": torch.zeros(5, 3)}, [5]))["action"].shape
        torch.Size([5, 2])
    """

    def __init__(
        self,
        *,
        config: SACConfig,
        device: str | torch.device = "cpu",
        precision: str = "fp32",
        actor: ProbabilisticActor,
        qvalue: ValueOperator,
        loss: SACLoss,
        observation_key: NestedKey,
        reward_key: NestedKey,
        observation_transform: Transform | None = None,
    ):
        self.config = config
        self.device = torch.device(device)
        self.precision = check_precision(precision)
        self.observation_transform = observation_transform
        self.actor = actor
        self.qvalue = qvalue
        self.loss = loss
        self.observation_key = observation_key
        self.target_updater = ForeachSoftUpdate(loss, eps=1.0 - config.tau)
        # What gradient clipping touches: every network, not the temperature (authors: clip 5).
        self._clipped = [
            p for params in (loss.actor_network_params, loss.qvalue_network_params, loss.value_network_params)
            if params is not None for p in params.values(True, True)
        ]
        # One Adam for every network (and α when tuned): Adam is elementwise and all share one
        # learning rate, so this is the per-network optimisers' arithmetic in one fused step.
        self.optimizer = make_adam(self._clipped + ([] if config.fixed_alpha else [loss.log_alpha]), lr=config.lr)
        self.replay_buffer = TensorDictReplayBuffer(
            storage=LazyTensorStorage(config.replay_capacity, device=self.device),
            batch_size=config.batch_size,
        )
        self.num_updates = 0
        self.update_time_s = 0.0
        self.set_reward_key(reward_key)
        self.fused_loss = FusedSACv1Loss(loss) if config.fused and config.version == 1 else None

    def normalize(self, transitions: TensorDictBase) -> TensorDictBase:
        """``transitions`` as the actor reads them: the observation transform applied to the
        root and ``"next"`` entries (a copy), or ``transitions`` itself without a transform."""
        if self.observation_transform is None:
            return transitions
        out = self.observation_transform(transitions.clone(False))
        out.set("next", self.observation_transform(out.get("next").clone(False)))
        return out

    @property
    def reward_key(self) -> NestedKey:
        """The key under ``"next"`` that the critic regresses on."""
        return self.loss.tensor_keys.reward

    def set_reward_key(self, reward_key: NestedKey) -> None:
        """Trains on ``("next", reward_key)`` from now on (e.g. ``"utility"`` or ``"reward"``)."""
        self.loss.set_keys(reward=reward_key)

    @property
    def transition_keys(self) -> list[NestedKey]:
        """The entries an update reads; the trainer stores only these in the replay."""
        observation_keys = list(self.actor.in_keys)
        keys = [
            *observation_keys,
            self.loss.tensor_keys.action,
            *(("next", key) for key in observation_keys),
            ("next", self.reward_key),
            ("next", self.loss.tensor_keys.done),
            ("next", self.loss.tensor_keys.terminated),
        ]
        return [unravel_key(key) for key in keys]

    def policy(self, deterministic: bool = False) -> TensorDictModuleBase:
        """The actor as a policy module for ``env.rollout`` or a collector.

        Args:
            deterministic: act with the tanh of the Gaussian mean (``ExplorationType
                .DETERMINISTIC``), as when the trained policy is deployed; otherwise sample.
        """
        kind = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
        return _FixedExplorationPolicy(self.actor, kind, self.observation_transform)

    @torch.no_grad()
    def entropy_bonus(self, observation: torch.Tensor) -> float:
        """SAC's entropy bonus per step at these states: ``α · E[−log π(a|s)]``, ``a ~ π(·|s)``
        drawn from torch's default generator (one action per state), averaged over the states.

        It is what the soft value adds to each reward: a reward whose spread across states is
        far below its size leaves the agent a maximum-entropy policy. It is negative for a
        narrow policy (a log-density above 0: the authors' ``log_std="tanh_range"`` starts
        with ``std ≈ e⁻⁹``). Stds far below ``1e-6`` are finer than a float32 action
        resolves: their log-density, and so the bonus, reads a little high.

        Args:
            observation: ``[B, obs_dim]`` states as the env emits them (the observation
                transform, if any, is applied here).

        Example:
            >>> agent = make_sac(3, Bounded(-1.0, 1.0, shape=(2,)), config=SACConfig(hidden_sizes=(8,)))
            >>> bonus = agent.entropy_bonus(torch.randn(256, 3))  # α = 0.02 times the entropy
            >>> -1 < bonus < 0  # std ≈ 1e-4 at the start: a log-density ≈ 15 for 2 action dims
            True
        """
        td = TensorDict({"observation": observation.to(self.device)}, batch_size=observation.shape[:-1], device=self.device)
        if self.observation_transform is not None:
            td = self.observation_transform(td)
        dist = self.actor.get_dist(td)
        log_prob = dist.log_prob(dist.sample())
        return (self.loss.log_alpha.detach().exp() * -log_prob).mean().item()

    def optimize(self, batch: TensorDictBase) -> TensorDictBase:
        """One gradient step of actor, critics (and α when tuned), without the target update;
        gradients clipped by value at ``config.grad_clip`` first.

        Args:
            batch: transitions with :attr:`transition_keys`, batch dims first.

        Returns:
            The detached scalar losses (``loss_actor``, ``loss_qvalue``, ``loss_alpha``,
            ``alpha``, ``entropy``), left on the device (no host synchronisation).
        """
        start = time.perf_counter()
        batch = batch.to(self.device)
        with autocast(self.precision, self.device):
            losses = self._losses(batch)
        # The three losses touch disjoint parameters (SACLoss detaches the critics inside the
        # actor loss), so one backward pass serves them all.
        total = losses["loss_actor"].float() + losses["loss_qvalue"].float()
        if "loss_value" in losses.keys():
            total = total + losses["loss_value"]
        if not self.config.fixed_alpha:
            total = total + losses["loss_alpha"]
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        if self.config.grad_clip is not None:
            # clip_grad_value_ without its per-call grouping: one foreach clamp each way.
            grads = [p.grad for p in self._clipped if p.grad is not None]
            torch._foreach_clamp_min_(grads, -self.config.grad_clip)
            torch._foreach_clamp_max_(grads, self.config.grad_clip)
        self.optimizer.step()
        self.num_updates += 1
        self.update_time_s += time.perf_counter() - start
        if self.fused_loss is not None:  # its losses are all scalars
            return TensorDict({key: value.detach() for key, value in losses.items()}, [])
        return losses.select(*(key for key, value in losses.items() if value.numel() == 1)).detach()

    def _losses(self, batch: TensorDictBase) -> TensorDictBase | dict[str, torch.Tensor]:
        if self.fused_loss is None:
            return self.loss(batch)
        keys = self.loss.tensor_keys
        observation_key = self.actor.in_keys[0]
        return self.fused_loss(
            batch.get(observation_key),
            batch.get(keys.action),
            batch.get(("next", keys.reward)),
            batch.get(("next", observation_key)),
            batch.get(("next", keys.terminated)),
        )

    def update(self, batch: TensorDictBase) -> dict[str, float]:
        """:meth:`optimize`, then a target update: one SAC update outside a trainer.

        Returns:
            ``{"loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy"}`` as floats.
        """
        losses = self.optimize(batch)
        self.target_updater.step()
        # One device-to-host copy for all scalars (a sync per scalar adds up on CUDA).
        values = torch.stack([value.reshape(()) for value in losses.values()]).tolist()
        return dict(zip(losses.keys(), values))

    def state_dict(self) -> dict:
        """Networks, targets, α, optimiser states and the observation transform's statistics
        (the replay is saved separately)."""
        state = {
            "loss": self.loss.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "num_updates": self.num_updates,
        }
        if self.observation_transform is not None:
            state["observation_transform"] = self.observation_transform.state_dict()
        return state

    def load_state_dict(self, state: dict) -> None:
        """Restores what :meth:`state_dict` returned."""
        self.loss.load_state_dict(state["loss"])
        if self.observation_transform is not None:
            self.observation_transform.load_state_dict(state["observation_transform"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.num_updates = state["num_updates"]


def _unbatched_bounds(action_spec: TensorSpec) -> tuple[torch.Tensor, torch.Tensor]:
    if not isinstance(action_spec, Bounded):
        raise ValueError(
            f"make_sac: action_spec is a {type(action_spec).__name__}, expected a Bounded "
            "(continuous, finite low/high) spec: SAC's tanh policy is scaled to the bounds."
        )
    low, high = action_spec.space.low, action_spec.space.high
    dim = action_spec.shape[-1]
    # A batched env's spec repeats the same bounds for every sub-env.
    low, high = low.reshape(-1, dim), high.reshape(-1, dim)
    if not ((low == low[0]).all() and (high == high[0]).all()):
        raise ValueError("make_sac: action bounds differ across the batch dims of action_spec.")
    low, high = low[0], high[0]
    if not (torch.isfinite(low).all() and torch.isfinite(high).all() and (high > low).all()):
        raise ValueError(
            f"make_sac: action bounds low={low.tolist()}, high={high.tolist()}, expected "
            "finite values with high > low."
        )
    return low, high


def make_sac(
    observation_dim: int,
    action_spec: TensorSpec,
    *,
    config: SACConfig | None = None,
    observation_key: NestedKey = "observation",
    action_key: NestedKey = "action",
    reward_key: NestedKey = "reward",
    observation_transform: Transform | None = None,
    device: str | torch.device = "cpu",
    precision: str = "fp32",
) -> SACAgent:
    """Builds a SAC learner for a flat observation and a bounded continuous action.

    Args:
        observation_dim: size of the (last dim of the) observation.
        action_spec: the env's action spec (batched or not); must be ``Bounded``.
        config: hyperparameters; ``SACConfig()`` by default.
        observation_key: entry the actor and critics read.
        action_key: entry the actor writes.
        reward_key: entry under ``"next"`` the critics learn from (changeable later with
            :meth:`SACAgent.set_reward_key`).
        observation_transform: a TorchRL transform that writes ``observation_key`` from an
            env's output (e.g. ``ObservationNorm(..., out_keys=[observation_key])``); the
            agent's :meth:`~SACAgent.policy` applies it before the actor.
        device: device of the networks and of the replay storage.
        precision: ``"fp32"`` (default) or ``"bf16"``: the loss's forward pass (and so its
            backward) runs under bfloat16 autocast; parameters, gradients and Adam's states
            stay float32.

    Returns:
        A :class:`SACAgent` on ``device``.

    Raises:
        ValueError: for a non-positive ``observation_dim`` or an unbounded action spec.

    Example:
        >>> from torchrl.data import Bounded
        >>> agent = make_sac(3, Bounded(-2.0, 2.0, shape=(1,)),
        ...                  config=SACConfig(hidden_sizes=(16,)), reward_key="utility")
        >>> agent.reward_key
        'utility'
    """
    config = SACConfig() if config is None else config
    precision = check_precision(precision)
    if not (isinstance(observation_dim, int) and observation_dim >= 1):
        raise ValueError(f"make_sac: observation_dim={observation_dim!r}, expected an int >= 1.")
    low, high = _unbatched_bounds(action_spec)
    device = torch.device(device)
    low, high = low.to(device), high.to(device)
    action_dim = low.numel()
    activation = ACTIVATIONS[config.activation]

    actor_net = nn.Sequential(
        MLP(
            in_features=observation_dim,
            out_features=2 * action_dim,
            num_cells=list(config.hidden_sizes),
            activation_class=activation,
            device=device,
        ),
        TanhRangeNormalParams() if config.log_std == "tanh_range" else NormalParamExtractor(
            scale_mapping="biased_softplus_1.0", scale_lb=1e-4
        ),
    )
    unbatched_spec = Bounded(low, high, shape=(action_dim,), device=device, dtype=low.dtype)
    actor = ProbabilisticActor(
        TensorDictModule(actor_net, in_keys=[observation_key], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        out_keys=[action_key],
        spec=unbatched_spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": low, "high": high},
        return_log_prob=False,
    )
    qvalue = ValueOperator(
        # TorchRL's MLP concatenates its inputs (observation, action) along the last dim.
        MLP(in_features=observation_dim + action_dim, out_features=1, num_cells=list(config.hidden_sizes),
            activation_class=activation, device=device),
        in_keys=[observation_key, action_key],
    )
    value = None
    if config.version == 1:
        value = ValueOperator(
            MLP(in_features=observation_dim, out_features=1, num_cells=list(config.hidden_sizes),
                activation_class=activation, device=device),
            in_keys=[observation_key],
        )
    loss = PenalizedSACLoss(
        actor,
        qvalue,
        value,
        num_qvalue_nets=2,
        loss_function=config.loss_function,
        alpha_init=config.alpha,
        fixed_alpha=config.fixed_alpha,
        target_entropy=config.target_entropy,
        action_spec=unbatched_spec,
        # SAC v1 as the authors': the value target reads the live Q networks (they keep no Q
        # targets; only the value network has a Polyak copy).
        delay_qvalue=config.version == 2,
        action_penalty=config.action_penalty,
    )
    if config.init == "orthogonal":
        # After SACLoss: it resamples the second Q network's copy of the parameters.
        for params in (loss.actor_network_params, loss.qvalue_network_params, loss.value_network_params):
            if params is not None:
                orthogonal_init_(params)
        with warnings.catch_warnings():
            # The agent's SoftUpdate comes after: TorchRL would warn that none is associated yet.
            warnings.filterwarnings("ignore", message="No target network updater")
            for name in ("actor", "qvalue", "value"):
                target = getattr(loss, f"target_{name}_network_params", None)
                if target is not None:
                    target.update_(getattr(loss, f"{name}_network_params").detach())
    loss.set_keys(action=action_key)
    loss.make_value_estimator(gamma=config.gamma)
    logger.debug(
        "make_sac: obs %d, action %d, hidden %s, alpha %g (%s)",
        observation_dim,
        action_dim,
        config.hidden_sizes,
        config.alpha,
        "fixed" if config.fixed_alpha else "tuned",
    )
    return SACAgent(
        config=config,
        device=device,
        precision=precision,
        actor=actor,
        qvalue=qvalue,
        loss=loss,
        observation_key=observation_key,
        reward_key=reward_key,
        observation_transform=observation_transform,
    )


class TanhRangeNormalParams(nn.Module):
    """Splits the actor's output into ``(loc, scale)`` with the authors' log-std squash
    ``log σ = min + ½ (max − min)(tanh(x) + 1)``, in ``[min, max]`` (MAX's SAC: −20, 2; −9 at
    ``x = 0``).

    Example:
        >>> loc, scale = TanhRangeNormalParams()(torch.zeros(1, 4))
        >>> scale.log()
        tensor([[-9., -9.]])
    """

    def __init__(self, low: float = LOG_STD_MIN, high: float = LOG_STD_MAX):
        super().__init__()
        self.low, self.high = float(low), float(high)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc, raw = x.chunk(2, -1)
        log_std = self.low + 0.5 * (self.high - self.low) * (torch.tanh(raw) + 1)
        return loc, log_std.exp()


@torch.no_grad()
def orthogonal_init_(params: TensorDictBase) -> None:
    """Orthogonal weights (gain 1) and zero biases, in place, for every linear layer in
    ``params`` (a loss's functional parameters; a leading dim of stacked copies, as the twin
    Q networks', gets an independent draw per copy)."""
    for key, value in params.items(True, True):
        name = key[-1] if isinstance(key, tuple) else key
        if name == "bias":
            value.zero_()
        elif name == "weight":
            flat = value.data.reshape(-1, *value.shape[-2:])
            for matrix in flat:
                nn.init.orthogonal_(matrix)
