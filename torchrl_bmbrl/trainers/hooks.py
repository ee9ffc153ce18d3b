"""The pipeline's own steps as TorchRL trainer hooks (:class:`~torchrl.trainers.TrainerHookBase`).

The exploration pipeline is a :class:`~torchrl.trainers.Trainer` whose collector steps the
real env one transition per batch with a :class:`ExplorationPolicy`; everything else is a hook:

- :class:`AppendTransitions` (``batch_process``): every real transition goes to the durable
  :class:`~torchrl_bmbrl.storage.transition_log.TransitionLog` and the real replay buffer
  before the next step;
- :class:`RefitWorldModel` (``setup``, ``post_steps``): refits the world model on all real
  data after the warm-up and every ``every`` real steps;
- :class:`Replan` (``batch_process``, ``setup``, ``post_steps``): after every refit and every
  real episode end, plans the policy that acts next, from the real state it acts in;
- :class:`SaveSnapshots` (``post_steps``): buffer snapshot, progress and exploration metrics;
- :class:`EvaluateTasks` (``post_steps``): scores the buffer so far at chosen real steps.

Each hook counts real steps as ``start_step + trainer.collected_frames`` (a resumed run
starts its collector at the logged step). A user composes their own trainer from these and
their own hooks (``examples/custom_trainer.py``).
"""

from __future__ import annotations

import logging
from typing import Callable, Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.trainers import Trainer, TrainerHookBase

from torchrl_bmbrl.seeding import as_default_generator, stream_generator

logger = logging.getLogger(__name__)

__all__ = [
    "AppendTransitions", "EvaluateTasks", "ExplorationPolicy", "RandomActions", "RefitWorldModel", "Replan",
    "SaveSnapshots", "next_observation", "replan_due",
]


def replan_due(step: int, *, warmup_steps: int, every: int) -> bool:
    """Whether the world model is refitted (and the policy re-planned) before real step ``step``:
    at the warm-up's end and at every later multiple of ``every`` (the authors' ``main.py``:
    256, 275, 300, ...).

    Example:
        >>> [s for s in range(240, 330) if replan_due(s, warmup_steps=256, every=25)]
        [256, 275, 300, 325]
    """
    return step == warmup_steps or (step > warmup_steps and step % every == 0)


class RandomActions(TensorDictModuleBase):
    """Uniformly random actions in ``[low, high]``, real step ``k``'s drawn from the run's
    ``"warmup"`` stream at ``k`` (:func:`~torchrl_bmbrl.seeding.stream_generator`).

    So every method of a seed takes the same warm-up actions, whatever it built before
    (a model's initial weights), and a run resumed at step ``k`` takes the actions the
    uninterrupted run took from ``k``.

    Args:
        low, high: the action bounds, ``[action_dim]``.
        seed: the run's seed.

    Keyword Args:
        start_step: the real step of the first call (a resumed run's logged steps).

    Example:
        >>> first = RandomActions(-torch.ones(2), torch.ones(2), seed=0)
        >>> resumed = RandomActions(-torch.ones(2), torch.ones(2), seed=0, start_step=1)
        >>> from tensordict import TensorDict
        >>> td = lambda: TensorDict({"observation": torch.zeros(3)}, [])
        >>> _, second = first(td())["action"], first(td())["action"]
        >>> bool(torch.equal(resumed(td())["action"], second))
        True
    """

    def __init__(self, low: torch.Tensor, high: torch.Tensor, *, seed: int, start_step: int = 0):
        super().__init__()
        self.low, self.high, self.seed, self.step = low, high, int(seed), int(start_step)
        self.in_keys, self.out_keys = ["observation"], ["action"]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        generator = stream_generator(self.seed, "warmup", step=self.step)
        self.step += 1
        u = torch.rand(self.low.shape, generator=generator, dtype=self.low.dtype)
        return tensordict.set("action", (self.low.cpu() + (self.high - self.low).cpu() * u).to(self.low.device))


class ExplorationPolicy(TensorDictModuleBase):
    """The real env's policy: random warm-up actions, then the planned policy (:meth:`set`).

    Until real step ``warmup_steps`` it acts with ``random_actions``; then with the policy a
    :class:`Replan` hook hands it (a SAC agent's actor, or a planner), every draw of real step
    ``k``'s action from the run's ``"act"`` stream at ``k``. It plans nothing itself: acting
    without a policy after the warm-up is an error.

    Args:
        device: where the policy acts.

    Keyword Args:
        random_actions: the warm-up's policy (:class:`RandomActions`).
        warmup_steps: real steps of random actions.
        seed: the run's seed (the ``"act"`` stream's).
        start_step: the real step of the first call.

    Example:
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from torchrl_bmbrl.agents.sac import SACConfig, make_sac
        >>> agent = make_sac(3, Bounded(-2.0, 2.0, shape=(1,)), config=SACConfig(hidden_sizes=(8,)))
        >>> policy = ExplorationPolicy("cpu")
        >>> policy.set(agent.policy(deterministic=False))  # sampled: from the "act" stream at each step
        >>> state = TensorDict({"observation": torch.zeros(3)}, [])
        >>> policy(state.clone())["action"].shape
        torch.Size([1])
        >>> policy.forget()
        >>> policy.actor is None, policy.last_actor is not None
        (True, True)
    """

    def __init__(self, device: torch.device | str, *, random_actions: RandomActions | None = None, warmup_steps: int = 0,
                 seed: int = 0, start_step: int = 0):
        super().__init__()
        self.device = torch.device(device)
        self.in_keys, self.out_keys = ["observation"], ["action"]
        self.actor: TensorDictModuleBase | None = None
        self.last_actor: TensorDictModuleBase | None = None
        self.random_actions, self.warmup_steps = random_actions, int(warmup_steps)
        self.seed, self.step = int(seed), int(start_step)

    def set(self, actor: TensorDictModuleBase) -> None:
        """The policy that acts from the next step on."""
        self.actor = actor

    def forget(self) -> None:
        """Drops the current policy (kept as :attr:`last_actor`, a failed plan's fallback)."""
        if self.actor is not None:
            self.last_actor, self.actor = self.actor, None

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        step, self.step = self.step, self.step + 1
        if step < self.warmup_steps and self.random_actions is not None:
            self.random_actions.step = step
            return self.random_actions(tensordict)
        if self.actor is None:
            raise RuntimeError(
                f"step {step}: the exploration policy has nothing to act with after the warm-up; a Replan hook "
                "(registered after RefitWorldModel) sets one before each action."
            )
        with torch.no_grad(), as_default_generator(stream_generator(self.seed, "act", step=step, device=self.device)):
            return self.actor(tensordict)


def next_observation(trainer: Trainer) -> torch.Tensor:
    """The real observation that ``trainer``'s collector acts on next: after a step, the next
    state, or the reset state where the episode ended.

    TorchRL's single-process :class:`~torchrl.collectors.Collector` (0.15) keeps it in its
    carrier, the tensordict its next policy call reads; a test pins this reading.

    Example:
        >>> from torchrl.collectors import Collector
        >>> from torchrl_bmbrl.envs import make_env
        >>> collector = Collector(make_env("Pendulum-v1", seed=0), None, frames_per_batch=1, total_frames=3,
        ...                       use_buffers=False, auto_register_policy_transforms=False)
        >>> trainer = Trainer(collector=collector, total_frames=3, frame_skip=1, optim_steps_per_batch=0,
        ...                   loss_module=None, progress_bar=False)
        >>> next_observation(trainer).shape  # before the first step: the reset state
        torch.Size([3])
    """
    carrier = getattr(trainer.collector, "_carrier", None)
    if carrier is None or "observation" not in carrier.keys():
        raise RuntimeError(
            f"{type(trainer.collector).__name__} holds no carrier with an 'observation' (TorchRL's single-process "
            "Collector keeps the state its policy acts on next there): a Replan hook needs that collector."
        )
    return carrier.get("observation")


class _StatelessHook(TrainerHookBase):
    """A hook whose state lives elsewhere (the run dir, the model): nothing to checkpoint."""

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state_dict: dict) -> None:
        return


class AppendTransitions(_StatelessHook):
    """``batch_process``: checks each real transition and appends it to the durable log.

    Args:
        record: ``record(transition)`` writes one unbatched transition (log first, then the
            replay buffer), so that it survives a kill once this hook returns.
        keys: the entries a transition keeps.
        check: ``check(transition, step)`` raises on a bad transition (non-finite values)
            before anything of it is written.
        start_step: real steps logged before this trainer started.

    Example:
        >>> from torchrl.collectors import Collector
        >>> from torchrl_bmbrl.envs import make_env
        >>> def tiny_trainer(frames, policy=None):  # a real Pendulum, random actions without a policy
        ...     collector = Collector(make_env("Pendulum-v1", seed=0), policy, frames_per_batch=1, total_frames=frames,
        ...                           use_buffers=False, auto_register_policy_transforms=False)
        ...     return Trainer(collector=collector, total_frames=frames, frame_skip=1, optim_steps_per_batch=0,
        ...                    loss_module=None, progress_bar=False)
        >>> trainer, kept = tiny_trainer(6), []
        >>> AppendTransitions(kept.append, ["observation", "action", ("next", "reward")],
        ...                   check=lambda transition, step: None).register(trainer)
        >>> trainer.train()
        >>> len(kept), kept[0].batch_size, sorted(map(str, kept[0].keys(True, True)))
        (6, torch.Size([]), ["('next', 'reward')", 'action', 'observation'])
    """

    def __init__(self, record: Callable, keys: Sequence, *, check: Callable, start_step: int = 0):
        self.record, self.keys, self.check, self.start_step = record, list(keys), check, start_step
        self._trainer: Trainer | None = None

    def __call__(self, batch: TensorDictBase) -> TensorDictBase:
        step = self.start_step + self._trainer.collected_frames
        for transition in batch.reshape(-1).select(*self.keys).unbind(0):
            self.check(transition, step)
            self.record(transition)
            step += 1
        return batch

    def register(self, trainer: Trainer, name: str = "append_transitions") -> None:
        self._trainer = trainer
        trainer.register_op("batch_process", self)
        trainer.register_module(name, self)


class _StepHook(_StatelessHook):
    """A hook that acts after real steps, counted from ``start_step``."""

    def __init__(self, start_step: int = 0):
        self.start_step = start_step
        self._trainer: Trainer | None = None

    @property
    def step(self) -> int:
        return self.start_step + (self._trainer.collected_frames if self._trainer is not None else 0)


class _BeforeActing(_StepHook):
    """A hook that may act before the policy's next action: at ``setup`` and after every real
    step but the last (after which nothing is left to act on)."""

    def act(self) -> None:
        raise NotImplementedError

    def setup(self) -> None:
        self.act()

    def post_steps(self) -> None:
        if self._trainer.collected_frames < self._trainer.total_frames:
            self.act()

    def register(self, trainer: Trainer, name: str | None = None) -> None:
        self._trainer = trainer
        trainer.register_op("setup", self.setup)
        trainer.register_op("post_steps", self.post_steps)
        trainer.register_module(name or type(self).__name__, self)


class RefitWorldModel(_BeforeActing):
    """Refits the world model on all real data, at the warm-up's end and every ``every`` steps.

    At ``setup`` it refits a run that resumes past the warm-up without a restored model. It
    keeps ``fitted`` and ``refitted_at`` in the run's shared planning state.

    Args:
        refit: ``refit(step)`` fits the model on the first ``step`` real transitions.
        state: the shared :class:`~torchrl_bmbrl.trainers.exploration.PlanningState`.
        warmup_steps, every: the schedule (:func:`replan_due`).
        start_step: real steps logged before this trainer started.

    Example:
        >>> from torchrl_bmbrl.trainers.exploration import PlanningState
        >>> from torchrl.collectors import Collector
        >>> from torchrl_bmbrl.envs import make_env
        >>> def tiny_trainer(frames, policy=None):  # a real Pendulum, random actions without a policy
        ...     collector = Collector(make_env("Pendulum-v1", seed=0), policy, frames_per_batch=1, total_frames=frames,
        ...                           use_buffers=False, auto_register_policy_transforms=False)
        ...     return Trainer(collector=collector, total_frames=frames, frame_skip=1, optim_steps_per_batch=0,
        ...                    loss_module=None, progress_bar=False)
        >>> trainer, refits, state = tiny_trainer(6), [], PlanningState()
        >>> refit = RefitWorldModel(refits.append, state, warmup_steps=2, every=3)
        >>> refit.register(trainer)
        >>> trainer.train()
        >>> refits, state.fitted, state.refitted_at  # the warm-up's end, then every 3 steps
        ([2, 3], True, 3)
    """

    def __init__(self, refit: Callable[[int], None], state, *, warmup_steps: int, every: int, start_step: int = 0):
        super().__init__(start_step)
        self.refit, self.state, self.warmup_steps, self.every = refit, state, warmup_steps, every

    @property
    def fitted(self) -> bool:
        """Whether the model holds a fit (the shared planning state's)."""
        return self.state.fitted

    @property
    def refitted_at(self) -> int | None:
        """The real step of the last refit (``None`` before the first)."""
        return self.state.refitted_at

    def act(self) -> None:
        """Refits before the next action if one is due (or the model was never fitted)."""
        step = self.step
        if step >= self.warmup_steps and (not self.fitted or replan_due(step, warmup_steps=self.warmup_steps, every=self.every)):
            self.refit(step)
            self.state.fitted, self.state.refitted_at = True, step


class Replan(_BeforeActing):
    """Plans the exploring policy after every refit and every real episode end.

    At ``setup`` and after each real step (``post_steps``), it drops the policy's actor if the
    model was refitted at this step or the real episode just ended; then, whenever the policy
    has none and the model is fitted, it calls ``plan(observation, fallback)`` with the real
    state the policy acts in next (:func:`next_observation`) and hands the result to the policy.
    ``fallback`` is the previous actor, for a plan that diverges.

    Args:
        plan: ``plan(observation, fallback) -> policy`` (e.g. an
            :class:`~torchrl_bmbrl.solvers.exploration.ExplorationSolver`'s ``solve``).
        policy: the :class:`ExplorationPolicy` of the collector.
        refit: the trainer's :class:`RefitWorldModel` hook, registered before this one: a
            refit at a step comes before the plan of that step.

    Example:
        >>> from torchrl.data import Bounded
        >>> from torchrl_bmbrl.agents.sac import SACConfig, make_sac
        >>> from torchrl_bmbrl.trainers.exploration import PlanningState
        >>> from torchrl.collectors import Collector
        >>> from torchrl_bmbrl.envs import make_env
        >>> def tiny_trainer(frames, policy=None):  # a real Pendulum, random actions without a policy
        ...     collector = Collector(make_env("Pendulum-v1", seed=0), policy, frames_per_batch=1, total_frames=frames,
        ...                           use_buffers=False, auto_register_policy_transforms=False)
        ...     return Trainer(collector=collector, total_frames=frames, frame_skip=1, optim_steps_per_batch=0,
        ...                    loss_module=None, progress_bar=False)
        >>> plans = []
        >>> def plan(observation, fallback):  # a fresh (here: untrained) agent's policy for this state
        ...     plans.append(observation)
        ...     return make_sac(3, Bounded(-2.0, 2.0, shape=(1,)), config=SACConfig(hidden_sizes=(8,))).policy()
        >>> policy = ExplorationPolicy("cpu", warmup_steps=2,
        ...                            random_actions=RandomActions(-2 * torch.ones(1), 2 * torch.ones(1), seed=0))
        >>> trainer = tiny_trainer(6, policy)
        >>> refit = RefitWorldModel(lambda step: None, PlanningState(), warmup_steps=2, every=3)
        >>> refit.register(trainer)
        >>> Replan(plan, policy, refit).register(trainer)
        >>> trainer.train()
        >>> len(plans), plans[0].shape  # planned after the refits at steps 2 and 3, from Pendulum's state
        (2, torch.Size([3]))
    """

    def __init__(self, plan: Callable, policy: ExplorationPolicy, refit: RefitWorldModel):
        super().__init__(refit.start_step)
        self.plan, self.policy, self.refit = plan, policy, refit
        self._episode_ended = False

    def on_batch(self, batch: TensorDictBase) -> TensorDictBase:
        """Notes whether the real episode ended in ``batch``; returns the batch unchanged."""
        self._episode_ended = bool(batch.get(("next", "done")).any())
        return batch

    def act(self) -> None:
        """A fresh plan for the next action after a new model or a new real episode."""
        if self._episode_ended or self.refit.refitted_at == self.step:
            self.policy.forget()
        self._episode_ended = False
        if self.policy.actor is None and self.refit.fitted:
            observation = next_observation(self._trainer).to(self.policy.device)
            self.policy.set(self.plan(observation, self.policy.last_actor))

    def register(self, trainer: Trainer, name: str = "replan") -> None:
        if self.refit._trainer is not trainer:
            raise RuntimeError(
                "Replan.register: its RefitWorldModel hook is not registered on this trainer yet; register it first, "
                "so that a refit at a step comes before the plan of that step."
            )
        trainer.register_op("batch_process", self.on_batch)
        super().register(trainer, name)


class SaveSnapshots(_StepHook):
    """``post_steps``: ``save(step)`` every ``every`` real steps and at ``total_steps``.

    Example:
        >>> from torchrl.collectors import Collector
        >>> from torchrl_bmbrl.envs import make_env
        >>> def tiny_trainer(frames, policy=None):  # a real Pendulum, random actions without a policy
        ...     collector = Collector(make_env("Pendulum-v1", seed=0), policy, frames_per_batch=1, total_frames=frames,
        ...                           use_buffers=False, auto_register_policy_transforms=False)
        ...     return Trainer(collector=collector, total_frames=frames, frame_skip=1, optim_steps_per_batch=0,
        ...                    loss_module=None, progress_bar=False)
        >>> trainer, saved = tiny_trainer(6), []
        >>> SaveSnapshots(saved.append, every=4, total_steps=6).register(trainer)
        >>> trainer.train()
        >>> saved
        [4, 6]
    """

    def __init__(self, save: Callable[[int], None], *, every: int, total_steps: int, start_step: int = 0):
        super().__init__(start_step)
        self.save, self.every, self.total_steps = save, every, total_steps

    def __call__(self) -> None:
        step = self.step
        if step % self.every == 0 or step == self.total_steps:
            self.save(step)

    def register(self, trainer: Trainer, name: str = "save_snapshots") -> None:
        self._trainer = trainer
        trainer.register_op("post_steps", self)
        trainer.register_module(name, self)


class EvaluateTasks(_StepHook):
    """``post_steps``: ``evaluate(step)`` at each real step of ``steps`` (e.g. scoring task
    policies trained in a model of the buffer so far, as the evaluation pipeline does).

    Example:
        >>> from torchrl.collectors import Collector
        >>> from torchrl_bmbrl.envs import make_env
        >>> def tiny_trainer(frames, policy=None):  # a real Pendulum, random actions without a policy
        ...     collector = Collector(make_env("Pendulum-v1", seed=0), policy, frames_per_batch=1, total_frames=frames,
        ...                           use_buffers=False, auto_register_policy_transforms=False)
        ...     return Trainer(collector=collector, total_frames=frames, frame_skip=1, optim_steps_per_batch=0,
        ...                    loss_module=None, progress_bar=False)
        >>> trainer, evaluated = tiny_trainer(6), []
        >>> EvaluateTasks(evaluated.append, steps=[2, 5]).register(trainer)
        >>> trainer.train()
        >>> evaluated
        [2, 5]
    """

    def __init__(self, evaluate: Callable[[int], None], *, steps: Sequence[int], start_step: int = 0):
        super().__init__(start_step)
        self.evaluate, self.steps = evaluate, set(int(s) for s in steps)

    def __call__(self) -> None:
        if self.step in self.steps:
            self.evaluate(self.step)

    def register(self, trainer: Trainer, name: str = "evaluate_tasks") -> None:
        self._trainer = trainer
        trainer.register_op("post_steps", self)
        trainer.register_module(name, self)
