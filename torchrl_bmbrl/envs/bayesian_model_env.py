"""An imagined MDP: a batch of actors stepping through a Bayesian world model."""

from __future__ import annotations

import warnings
from typing import Callable, Literal

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import CudaGraphModule
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import ModelBasedEnvBase

from torchrl_bmbrl.models.base import BayesianWorldModel
from torchrl_bmbrl.models.precision import autocast, check_precision
from torchrl_bmbrl.models.propagation import PROPAGATIONS, check_propagation, propagate

RewardFn = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]


def __getattr__(name: str):
    if name == "SAMPLINGS":  # the old name of the modes, before the env and the planner shared one engine
        warnings.warn("torchrl_bmbrl.envs.bayesian_model_env.SAMPLINGS is now "
                      "torchrl_bmbrl.models.propagation.PROPAGATIONS; the old name will be removed.", FutureWarning,
                      stacklevel=2)
        return PROPAGATIONS
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


#: Where ``propagation="ts_inf"`` keeps each actor's member / posterior sample between steps.
MEMBER_KEY = "member"


class BayesianModelEnv(ModelBasedEnvBase):
    """Parallel actors whose transitions are sampled from a Bayesian world model.

    A :class:`~torchrl.envs.model_based.ModelBasedEnvBase` like TorchRL's own
    ``WorldModelEnv`` and ``ImaginedEnv``; it differs in what a step samples: the next state
    from the model's ``N`` predicted Gaussians (its members or posterior samples), so that a
    utility transform can read the disagreement among them.

    Reset draws each actor's start state uniformly from ``start_states`` (typically the
    observations of the real replay buffer). A step asks the model for its ``N`` predicted
    Gaussians and draws the next state from them by the propagation engine that the planner
    uses too (:func:`~torchrl_bmbrl.models.propagation.propagate`, with ``member_noise=True``):

    - ``propagation="ts1"``: each actor picks one member/sample at random and draws from its
      Gaussian (trajectory sampling, TS1);
    - ``propagation="ts_inf"``: each actor picks its member/sample once, at reset (or at its
      first step when a rollout starts without a reset, as a planner's does), keeps it in
      ``"member"`` and draws from that member's Gaussian for the whole rollout (PETS's TS∞).
      A Laplace MC model holds one set of ``N`` posterior samples per rollout; models whose
      samples cannot persist between forwards (MC dropout, linearised Laplace) are refused;
    - ``propagation="moments"``: draws from the moment-matched (or, for linearised Laplace,
      closed-form) predictive ``N(loc, diag(epistemic_var + aleatoric_var))``, diagonal as in
      the authors' code; ``moments_covariance="full"`` keeps the epistemic correlations,
      ``N(loc, epistemic_cov + diag(aleatoric_var))``. The moments are matched to the same
      ``N`` Gaussians the step writes (one model pass per step, and the utility scores the
      very draw the next state comes from);
    - ``propagation="mean"``: the predictive mean, no noise (not the authors': the imagined
      trajectory then follows the actions alone, see docs/results/stall.md).

    The per-sample predictions the model writes (``("prediction", "delta_loc")``, ...) are
    part of the observation spec, so utility transforms such as
    :class:`~torchrl_bmbrl.utilities.UtilityReward` can read them from the step's output
    (``keep_predictions=False`` leaves them out, for a task reward that never reads them).
    The reward is ``reward_fn(s, a, s')`` (a task reward, e.g. a
    :class:`~torchrl_bmbrl.envs.tasks.Task`'s ``reward``; or append a
    :class:`~torchrl_bmbrl.envs.tasks.TaskReward`) or zero; episodes never end by themselves,
    add a :class:`~torchrl.envs.StepCounter` for a horizon.

    ``batch_size=None`` makes the env batch-free: its specs are unbatched and every reset or
    step takes its batch from the incoming tensordict, so TorchRL's planners
    (:class:`~torchrl.modules.CEMPlanner`, :class:`~torchrl.modules.MPPIPlanner`), which expand
    the real state over their candidates, run on it unchanged.

    Args:
        world_model: a fitted :class:`~torchrl_bmbrl.models.BayesianWorldModel`.
        start_states: ``[M, obs_dim]`` states to start from.

    Keyword Args:
        action_low, action_high: action bounds, tensors or floats broadcast to ``action_dim``.
        batch_size: number of parallel actors (default 128); ``None``: batch-free (see above).
        propagation: ``"ts1"`` (default), ``"ts_inf"``, ``"mean"`` or ``"moments"``
            (:data:`~torchrl_bmbrl.models.propagation.PROPAGATIONS`).
        sampling: the old name of ``propagation`` (a ``FutureWarning``); the run config's
            ``policy.sampling`` keeps it.
        moments_covariance: ``"diagonal"`` (default) or ``"full"``, for ``propagation="moments"``.
        reward_fn: ``reward_fn(observation, action, next_observation) -> [batch]``.
        device: where the actors live (the model is moved there).
        seed: seeds the env's own generator (start states, member choice, noise).
        precision: ``"fp32"`` (default) or ``"bf16"``: the model's forward runs under
            bfloat16 autocast (its matmuls in bfloat16), the predictions it writes and the
            sampling stay in the model's dtype.
        compile: run the model's forward through :func:`torch.compile` (compiled on the
            first step; worth it when the TorchRL step overhead matters, see
            ``benchmarks/step_overhead.py``).
        cudagraphs: on CUDA, replay the model's forward as a CUDA graph
            (:class:`tensordict.nn.CudaGraphModule`, recorded on the third step): one launch
            per step instead of one per kernel.
        draw_pool_size: a model that draws at every forward (Laplace MC: ``N`` fresh
            posterior samples per step) draws for this many steps at once, from the env's
            generator (:meth:`~torchrl_bmbrl.models.BayesianWorldModel.draw_pool`); every step
            still gets its own fresh samples. ``1`` draws at each step. Not used with
            ``compile`` or ``cudagraphs``, whose forwards draw inside the compiled graph.
        keep_predictions: write the model's per-sample predictions into each step's output
            (default); ``False`` leaves them out of the specs and the output.

    Example:
        >>> from torchrl.envs.utils import check_env_specs
        >>> from torchrl_bmbrl.models import DeepEnsemble
        >>> model = DeepEnsemble(3, 1, num_members=4, hidden_sizes=(8,))
        >>> env = BayesianModelEnv(model, torch.randn(20, 3), action_low=-1.0, action_high=1.0, batch_size=8)
        >>> check_env_specs(env)
        >>> env.rollout(5)["next", "prediction", "delta_loc"].shape
        torch.Size([8, 5, 4, 3])
        >>> free = BayesianModelEnv(model, torch.randn(20, 3), batch_size=None, propagation="ts_inf", keep_predictions=False)
        >>> free.rollout(5, tensordict=free.reset(TensorDict(batch_size=[7])))["next", "observation"].shape
        torch.Size([7, 5, 3])
    """

    def __init__(
        self,
        world_model: BayesianWorldModel,
        start_states: torch.Tensor,
        *,
        action_low: torch.Tensor | float = -1.0,
        action_high: torch.Tensor | float = 1.0,
        batch_size: int | None = 128,
        propagation: Literal["ts1", "ts_inf", "mean", "moments"] = "ts1",
        moments_covariance: Literal["diagonal", "full"] = "diagonal",
        reward_fn: RewardFn | None = None,
        device: torch.device | str = "cpu",
        seed: int | None = None,
        precision: str = "fp32",
        compile: bool = False,
        cudagraphs: bool = False,
        draw_pool_size: int = 16,
        keep_predictions: bool = True,
        sampling: str | None = None,
    ):
        if sampling is not None:
            warnings.warn("BayesianModelEnv(sampling=...) is now propagation=..., the planner's name for the same "
                          "engine; the old keyword will be removed.", FutureWarning, stacklevel=3)
            propagation = sampling
        check_propagation(propagation, name="propagation" if sampling is None else "sampling", covariance=moments_covariance)
        if batch_size is not None and (not isinstance(batch_size, int) or batch_size < 1):
            raise ValueError(f"batch_size={batch_size!r}: expected a positive integer, or None for a batch-free env.")
        self.precision = check_precision(precision)
        super().__init__(world_model, device=device, batch_size=torch.Size([] if batch_size is None else [batch_size]))
        # Batch-free: specs without a batch dim, each call's batch from its tensordict.
        self._batch_locked = batch_size is not None
        self.keep_predictions = keep_predictions
        self._predict = torch.compile(self._predict_eager, dynamic=False) if compile else self._predict_eager
        if cudagraphs:
            if self.device.type != "cuda":
                raise ValueError(f"cudagraphs=True on device {self.device}: CUDA graphs need a CUDA device.")
            self._predict = CudaGraphModule(self._predict, warmup=3)
        self.propagation = propagation
        self.moments_covariance = moments_covariance
        self.reward_fn = reward_fn
        if not isinstance(draw_pool_size, int) or draw_pool_size < 1:
            raise ValueError(f"draw_pool_size={draw_pool_size!r}: expected a positive integer.")
        self._generator = torch.Generator(device=self.device)
        self._draw_pool = None if compile or cudagraphs else world_model.draw_pool(draw_pool_size, generator=self._generator)
        self._held_draw = None
        if propagation == "ts_inf" and (compile or cudagraphs) and world_model.independent_members < world_model.num_samples:
            raise ValueError(f"propagation='ts_inf' with compile/cudagraphs: {type(world_model).__name__} draws its samples "
                             "inside the compiled forward, where they cannot be held for a rollout.")
        if propagation == "ts_inf" and not world_model.can_hold_draws():
            world_model.held_draw()  # raises, naming the model
        self._set_seed(seed)
        obs_dim, act_dim = world_model.observation_dim, world_model.action_dim
        self.set_start_states(start_states)

        dtype = world_model.dtype
        low = torch.as_tensor(action_low, dtype=dtype, device=self.device).expand(act_dim)
        high = torch.as_tensor(action_high, dtype=dtype, device=self.device).expand(act_dim)
        if not (low < high).all():
            raise ValueError(f"action bounds low={low.tolist()} high={high.tolist()}: expected low < high.")
        b, n = self.batch_size, world_model.num_samples
        self.action_spec = Bounded(low.expand(*b, act_dim), high.expand(*b, act_dim), shape=(*b, act_dim), dtype=dtype, device=self.device)
        observation = {"observation": Unbounded((*b, obs_dim), dtype=dtype, device=self.device)}
        if keep_predictions:
            prediction = {
                key[-1]: Unbounded((*b, obs_dim, obs_dim) if key[-1] == "delta_epistemic_cov" else (*b, n, obs_dim), dtype=dtype, device=self.device)
                for key in world_model.out_keys
            }
            observation[world_model.out_keys[0][:-1]] = Composite(prediction, shape=b, device=self.device)
        if propagation == "ts_inf":
            observation[MEMBER_KEY] = Categorical(n, b, dtype=torch.int64, device=self.device)
        self.observation_spec = Composite(observation, shape=b, device=self.device)
        self.reward_spec = Unbounded((*b, 1), dtype=dtype, device=self.device)
        self.done_spec = Composite(
            {k: Categorical(2, (*b, 1), dtype=torch.bool, device=self.device) for k in ("done", "terminated")},
            shape=b,
            device=self.device,
        )

    def extra_repr(self) -> str:
        """The settings nn.Module's repr shows beside the world model."""
        return (f"propagation={self.propagation!r}, batch_size={tuple(self.batch_size) if self._batch_locked else None}, "
                f"keep_predictions={self.keep_predictions}, precision={self.precision!r}")

    @property
    def sampling(self) -> str:
        """The old name of :attr:`propagation` (a ``FutureWarning``)."""
        warnings.warn("BayesianModelEnv.sampling is now .propagation; the old name will be removed.", FutureWarning,
                      stacklevel=2)
        return self.propagation

    def set_start_states(self, start_states: torch.Tensor) -> None:
        """Replaces the pool of start states (e.g. after new real transitions arrived)."""
        obs_dim = self.world_model.observation_dim
        start_states = torch.as_tensor(start_states)
        if start_states.ndim != 2 or start_states.shape[-1] != obs_dim or start_states.shape[0] == 0:
            raise ValueError(f"start_states of shape {tuple(start_states.shape)}: expected [M >= 1, {obs_dim}].")
        self.start_states = start_states.to(self.device, self.world_model.dtype)

    def _set_seed(self, seed: int | None) -> None:
        if getattr(self, "_draw_pool", None) is not None:
            self._draw_pool.clear()
        if seed is None:
            self._generator.seed()
        else:
            # Derived, so that seeding the env and torch with one integer gives independent streams.
            self._generator.manual_seed(int(np.random.SeedSequence([seed, 0x1A61]).generate_state(1, np.uint64)[0] >> 1))

    def _empty_predictions(self, batch: torch.Size) -> TensorDictBase:
        spec = self.observation_spec[self.world_model.out_keys[0][:-1]]
        return spec.zero() if self.batch_locked else spec.zero(batch)

    def _batch(self, tensordict: TensorDictBase | None) -> torch.Size:
        if self.batch_locked or tensordict is None:
            return self.batch_size
        return tensordict.batch_size

    def _draw_members(self, batch: torch.Size) -> torch.Tensor:
        """New TS∞ members for ``batch`` actors (and, for Laplace MC, a new held posterior draw)."""
        self._held_draw = self.world_model.held_draw(generator=self._generator)
        return torch.randint(self.world_model.num_samples, batch, generator=self._generator, device=self.device)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        batch = self._batch(tensordict)
        idx = torch.randint(len(self.start_states), batch, generator=self._generator, device=self.device)
        observation = self.start_states[idx]
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys() and "observation" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(*batch, 1)
            observation = torch.where(mask, observation, tensordict.get("observation"))
        out = TensorDict(
            {"observation": observation, "done": torch.zeros(*batch, 1, dtype=torch.bool, device=self.device)},
            batch,
            device=self.device,
        )
        out["terminated"] = out["done"].clone()
        if self.keep_predictions:
            out[self.world_model.out_keys[0][:-1]] = self._empty_predictions(batch)
        if self.propagation == "ts_inf":
            if mask is not None and MEMBER_KEY in tensordict.keys():
                # A partial reset: only the reset actors draw a member; the held draw stays.
                fresh = torch.randint(self.world_model.num_samples, batch, generator=self._generator, device=self.device)
                out[MEMBER_KEY] = torch.where(mask.squeeze(-1), fresh, tensordict.get(MEMBER_KEY))
            else:
                out[MEMBER_KEY] = self._draw_members(batch)
        return out

    def _predict_eager(self, observation: torch.Tensor, action: torch.Tensor) -> TensorDictBase:
        model = self.world_model
        with autocast(self.precision, self.device):
            pred = model(TensorDict({model.observation_key: observation, model.action_key: action}, observation.shape[:-1]))
        if self.precision == "fp32":
            return pred
        return pred.apply(lambda value: value.to(model.dtype) if value.is_floating_point() else value)

    @torch.no_grad()
    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        model = self.world_model
        batch = self._batch(tensordict)
        observation, action = tensordict.get("observation"), tensordict.get("action")
        if observation.shape[:-1] != action.shape[:-1]:
            raise ValueError(
                f"observation batch shape {tuple(observation.shape[:-1])} differs from action batch shape "
                f"{tuple(action.shape[:-1])}: a batch-free env takes one action per observation."
            )
        member = None
        if self.propagation == "ts_inf":
            member = tensordict.get(MEMBER_KEY, None)
            if member is None:  # a rollout that starts without a reset (a planner's)
                member = self._draw_members(batch)
        with model.drawing_from(self._held_draw if self.propagation == "ts_inf" else self._draw_pool):
            pred = self._predict(observation, action)
        # Without closed-form moments the engine matches those of the Gaussians this step already
        # drew: the utility then reads the same draw the next state comes from, and the model runs
        # once per step, not twice.
        closed_form = model.closed_form_moments and self.propagation in ("mean", "moments")
        next_observation = propagate(
            self.propagation, pred.get(model.prediction_keys["loc"]), pred.get(model.prediction_keys["var"]),
            moments=model.predict_moments(observation, action) if closed_form else None, member=member,
            covariance=self.moments_covariance, generator=self._generator,
        )
        if self.reward_fn is None:
            reward = torch.zeros(*batch, 1, device=self.device, dtype=next_observation.dtype)
        else:
            reward = torch.as_tensor(self.reward_fn(observation, action, next_observation)).reshape(*batch, 1)
        done = torch.zeros(*batch, 1, dtype=torch.bool, device=self.device)
        out = TensorDict(
            {"observation": next_observation, "reward": reward.to(next_observation.dtype), "done": done, "terminated": done.clone()},
            batch,
            device=self.device,
        )
        if self.keep_predictions:
            prefix = model.out_keys[0][:-1]
            out[prefix] = pred.get(prefix).select(*(k[-1] for k in model.out_keys))
        if self.propagation == "ts_inf":
            out[MEMBER_KEY] = member
        return out
