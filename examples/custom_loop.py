"""A hand-written active-exploration loop from library pieces, without the recipe machinery.

World model → utility reward → imagined env → SACLoss, then act in the real env:

    python examples/custom_loop.py                 # HalfCheetah, a few minutes on a CPU
    python examples/custom_loop.py --tiny          # seconds (what the test runs)
"""

from __future__ import annotations

import argparse

import torch
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import Compose, StepCounter, TransformedEnv

from torchrl_bmbrl.envs.imagined import ImaginedEnv
from torchrl_bmbrl.envs.real import make_env
from torchrl_bmbrl.models import DeepEnsemble
from torchrl_bmbrl.objectives.sac import SACConfig, make_sac
from torchrl_bmbrl.utilities import UtilityReward, make_utility


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--tiny", action="store_true", help="toy sizes, for a smoke test")
    parser.add_argument("--env", default="HalfCheetah-v5")
    args = parser.parse_args(argv)
    width, rounds, warmup, act_steps, episodes = (16, 2, 50, 20, 2) if args.tiny else (128, 5, 500, 100, 20)
    torch.manual_seed(0)

    # 1. Real env and a TorchRL replay buffer of real transitions, seeded with random steps.
    env = make_env(args.env, seed=0, max_episode_steps=100, observation_noise_std=0.02)
    real = TensorDictReplayBuffer(storage=LazyTensorStorage(warmup + rounds * act_steps))
    keys = ["observation", "action", ("next", "observation"), ("next", "reward"), ("next", "done"), ("next", "terminated")]
    real.extend(env.rollout(warmup, break_when_any_done=False).reshape(-1).select(*keys))
    obs_dim, act_dim = env.observation_spec["observation"].shape[-1], env.action_spec.shape[-1]

    model = DeepEnsemble(obs_dim, act_dim, num_members=5, hidden_sizes=(width, width))
    utility = make_utility("jrd")
    td = env.reset()
    for round_ in range(rounds):
        # 2. Refit the world model on everything collected so far.
        losses = model.fit(real, epochs=10, batch_size=64, reinitialize=True, seed=round_)

        # 3. An imagined MDP whose reward is the model's Jensen-Rényi divergence.
        start_states = real.storage[: len(real)]["observation"]
        imagined = TransformedEnv(
            ImaginedEnv(model, start_states, action_low=-1.0, action_high=1.0, batch_size=32, seed=round_),
            Compose(StepCounter(10), UtilityReward(utility)),
        )

        # 4. SAC (TorchRL's SACLoss) trained inside the model.
        agent = make_sac(obs_dim, imagined.action_spec, config=SACConfig(hidden_sizes=(width, width), batch_size=256))
        policy = agent.policy()
        for _ in range(episodes):
            with torch.no_grad():
                rollout = imagined.rollout(10, policy, break_when_any_done=False)
            agent.replay_buffer.extend(rollout.reshape(-1).select(*agent.transition_keys))
            for _ in range(10):
                agent.update(agent.replay_buffer.sample())

        # 5. Act in the real env with the deterministic exploration policy.
        greedy = agent.policy(deterministic=True)
        for _ in range(act_steps):
            with torch.no_grad():
                td = greedy(td)
            td, next_td = env.step_and_maybe_reset(td)
            real.extend(td.unsqueeze(0).select(*keys))
            td = next_td
        print(f"round {round_}: model loss {losses[-1]:.3f}, {len(real)} real transitions, "
              f"imagined utility {rollout['next', 'reward'].mean():.4f}")
    return {"transitions": len(real), "model_loss": losses[-1]}


if __name__ == "__main__":
    main()
