"""TorchRL's TD-MPC2 planner over a Bayesian world model, with the task's reward as its reward head.

TorchRL's :class:`~torchrl.modules.planners.TdMpc2Planner` plans in a learned latent space:
policy-prior trajectories mixed with sampled sequences, scored by the world model's rewards and
a Q ensemble at the horizon, elites refitted, the warm start carried in the tensordict.
:func:`tdmpc2_planner` puts the library's pieces behind its interfaces, so that it plans in a
:class:`~torchrl_bmbrl.models.BayesianWorldModel`:

- the latent is the raw observation (the encoder is the identity);
- the dynamics is the model's predictive mean (the propagation engine's ``"mean"``: the planner
  keeps one latent per candidate, so it has no particles and no uncertainty penalty);
- the reward head is the task's ``reward(s, a, s')``, two-hot encoded on TD-MPC2's symlog
  support so that the planner's decoding gives it back (exactly, up to float rounding);
- the "Q ensemble" is a terminal value ``V(s_H)`` (e.g. :func:`~torchrl_bmbrl.solvers.iql_value`)
  and the policy prior an actor ``π(s)`` (e.g. :func:`~torchrl_bmbrl.solvers.iql_actor`).

It is what the library's own loop (:class:`~torchrl_bmbrl.solvers.MPCPolicy` with
``propagation="mean"``, a ``value_fn``, an ``actor`` and ``prior_candidates``) computes with
TorchRL's planner instead; ``benchmarks/mpc.py --tdmpc2`` measures its overhead.
"""

from __future__ import annotations

from typing import Callable

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torch import nn
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules.planners import TdMpc2Planner

from torchrl_bmbrl.envs.tasks import RewardFn
from torchrl_bmbrl.models.base import BayesianWorldModel
from torchrl_bmbrl.models.propagation import propagate
from torchrl_bmbrl.seeding import as_default_generator

#: ``V(s) -> [R]`` and ``π(s) -> [R, A]`` of raw states (:mod:`torchrl_bmbrl.solvers.mpc`'s too).
ValueFn = ActorFn = Callable[[torch.Tensor], torch.Tensor]

__all__ = ["TdMpc2Policy", "tdmpc2_planner", "two_hot_logits"]

_LATENT, _ACTION = "latent", "action"
#: TD-MPC2's symlog support of the reward head and value: wide enough that no task reward clips.
_VMIN, _VMAX, _BINS = -20.0, 20.0, 101


def two_hot_logits(value: torch.Tensor, *, vmin: float = _VMIN, vmax: float = _VMAX, bins: int = _BINS) -> torch.Tensor:
    """Logits ``[*value.shape, bins]`` whose TD-MPC2 decoding (softmax over the symlog support,
    then symexp) gives ``value`` back: the two-hot of ``symlog(value)`` on ``bins`` points of
    ``[vmin, vmax]``, as log-probabilities.

    Example:
        >>> from torchrl.modules.models.tdmpc2 import symlog_two_hot_decode
        >>> r = torch.tensor([-3.5, 0.0, 12.25])
        >>> decoded = symlog_two_hot_decode(two_hot_logits(r), -20.0, 20.0, 101).squeeze(-1)
        >>> bool(((decoded - r).abs() <= 1e-5 * (1 + r.abs())).all())  # float32 rounding only
        True
    """
    x = (torch.sign(value) * torch.log1p(value.abs())).clamp(vmin, vmax)
    position = (x - vmin) / (vmax - vmin) * (bins - 1)
    low = position.floor().clamp(max=bins - 2)
    upper = (position - low).unsqueeze(-1)
    probs = torch.zeros(*value.shape, bins, dtype=value.dtype, device=value.device)
    index = low.long().unsqueeze(-1)
    probs.scatter_(-1, index, 1 - upper)
    probs.scatter_add_(-1, index + 1, upper)
    # log(0) would make the softmax's other bins NaN-free but -inf; a tiny floor keeps it finite.
    return probs.clamp_min(1e-30).log()


class _WorldModel(nn.Module):
    """The Bayesian model behind TD-MPC2's world-model interface (encoder, dynamics, reward head)."""

    def __init__(self, model: BayesianWorldModel, reward_fn: RewardFn, low: torch.Tensor, high: torch.Tensor):
        super().__init__()
        # Not a submodule: the planner switches its components to eval mode, and the Bayesian
        # model's sampling mode is its own.
        self.__dict__["model"] = model
        self.reward_fn, self.low, self.high = reward_fn, low, high
        self.encoder = TensorDictModule(lambda observation: observation, ["observation"], [_LATENT])
        self.dynamics = TensorDictModule(self._next_state, [_LATENT, _ACTION], [("next", _LATENT)])
        self.reward_head = TensorDictModule(self._reward_logits, [_LATENT, _ACTION, ("next", _LATENT)], ["reward_logits"])
        self.done_head = None

    def real_action(self, unit_action: torch.Tensor) -> torch.Tensor:
        return self.low + (unit_action + 1) * (self.high - self.low) / 2

    def _next_state(self, state: torch.Tensor, unit_action: torch.Tensor) -> torch.Tensor:
        model, action = self.model, self.real_action(unit_action)
        if model.closed_form_moments:
            return propagate("mean", moments=model.predict_moments(state, action))
        prediction = model.predict(state, action)
        return propagate("mean", prediction.loc, prediction.var)

    def _reward_logits(self, state, unit_action, next_state):
        reward = torch.as_tensor(self.reward_fn(state, self.real_action(unit_action), next_state), device=state.device)
        return two_hot_logits(reward.reshape(state.shape[:-1]).to(state.dtype))

    def encode(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self.encoder(tensordict)

    def step(self, tensordict: TensorDictBase) -> TensorDictBase:
        self.dynamics(tensordict)
        logits = self.reward_head.module(*(tensordict.get(k) for k in self.reward_head.in_keys))
        return tensordict.set(("next", "reward_logits"), logits)


class _TerminalValue(nn.Module):
    """A state value ``V(s)`` where TD-MPC2's planner asks its Q ensemble (the action is ignored:
    the planner asks at the policy prior's action, which ``V`` already assumes)."""

    in_keys = [_LATENT, _ACTION]
    q_value_key = "state_value"
    vmin, vmax, num_bins = _VMIN, _VMAX, _BINS

    def __init__(self, value_fn: ValueFn | None):
        super().__init__()
        self.value_fn = value_fn

    def reduce(self, tensordict: TensorDictBase, reduction: str = "avg", source: str = "online") -> TensorDictBase:
        state = tensordict.get(_LATENT)
        value = (torch.zeros(state.shape[:-1], device=state.device, dtype=state.dtype) if self.value_fn is None
                 else torch.as_tensor(self.value_fn(state), device=state.device, dtype=state.dtype))
        return tensordict.set(self.q_value_key, value.reshape(*state.shape[:-1], 1))


class TdMpc2Policy(TensorDictModuleBase):
    """A :class:`~torchrl.modules.planners.TdMpc2Planner` as a policy of raw observations and real
    actions: it keeps the planner's warm start between calls (dropped at a new real episode,
    ``step_count`` 0) and draws its samples from ``generator``. Made by :func:`tdmpc2_planner`.

    Attributes:
        planner: the TorchRL planner.
    """

    def __init__(self, planner: TdMpc2Planner, world_model: _WorldModel, *, generator: torch.Generator | None = None):
        super().__init__()
        self.planner, self.world_model, self.generator = planner, world_model, generator
        self.in_keys, self.out_keys = ["observation"], ["action"]
        self._mean: torch.Tensor | None = None

    def reset(self) -> None:
        """Forgets the warm start: the next call plans from zero mean."""
        self._mean = None

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        observation = tensordict.get("observation")
        step = tensordict.get("step_count", None)
        if step is not None and bool((step == 0).any()):
            self.reset()
        model = self.world_model.model
        state = observation.to(model.device, model.dtype).reshape(-1, observation.shape[-1])
        td = TensorDict({"observation": state, "is_init": torch.full((state.shape[0],), self._mean is None,
                                                                     device=state.device)}, [state.shape[0]])
        if self._mean is not None and self._mean.shape[0] == state.shape[0]:
            td.set(self.planner.prev_mean_key, self._mean)
        else:
            td.set("is_init", torch.ones(state.shape[0], dtype=torch.bool, device=state.device))
        # The planner draws with torch's global generator; a deterministic exploration type keeps
        # its own action noise off (its choice among the elites is still a draw).
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            if self.generator is None:
                self.planner(td)
            else:
                with as_default_generator(self.generator):
                    self.planner(td)
        self._mean = td.get(self.planner.next_prev_mean_key)
        action = self.world_model.real_action(td.get(_ACTION)).reshape(*observation.shape[:-1], -1)
        return tensordict.set("action", action.to(observation.device))


def tdmpc2_planner(
    model: BayesianWorldModel,
    reward_fn: RewardFn,
    *,
    value_fn: ValueFn | None = None,
    actor: ActorFn | None = None,
    action_low: torch.Tensor | float = -1.0,
    action_high: torch.Tensor | float = 1.0,
    horizon: int = 3,
    candidates: int = 512,
    elites: int = 64,
    prior_candidates: int = 24,
    iterations: int = 6,
    discount: float = 0.99,
    temperature: float = 0.5,
    init_std: float = 2.0,
    min_std: float = 0.05,
    generator: torch.Generator | None = None,
) -> TdMpc2Policy:
    """TorchRL's TD-MPC2 planner in ``model``, scoring ``reward_fn`` plus ``γ^H·V(s_H)``.

    The defaults are TD-MPC2's (horizon 3, 512 candidates of which 24 follow the policy prior,
    64 elites, 6 iterations, γ 0.99). TorchRL's planner expects actions in ``[-1, 1]``: the
    policy maps them to ``[action_low, action_high]`` and back.

    Args:
        model: a fitted world model; its predictive mean steps each candidate.
        reward_fn: ``reward_fn(s, a, s') -> [R]`` (a task's ``reward``).

    Keyword Args:
        value_fn: ``V(s_H) -> [R]`` at the horizon (``None``: zero, rewards only).
        actor: ``π(s) -> [R, A]`` in real action units, the policy prior; needed when
            ``prior_candidates > 0``.
        action_low, action_high: the action bounds.
        horizon, candidates, elites, prior_candidates, iterations, discount, temperature: the
            planner's (``num_samples``, ``num_elites``, ``num_pi_trajs``, ...).
        init_std, min_std: the sampling std at the first iteration and its floor, in half
            action ranges (the planner's ``max_std`` and ``min_std``).
        generator: the source of the planner's draws (default: torch's global generator).

    Raises:
        ValueError: ``prior_candidates > 0`` without an ``actor``.

    Example:
        >>> from torchrl_bmbrl.models import DeepEnsemble
        >>> model = DeepEnsemble(2, 1, num_members=3, hidden_sizes=(8,))
        >>> policy = tdmpc2_planner(model, lambda s, a, s2: -s2.square().sum(-1), value_fn=lambda s: -s.square().sum(-1),
        ...                         actor=lambda s: torch.zeros(s.shape[0], 1), action_low=-2.0, action_high=2.0,
        ...                         candidates=32, elites=4, prior_candidates=4, generator=torch.Generator().manual_seed(0))
        >>> action = policy(TensorDict({"observation": torch.zeros(2)}))["action"]
        >>> action.shape, bool(action.abs().max() <= 2.0)
        (torch.Size([1]), True)
    """
    if prior_candidates and actor is None:
        raise ValueError(f"prior_candidates={prior_candidates}: expected an actor for the policy-prior trajectories.")
    shape = (model.action_dim,)
    low = torch.as_tensor(action_low, dtype=model.dtype, device=model.device).expand(shape).clone()
    high = torch.as_tensor(action_high, dtype=model.dtype, device=model.device).expand(shape).clone()
    world = _WorldModel(model, reward_fn, low, high)

    def unit_prior(state: torch.Tensor) -> torch.Tensor:
        action = torch.as_tensor(actor(state), device=state.device, dtype=state.dtype)
        return ((action - low) * 2 / (high - low) - 1).clamp(-1, 1)

    prior = TensorDictModule(unit_prior if actor is not None else (lambda state: torch.zeros(*state.shape[:-1], *shape)),
                             [_LATENT], [_ACTION])
    planner = TdMpc2Planner(world, prior, _TerminalValue(value_fn), horizon=horizon, discount=discount,
                            num_samples=candidates, num_elites=elites, num_pi_trajs=prior_candidates, iterations=iterations,
                            temperature=temperature, min_std=min_std, max_std=init_std, action_dim=model.action_dim)
    planner.eval()
    return TdMpc2Policy(planner, world, generator=generator)
