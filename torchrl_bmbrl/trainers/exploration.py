"""The exploration loop as a TorchRL :class:`~torchrl.trainers.Trainer`: refit → re-plan → act.

:class:`ExplorationTrainer` collects one real transition per batch and runs the hooks of
:mod:`torchrl_bmbrl.trainers.hooks` around it. The hooks share one :class:`PlanningState`
(the world model, its utility, whether it is fitted, the real data relabelled for the next
plan), a module of the trainer, so its state goes through TorchRL's checkpointing
(:meth:`Trainer.state_dict`). The run dir it writes to (log, snapshots, checkpoints) is its
run's: :class:`~torchrl_bmbrl.pipelines.exploration.ExplorationRun` builds it once the run dir
is prepared.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Protocol

import torch
from tensordict import TensorDictBase
from torchrl.collectors import Collector
from torchrl.trainers import Trainer

from torchrl_bmbrl.storage.buffers import TRANSITION_KEYS
from torchrl_bmbrl.trainers.hooks import (
    AppendTransitions,
    ExplorationPolicy,
    RandomActions,
    RefitWorldModel,
    RelabelWithUtility,
    RenewAgent,
    SaveSnapshots,
)


@dataclasses.dataclass
class PlanningState:
    """What the exploration hooks share, one object per run.

    Attributes:
        model: the world model (``None`` for a random run).
        utility: its utility module.
        fitted: whether the model holds a fit (set by :class:`~torchrl_bmbrl.trainers.hooks.RefitWorldModel`).
        refitted_at: the real step of the last refit.
        relabelled: the real transitions rewarded by the utility under the current model, for
            the next plan (set by :class:`~torchrl_bmbrl.trainers.hooks.RelabelWithUtility`,
            taken by the planner).
        timings: seconds spent fitting (``fit_s``), planning (``plan_s``) and acting (``act_s``).
    """

    model: Any = None
    utility: Any = None
    fitted: bool = False
    refitted_at: int | None = None
    relabelled: TensorDictBase | None = None
    timings: dict = dataclasses.field(default_factory=lambda: {"fit_s": 0.0, "plan_s": 0.0, "act_s": 0.0})

    def take_relabelled(self) -> TensorDictBase | None:
        """The relabelled data, once: a plan without fresh relabelling is an error upstream."""
        relabelled, self.relabelled = self.relabelled, None
        return relabelled

    def state_dict(self) -> dict:
        """The model's weights and the refit bookkeeping (the relabelled data is rebuilt by the
        next plan)."""
        return {
            "model": self.model.state_dict() if self.model is not None else {},
            "fitted": self.fitted,
            "refitted_at": -1 if self.refitted_at is None else self.refitted_at,
            "timings": dict(self.timings),
        }

    def load_state_dict(self, state: dict) -> None:
        if self.model is not None and state["model"]:
            self.model.load_state_dict(state["model"])
        self.fitted = bool(state["fitted"])
        self.refitted_at = None if state["refitted_at"] < 0 else int(state["refitted_at"])
        self.timings.update(state["timings"])


class ExplorationRunHooks(Protocol):
    """What an :class:`ExplorationTrainer` calls back into its run (the run dir's owner)."""

    def record(self, transition: TensorDictBase) -> None: ...
    def check_transition(self, transition: TensorDictBase, step: int) -> None: ...
    def refit(self, step: int) -> None: ...
    def relabel(self, step: int) -> TensorDictBase: ...
    def plan(self, observation: torch.Tensor, step: int, fallback): ...
    def save(self, step: int) -> None: ...
    def before_step(self) -> None: ...
    def after_step(self, batch: TensorDictBase) -> None: ...


class ExplorationTrainer(Trainer):
    """Explores a real env: random warm-up, then refit → re-plan → act, one transition a batch.

    The loop (the authors' ``main.py``): ``warmup_steps`` uniformly random actions
    (:class:`~torchrl_bmbrl.trainers.hooks.RandomActions`); then every ``replan_every`` steps
    the world model is refitted on all real data and the policy discarded; whenever there is
    no policy (after a refit, and after a real episode ends) the run plans a fresh agent from
    the current real state (:class:`~torchrl_bmbrl.trainers.hooks.ExplorationPolicy`). A random
    run (``state=None``) has no model hooks. Every transition goes to ``run.record`` (the
    durable log) before the next step; ``run.save`` snapshots every ``save_every`` steps.

    Args:
        run: the run dir's owner (:class:`ExplorationRunHooks`, e.g.
            :class:`~torchrl_bmbrl.pipelines.exploration.ExplorationRun`).
        env: the real env.
        state: the :class:`PlanningState` of a model-based run; ``None`` for a random one.

    Keyword Args:
        start_step: real steps logged before this trainer (a resumed run).
        total_steps, warmup_steps, replan_every, save_every: the schedule.
        seed: the run's seed (its random streams, :mod:`torchrl_bmbrl.seeding`).
        deterministic: act with the agent's deterministic policy (the authors') or sample it.
        device: where the policy runs.
        progress: show TorchRL's progress bar.
    """

    def __init__(self, run: ExplorationRunHooks, env, state: PlanningState | None, *, start_step: int, total_steps: int,
                 warmup_steps: int, replan_every: int, save_every: int, seed: int, deterministic: bool = True,
                 device: str | torch.device = "cpu", progress: bool = False):
        device = torch.device(device)
        remaining = total_steps - start_step
        space = env.action_spec.space
        low, high = (b.reshape(-1, env.action_spec.shape[-1])[0].to(device) for b in (space.low, space.high))
        policy = RandomActions(low, high, seed=seed, start_step=start_step)
        if state is not None:
            policy = ExplorationPolicy(
                lambda observation, fallback: run.plan(observation, self.step, fallback), device=device,
                deterministic=deterministic, random_actions=policy, warmup_steps=warmup_steps, seed=seed, start_step=start_step,
            )
        self.start_step, self.planning_state, self.policy = start_step, state, policy
        collector = Collector(
            env, policy, frames_per_batch=1, total_frames=remaining, policy_device=device, env_device=env.device,
            storing_device="cpu", track_traj_ids=False, trust_policy=True, auto_register_policy_transforms=False,
            # Without preallocated buffers the collector takes the policy's out_keys as they are,
            # instead of calling it once at construction (which would plan an agent).
            use_buffers=False,
            # Tell an env failure from a planning one, and time the acting.
            pre_collect_hook=run.before_step, post_collect_hook=run.after_step,
        )
        super().__init__(
            collector=collector, total_frames=remaining, frame_skip=1, optim_steps_per_batch=0, loss_module=None,
            progress_bar=progress, auto_log_optim_steps=False,
        )
        AppendTransitions(run.record, TRANSITION_KEYS, check=run.check_transition, start_step=start_step).register(self)
        if state is not None:
            self.register_module("planning_state", state)
            refit = RefitWorldModel(run.refit, state, warmup_steps=warmup_steps, every=replan_every, start_step=start_step)
            refit.register(self)
            RenewAgent(policy, refit).register(self)
            RelabelWithUtility(run.relabel, policy, refit, start_step=start_step).register(self)
        SaveSnapshots(run.save, every=save_every, total_steps=total_steps, start_step=start_step).register(self)

    @property
    def step(self) -> int:
        """The real step the next transition will have."""
        return self.start_step + self.collected_frames

    def checkpoint_state(self) -> dict:
        """The state of every module but the collector (the real env cannot be restored: a
        resumed run starts a new real episode, which re-plans anyway): what TorchRL's
        :meth:`~torchrl.trainers.Trainer.state_dict` holds of the hooks and the planning state."""
        return {name: module.state_dict() for name, module in self._modules.items() if name != "collector"}

    def load_checkpoint_state(self, state: dict) -> None:
        """Restores what :meth:`checkpoint_state` returned (unknown modules are an error)."""
        for name, module_state in state.items():
            self._modules[name].load_state_dict(module_state)
