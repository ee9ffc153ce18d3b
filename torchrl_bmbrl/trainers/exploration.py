"""The exploration loop as a TorchRL :class:`~torchrl.trainers.Trainer`: refit → re-plan → act.

:class:`ExplorationTrainer` collects one real transition per batch and runs the hooks of
:mod:`torchrl_bmbrl.trainers.hooks` around it. The hooks share one :class:`PlanningState`
(the world model, its utility, whether and when it was fitted), a module of the trainer, so its
state goes through TorchRL's checkpointing (:meth:`Trainer.state_dict`). It takes what a refit
and a re-plan do from a solver (:class:`~torchrl_bmbrl.solvers.exploration.ExplorationSolver`,
whose task is the utility) and writes through a recorder
(:class:`ExplorationRecorder`); :class:`~torchrl_bmbrl.pipelines.exploration.ExplorationRun`
builds it with both once the run dir is prepared.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from typing import Any, Protocol

import torch
from tensordict import TensorDictBase
from torchrl.collectors import Collector
from torchrl.trainers import Trainer

from torchrl_bmbrl.envs.real import action_bounds
from torchrl_bmbrl.envs.tasks import ExplorationTask
from torchrl_bmbrl.storage.buffers import TRANSITION_KEYS
from torchrl_bmbrl.storage.loggers import follow_trainer
from torchrl_bmbrl.trainers.hooks import (
    AppendTransitions,
    ExplorationPolicy,
    RandomActions,
    RefitWorldModel,
    Replan,
    SaveSnapshots,
)

logger = logging.getLogger(__name__)


def zero_timings() -> dict[str, float]:
    """The exploration's wall-time counters at zero: seconds fitting (``fit_s``), planning
    (``plan_s``) and acting (``act_s``), as a run saves them in ``exploration.json``.

    Example:
        >>> zero_timings()
        {'fit_s': 0.0, 'plan_s': 0.0, 'act_s': 0.0}
    """
    return {"fit_s": 0.0, "plan_s": 0.0, "act_s": 0.0}


@dataclasses.dataclass
class PlanningState:
    """What the exploration hooks share, one object per run.

    Attributes:
        model: the world model (``None`` for a random run).
        utility: its utility module.
        fitted: whether the model holds a fit (set by :class:`~torchrl_bmbrl.trainers.hooks.RefitWorldModel`).
        refitted_at: the real step of the last refit.
        timings: seconds spent fitting (``fit_s``), planning (``plan_s``) and acting (``act_s``).
    """

    model: Any = None
    utility: Any = None
    fitted: bool = False
    refitted_at: int | None = None
    timings: dict = dataclasses.field(default_factory=zero_timings)

    def state_dict(self) -> dict:
        """The model's weights and the refit bookkeeping."""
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


class ExplorationRecorder(Protocol):
    """Where an :class:`ExplorationTrainer` keeps its run (the run dir's writer, e.g.
    :class:`~torchrl_bmbrl.pipelines.exploration.RunDirRecorder`).

    Example:
        >>> class MemoryRecorder:  # keeps a run in memory: a test's or a notebook's recorder
        ...     def __init__(self):
        ...         self.kept, self.saved = [], []
        ...     def check(self, transition, step): pass
        ...     def record(self, transition): self.kept.append(transition.clone())
        ...     def transitions(self, step=None): return torch.stack(self.kept[:step])
        ...     def fitted(self, model, step, losses, size, *, health): pass
        ...     def planned(self, step, relabelled, stats): pass
        ...     def checkpoint(self, step, state): pass
        ...     def save(self, step, timings): self.saved.append(step)
        >>> from torchrl_bmbrl.envs import make_env
        >>> recorder = MemoryRecorder()
        >>> trainer = ExplorationTrainer(make_env("Pendulum-v1", seed=0), None, solver=None, recorder=recorder,
        ...                              start_step=0, total_steps=6, warmup_steps=6, replan_every=3, save_every=3, seed=0)
        >>> trainer.train()
        >>> recorder.transitions().shape, recorder.saved
        (torch.Size([6]), [3, 6])
    """

    def check(self, transition: TensorDictBase, step: int) -> None:
        """Raises before anything of a bad transition is written (a non-finite value:
        :class:`~torchrl_bmbrl.pipelines.exploration.NonFiniteStepError`, which the run
        refuses and goes on from a reset)."""

    def record(self, transition: TensorDictBase) -> None:
        """Keeps one real transition (durably, before the next step)."""

    def transitions(self, step: int | None = None) -> TensorDictBase:
        """The first ``step`` real transitions (all of them with ``None``)."""

    def fitted(self, model, step: int, losses: list[float], size: int, *, health: dict[str, float]) -> None:
        """Notes a refit of ``model`` on ``size`` transitions and its health figures
        (:func:`~torchrl_bmbrl.metrics.health.model_health`)."""

    def planned(self, step: int, relabelled: TensorDictBase, stats: dict) -> None:
        """Notes a fresh agent, the real data's utility it trained on and its statistics."""

    def checkpoint(self, step: int, state: dict) -> None:
        """Keeps the trainer's state after a re-plan (:meth:`ExplorationTrainer.checkpoint_state`)."""

    def save(self, step: int, timings: dict) -> None:
        """Saves what the run has at ``step`` (snapshots, metrics)."""


class _EnvOwnedElsewhere(Collector):
    """A collector that leaves its env open when it shuts down (``Trainer.train`` shuts its
    collector down however it ends): the env's owner closes it."""

    def shutdown(self, timeout: float | None = None, close_env: bool = False, raise_on_error: bool = True) -> None:
        super().shutdown(timeout=timeout, close_env=close_env, raise_on_error=raise_on_error)


class ExplorationTrainer(Trainer):
    """Explores a real env: random warm-up, then refit → re-plan → act, one transition a batch.

    The loop (the authors' ``main.py``): ``warmup_steps`` uniformly random actions
    (:class:`~torchrl_bmbrl.trainers.hooks.RandomActions`); then every ``replan_every`` steps
    the world model is refitted on all real data (:class:`~torchrl_bmbrl.trainers.hooks.RefitWorldModel`),
    and after each refit and each real episode end the policy that acts next is planned from
    the current real state (:class:`~torchrl_bmbrl.trainers.hooks.Replan`, a hook at
    ``post_steps``), before the collector's next step. What a refit and a re-plan do is the
    ``solver``'s (``fit``, and ``solve`` of the :class:`~torchrl_bmbrl.envs.tasks.ExplorationTask`
    at the step: an :class:`~torchrl_bmbrl.solvers.exploration.ExplorationSolver`); what the run keeps is the
    ``recorder``'s: every transition before the next step, a checkpoint after each plan, a
    save every ``save_every`` steps. A random run (``state=None``) has no model hooks.

    Args:
        env: the real env.
        state: the :class:`PlanningState` of a model-based run; ``None`` for a random one.

    Keyword Args:
        solver: fits, relabels and solves (unused by a random run).
        recorder: the run's :class:`ExplorationRecorder`.
        start_step: real steps logged before this trainer (a resumed run).
        total_steps, warmup_steps, replan_every, save_every: the schedule.
        seed: the run's seed (its random streams, :mod:`torchrl_bmbrl.seeding`).
        device: where the policy runs.
        progress: show the real steps taken (a bar on a terminal, else log lines;
            :func:`~torchrl_bmbrl.storage.loggers.follow_trainer`).
        close_env: close ``env`` when the training ends (TorchRL's collectors do). ``False``
            leaves it open to its owner, which can go on with another trainer on it: a run that
            refuses a faulty step resets the same env and goes on.

    Attributes:
        phase: where the loop is, ``"env"`` (stepping the real env), ``"plan"`` or ``"hooks"``:
            a run tells an env failure from a planning one by it.
        timings: seconds spent fitting (``fit_s``), planning (``plan_s``) and acting (``act_s``).

    Example:
        >>> from types import SimpleNamespace
        >>> from torchrl_bmbrl.envs import make_env
        >>> kept = []  # a random run calls only check, record and save of its recorder
        >>> recorder = SimpleNamespace(check=lambda transition, step: None, record=kept.append, save=lambda step, timings: None)
        >>> trainer = ExplorationTrainer(make_env("Pendulum-v1", seed=0), None, solver=None, recorder=recorder,
        ...                              start_step=0, total_steps=5, warmup_steps=5, replan_every=5, save_every=5, seed=0)
        >>> trainer.train()
        >>> len(kept), trainer.step, bool(torch.stack(kept)["action"].abs().max() <= 2.0)  # Pendulum's bounds
        (5, 5, True)
    """

    def __init__(self, env, state: PlanningState | None, *, solver, recorder: ExplorationRecorder, start_step: int,
                 total_steps: int, warmup_steps: int, replan_every: int, save_every: int, seed: int,
                 device: str | torch.device = "cpu", progress: bool = False, close_env: bool = True):
        device = torch.device(device)
        remaining = total_steps - start_step
        self.solver, self.recorder, self.action_spec = solver, recorder, env.action_spec
        self.run_seed, self.device = int(seed), device
        self.phase, self._step_started = "hooks", 0.0
        self.timings = state.timings if state is not None else zero_timings()
        low, high = (b.to(device) for b in action_bounds(env.action_spec))
        policy = RandomActions(low, high, seed=seed, start_step=start_step)
        if state is not None:
            policy = ExplorationPolicy(device, random_actions=policy, warmup_steps=warmup_steps, seed=seed,
                                       start_step=start_step)
        self.start_step, self.planning_state, self.policy = start_step, state, policy
        collector = (Collector if close_env else _EnvOwnedElsewhere)(
            env, policy, frames_per_batch=1, total_frames=remaining, policy_device=device, env_device=env.device,
            storing_device="cpu", track_traj_ids=False, trust_policy=True, auto_register_policy_transforms=False,
            # Without preallocated buffers the collector takes the policy's out_keys as they are,
            # instead of calling it once at construction (before any policy is planned).
            use_buffers=False,
            pre_collect_hook=self._before_step, post_collect_hook=self._after_step,
        )
        super().__init__(
            collector=collector, total_frames=remaining, frame_skip=1, optim_steps_per_batch=0, loss_module=None,
            progress_bar=False, auto_log_optim_steps=False,  # follow_trainer's bar instead: TorchRL's redraws every step
        )
        AppendTransitions(recorder.record, TRANSITION_KEYS, check=recorder.check, start_step=start_step).register(self)
        if state is not None:
            self.register_module("planning_state", state)
            refit = RefitWorldModel(self._refit, state, warmup_steps=warmup_steps, every=replan_every, start_step=start_step)
            refit.register(self)
        SaveSnapshots(lambda step: recorder.save(step, self.timings), every=save_every, total_steps=total_steps,
                      start_step=start_step).register(self)
        if state is not None:
            # After the save, so that a step's snapshot comes before the plan that follows it.
            Replan(self._plan, policy, refit).register(self)
        # Last, so that a step's progress line follows the step's own records.
        follow_trainer(self, desc="explore", enabled=progress)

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
        """Restores what :meth:`checkpoint_state` returned.

        An entry of a module this trainer does not have is an error, unless its state is empty
        (a stateless hook of an older layout: run dirs written before re-planning became the
        ``replan`` hook hold ``renew_agent`` and ``RelabelWithUtility``)."""
        unknown = sorted(name for name, module_state in state.items() if name not in self._modules and module_state)
        if unknown:
            raise KeyError(f"checkpoint entries {unknown} belong to no module of this trainer (it has {sorted(self._modules)}).")
        for name, module_state in state.items():
            if name in self._modules:
                self._modules[name].load_state_dict(module_state)

    # --- the hooks' callbacks: the solver's work, timed, and the recorder's notes ---------------
    def _refit(self, step: int) -> None:
        model, data = self.planning_state.model, self.recorder.transitions(step)
        start = time.perf_counter()
        losses = self.solver.fit(model, data, seed=self.run_seed, step=step)
        health = self.solver.health(model, data, seed=self.run_seed, step=step)
        self.timings["fit_s"] += time.perf_counter() - start
        self.recorder.fitted(model, step, losses, len(data), health=health)

    def _plan(self, observation: torch.Tensor, fallback):
        # The policy for the real state the collector acts in next; if its plan diverges
        # (non-finite numbers), the previous one acts instead.
        self.phase, started, step, state = "plan", time.perf_counter(), self.step, self.planning_state
        data = self.recorder.transitions()
        try:
            policy = self.solver.solve(state.model, ExplorationTask(state.utility, step), start_state=observation,
                                       data=data, action_spec=self.action_spec, seed=self.run_seed, device=self.device)
            self.timings["plan_s"] += time.perf_counter() - started
            self.recorder.planned(step, self.solver.last_relabelled, self.solver.last_stats)
        except FloatingPointError as err:
            if fallback is None:
                raise
            logger.warning("step %d: re-planning failed (%s); acting with the previous policy.", step, err)
            policy = fallback
        self.recorder.checkpoint(step, self.checkpoint_state())
        self.phase = "hooks"
        return policy

    def _before_step(self) -> None:
        self.phase, self._step_started = "env", time.perf_counter()

    def _after_step(self, batch: TensorDictBase) -> None:
        # Acting time: the policy and the env step (a re-plan runs in the hooks, outside it).
        self.timings["act_s"] += time.perf_counter() - self._step_started
        self.phase = "hooks"
