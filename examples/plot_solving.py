"""
Solving a task inside a learned model
=====================================

A world model fitted on random transitions of the pendulum, then a task solved inside it and
run on the real environment, with nothing trained: model-predictive control
(:class:`~torchrl_bmbrl.solvers.MPCPolicy`) plans 15 steps ahead at every real step, keeps the
first action and warm-starts the next plan with the rest. The task's reward is a function of
the transition, ``reward(s, a, s')``, so the same function scores the imagined candidates and
the real steps. TorchRL's own :class:`~torchrl.modules.CEMPlanner` runs over the batch-free
:class:`~torchrl_bmbrl.envs.BayesianModelEnv` as well (:func:`~torchrl_bmbrl.solvers.torchrl_planner`);
both are compared with random actions. :doc:`/solving` says which solver to use when.
"""

# %%
# A model of the pendulum from random actions
# -------------------------------------------
import matplotlib.pyplot as plt
import torch

from torchrl_bmbrl.envs import Task, make_env
from torchrl_bmbrl.models import DeepEnsemble
from torchrl_bmbrl.solvers import MPCPolicy, torchrl_planner

torch.manual_seed(0)
torch.set_num_threads(2)
env = make_env("Pendulum-v1", seed=0, max_episode_steps=50)
data = env.rollout(2000, break_when_any_done=False).reshape(-1)
model = DeepEnsemble(3, 1, num_members=5, hidden_sizes=(64, 64))
model.fit(data, epochs=40, seed=0)


def upright(s, a, s_next):
    """Gymnasium's pendulum cost as a reward of the transition: the angle from upright, its speed, the torque."""
    theta = torch.atan2(s_next[..., 1], s_next[..., 0])
    return -(theta**2 + 0.1 * s_next[..., 2] ** 2 + 0.001 * a[..., 0] ** 2)


task = Task("pendulum-upright", env_id="Pendulum-v1", reward_fn=upright, episode_length=50)

# %%
# Plan at every real step
# -----------------------
# Each policy reads ``"observation"`` and writes ``"action"``: a real rollout runs it as any
# TorchRL policy. The MPC policy's plan starts over when ``step_count`` is 0 (a new episode).
policies = {
    "MPC (CEM, TS∞ particles)": MPCPolicy(model, upright, action_low=-2.0, action_high=2.0, horizon=10, candidates=64,
                                         iterations=3, elites=8, particles=5, generator=torch.Generator().manual_seed(0)),
    "TorchRL CEMPlanner": torchrl_planner(model, upright, action_low=-2.0, action_high=2.0, horizon=10, candidates=64,
                                          iterations=3, elites=8, seed=0),
}
curves = {}
for name, policy in policies.items():
    rollout = make_env("Pendulum-v1", seed=1, max_episode_steps=50).rollout(50, policy)
    curves[name] = upright(rollout["observation"], rollout["action"], rollout["next", "observation"])
rollout = make_env("Pendulum-v1", seed=1, max_episode_steps=50).rollout(50)  # random actions
curves["random actions"] = upright(rollout["observation"], rollout["action"], rollout["next", "observation"])

# %%
# Reward per real step
# --------------------
fig, ax = plt.subplots(figsize=(6, 3.2))
for name, reward in curves.items():
    ax.plot(reward.numpy(), label=f"{name}: return {float(reward.sum()):.0f}")
ax.set_xlabel("real step")
ax.set_ylabel("reward (0 = upright, still)")
ax.legend(fontsize=8)
fig.tight_layout()
