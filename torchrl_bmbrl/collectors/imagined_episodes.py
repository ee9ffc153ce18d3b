"""Whole imagined episodes of a frozen policy, one batch each, without TorchRL's per-step machinery."""

from __future__ import annotations

from typing import Iterator

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import Compose, EnvBase, ObservationNorm, StepCounter, TransformedEnv

from torchrl_bmbrl.envs.bayesian_model_env import BayesianModelEnv
from torchrl_bmbrl.utilities.transforms import UncertaintyPenalty, UtilityReward

__all__ = ["EPISODE_TRANSFORMS", "ImaginedEpisodeCollector", "episode_collector_unsupported"]

#: Transforms that read one step's output alone: each runs once on a whole episode, through its
#: public call. Another transform needs TorchRL's per-step collector (the trainer logs why).
EPISODE_TRANSFORMS = (UtilityReward, UncertaintyPenalty, ObservationNorm)


def episode_collector_unsupported(env: EnvBase, steps_per_episode: int | None) -> str | None:
    """Why :class:`ImaginedEpisodeCollector` cannot collect ``env``'s episodes, or ``None`` if it can.

    It can for the env :func:`~torchrl_bmbrl.trainers.in_model.make_imagined_env` builds: a
    :class:`~torchrl_bmbrl.envs.BayesianModelEnv` under a ``StepCounter(steps_per_episode)``
    followed by any of :data:`EPISODE_TRANSFORMS`: :class:`~torchrl_bmbrl.utilities.UtilityReward`,
    :class:`~torchrl_bmbrl.utilities.UncertaintyPenalty` and :class:`~torchrl.envs.ObservationNorm`.

    Example:
        >>> from torchrl.envs import StepCounter, TransformedEnv
        >>> from torchrl_bmbrl.models import DeepEnsemble
        >>> model_env = BayesianModelEnv(DeepEnsemble(3, 1, num_members=2, hidden_sizes=(8,)),
        ...                              torch.randn(20, 3), batch_size=4)
        >>> print(episode_collector_unsupported(TransformedEnv(model_env, StepCounter(5)), 5))
        None
        >>> episode_collector_unsupported(model_env, 5)
        'BayesianModelEnv is not a TransformedEnv over a BayesianModelEnv'
    """
    if not isinstance(env, TransformedEnv) or not isinstance(env.base_env, BayesianModelEnv):
        return f"{type(env).__name__} is not a TransformedEnv over a BayesianModelEnv"
    transforms = _transforms(env)
    if not transforms or not isinstance(transforms[0], StepCounter):
        return "its first transform is not a StepCounter"
    if transforms[0].max_steps is None or transforms[0].max_steps != steps_per_episode:
        return f"its StepCounter's max_steps={transforms[0].max_steps} is not steps_per_episode={steps_per_episode}"
    others = [type(t).__name__ for t in transforms[1:] if not isinstance(t, EPISODE_TRANSFORMS)]
    if others:
        return f"it has transforms {others} that an episode-wide pass cannot replace"
    return None


def _transforms(env: TransformedEnv) -> list:
    return list(env.transform) if isinstance(env.transform, Compose) else [env.transform]


class ImaginedEpisodeCollector:
    """Collects whole episodes of an imagined env's ``B`` actors with a frozen policy: one
    ``[B, T]`` batch per episode, as TorchRL's :class:`~torchrl.collectors.Collector` with
    ``frames_per_batch = B × T`` yields it (the same entries, the same values from the same
    seeds), at the cost of the model's step alone.

    Each step runs the policy and :class:`~torchrl_bmbrl.envs.BayesianModelEnv`'s own step,
    nothing else. The transforms that read one step's output alone (the utility reward, the
    uncertainty penalty, the observation norm) then run once on the whole episode, and the horizon's counter and
    truncation flags are written for it. Per step, that skips ``EnvBase.step``'s checks, three
    transforms, ``step_mdp`` and the collector's bookkeeping, which cost as much as the model
    at the quickstart's size (docs/benchmarks.md). The policy never sees rewards, so computing
    them after the episode changes nothing it does.

    Args:
        env: an env as :func:`episode_collector_unsupported` accepts (that of
            :func:`~torchrl_bmbrl.trainers.in_model.make_imagined_env`).
        policy: a tensordict module reading the env's observation and writing ``"action"``
            (e.g. :meth:`~torchrl_bmbrl.agents.sac.SACAgent.policy`).

    Keyword Args:
        total_frames: transitions to collect (whole episodes: a multiple of ``B × T``).
        init_random_frames: leading transitions with uniformly random actions (whole episodes).
        storing_device: where the batches go (default: the env's device).

    Example:
        >>> from torchrl.envs import StepCounter, TransformedEnv
        >>> from torchrl_bmbrl.envs import BayesianModelEnv
        >>> from torchrl_bmbrl.models import DeepEnsemble
        >>> env = TransformedEnv(BayesianModelEnv(DeepEnsemble(3, 1, num_members=4, hidden_sizes=(8,)),
        ...                                       torch.randn(20, 3), batch_size=8), StepCounter(5))
        >>> collector = ImaginedEpisodeCollector(env, None, total_frames=80, init_random_frames=80)
        >>> [batch["next", "truncated"][0, :, 0].tolist() for batch in collector][0]
        [False, False, False, False, True]
    """

    def __init__(
        self,
        env: TransformedEnv,
        policy: TensorDictModuleBase | None,
        *,
        total_frames: int,
        init_random_frames: int = 0,
        storing_device: torch.device | str | None = None,
    ):
        transforms = _transforms(env) if isinstance(env, TransformedEnv) else []
        horizon = transforms[0].max_steps if transforms and isinstance(transforms[0], StepCounter) else None
        why = episode_collector_unsupported(env, horizon)
        if why is not None:
            raise ValueError(f"ImaginedEpisodeCollector: {why}.")
        self.env, self.policy = env, policy
        self.horizon = horizon
        self.frames_per_batch = env.batch_size.numel() * self.horizon
        for name, frames in (("total_frames", total_frames), ("init_random_frames", init_random_frames)):
            if not isinstance(frames, int) or frames < 0 or frames % self.frames_per_batch:
                raise ValueError(
                    f"ImaginedEpisodeCollector: {name}={frames!r}, expected a multiple of the "
                    f"{self.frames_per_batch} transitions of one episode (whole episodes)."
                )
        if policy is None and init_random_frames < total_frames:
            raise ValueError("ImaginedEpisodeCollector: policy=None, but not every episode is random.")
        self.total_frames, self.init_random_frames = total_frames, init_random_frames
        self.storing_device = torch.device(storing_device) if storing_device is not None else env.device
        self._transforms = transforms[1:]
        self._frames = 0

    def __iter__(self) -> Iterator[TensorDictBase]:
        while self._frames < self.total_frames:
            batch = self._episode(random=self._frames < self.init_random_frames)
            self._frames += self.frames_per_batch
            yield batch

    @torch.no_grad()
    def _episode(self, *, random: bool) -> TensorDictBase:
        env, base = self.env, self.env.base_env
        batch_size = base.batch_size
        # The reset of TorchRL, once per episode: the start states from the env's generator.
        observation = env.reset().get("observation")
        roots, nexts = [], []
        for _ in range(self.horizon):
            root = TensorDict({"observation": observation}, batch_size, device=base.device)
            root = env.rand_action(root) if random else self.policy(root)
            step = base._step(root)
            roots.append(root)
            nexts.append(step)
            observation = step.get("observation")
        batch, nxt = torch.stack(roots, -1), torch.stack(nexts, -1)
        # What the StepCounter writes: the count, and the truncation at the horizon.
        count = torch.arange(1, self.horizon + 1, device=base.device).view(1, -1, 1).expand(*batch_size, -1, 1)
        truncated = count >= self.horizon
        no = torch.zeros_like(truncated)
        batch.update({"step_count": count - 1, "done": no, "terminated": no, "truncated": no})
        nxt.update({"step_count": count, "truncated": truncated, "done": nxt.get("done") | truncated})
        for transform in self._transforms:
            transform(nxt)
            if isinstance(transform, ObservationNorm):
                transform(batch)
        batch.set("next", nxt)
        return batch.to(self.storing_device)

    # --- what TorchRL's Trainer asks of a collector ------------------------------------
    def update_policy_weights_(self, *args, **kwargs) -> None:
        """The policy is the trainer's own module: nothing to copy."""

    def set_seed(self, seed: int, static_seed: bool = False) -> int:
        """Seeds the env (its start states and the model's draws); returns the env's next seed."""
        return self.env.set_seed(seed, static_seed=static_seed)

    def state_dict(self) -> dict:
        """The frames collected so far, for a resumed trainer."""
        return {"frames": self._frames}

    def load_state_dict(self, state_dict: dict) -> None:
        """Restores what :meth:`state_dict` returned."""
        self._frames = state_dict["frames"]

    def shutdown(self) -> None:
        """Nothing runs in the background."""
