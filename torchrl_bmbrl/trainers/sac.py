"""Train a SAC agent inside a batched TorchRL environment (real or imagined), on TorchRL's
:class:`~torchrl.trainers.Trainer` and :class:`~torchrl.collectors.Collector`.

This is the inner loop of the pipeline: after every model refit the exploration policy is
trained in the imagined MDP on a utility reward, and at evaluation a task policy is trained in
it on a task reward. The loop is the authors' schedule:

1. optionally pre-fill the replay with given transitions (real transitions relabelled by the
   utility) and run ``reactive_updates`` SAC updates on them;
2. ``warmup_episodes`` episodes with uniformly random actions, collected without updates (the
   collector's ``init_random_frames``);
3. ``episodes`` episodes with the stochastic policy. ``update_schedule="episode"`` (the
   authors' ``SAC.episode``): each episode runs with the policy frozen, then
   ``updates_per_step × steps_per_episode`` SAC updates follow it; ``"step"``:
   ``updates_per_step`` updates after every (batched) environment step.

:func:`make_sac_trainer` assembles the TorchRL trainer: a collector of one batched env step
(``"step"``) or one whole episode of every actor (``"episode"``) per batch,
:class:`~torchrl.trainers.SelectKeys` (only the entries SAC reads are stored, so large
per-sample model predictions in the env's output do not fill memory), :class:`DropNonFinite`
(imagined transitions with a NaN or an Inf never reach the replay, as the authors'
``Replay.add``),
:class:`~torchrl.trainers.ReplayBufferTrainer`, the agent's
:class:`~torchrl_bmbrl.trainers.sac.SACOptimizationStepper` and a
:class:`~torchrl.trainers.TargetNetUpdaterHook` after every update.
:func:`train_policy_in_env` adds the reactive updates and an :class:`EpisodeStats` hook, runs
it and returns the statistics.

Example:
    >>> from torchrl.envs import GymEnv
    >>> from torchrl_bmbrl.agents.sac import SACConfig, make_sac
    >>> env = GymEnv("Pendulum-v1")
    >>> agent = make_sac(3, env.action_spec, config=SACConfig(hidden_sizes=(16,), batch_size=8))
    >>> stats = train_policy_in_env(env, agent, episodes=1, steps_per_episode=5,
    ...                             warmup_episodes=1)
    >>> stats["updates"], stats["env_steps"]
    (5, 10)
"""

from __future__ import annotations

import logging
import time
from typing import Callable

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey, unravel_key
from torchrl.collectors import Collector
from torchrl.envs import EnvBase
from torchrl.trainers import OptimizationStepper, ReplayBufferTrainer, SelectKeys, TargetNetUpdaterHook, Trainer, TrainerHookBase

from torchrl_bmbrl.agents.sac import SACAgent
from torchrl_bmbrl.collectors import ImaginedEpisodeCollector, episode_collector_unsupported
from torchrl_bmbrl.storage.loggers import follow_trainer


class SACOptimizationStepper(OptimizationStepper):
    """A TorchRL optimisation stepper running :meth:`SACAgent.optimize`: one backward pass
    and a step of the agent's optimiser (register a target-update hook beside it).

    Its state is the agent's (:meth:`SACAgent.state_dict`: networks, targets, α, the Adam
    moments, the update count), so a trainer's checkpoint carries the optimiser state.

    Example:
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from torchrl_bmbrl.agents.sac import SACConfig, make_sac
        >>> spec, config = Bounded(-1.0, 1.0, shape=(1,)), SACConfig(hidden_sizes=(8,), batch_size=4)
        >>> stepper = SACOptimizationStepper(make_sac(3, spec, config=config))
        >>> no = torch.zeros(4, 1, dtype=torch.bool)
        >>> batch = TensorDict({"observation": torch.randn(4, 3), "action": torch.rand(4, 1) * 2 - 1,
        ...                     ("next", "observation"): torch.randn(4, 3), ("next", "reward"): torch.randn(4, 1),
        ...                     ("next", "done"): no, ("next", "terminated"): no}, [4])
        >>> sorted(stepper.step(None, batch).keys())
        ['alpha', 'entropy', 'loss_actor', 'loss_alpha', 'loss_qvalue', 'loss_value']
        >>> resumed = SACOptimizationStepper(make_sac(3, spec, config=config))
        >>> resumed.load_state_dict(stepper.state_dict())
        >>> resumed.agent.num_updates
        1
    """

    def __init__(self, agent: SACAgent):
        self.agent = agent

    def step(self, trainer, sub_batch: TensorDictBase) -> TensorDictBase:
        return self.agent.optimize(sub_batch)

    def state_dict(self) -> dict:
        """The agent's state (:meth:`SACAgent.state_dict`), optimiser moments included."""
        return self.agent.state_dict()

    def load_state_dict(self, state_dict: dict) -> None:
        """Restores what :meth:`state_dict` returned into the agent."""
        self.agent.load_state_dict(state_dict)

# Module logger; the ``logger`` argument of train_policy_in_env is a TorchRL metrics logger.
_LOG = logging.getLogger(__name__)

_LOGGED = ("loss_actor", "loss_qvalue", "loss_value", "loss_alpha", "alpha", "entropy")
#: When the SAC updates run: after each frozen-policy episode (the authors') or each step.
UPDATE_SCHEDULES = ("episode", "step")
#: Which collector a trainer uses (see :func:`make_sac_trainer`).
COLLECTORS = ("auto", "imagined", "torchrl")
_LOGGED_CHOICES: set[str] = set()


def _log_choice(choice: str) -> None:
    # A run builds a trainer per re-plan: each distinct choice is logged once at INFO.
    _LOG.log(logging.DEBUG if choice in _LOGGED_CHOICES else logging.INFO, "make_sac_trainer: %s.", choice)
    _LOGGED_CHOICES.add(choice)


class WarmupBoundaryTrainer(Trainer):
    """TorchRL's :class:`~torchrl.trainers.Trainer` with the authors' warm-up boundary.

    TorchRL starts optimising on the batch that completes ``init_random_frames``; the authors
    update only after policy steps, so the last random batch is not followed by updates.
    """

    def optim_steps(self, batch, **kwargs) -> None:
        if batch is not None and self.collected_frames <= self.collector.init_random_frames:
            return
        super().optim_steps(batch, **kwargs)


class EpisodeStats(TrainerHookBase):
    """Per-episode statistics of a :class:`WarmupBoundaryTrainer`: returns, mean losses, counts, times.

    Each collected batch is one step of every actor (``batches_per_episode = steps_per_episode``)
    or one whole episode of every actor, time as its last batch dim (``batches_per_episode=1``);
    the first ``warmup_episodes`` episodes are random.

    Args:
        batches_per_episode: batches per episode.
        warmup_episodes: leading episodes of random actions.
        reward_key: the entry under ``"next"`` whose sum is the episode return.

    Keyword Args:
        logger: an optional TorchRL logger; per policy episode, ``"sac/episode_return"`` and
            ``"sac/<loss>"`` are logged with the episode index as step.
    """

    def __init__(self, batches_per_episode: int, warmup_episodes: int, reward_key: NestedKey, *, logger=None):
        self.batches_per_episode = batches_per_episode
        self.warmup_episodes = warmup_episodes
        self.reward_key = ("next", *_as_tuple(reward_key))
        self.logger = logger
        self.stats: dict = {
            "episode_returns": [],
            "warmup_returns": [],
            **{name: [] for name in _LOGGED},
            "reactive_losses": {},
            "updates": 0,
            "env_steps": 0,
            "dropped_nonfinite": 0,
            "time_update_s": 0.0,
        }
        self._batches = 0
        self._return = None
        self._losses: list[TensorDictBase] = []

    def on_batch(self, batch: TensorDictBase) -> None:
        """``pre_steps_log``: adds the batch's rewards to the running episode return."""
        reward = batch.get(self.reward_key).reshape(*batch.shape, -1).sum(-1)
        if self.batches_per_episode == 1:
            reward = reward.sum(-1)  # a whole episode: time is the last batch dim
        reward = reward.reshape(-1)
        self._return = reward if self._return is None else self._return + reward
        self.stats["env_steps"] += batch.numel()
        self._batches += 1

    def on_losses(self, optim_steps: int, average_losses: TensorDictBase | None) -> None:
        """``post_optim_complete_log``: keeps the batch's mean losses for the episode's mean."""
        if average_losses is not None:
            self._losses.append(average_losses)

    def on_step_end(self) -> None:
        """``post_steps``: closes the episode after its last batch."""
        if self._batches % self.batches_per_episode:
            return
        episode = self._batches // self.batches_per_episode - 1
        mean_return = self._return.float().mean().item()
        self._return = None
        if episode < self.warmup_episodes:
            self.stats["warmup_returns"].append(mean_return)
            _LOG.debug("episode %d (warm-up): return %.4g", episode, mean_return)
            return
        self.stats["episode_returns"].append(mean_return)
        means = mean_losses(self._losses)
        self._losses = []
        for name in _LOGGED:
            self.stats[name].append(means.get(name, float("nan")))
        if self.logger is not None:
            index = episode - self.warmup_episodes
            self.logger.log_scalar("sac/episode_return", mean_return, step=index)
            for name, value in means.items():
                self.logger.log_scalar(f"sac/{name}", value, step=index)
        _LOG.debug("episode %d (policy): return %.4g", episode, mean_return)

    def register(self, trainer: Trainer, name: str = "episode_stats") -> None:
        trainer.register_op("pre_steps_log", self.on_batch)
        trainer.register_op("post_optim_complete_log", self.on_losses)
        trainer.register_op("post_steps", self.on_step_end)
        trainer.register_module(name, self)

    def state_dict(self) -> dict:
        return {"stats": self.stats, "batches": self._batches}

    def load_state_dict(self, state_dict: dict) -> None:
        self.stats, self._batches = state_dict["stats"], state_dict["batches"]


class DropNonFinite(TrainerHookBase):
    """``batch_process``: extends the replay with the batch's transitions, dropping (and
    counting) those that hold a NaN or an Inf, as the authors' ``Replay.add`` does.

    A model driven far from its data can predict non-finite states; one of them in the replay
    would turn every later update's loss into NaN. The batch the trainer's later hooks see is
    left as collected (statistics still count every transition the env produced).

    Args:
        extend: ``extend(transitions)``, e.g. a :class:`~torchrl.trainers.ReplayBufferTrainer`'s.
        stats: a dict whose ``"dropped_nonfinite"`` entry counts the dropped transitions.
    """

    def __init__(self, extend: Callable, stats: dict):
        self.extend, self.stats = extend, stats

    def __call__(self, batch: TensorDictBase) -> None:
        flat = batch.reshape(-1)
        finite = torch.ones(flat.shape, dtype=torch.bool, device=flat.device)
        for value in flat.values(True, True):
            if value.is_floating_point():
                finite &= torch.isfinite(value).reshape(flat.shape[0], -1).all(-1)
        dropped = int((~finite).sum())  # one host sync per batch (an episode, or a step)
        if dropped:
            self.stats["dropped_nonfinite"] = self.stats.get("dropped_nonfinite", 0) + dropped
            flat = flat[finite]
        if flat.numel():
            self.extend(flat)

    def register(self, trainer: Trainer, name: str = "drop_nonfinite") -> None:
        trainer.register_op("batch_process", self)
        trainer.register_module(name, self)

    def state_dict(self) -> dict:
        return {"dropped_nonfinite": self.stats.get("dropped_nonfinite", 0)}

    def load_state_dict(self, state_dict: dict) -> None:
        self.stats["dropped_nonfinite"] = state_dict["dropped_nonfinite"]


def make_sac_trainer(
    env: EnvBase,
    agent: SACAgent,
    *,
    total_steps: int,
    random_steps: int = 0,
    updates_per_step: int = 1,
    reward_key: NestedKey = "reward",
    steps_per_episode: int | None = None,
    update_schedule: str = "episode",
    stats: dict | None = None,
    progress: bool = False,
    collector: str = "auto",
) -> WarmupBoundaryTrainer:
    """A TorchRL trainer for SAC on ``("next", reward_key)`` of a (batched) env.

    ``update_schedule="step"``: every collected batch is one step of the env's ``B`` actors,
    stored in the agent's replay (only
    :attr:`~torchrl_bmbrl.agents.sac.SACAgent.transition_keys`, finite ones) and followed by
    ``updates_per_step`` updates. ``"episode"`` (the authors'): every batch is a whole episode
    of ``steps_per_episode`` steps of the ``B`` actors, collected with the policy frozen, then
    ``updates_per_step × steps_per_episode`` updates. No updates follow the first
    ``random_steps`` steps, which take uniformly random actions.

    Args:
        env: a TorchRL env with the agent's observation (or what the agent's observation
            transform reads), a bounded action and ``("next", reward_key)``. It may live on
            another device than the agent (a real env on CPU, the agent on CUDA).
        agent: the :class:`~torchrl_bmbrl.agents.sac.SACAgent`; its replay is extended.
        total_steps: env steps (batches) to collect.
        random_steps: leading steps with random actions and no updates.
        updates_per_step: SAC updates per step.
        reward_key: the entry under ``"next"`` the critic regresses on.
        steps_per_episode: episodes are truncated after this many steps by a
            :class:`~torchrl.envs.StepCounter` that the collector adds; ``None`` (or an env
            with its own step counter) keeps the env's episodes. Required by ``"episode"``.
        update_schedule: ``"episode"`` or ``"step"`` (see above).
        stats: a dict in which :class:`DropNonFinite` counts ``"dropped_nonfinite"``.
        progress: show the collected frames (a bar on a terminal, else log lines;
            :func:`~torchrl_bmbrl.storage.loggers.follow_trainer`).
        collector: ``"imagined"``: an
            :class:`~torchrl_bmbrl.collectors.ImaginedEpisodeCollector` (the ``"episode"``
            schedule on an imagined env of
            :func:`~torchrl_bmbrl.trainers.in_model.make_imagined_env`: the same batches
            without TorchRL's per-step machinery); ``"torchrl"``: TorchRL's
            :class:`~torchrl.collectors.Collector`; ``"auto"`` (default): the first where it
            applies.

    Returns:
        A :class:`WarmupBoundaryTrainer` with its replay, optimisation and target-update hooks registered;
        register more (e.g. :class:`EpisodeStats`) before ``train()``.

    Example:
        >>> from torchrl_bmbrl.agents.sac import SACConfig, make_sac
        >>> from torchrl_bmbrl.envs import make_env
        >>> env = make_env("Pendulum-v1", seed=0)
        >>> agent = make_sac(3, env.action_spec, config=SACConfig(hidden_sizes=(8,), batch_size=4))
        >>> trainer = make_sac_trainer(env, agent, total_steps=8, random_steps=4, update_schedule="step")
        >>> trainer.train()
        >>> len(agent.replay_buffer), agent.num_updates  # no updates after the 4 random steps
        (8, 4)
    """
    if update_schedule not in UPDATE_SCHEDULES:
        raise ValueError(f"make_sac_trainer: update_schedule={update_schedule!r}, expected one of {UPDATE_SCHEDULES}.")
    if update_schedule == "episode" and steps_per_episode is None:
        raise ValueError("make_sac_trainer: update_schedule='episode' needs steps_per_episode (the batch is an episode).")
    if collector not in COLLECTORS:
        raise ValueError(f"make_sac_trainer: collector={collector!r}, expected one of {COLLECTORS}.")
    why_not = "the schedule is per step" if update_schedule != "episode" else episode_collector_unsupported(env, steps_per_episode)
    if collector == "imagined" and why_not is not None:
        raise ValueError(f"make_sac_trainer: collector='imagined', but {why_not}.")
    agent.set_reward_key(reward_key)
    actors = env.batch_size.numel()
    steps_per_batch = steps_per_episode if update_schedule == "episode" else 1
    has_step_counter = any("step_count" in _as_tuple(key) for key in env.output_spec.keys(True, True))
    if collector != "torchrl" and why_not is None:
        _log_choice(f"ImaginedEpisodeCollector (collector={collector!r}: whole episodes of a frozen policy)")
        collector = ImaginedEpisodeCollector(
            env, agent.policy(deterministic=False), total_frames=total_steps * actors,
            init_random_frames=random_steps * actors, storing_device=agent.device,
        )
    else:
        _log_choice(f"TorchRL's Collector (collector={collector!r}"
                    + (")" if collector == "torchrl" else f"; the episode collector does not apply: {why_not})"))
        collector = Collector(
            env,
            agent.policy(deterministic=False),
            frames_per_batch=actors * steps_per_batch,
            total_frames=total_steps * actors,
            init_random_frames=random_steps * actors,
            max_frames_per_traj=0 if has_step_counter or steps_per_episode is None else steps_per_episode,
            policy_device=agent.device,
            env_device=env.device,
            storing_device=agent.device,
            track_traj_ids=False,
            trust_policy=True,
            # The actor is a feed-forward MLP: no recurrent-state transform to add to the env.
            auto_register_policy_transforms=False,
            # No policy call at construction: it would draw, and shift the run's random stream.
            use_buffers=False,
        )
    trainer = WarmupBoundaryTrainer(
        collector=collector,
        total_frames=collector.total_frames,
        frame_skip=1,
        optim_steps_per_batch=updates_per_step * steps_per_batch,
        loss_module=agent.loss,
        optimization_stepper=SACOptimizationStepper(agent),
        progress_bar=False,  # follow_trainer's instead: TorchRL's redraws every batch, even into a file
        auto_log_optim_steps=False,
    )
    SelectKeys(agent.transition_keys).register(trainer)
    replay = ReplayBufferTrainer(agent.replay_buffer, flatten_tensordicts=True, device=agent.device)
    # Its extend (of the finite transitions) and sample only: the replay has no priorities.
    DropNonFinite(replay.extend, {} if stats is None else stats).register(trainer)
    trainer.register_op("process_optim_batch", timed_sample(agent, replay.sample))
    trainer.register_module("replay_buffer", replay)
    # After every update, as SACAgent.update does (TorchRL's own registration is per batch).
    trainer.register_op("post_optim", TargetNetUpdaterHook(agent.target_updater))
    follow_trainer(trainer, desc="SAC", enabled=progress)
    return trainer


def train_policy_in_env(
    env: EnvBase | None,
    agent: SACAgent,
    *,
    episodes: int,
    steps_per_episode: int,
    warmup_episodes: int = 3,
    updates_per_step: int = 1,
    update_schedule: str = "episode",
    reward_key: NestedKey = "reward",
    prefill: TensorDictBase | None = None,
    reactive_updates: int = 0,
    reset_replay: bool = False,
    progress: bool = False,
    logger=None,
    collector: str = "auto",
) -> dict:
    """Trains ``agent`` with SAC on ``("next", reward_key)`` of a (batched) TorchRL env.

    Args:
        env: any TorchRL env with a flat observation (``agent.observation_key``), a bounded
            action and ``("next", reward_key)`` in its specs; batch dims are flattened into the
            replay. It must live on the agent's device. Not stepped (nor checked) when
            ``warmup_episodes + episodes == 0`` (reactive-only training).
        agent: a :class:`~torchrl_bmbrl.agents.sac.SACAgent`; its replay buffer keeps
            whatever it held before (build a fresh agent for a fresh start).
        episodes: policy episodes.
        steps_per_episode: env steps per episode (imagination horizon).
        warmup_episodes: episodes of uniform random actions before the first policy episode.
        updates_per_step: SAC updates per env step.
        update_schedule: ``"episode"`` (default, the authors'): each policy episode runs with
            the policy frozen and ``updates_per_step × steps_per_episode`` updates follow it;
            ``"step"``: ``updates_per_step`` updates after every env step.
        reward_key: the entry under ``"next"`` to learn from (``"reward"``, ``"utility"``...).
        prefill: transitions added to the replay first (must hold ``agent.transition_keys``
            for this ``reward_key``), e.g. real transitions relabelled by a utility.
        reactive_updates: SAC updates on the replay right after ``prefill`` (authors: 100).
        reset_replay: empty the replay after the reactive updates, so that only the env's
            transitions train the policy from then on (the authors' exploration agent).
        progress: show the collected frames (:func:`make_sac_trainer`).
        logger: an optional TorchRL logger (``log_scalar(name, value, step)``); per-episode
            means are logged under ``"sac/<name>"`` with the episode index as step.
        collector: which collector runs the episodes, as in :func:`make_sac_trainer`.

    Returns:
        A dict with ``episode_returns`` (per policy episode: the batch mean of the summed
        rewards), ``warmup_returns``, per-episode means of ``loss_actor``, ``loss_qvalue``,
        ``loss_alpha``, ``alpha``, ``entropy`` (lists), ``reactive_losses`` (the means over the
        reactive updates, or ``{}``), ``updates``, ``env_steps`` (transitions the env
        produced), ``dropped_nonfinite`` (those of them with a NaN or Inf, never stored),
        ``replay_size``, and wall times ``time_update_s`` (the SAC updates: drawing
        their batches and the gradient steps), ``time_env_s`` (the trainer's loop without its
        updates: collection, storage, hooks) and ``time_s`` (all of it, with the trainer's
        construction; on CUDA, asynchronous kernels make the split approximate).

    Raises:
        ValueError: for a bad count, a ``reward_key`` the env does not declare, an env on
            another device than the agent, or a ``prefill`` lacking required entries; all
            before the first step.

    Example:
        >>> from torchrl_bmbrl.agents.sac import SACConfig, make_sac
        >>> from torchrl_bmbrl.envs import make_env
        >>> env = make_env("Pendulum-v1", seed=0)
        >>> agent = make_sac(3, env.action_spec, config=SACConfig(hidden_sizes=(8,), batch_size=4))
        >>> stats = train_policy_in_env(env, agent, episodes=1, steps_per_episode=5, warmup_episodes=1)
        >>> stats["env_steps"], stats["updates"], len(stats["episode_returns"])  # updates follow the policy episode
        (10, 5, 1)
    """
    _check_counts(
        episodes=episodes,
        steps_per_episode=steps_per_episode,
        warmup_episodes=warmup_episodes,
        updates_per_step=updates_per_step,
        reactive_updates=reactive_updates,
    )
    if update_schedule not in UPDATE_SCHEDULES:
        raise ValueError(f"train_policy_in_env: update_schedule={update_schedule!r}, expected one of {UPDATE_SCHEDULES}.")
    if reactive_updates > 0 and (prefill is None or prefill.numel() == 0) and not len(
        agent.replay_buffer
    ):
        raise ValueError(
            f"train_policy_in_env: reactive_updates={reactive_updates} with no prefill and an "
            "empty replay: there is nothing to update on."
        )
    collect = warmup_episodes + episodes > 0
    if collect:
        # Reactive-only training (no episodes) never steps the env: its specs don't matter.
        _check_env(env, agent, reward_key)
    agent.set_reward_key(reward_key)
    keys = agent.transition_keys
    if prefill is not None:
        missing = [key for key in keys if key not in prefill.keys(True, True)]
        if missing:
            raise ValueError(
                f"train_policy_in_env: prefill lacks {missing}; SAC on reward_key="
                f"{reward_key!r} needs {keys}."
            )
    replay = agent.replay_buffer
    start = time.perf_counter()
    updates_before, update_time_before = agent.num_updates, agent.update_time_s
    reactive_losses: dict[str, float] = {}
    if prefill is not None and prefill.numel() > 0:
        replay.extend(prefill.select(*keys).reshape(-1))
    if reactive_updates:
        # Optimisation steps with no collection: the same gradient step and target update.
        losses = []
        for _ in range(reactive_updates):
            losses.append(agent.optimize(timed_sample(agent, replay.sample)(None)))
            agent.target_updater.step()
        reactive_losses = mean_losses(losses)
        _LOG.info("%d reactive updates on a replay of %d transitions: %s",
                  reactive_updates, len(replay), reactive_losses)
    if reset_replay:
        replay.empty()
    if collect:
        episode_stats = EpisodeStats(
            1 if update_schedule == "episode" else steps_per_episode, warmup_episodes, reward_key, logger=logger
        )
        trainer = make_sac_trainer(
            env, agent, total_steps=(warmup_episodes + episodes) * steps_per_episode,
            random_steps=warmup_episodes * steps_per_episode, updates_per_step=updates_per_step,
            reward_key=reward_key, steps_per_episode=steps_per_episode, update_schedule=update_schedule,
            stats=episode_stats.stats, progress=progress, collector=collector,
        )
        episode_stats.register(trainer)
        train_start, updates_time = time.perf_counter(), agent.update_time_s
        trainer.train()
        # The imagination loop: collection, storage and hooks, without the updates inside it.
        time_env = time.perf_counter() - train_start - (agent.update_time_s - updates_time)
        stats = episode_stats.stats
    else:
        stats = EpisodeStats(steps_per_episode, warmup_episodes, reward_key).stats
    if stats["dropped_nonfinite"]:
        _LOG.warning(
            "SAC on %r: dropped %d of %d env transitions holding a NaN or an Inf (never trained on).",
            reward_key, stats["dropped_nonfinite"], stats["env_steps"],
        )
    stats["reactive_losses"] = reactive_losses
    stats["updates"] = agent.num_updates - updates_before
    stats["time_update_s"] = agent.update_time_s - update_time_before
    stats["replay_size"] = len(replay)
    stats["time_s"] = time.perf_counter() - start
    stats["time_env_s"] = time_env if collect else 0.0
    _LOG.info(
        "SAC on %r: %d episodes, %d env transitions, %d updates in %.1f s (updates %.1f s); last return %s",
        reward_key, episodes, stats["env_steps"], stats["updates"], stats["time_s"], stats["time_update_s"],
        f"{stats['episode_returns'][-1]:.4g}" if stats["episode_returns"] else "n/a",
    )
    return stats


def timed_sample(agent: SACAgent, sample):
    """``sample(batch)``, its wall time added to ``agent.update_time_s``: an update's cost is
    drawing its batch and its gradient step."""

    def timed(batch):
        start = time.perf_counter()
        out = sample(batch)
        agent.update_time_s += time.perf_counter() - start
        return out

    return timed


def mean_losses(losses: list) -> dict[str, float]:
    """The mean of each scalar entry over a list of loss TensorDicts (one host copy)."""
    if not losses:
        return {}
    names = [name for name, value in losses[0].items() if value.numel() == 1]
    table = torch.stack([torch.stack([td.get(name).reshape(()).float() for name in names]) for td in losses])
    return dict(zip(names, table.mean(0).tolist()))


def _as_tuple(key: NestedKey) -> tuple:
    key = unravel_key(key)
    return key if isinstance(key, tuple) else (key,)


def _check_counts(**counts: int) -> None:
    minimum = {"steps_per_episode": 1, "updates_per_step": 1}
    for name, value in counts.items():
        low = minimum.get(name, 0)
        if not (isinstance(value, int) and not isinstance(value, bool) and value >= low):
            raise ValueError(f"train_policy_in_env: {name}={value!r}, expected an int >= {low}.")


def _same_device(a: torch.device, b: torch.device) -> bool:
    # "cuda" and "cuda:0" name the same device when the current device is 0.
    return a.type == b.type and (a.index is None or b.index is None or a.index == b.index)


def _check_env(env: EnvBase, agent: SACAgent, reward_key: NestedKey) -> None:
    if env.device is not None and not _same_device(torch.device(env.device), agent.device):
        raise ValueError(
            f"train_policy_in_env: env is on {env.device} but the agent on {agent.device}; "
            "build both on the same device."
        )
    declared = set(env.full_reward_spec.keys(True, True)) | set(
        env.full_observation_spec.keys(True, True)
    )
    if unravel_key(reward_key) not in declared:
        raise ValueError(
            f"train_policy_in_env: reward_key={reward_key!r} is not in the env's reward or "
            f"observation specs; declared entries: {sorted(map(str, declared))}."
        )
    observation_key = unravel_key(agent.observation_key)
    if observation_key not in env.full_observation_spec.keys(True, True):
        raise ValueError(
            f"train_policy_in_env: the agent reads {agent.observation_key!r}, which the env "
            "does not declare in its observation spec."
        )
