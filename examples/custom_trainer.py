"""
A custom active-exploration trainer from the hooks
==================================================

A trainer composed by hand from the library's TorchRL hooks, without the recipe machinery: a
real-env collector acting with a :class:`~torchrl_bmbrl.trainers.hooks.ExplorationPolicy`, and
the library's hooks to append transitions
(:class:`~torchrl_bmbrl.trainers.hooks.AppendTransitions`), refit the model
(:class:`~torchrl_bmbrl.trainers.hooks.RefitWorldModel`) and re-plan
(:class:`~torchrl_bmbrl.trainers.hooks.Replan`: a fresh SAC agent trained inside a deep
ensemble on the Jensen–Rényi divergence, from the current real state, hands its policy to the
collector's). One hook is the user's own:
``CoverageProbe`` records how many cells of a state grid the real data has visited, every
``every`` real steps. See :doc:`/custom-trainer` for the walk-through.

.. code-block:: bash

    python examples/custom_trainer.py            # toy sizes: about 25 s on 2 cores (the docs build, the test)
    python examples/custom_trainer.py --full     # 1500 HalfCheetah steps, a few minutes on a CPU
"""

from __future__ import annotations

import argparse
import logging

import matplotlib.pyplot as plt
import torch
from torchrl.collectors import Collector
from torchrl.envs import StepCounter, TransformedEnv
from torchrl.trainers import Trainer, TrainerHookBase

from torchrl_bmbrl.agents.sac import SACConfig, make_sac
from torchrl_bmbrl.envs import BayesianModelEnv, make_env
from torchrl_bmbrl.metrics.coverage import exploration_metrics
from torchrl_bmbrl.models import DeepEnsemble
from torchrl_bmbrl.storage.buffers import TRANSITION_KEYS, new_buffer, transitions
from torchrl_bmbrl.trainers.exploration import PlanningState
from torchrl_bmbrl.trainers.hooks import AppendTransitions, ExplorationPolicy, RefitWorldModel, Replan
from torchrl_bmbrl.trainers.sac import train_policy_in_env
from torchrl_bmbrl.utilities import UtilityReward, make_utility


class CoverageProbe(TrainerHookBase):
    """The user's hook: the exploration metrics of the real data every ``every`` steps."""

    def __init__(self, env_id: str, buffer, *, every: int):
        self.env_id, self.buffer, self.every = env_id, buffer, every
        self.history: list[tuple[int, dict]] = []
        self._trainer = None

    def __call__(self) -> None:
        step = self._trainer.collected_frames
        if step % self.every == 0:
            self.history.append((step, exploration_metrics(self.env_id, transitions(self.buffer))))

    def register(self, trainer: Trainer, name: str = "coverage_probe") -> None:
        self._trainer = trainer
        trainer.register_op("post_steps", self)
        trainer.register_module(name, self)

    def state_dict(self) -> dict:
        return {"history": self.history}

    def load_state_dict(self, state_dict: dict) -> None:
        self.history = state_dict["history"]


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--tiny", action="store_true", help="toy sizes (the default; kept for old command lines)")
    parser.add_argument("--full", action="store_true", help="1500 real steps of 128-unit networks (minutes)")
    parser.add_argument("--env", default="HalfCheetah-v5")
    args = parser.parse_args(argv)
    width, steps, warmup, every, episodes, horizon = (128, 1500, 500, 100, 20, 20) if args.full else (16, 90, 50, 20, 2, 5)
    torch.manual_seed(0)
    logging.getLogger("torchrl").setLevel(logging.WARNING)  # TorchRL announces every storage

    env = make_env(args.env, seed=0, max_episode_steps=100, observation_noise_std=0.02)
    obs_dim, act_dim = env.observation_spec["observation"].shape[-1], env.action_spec.shape[-1]
    buffer = new_buffer(steps)
    model = DeepEnsemble(obs_dim, act_dim, num_members=5, hidden_sizes=(width, width))
    utility = make_utility("jrd")

    def refit(step: int) -> None:
        model.fit(transitions(buffer), epochs=10, batch_size=64, reinitialize=True, seed=step)

    def plan(observation, fallback):
        # An imagined MDP from the current real state, rewarded by the model's utility.
        imagined = TransformedEnv(
            BayesianModelEnv(model, observation.reshape(1, -1), action_low=-1.0, action_high=1.0, batch_size=32),
            StepCounter(horizon),
        )
        imagined.append_transform(UtilityReward(utility))
        agent = make_sac(obs_dim, imagined.action_spec, config=SACConfig(hidden_sizes=(width, width), batch_size=256))
        train_policy_in_env(imagined, agent, episodes=episodes, steps_per_episode=horizon, warmup_episodes=1)
        return agent.policy(deterministic=True)

    policy = ExplorationPolicy("cpu")
    collector = Collector(
        env, policy, frames_per_batch=1, total_frames=steps, init_random_frames=warmup,
        use_buffers=False, track_traj_ids=False, trust_policy=True, auto_register_policy_transforms=False,
    )
    trainer = Trainer(collector=collector, total_frames=steps, frame_skip=1, optim_steps_per_batch=0,
                      loss_module=None, progress_bar=args.full)
    AppendTransitions(lambda t: buffer.extend(t.unsqueeze(0)), TRANSITION_KEYS, check=lambda t, step: None).register(trainer)
    # What the hooks share: the model and whether it is fitted (a module of the trainer, so checkpointed).
    state = PlanningState(model=model, utility=utility)
    trainer.register_module("planning_state", state)
    refit_hook = RefitWorldModel(refit, state, warmup_steps=warmup, every=every)
    refit_hook.register(trainer)
    Replan(plan, policy, refit_hook).register(trainer)  # after the refit: a step's plan follows its refit
    probe = CoverageProbe(args.env, buffer, every=every)
    probe.register(trainer)
    trainer.train()
    for step, metrics in probe.history:
        print(f"step {step}: {metrics}")
    return {"transitions": len(buffer), "coverage": probe.history, "policy": policy.actor}


def plot_coverage(result: dict) -> None:
    """Occupied grid cells of the real data, as the user's hook recorded them."""
    steps = [step for step, _ in result["coverage"]]
    cells = [metrics["cells"] for _, metrics in result["coverage"]]
    fig, ax = plt.subplots(figsize=(5, 3))
    ax.plot(steps, cells, marker="o")
    ax.set_xlabel("real steps")
    ax.set_ylabel("occupied cells")
    ax.set_title("CoverageProbe: the user's hook")
    fig.tight_layout()


if __name__ == "__main__":
    plot_coverage(main())
