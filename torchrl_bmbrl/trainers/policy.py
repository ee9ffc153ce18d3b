"""Train a SAC agent inside a batched TorchRL environment (real or imagined).

This is the inner loop of the pipeline: after every model refit the exploration policy is
trained in the imagined MDP on a utility reward, and at evaluation a task policy is trained in
it on a task reward. The loop is the authors' schedule (reference.md §3):

1. optionally pre-fill the replay with given transitions (real transitions relabelled by the
   utility) and run ``reactive_updates`` SAC updates on them;
2. ``warmup_episodes`` episodes with uniformly random actions, collected without updates;
3. ``episodes`` episodes with the stochastic policy, ``updates_per_step`` SAC updates after
   every (batched) environment step.

Every step of a ``[B]``-batched env adds ``B`` transitions to the agent's replay buffer; only
the entries SAC reads are stored (:attr:`SACAgent.transition_keys`), so large per-sample model
predictions in the env's output do not fill memory.

Example:
    >>> from torchrl.envs import GymEnv
    >>> from torchrl_bmbrl.objectives.sac import SACConfig, make_sac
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

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey, unravel_key
from torchrl.envs import EnvBase
from tqdm.auto import tqdm

from torchrl_bmbrl.objectives.sac import SACAgent

__all__ = ["train_policy_in_env"]

# Module logger; the ``logger`` argument of train_policy_in_env is a TorchRL metrics logger.
_LOG = logging.getLogger(__name__)

_LOGGED = ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy")


def train_policy_in_env(
    env: EnvBase | None,
    agent: SACAgent,
    *,
    episodes: int,
    steps_per_episode: int,
    warmup_episodes: int = 3,
    updates_per_step: int | None = None,
    reward_key: NestedKey = "reward",
    prefill: TensorDictBase | None = None,
    reactive_updates: int = 0,
    reset_replay: bool = False,
    progress: bool = False,
    logger=None,
) -> dict:
    """Trains ``agent`` with SAC on ``("next", reward_key)`` of a (batched) TorchRL env.

    Args:
        env: any TorchRL env with a flat observation (``agent.observation_key``), a bounded
            action and ``("next", reward_key)`` in its specs; batch dims are flattened into the
            replay. It must live on the agent's device. Not stepped (nor checked) when
            ``warmup_episodes + episodes == 0`` (reactive-only training).
        agent: a :class:`~torchrl_bmbrl.objectives.sac.SACAgent`; its replay buffer keeps
            whatever it held before (build a fresh agent for a fresh start).
        episodes: policy episodes (each one starts from ``env.reset()``).
        steps_per_episode: env steps per episode (imagination horizon).
        warmup_episodes: episodes of uniform random actions before the first policy episode.
        updates_per_step: SAC updates per env step; ``None`` uses ``agent.config.utd_ratio``.
        reward_key: the entry under ``"next"`` to learn from (``"reward"``, ``"utility"``...).
        prefill: transitions added to the replay first (must hold ``agent.transition_keys``
            for this ``reward_key``), e.g. real transitions relabelled by a utility.
        reactive_updates: SAC updates on the replay right after ``prefill`` (authors: 100).
        reset_replay: empty the replay after the reactive updates, so that only the env's
            transitions train the policy from then on (the authors' exploration agent).
        progress: show a tqdm progress bar over episodes.
        logger: an optional TorchRL logger (``log_scalar(name, value, step)``); per-episode
            means are logged under ``"sac/<name>"`` with the episode index as step.

    Returns:
        A dict with ``episode_returns`` (per policy episode: the batch mean of the summed
        rewards), ``warmup_returns``, per-episode means of ``loss_actor``, ``loss_qvalue``,
        ``loss_alpha``, ``alpha``, ``entropy`` (lists), ``reactive_losses`` (the means over the
        reactive updates, or ``{}``), ``updates``, ``env_steps`` (transitions added by the
        env), ``replay_size``, and wall times ``time_env_s``, ``time_update_s``, ``time_s``
        (on CUDA, asynchronous kernels make the env/update split approximate).

    Raises:
        ValueError: for a bad count, a ``reward_key`` the env does not declare, an env on
            another device than the agent, or a ``prefill`` lacking required entries; all
            before the first step.
    """
    updates_per_step = agent.config.utd_ratio if updates_per_step is None else updates_per_step
    _check_counts(
        episodes=episodes,
        steps_per_episode=steps_per_episode,
        warmup_episodes=warmup_episodes,
        updates_per_step=updates_per_step,
        reactive_updates=reactive_updates,
    )
    if reactive_updates > 0 and (prefill is None or prefill.numel() == 0) and not len(
        agent.replay_buffer
    ):
        raise ValueError(
            f"train_policy_in_env: reactive_updates={reactive_updates} with no prefill and an "
            "empty replay: there is nothing to update on."
        )
    if warmup_episodes + episodes > 0:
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
    stats: dict = {
        "episode_returns": [],
        "warmup_returns": [],
        **{name: [] for name in _LOGGED},
        "reactive_losses": {},
        "updates": 0,
        "env_steps": 0,
        "time_env_s": 0.0,
        "time_update_s": 0.0,
    }

    def run_updates(n: int) -> list[dict[str, float]]:
        t0 = time.perf_counter()
        out = [agent.update(replay.sample()) for _ in range(n)]
        stats["time_update_s"] += time.perf_counter() - t0
        stats["updates"] += n
        return out

    if prefill is not None and prefill.numel() > 0:
        replay.extend(prefill.select(*keys).reshape(-1))
    if reactive_updates:
        stats["reactive_losses"] = _mean(run_updates(reactive_updates))
        _LOG.info("%d reactive updates on a replay of %d transitions: %s",
                  reactive_updates, len(replay), stats["reactive_losses"])
    if reset_replay:
        replay.empty()

    policy = agent.policy(deterministic=False)
    total = warmup_episodes + episodes
    bar = tqdm(total=total, desc=f"SAC on {reward_key!r}", disable=not progress, leave=False)
    for episode in range(total):
        warmup = episode < warmup_episodes
        tensordict = env.reset()
        episode_return = None
        episode_losses: list[dict[str, float]] = []
        for _ in range(steps_per_episode):
            t0 = time.perf_counter()
            with torch.no_grad():
                if warmup:
                    tensordict = env.rand_action(tensordict)
                else:
                    tensordict = policy(tensordict)
                transition, tensordict = env.step_and_maybe_reset(tensordict)
            replay.extend(transition.select(*keys).reshape(-1))
            reward = transition.get(("next", *_as_tuple(reward_key)))
            episode_return = reward if episode_return is None else episode_return + reward
            stats["env_steps"] += transition.numel()
            stats["time_env_s"] += time.perf_counter() - t0
            if not warmup:
                episode_losses.extend(run_updates(updates_per_step))
        mean_return = episode_return.float().mean().item()
        if warmup:
            stats["warmup_returns"].append(mean_return)
        else:
            stats["episode_returns"].append(mean_return)
            means = _mean(episode_losses)
            for name in _LOGGED:
                stats[name].append(means.get(name, float("nan")))
            if logger is not None:
                index = episode - warmup_episodes
                logger.log_scalar("sac/episode_return", mean_return, step=index)
                for name, value in means.items():
                    logger.log_scalar(f"sac/{name}", value, step=index)
            bar.set_postfix(ret=f"{mean_return:.3g}", q=f"{means.get('loss_qvalue', 0):.3g}")
        _LOG.debug("episode %d (%s): return %.4g", episode, "warm-up" if warmup else "policy",
                   mean_return)
        bar.update()
    bar.close()
    stats["replay_size"] = len(replay)
    stats["time_s"] = time.perf_counter() - start
    _LOG.info(
        "SAC on %r: %d episodes, %d env transitions, %d updates in %.1f s (env %.1f s, "
        "updates %.1f s); last return %s",
        reward_key, episodes, stats["env_steps"], stats["updates"], stats["time_s"],
        stats["time_env_s"], stats["time_update_s"],
        f"{stats['episode_returns'][-1]:.4g}" if stats["episode_returns"] else "n/a",
    )
    return stats



def _as_tuple(key: NestedKey) -> tuple:
    key = unravel_key(key)
    return key if isinstance(key, tuple) else (key,)


def _mean(losses: list[dict[str, float]]) -> dict[str, float]:
    if not losses:
        return {}
    return {name: sum(d[name] for d in losses) / len(losses) for name in losses[0]}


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
