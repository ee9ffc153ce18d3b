"""Model-predictive control in a Bayesian world model: plan a few steps ahead, act, re-plan.

:class:`MPCPolicy` is a TorchRL policy (reads ``observation``, writes ``action``) that plans at
every call. A planning call samples ``candidates`` action sequences of ``horizon`` steps, scores
each by its imagined return in the model (:func:`imagined_returns`), and refits the sampling
distribution ``iterations`` times: to the ``elites`` best (``planner="cem"``, the
cross-entropy method) or to all candidates weighted by ``exp(temperature · return)``
(``planner="mppi"``). The first action of the refitted mean is executed; the rest, shifted by
one step, warm-starts the next call. iCEM's refinements (Pinneri et al. 2020) are options of
``cem``: temporally correlated (coloured) noise, elites kept between iterations, a smoothed
update.

The imagined return follows PETS (Chua et al. 2018) in how a candidate's state is propagated:
``"ts1"`` (a new member/posterior sample per step), ``"ts_inf"`` (one per particle for the
whole horizon), ``"mean"`` (the predictive mean) or ``"moments"`` (a draw from the
moment-matched Gaussian), drawn by the propagation engine the imagined env uses too
(:func:`~torchrl_bmbrl.models.propagation.propagate`, the members followed by their means). The reward is the task's ``reward(s, a, s')`` minus
``penalty × u``: ``u`` the model's epistemic std at each particle's input (:func:`epistemic_std`,
MOPO's; every member predicts every particle) or, cheaper, the spread of each candidate's TS∞
particles (:func:`particle_spread`; no prediction beyond the particles' own).

The planner here is a tensor loop over ``model.predict``; the same planners run through
TorchRL's :class:`~torchrl.modules.CEMPlanner` / :class:`~torchrl.modules.MPPIPlanner` over a
batch-free :class:`~torchrl_bmbrl.envs.BayesianModelEnv` (``torchrl_planner``), which
``benchmarks/mpc.py`` times against this loop.
"""

from __future__ import annotations

import inspect
from typing import Callable

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase

from torchrl_bmbrl.configs.checks import bad
from torchrl_bmbrl.configs.schema import (
    PLANNERS,
    TERMINAL_VALUES,
    UNCERTAINTIES,
    PolicyConfig,
    check_mpc_backend,
    check_mpc_options,
)
from torchrl_bmbrl.models.base import BayesianWorldModel, PredictiveMoments
from torchrl_bmbrl.models.propagation import assign_members, check_propagation, propagate
from torchrl_bmbrl.seeding import generator_of
from torchrl_bmbrl.solvers.base import TaskSolver, action_bounds
from torchrl_bmbrl.solvers.offline import OfflineSolver, iql_actor, iql_value
from torchrl_bmbrl.solvers.sac import SACSolver, sac_actor, sac_value
from torchrl_bmbrl.solvers.tdmpc2 import tdmpc2_planner
from torchrl_bmbrl.utilities.functional import epistemic_std as functional_epistemic_std
from torchrl_bmbrl.utilities.functional import without_finite_checks

RewardFn = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]
#: ``V(s) -> [R]``: a terminal value of imagined states ``[R, D]``.
ValueFn = Callable[[torch.Tensor], torch.Tensor]
#: ``π(s) -> [R, A]``: an actor's actions at imagined states ``[R, D]``.
ActorFn = Callable[[torch.Tensor], torch.Tensor]



def epistemic_std(model: BayesianWorldModel, loc: torch.Tensor | None = None, *,
                  moments: PredictiveMoments | None = None) -> torch.Tensor:
    """The model's epistemic uncertainty of a step, ``[*batch]``: the
    :func:`~torchrl_bmbrl.utilities.epistemic_std` of the predicted means in the normalised
    units of the model's targets, so one unit weighs every state dimension alike. From the
    ``N`` means ``loc [*batch, N, D]`` (raw next states) or from closed-form ``moments``
    (linearised Laplace).

    Example:
        >>> from torchrl_bmbrl.models import DeepEnsemble
        >>> model = DeepEnsemble(2, 1, num_members=2, hidden_sizes=(4,))
        >>> epistemic_std(model, torch.tensor([[[0.0, 0.0], [2.0, 2.0]]]))  # an unfitted normaliser: unit scale
        tensor([1.])
    """
    scale = model.normalizer.target_scale
    if moments is not None:
        return functional_epistemic_std(var=moments.epistemic_cov.diagonal(dim1=-2, dim2=-1) / scale**2)
    return functional_epistemic_std(loc / scale)


def particle_spread(model: BayesianWorldModel, state: torch.Tensor, particles: int) -> torch.Tensor:
    """The spread of each candidate's particles: the RMS over state dims of the std of its
    ``particles`` consecutive rows of ``state [R, D]``, in the units of :func:`epistemic_std`,
    repeated for each particle, ``[R]``.

    After the first step from a shared start state, with every member once per candidate, it
    equals :func:`epistemic_std` at that state; later it is the members' disagreement about the
    whole imagined trajectory so far, which grows where the plan leaves the data.

    Example:
        >>> from torchrl_bmbrl.models import DeepEnsemble
        >>> model = DeepEnsemble(1, 1, num_members=2, hidden_sizes=(4,))
        >>> particle_spread(model, torch.tensor([[0.0], [2.0], [1.0], [1.0]]), 2)  # two candidates
        tensor([1., 1., 0., 0.])
    """
    grouped = state.view(-1, particles, state.shape[-1])
    # By hand: torch's var over a middle dim is about 10 times slower here.
    deviation = (grouped - grouped.mean(1, keepdim=True)) / model.normalizer.target_scale
    return deviation.square().mean((1, 2)).sqrt().repeat_interleave(particles)


@torch.no_grad()
def imagined_returns(
    model: BayesianWorldModel,
    observation: torch.Tensor,
    actions: torch.Tensor,
    reward_fn: RewardFn | None,
    *,
    propagation: str = "ts_inf",
    penalty: float = 0.0,
    uncertainty: str = "members",
    particles: int = 1,
    utility: TensorDictModuleBase | None = None,
    generator: torch.Generator | None = None,
    discount: float = 1.0,
    value_fn: ValueFn | None = None,
    actor: ActorFn | None = None,
) -> torch.Tensor:
    """The imagined return of each row's action sequence from its start state.

    Args:
        model: a fitted world model.
        observation: start states ``[R, D]`` (one row per particle).
        actions: ``[R, H, A]``.
        reward_fn: ``reward_fn(s, a, s') -> [R]``.

    Keyword Args:
        propagation: ``"ts1"``, ``"ts_inf"``, ``"mean"`` or ``"moments"``: the engine's
            (:func:`~torchrl_bmbrl.models.propagation.propagate`), the imagined env's too. The
            trajectory-sampling modes follow their member's mean (``member_noise=False``): the
            reward is a function of the state, and the aleatoric noise would only add variance
            to the ranking.
        penalty: ``λ``: each step's reward is ``reward_fn(s, a, s') − λ·u``.
        uncertainty: ``u``: ``"members"``, the epistemic std at the step's input
            (:func:`epistemic_std`; every member predicts every row), or ``"particles"``, the
            spread of the candidate's particles after the step (:func:`particle_spread`; TS∞
            with ``particles >= 2``), or ``"reward"``, the std of the step's reward over the
            candidate's particles (reward units; TS∞ with ``particles >= 2``).
        particles: consecutive rows that are particles of one candidate (TS∞ covers the
            members evenly among them, :func:`assign_members`).
        utility: an exploration utility module (:mod:`torchrl_bmbrl.utilities`) whose value
            of each step's predictions is the reward instead of ``reward_fn``'s: the planner
            then explores.
        generator: the source of every draw (members, posterior samples, noise).
        discount: ``γ``: step ``t``'s (penalised) reward weighs ``γ^t`` (1: the plain sum).
        value_fn: a terminal value ``V(s_H) -> [R]`` of each row's last imagined state, added
            as ``γ^H·V(s_H)`` (e.g. a critic's ``Q(s_H, π(s_H))``, :func:`~torchrl_bmbrl.solvers.sac.sac_value`).
        actor: a closed-loop policy ``actor(s) -> [R, A]``: step ``t``'s action is then
            ``actor(s_t)``, written into ``actions[:, t]`` (which must be on the model's
            device and dtype); its given values are ignored. MPC's policy prior
            (:class:`MPCPolicy`, ``prior_candidates``) rolls out its actor so.

    Returns:
        ``[R]``: the (discounted) sum over the horizon of the (penalised) rewards, plus the
        discounted terminal value with ``value_fn``.

    Example:
        >>> from torchrl_bmbrl.models import DeepEnsemble
        >>> model = DeepEnsemble(2, 1, num_members=2, hidden_sizes=(4,))
        >>> reward = lambda s, a, s2: torch.ones(s.shape[0])
        >>> obs, actions = torch.zeros(3, 2), torch.zeros(3, 4, 1)
        >>> imagined_returns(model, obs, actions, reward, propagation="mean", discount=0.5,
        ...                  value_fn=lambda s: torch.full((s.shape[0],), 16.0))  # 1 + .5 + .25 + .125 + .5^4 · 16
        tensor([2.8750, 2.8750, 2.8750])
    """
    check_propagation(propagation)
    if uncertainty not in UNCERTAINTIES:
        raise ValueError(f"uncertainty={uncertainty!r}: expected one of {UNCERTAINTIES}.")
    spread = penalty and uncertainty != "members"
    if spread and (propagation != "ts_inf" or particles < 2 or actions.shape[0] % particles or utility is not None):
        raise ValueError(f"uncertainty={uncertainty!r} with propagation={propagation!r}, particles={particles}, "
                         f"{actions.shape[0]} rows{', a utility' if utility is not None else ''}: expected 'ts_inf', "
                         "particles >= 2 dividing the rows, and a task reward.")
    if not 0 < discount <= 1:
        raise ValueError(f"discount={discount!r}: expected a discount factor in (0, 1].")
    rows, horizon = actions.shape[0], actions.shape[1]
    device = model.device
    state = observation.to(device, model.dtype)
    given, actions = actions, actions.to(device, model.dtype)
    if actor is not None and actions is not given:
        raise ValueError(f"actions on {given.device} ({given.dtype}) with an actor: expected the model's "
                         f"{device} ({model.dtype}), where the actor's actions are written.")
    total = torch.zeros(rows, device=device, dtype=model.dtype)
    member = None
    if propagation == "ts_inf":
        pool = model.held_draw(generator=generator)
        member, order = assign_members(rows, model.num_samples, particles=particles, generator=generator, device=device)
        n, k = model.num_samples, -(-rows // model.num_samples)
        groups = torch.cat([order, order[: k * n - rows]]).view(k, n).T  # [N, k]: member i's rows (padded)
        own = torch.zeros(rows, dtype=torch.long, device=device)  # the engine's index into each row's own member
    else:
        pool = model.draw_pool(horizon, generator=generator)
    closed_form = model.closed_form_moments and propagation in ("mean", "moments") and utility is None
    with model.drawing_from(pool):
        for t in range(horizon):
            if actor is not None:
                actions[:, t] = actor(state)
            action = actions[:, t]
            weight = discount**t  # exactly 1.0 without a discount: the plain sum, bit for bit
            if propagation == "ts_inf" and (not penalty or spread) and utility is None:
                # Each member predicts for its own particles only (MOPO's penalty needs them all).
                grouped = model.predict_members(state[groups], action[groups]).loc  # [N, k, D]
                loc = torch.empty_like(state)
                loc[order] = grouped.transpose(0, 1).reshape(-1, state.shape[-1])[:rows]
                next_state = propagate("ts_inf", loc.unsqueeze(-2), member=own, member_noise=False)
                reward = torch.as_tensor(reward_fn(state, action, next_state), device=device).reshape(rows)
                total += reward if weight == 1.0 else weight * reward
                if spread:
                    u = (particle_spread(model, next_state, particles) if uncertainty == "particles"
                         else reward.view(-1, particles).std(1, unbiased=False).repeat_interleave(particles))
                    total -= penalty * u if weight == 1.0 else weight * penalty * u
                state = next_state
                continue
            loc = var = moments = None
            if closed_form:
                moments = model.predict_moments(state, action)
            elif utility is not None:
                prediction = model(TensorDict({model.observation_key: state, model.action_key: action}, [rows]))
                with without_finite_checks():
                    value = utility(prediction).get(utility.out_keys[0]).reshape(rows)
                loc, var = prediction.get(model.prediction_keys["loc"]), prediction.get(model.prediction_keys["var"])
            else:
                prediction = model.predict(state, action)
                loc, var = prediction.loc, prediction.var  # [R, N, D]
            next_state = propagate(propagation, loc, var, moments=moments, member=member, member_noise=False,
                                   generator=generator)
            if utility is not None:
                reward = value
            else:
                reward = torch.as_tensor(reward_fn(state, action, next_state), device=device).reshape(rows)
            if penalty:
                uncertainty = epistemic_std(model, moments=moments) if closed_form else epistemic_std(model, loc)
                reward = reward - penalty * uncertainty
            total += reward if weight == 1.0 else weight * reward
            state = next_state
    if value_fn is not None:
        total += discount**horizon * torch.as_tensor(value_fn(state), device=device, dtype=total.dtype).reshape(rows)
    return total


def colored_noise(shape: tuple[int, ...], beta: float, *, generator: torch.Generator | None = None,
                  device=None, dtype=None) -> torch.Tensor:
    """Standard-normal noise whose power spectrum along dim ``-2`` (time) falls as ``1/f^beta``
    (iCEM): ``beta=0`` is white noise, ``beta=2`` a random walk's smoothness. Unit variance per
    entry.

    Example:
        >>> x = colored_noise((4000, 16, 1), 2.0, generator=torch.Generator().manual_seed(0))
        >>> round(float(x.std()), 1), round(float((x[:, 1:] - x[:, :-1]).std()), 1)  # white noise's steps: 1.4
        (1.0, 0.7)
    """
    if beta == 0:
        return torch.randn(shape, generator=generator, device=device, dtype=dtype)
    *lead, steps, dim = shape
    freqs = torch.fft.rfftfreq(steps, device=device)
    freqs[0] = freqs[1] if steps > 1 else 1.0
    amplitude = freqs ** (-beta / 2)
    spectrum_shape = (*lead, dim, freqs.shape[0])
    real = torch.randn(spectrum_shape, generator=generator, device=device)
    imag = torch.randn(spectrum_shape, generator=generator, device=device)
    signal = torch.fft.irfft((real + 1j * imag) * amplitude, n=steps, dim=-1)
    # The exact std of an entry: irfft keeps the real part of the first (and, for an even
    # length, the last) coefficient and twice each other one's.
    power = amplitude**2
    inner = power[1:-1] if steps % 2 == 0 else power[1:]
    edge = power[0] + (power[-1] if steps % 2 == 0 and steps > 1 else 0.0)
    signal = signal * steps / (edge + 4 * inner.sum()).sqrt()
    return signal.transpose(-1, -2).to(dtype or torch.get_default_dtype())


class MPCPolicy(TensorDictModuleBase):
    """Model-predictive control in a Bayesian world model, as a TorchRL policy.

    Every call plans from each observation of the batch and writes the first action of the
    plan; the remaining plan, shifted by one step, warm-starts the next call. The warm start is
    dropped (:meth:`reset`) when the batch shape changes or the input's ``step_count`` is 0
    (a new real episode).

    Args:
        model: a fitted :class:`~torchrl_bmbrl.models.BayesianWorldModel`.
        reward_fn: ``reward_fn(s, a, s') -> [batch]`` (a task's ``reward``), or ``None`` with a
            ``utility``.

    Keyword Args:
        utility: an exploration utility module: the plan then maximises the utility of the
            model's predictions over the horizon (``exploration.planner: mpc``).
        action_low, action_high: the action bounds (floats or ``[A]`` tensors).
        planner: ``"cem"`` or ``"mppi"``.
        horizon: planned steps.
        candidates: action sequences per iteration.
        iterations: refits per planning call.
        elites: the best candidates a refit uses (MPPI: those it weights).
        init_std: the sampling std at the first iteration, in units of the half action range.
        min_std: the floor of the refitted std, in the same units.
        momentum: the weight of the previous mean and std in each refit (iCEM: 0.1).
        noise_beta: the colour of the sampling noise along time (:func:`colored_noise`;
            iCEM: 2-2.5; 0 is white).
        keep_elites: the fraction of the elites carried into the next iteration's candidates
            (iCEM: 0.3).
        temperature: MPPI's inverse temperature on returns (weights ``softmax(T · R)``,
            computed stably).
        propagation: ``"ts1"``, ``"ts_inf"``, ``"mean"`` or ``"moments"``.
        particles: rollouts per candidate (returns averaged); with ``"ts_inf"`` and a multiple
            of ``N``, they cover every member equally (:func:`assign_members`).
        penalty: ``λ`` of the reward ``r − λ·u`` (:func:`imagined_returns`).
        uncertainty: ``u``: ``"members"`` (:func:`epistemic_std`) or ``"particles"``
            (:func:`particle_spread`: free, for TS∞ with ``particles >= 2``).
        warm_start: shift the last plan into the next call (else every call starts from zero mean).
        discount: ``γ`` of the imagined return: step ``t``'s reward weighs ``γ^t`` and the
            terminal value ``γ^H`` (1: the plain sum, the default).
        value_fn: a terminal value ``V(s_H) -> [R]`` of each particle's last imagined state:
            a candidate's score is its imagined return plus ``γ^H·V(s_H)``, averaged over its
            particles as the rewards are (``None``: rewards only, the default). E.g. an
            in-model SAC's ``Q(s_H, π(s_H))`` (:func:`~torchrl_bmbrl.solvers.sac.sac_value`).
        actor: ``π(s) -> [R, A]``, the policy whose own imagined trajectories are the prior
            candidates (:func:`~torchrl_bmbrl.solvers.sac.sac_actor`); needed when
            ``prior_candidates > 0``.
        prior_candidates: how many of the ``candidates`` are the actor's imagined trajectories
            (LOOP's ARC; TD-MPC2 mixes 24 of 512). Rolled out once per planning call from the
            observation, closed loop, through the model as ``propagation`` says (one particle
            each: with ``"ts_inf"`` their members are spread evenly), and clamped to the
            action bounds, they take the last ``prior_candidates`` places of the population
            at every iteration. :attr:`last_prior_elites` counts how many made the elites.
        generator: the source of every draw (default: torch's global generator).
        observation_key, action_key: where the policy reads and writes.

    Attributes:
        last_imagined_return: ``[B]``, the best candidate's score at the last iteration.
        last_prior_elites: ``[B]``, how many of the last iteration's elites were prior
            candidates (``None`` without a prior).

    Example:
        >>> from tensordict import TensorDict
        >>> from torchrl_bmbrl.models import DeepEnsemble
        >>> model = DeepEnsemble(2, 1, num_members=3, hidden_sizes=(8,))
        >>> policy = MPCPolicy(model, lambda s, a, s2: -s2.square().sum(-1), horizon=4, candidates=16, elites=4)
        >>> policy(TensorDict({"observation": torch.zeros(2)}))["action"].shape
        torch.Size([1])
    """

    def __init__(
        self,
        model: BayesianWorldModel,
        reward_fn: RewardFn | None,
        *,
        utility: TensorDictModuleBase | None = None,
        action_low: torch.Tensor | float = -1.0,
        action_high: torch.Tensor | float = 1.0,
        planner: str = "cem",
        horizon: int = 20,
        candidates: int = 300,
        iterations: int = 5,
        elites: int = 30,
        init_std: float = 0.5,
        min_std: float = 0.05,
        momentum: float = 0.0,
        noise_beta: float = 0.0,
        keep_elites: float = 0.0,
        temperature: float = 1.0,
        propagation: str = "ts_inf",
        particles: int = 1,
        penalty: float = 0.0,
        uncertainty: str = "members",
        warm_start: bool = True,
        discount: float = 1.0,
        value_fn: ValueFn | None = None,
        actor: ActorFn | None = None,
        prior_candidates: int = 0,
        generator: torch.Generator | None = None,
        observation_key="observation",
        action_key="action",
    ):
        super().__init__()
        check_mpc_options(planner=planner, horizon=horizon, candidates=candidates, iterations=iterations, elites=elites,
                          init_std=init_std, min_std=min_std, momentum=momentum, noise_beta=noise_beta,
                          keep_elites=keep_elites, temperature=temperature, propagation=propagation,
                          particles=particles, penalty=penalty, uncertainty=uncertainty, discount=discount,
                          prior_candidates=prior_candidates)
        if propagation == "ts_inf" and not model.can_hold_draws():
            model.held_draw()  # raises, naming the model
        if (reward_fn is None) == (utility is None):
            raise ValueError("MPCPolicy: expected a reward_fn (a task) or a utility (exploration), exactly one.")
        if prior_candidates and actor is None:
            raise ValueError(f"MPCPolicy: prior_candidates={prior_candidates} without an actor: expected an actor "
                             "whose imagined trajectories they are, or prior_candidates=0.")
        self.model, self.reward_fn, self.utility = model, reward_fn, utility
        self.discount, self.value_fn, self.actor, self.prior_candidates = discount, value_fn, actor, prior_candidates
        act_dim = model.action_dim
        self.low = torch.as_tensor(action_low, dtype=model.dtype, device=model.device).expand(act_dim).clone()
        self.high = torch.as_tensor(action_high, dtype=model.dtype, device=model.device).expand(act_dim).clone()
        if not (self.low < self.high).all():
            raise ValueError(f"action bounds low={self.low.tolist()} high={self.high.tolist()}: expected low < high.")
        self.planner, self.horizon, self.candidates, self.iterations, self.elites = planner, horizon, candidates, iterations, elites
        self.init_std, self.min_std, self.momentum = init_std, min_std, momentum
        self.noise_beta, self.keep_elites, self.temperature = noise_beta, keep_elites, temperature
        self.propagation, self.particles, self.penalty, self.uncertainty = propagation, particles, penalty, uncertainty
        self.warm_start, self.generator = warm_start, generator
        self.in_keys, self.out_keys = [observation_key], [action_key]
        self._mean: torch.Tensor | None = None
        self.last_imagined_return: torch.Tensor | None = None
        self.last_prior_elites: torch.Tensor | None = None

    def reset(self) -> None:
        """Forgets the warm start (the next call plans from a zero mean)."""
        self._mean = None

    #: The settings the repr shows before the model.
    repr_options = ("planner", "horizon", "candidates", "iterations", "elites", "propagation", "particles", "penalty",
                    "uncertainty", "warm_start", "discount", "prior_candidates")

    def __repr__(self) -> str:
        # TensorDictModuleBase's repr shows the model and keys only; the settings decide the plans.
        options = ", ".join(f"{name}={getattr(self, name)!r}" for name in self.repr_options)
        return super().__repr__().replace("(\n", f"(\n    {options},\n", 1)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        observation = tensordict.get(self.in_keys[0])
        batch = observation.shape[:-1]
        flat = observation.reshape(-1, observation.shape[-1])
        step = tensordict.get("step_count", None)
        if self._mean is None or self._mean.shape[0] != flat.shape[0] or (step is not None and bool((step == 0).all())):
            self.reset()
        mean = self.plan(flat, self._mean)
        self._mean = shift(mean, (self.high + self.low) / 2) if self.warm_start else None
        tensordict.set(self.out_keys[0], mean[:, 0].reshape(*batch, -1).to(observation.device))
        return tensordict

    @torch.no_grad()
    def plan(self, observation: torch.Tensor, mean: torch.Tensor | None = None) -> torch.Tensor:
        """One planning call from ``observation [B, D]``; ``mean [B, H, A]`` is the warm start
        (``None``: zeros, the middle of the action range). Returns the refitted mean ``[B, H, A]``.
        """
        model = self.model
        b, h, a, c, p = observation.shape[0], self.horizon, model.action_dim, self.candidates, self.particles
        centre, half = (self.high + self.low) / 2, (self.high - self.low) / 2
        mean = centre.expand(b, h, a).clone() if mean is None else mean.to(model.device, model.dtype)
        std = (self.init_std * half).expand(b, h, a).clone()
        start = observation.to(model.device, model.dtype).repeat_interleave(c * p, 0)
        n = self.prior_candidates
        prior = self.prior_plans(observation) if n else None
        kept = None
        for _ in range(self.iterations):
            noise = colored_noise((b, c, h, a), self.noise_beta, generator=self.generator, device=model.device, dtype=model.dtype)
            actions = torch.maximum(torch.minimum(mean.unsqueeze(1) + std.unsqueeze(1) * noise, self.high), self.low)
            if kept is not None:
                actions[:, : kept.shape[1]] = kept
            if prior is not None:
                actions[:, c - n :] = prior
            rows = actions.repeat_interleave(p, 1).reshape(b * c * p, h, a)
            returns = imagined_returns(model, start, rows, self.reward_fn, propagation=self.propagation, penalty=self.penalty,
                                       uncertainty=self.uncertainty, particles=p, utility=self.utility,
                                       generator=self.generator, discount=self.discount,
                                       value_fn=self.value_fn).view(b, c, p).mean(-1)
            top, index = returns.topk(self.elites, dim=1)
            if prior is not None:
                self.last_prior_elites = (index >= c - n).sum(1)
            best = actions.gather(1, index[..., None, None].expand(b, self.elites, h, a))
            if self.planner == "mppi":
                weights = torch.softmax(self.temperature * top, dim=1)[..., None, None]
                new_mean = (weights * best).sum(1)
                new_std = (weights * (best - new_mean.unsqueeze(1)).square()).sum(1).sqrt()
            else:
                new_mean, new_std = best.mean(1), best.std(1)
            mean = self.momentum * mean + (1 - self.momentum) * new_mean
            std = torch.maximum(self.momentum * std + (1 - self.momentum) * new_std, self.min_std * half)
            if self.keep_elites:
                kept = best[:, : max(1, int(self.keep_elites * self.elites))]
            self.last_imagined_return = top[:, 0]
        return mean

    @torch.no_grad()
    def prior_plans(self, observation: torch.Tensor) -> torch.Tensor:
        """The actor's own imagined trajectories from ``observation [B, D]``: ``prior_candidates``
        closed-loop rollouts each, ``[B, prior_candidates, H, A]``, their actions clamped to
        the action bounds (:func:`imagined_returns` with ``actor``)."""
        model, n = self.model, self.prior_candidates
        b, h, a = observation.shape[0], self.horizon, model.action_dim
        plans = torch.empty(b * n, h, a, device=model.device, dtype=model.dtype)
        start = observation.to(model.device, model.dtype).repeat_interleave(n, 0)

        def actor(state):
            action = torch.as_tensor(self.actor(state), device=model.device, dtype=model.dtype)
            return torch.maximum(torch.minimum(action.reshape(-1, a), self.high), self.low)

        imagined_returns(model, start, plans, self.reward_fn, propagation=self.propagation, utility=self.utility,
                         generator=self.generator, actor=actor)
        return plans.view(b, n, h, a)


def shift(mean: torch.Tensor, fill: torch.Tensor | float = 0.0) -> torch.Tensor:
    """The warm start of the next real step: drop the executed step of ``mean [B, H, A]`` and
    append ``fill`` (the middle of the action range)."""
    return torch.cat([mean[:, 1:], torch.zeros_like(mean[:, :1]) + fill], 1)


def torchrl_planner(
    model: BayesianWorldModel,
    reward_fn: RewardFn,
    *,
    action_low: torch.Tensor | float = -1.0,
    action_high: torch.Tensor | float = 1.0,
    planner: str = "cem",
    horizon: int = 20,
    candidates: int = 300,
    iterations: int = 5,
    elites: int = 30,
    temperature: float = 1.0,
    propagation: str = "ts_inf",
    penalty: float = 0.0,
    seed: int | None = None,
):
    """TorchRL's own planner (:class:`~torchrl.modules.CEMPlanner` or
    :class:`~torchrl.modules.MPPIPlanner`) over a batch-free
    :class:`~torchrl_bmbrl.envs.BayesianModelEnv` with the task's reward (and, with
    ``penalty``, an :class:`~torchrl_bmbrl.utilities.UncertaintyPenalty`).

    TorchRL's planners start every call from a zero mean and unit std, with no warm start or
    std floor, and draw their candidates from torch's global generator; MPPI's advantage is
    the undiscounted imagined return (a zero value function). Use it as any policy; the
    imagined env's own draws are seeded by ``seed``.

    Example:
        >>> from torchrl_bmbrl.models import DeepEnsemble
        >>> from tensordict import TensorDict
        >>> model = DeepEnsemble(2, 1, num_members=3, hidden_sizes=(8,))
        >>> planner = torchrl_planner(model, lambda s, a, s2: -s2.square().sum(-1), horizon=3, candidates=8, elites=2)
        >>> planner(TensorDict({"observation": torch.zeros(2)}))["action"].shape
        torch.Size([1])
    """
    from tensordict.nn import TensorDictModule
    from torchrl.envs import TransformedEnv
    from torchrl.modules import CEMPlanner, MPPIPlanner
    from torchrl.objectives.value import TDLambdaEstimator

    from torchrl_bmbrl.envs.bayesian_model_env import BayesianModelEnv
    from torchrl_bmbrl.utilities.transforms import UncertaintyPenalty

    if planner not in PLANNERS:
        raise ValueError(f"planner={planner!r}: expected one of {PLANNERS}.")
    start = torch.zeros(1, model.observation_dim)  # never used: a planner's rollouts start from its input
    env = BayesianModelEnv(model, start, action_low=action_low, action_high=action_high, batch_size=None,
                           propagation=propagation, reward_fn=reward_fn, device=model.device, seed=seed,
                           keep_predictions=penalty > 0)
    if penalty > 0:
        env = TransformedEnv(env, UncertaintyPenalty(penalty))
    if planner == "cem":
        return CEMPlanner(env, horizon, iterations, candidates, elites)
    zero_value = TensorDictModule(lambda obs: torch.zeros(*obs.shape[:-1], 1, dtype=obs.dtype, device=obs.device),
                                  in_keys=["observation"], out_keys=["state_value"])
    advantage = TDLambdaEstimator(gamma=1.0, lmbda=1.0, value_network=zero_value)
    return MPPIPlanner(env, advantage, temperature, horizon, iterations, candidates, elites)


class MPCSolver(TaskSolver):
    """Solves a task by model-predictive control in the fitted model (:class:`MPCPolicy`, or
    TorchRL's planner with ``backend="torchrl"``); nothing is trained, unless a terminal value is.

    With ``terminal_value="sac_in_model"`` each solve first trains the ``sac`` solver's agent
    (:class:`~torchrl_bmbrl.solvers.SACSolver` with ``policy``, no penalty: the authors'), keeps
    it, and plans with its critic as the value at the horizon (:func:`~torchrl_bmbrl.solvers.sac.sac_value`)
    and its sampled actor as the policy prior (:func:`~torchrl_bmbrl.solvers.sac.sac_actor`,
    ``prior_candidates`` of the candidates). SAC's critic values discounted returns at its
    ``gamma``: set ``discount`` to it for one discount throughout (1, the default, sums the
    horizon's rewards plainly and adds the value undiscounted).

    With ``terminal_value="offline"`` the value and the prior's actor are instead those of an
    IQL agent trained off-policy on the real data relabelled by the task, no model in between
    (:meth:`~torchrl_bmbrl.solvers.OfflineSolver.fit` with ``value_options``; LOOP trains its
    terminal critic off-policy on the real buffer too): its :func:`~torchrl_bmbrl.solvers.offline.iql_value`
    values the discounted return at its ``gamma`` (0.99 by default) in the task reward's unit.

    Keyword Args:
        backend: ``"fast"`` (:class:`MPCPolicy`), ``"tdmpc2"`` (TorchRL's ``TdMpc2Planner``,
            :func:`~torchrl_bmbrl.solvers.tdmpc2.tdmpc2_planner`: the predictive mean, MPPI's
            weights, the terminal value and prior of ``terminal_value``) or ``"torchrl"`` (:func:`torchrl_planner`:
            TorchRL's CEM/MPPI, no warm start, draws from torch's global generator).
        terminal_value: ``"none"``, ``"sac_in_model"`` or ``"offline"`` (:data:`~torchrl_bmbrl.configs.schema.TERMINAL_VALUES`).
        policy: the in-model agent's section (``evaluation.policy``), for ``"sac_in_model"``.
        value_options: :class:`~torchrl_bmbrl.solvers.OfflineSolver`'s options for
            ``"offline"`` (default: its defaults).
        **options: :class:`MPCPolicy`'s keyword options (``planner``, ``horizon``, ...), but
            the callables it is given here (``value_fn``, ``actor``, ``utility``, ...).

    Attributes:
        last_stats: the in-model agent's training statistics of the last solve (``None``
            without one).

    Example:
        >>> MPCSolver(horizon=10).options["horizon"]
        10
        >>> MPCSolver(terminal_value="critic")
        Traceback (most recent call last):
        ...
        ValueError: terminal_value='critic': expected one of ('none', 'sac_in_model', 'offline').
    """

    @property
    def shares_across_episodes(self) -> bool:
        """With ``terminal_value="offline"`` one IQL agent serves every real episode of a (step,
        task): the evaluation hands them the seed of the first, and the agent is trained once
        (its data do not change between those episodes; the planner's draws then share a seed too)."""
        return self.terminal_value == "offline"

    #: :class:`MPCPolicy`'s options that :meth:`solve` builds: not the solver's to set.
    RUNTIME = ("action_low", "action_high", "generator", "utility", "value_fn", "actor")

    def __init__(self, *, backend: str = "fast", terminal_value: str = "none", policy: PolicyConfig | None = None,
                 value_options: dict | None = None, **options):
        defaults = {k: v.default for k, v in inspect.signature(MPCPolicy).parameters.items()
                    if v.kind is v.KEYWORD_ONLY and k not in self.RUNTIME}
        unknown = sorted(set(options) - set(defaults))
        if unknown:
            raise ValueError(f"MPCSolver: unknown options {unknown}; expected some of {sorted(defaults)}.")
        self.backend, self.options = backend, {**defaults, **options}
        check_mpc_backend(backend, {**self.options, "terminal_value": terminal_value})
        check_mpc_options(**{k: self.options[k] for k in inspect.signature(check_mpc_options).parameters})
        if terminal_value not in TERMINAL_VALUES:
            bad("terminal_value", terminal_value, f"one of {TERMINAL_VALUES}")
        if self.options["prior_candidates"] and terminal_value == "none":
            bad("prior_candidates", self.options["prior_candidates"],
                "0 with terminal_value='none' (the prior candidates are the rollouts of the terminal value's actor: "
                "terminal_value='sac_in_model' or 'offline' has one)")
        if value_options and terminal_value != "offline":
            bad("value_options", value_options, "None unless terminal_value='offline' (they are its IQL agent's options)")
        if terminal_value == "sac_in_model" and policy is None:
            raise ValueError("terminal_value='sac_in_model': expected the in-model agent's policy section (policy=...).")
        self.terminal_value = terminal_value
        self.value_solver = (SACSolver(policy) if terminal_value == "sac_in_model"
                             else OfflineSolver(**(value_options or {})) if terminal_value == "offline" else None)
        self.last_stats: dict | None = None

    def solve(self, model, task, *, action_spec, seed: int, start_state=None, data=None, device="cpu"):
        """An :class:`MPCPolicy` that plans ``task`` in ``model`` at every real step.

        Args:
            model: the fitted world model the candidates are imagined in.
            task: its ``reward(s, a, s')`` scores them.

        Keyword Args:
            action_spec: the real env's action spec (the plans' bounds).
            seed: the seed of every draw of the planner (and of the terminal value's agent).
            start_state: ``[obs_dim]``, the real episode's reset state; only the terminal
                value's in-model SAC (``terminal_value="sac_in_model"``) starts there.
            data: the real transitions the model was fitted on; only the terminal value's
                agent reads them (the in-model SAC's replay, or IQL's training set).
            device: where the terminal value's agent trains.

        Raises:
            ValueError: ``terminal_value="sac_in_model"`` without ``start_state`` or ``data``,
                ``"offline"`` without ``data``.

        Example:
            >>> from torchrl.data import Bounded
            >>> from torchrl_bmbrl.envs.tasks import Task
            >>> from torchrl_bmbrl.models import DeepEnsemble
            >>> task = Task("toy-up", env_id="toy", reward_fn=lambda s, a, s2: s2[..., 0])
            >>> model = DeepEnsemble(2, 1, num_members=2, hidden_sizes=(8,))
            >>> policy = MPCSolver(horizon=3, candidates=16, elites=4, iterations=1).solve(
            ...     model, task, action_spec=Bounded(-1.0, 1.0, shape=(1,)), seed=0)
            >>> from tensordict import TensorDict
            >>> policy(TensorDict({"observation": torch.zeros(2)}, []))["action"].shape
            torch.Size([1])
        """
        if self.terminal_value == "sac_in_model" and (start_state is None or data is None):
            raise ValueError("MPCSolver(terminal_value='sac_in_model').solve needs start_state and data: "
                             "its in-model SAC agent trains from them.")
        if self.terminal_value == "offline" and data is None:
            raise ValueError("MPCSolver(terminal_value='offline').solve needs data: its IQL agent trains on them.")
        low, high = action_bounds(action_spec)
        o = self.options
        if self.backend == "torchrl":
            return torchrl_planner(model, task.reward, action_low=low, action_high=high, planner=o["planner"],
                                   horizon=o["horizon"], candidates=o["candidates"], iterations=o["iterations"],
                                   elites=o["elites"], temperature=o["temperature"], propagation=o["propagation"],
                                   penalty=o["penalty"], seed=seed)
        generator = generator_of(seed, device=model.device)
        heads = {}
        if self.terminal_value == "sac_in_model":
            agent = self.value_solver.train(model, task, start_state=start_state, data=data, action_spec=action_spec,
                                            seed=seed, device=device)
            heads = {"value_fn": sac_value(agent), "actor": sac_actor(agent, generator=generator)}
        elif self.terminal_value == "offline":
            agent = self.value_solver.agent(task, data=data, action_spec=action_spec, seed=seed, device=model.device)
            heads = {"value_fn": iql_value(agent), "actor": iql_actor(agent, generator=generator)}
        if self.value_solver is not None:
            self.last_stats = self.value_solver.last_stats
        if self.backend == "tdmpc2":
            return tdmpc2_planner(model, task.reward, action_low=low, action_high=high, horizon=o["horizon"],
                                  candidates=o["candidates"], elites=o["elites"], iterations=o["iterations"],
                                  prior_candidates=o["prior_candidates"], discount=o["discount"],
                                  temperature=o["temperature"], init_std=o["init_std"], min_std=o["min_std"],
                                  generator=generator, **heads)
        return MPCPolicy(model, task.reward, action_low=low, action_high=high, generator=generator, **heads, **o)
