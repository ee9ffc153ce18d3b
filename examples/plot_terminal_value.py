"""
Planning past the horizon with a terminal value
===============================================

A planner that sums ``H`` steps of imagined reward sees nothing beyond them. With a value at
the horizon each candidate scores its imagined rewards plus ``γ^H·V(s_H)`` (LOOP, TD-MPC2),
and the value's actor can add its own imagined trajectories to the candidates (a policy prior).
Here the value is that of IQL trained off-policy on the same random transitions the model was
fitted on (:meth:`~torchrl_bmbrl.solvers.OfflineSolver.fit`, :func:`~torchrl_bmbrl.solvers.iql_value`):
the pendulum's swing-up, planned 3 steps ahead with and without it, against a plan 15 steps
ahead. :doc:`/solving` gives the options and what they cost.
"""

# %%
# A model and an off-policy value from the same random data
# ---------------------------------------------------------
import matplotlib.pyplot as plt
import torch

from torchrl_bmbrl.envs import Task, make_env
from torchrl_bmbrl.models import DeepEnsemble
from torchrl_bmbrl.solvers import MPCPolicy, OfflineSolver, iql_actor, iql_value, tdmpc2_planner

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
# IQL on the random data relabelled by the task: no model in between. Its value is the
# discounted return at gamma, in the task reward's unit.
agent = OfflineSolver(updates=2000, hidden_sizes=(64, 64), gamma=0.9).fit(task, data=data,
                                                                          action_spec=env.action_spec, seed=0)

# %%
# Four planners
# -------------
# The same CEM over TS∞ particles; the valued one discounts its rewards at the value's gamma
# and mixes 8 of its 64 candidates from the IQL actor's imagined trajectories. The last is
# TorchRL's TD-MPC2 planner over the same model (its predictive mean, one latent per
# candidate), with the same value and prior.
plan = dict(action_low=-2.0, action_high=2.0, candidates=64, iterations=3, elites=8, particles=5)
policies = {
    "horizon 3": MPCPolicy(model, upright, horizon=3, generator=torch.Generator().manual_seed(0), **plan),
    "horizon 3 + IQL value and prior": MPCPolicy(
        model, upright, horizon=3, discount=agent.gamma, value_fn=iql_value(agent), prior_candidates=8,
        actor=iql_actor(agent, generator=torch.Generator().manual_seed(1)),
        generator=torch.Generator().manual_seed(0), **plan),
    "horizon 15": MPCPolicy(model, upright, horizon=15, generator=torch.Generator().manual_seed(0), **plan),
    "TorchRL TdMpc2Planner, horizon 3 + the same": tdmpc2_planner(
        model, upright, horizon=3, discount=agent.gamma, value_fn=iql_value(agent), prior_candidates=8,
        actor=iql_actor(agent, generator=torch.Generator().manual_seed(1)), action_low=-2.0, action_high=2.0,
        candidates=64, iterations=3, elites=8, generator=torch.Generator().manual_seed(0)),
}
curves = {}
for name, policy in policies.items():
    rollout = make_env("Pendulum-v1", seed=1, max_episode_steps=50).rollout(50, policy)
    curves[name] = upright(rollout["observation"], rollout["action"], rollout["next", "observation"])

# %%
# Reward per real step
# --------------------
# ``MPCPolicy.last_prior_elites`` counts how many of the last plan's elites were the actor's.
fig, ax = plt.subplots(figsize=(6, 3.2))
for name, reward in curves.items():
    ax.plot(reward.numpy(), label=f"{name}: return {float(reward.sum()):.0f}")
ax.set_xlabel("real step")
ax.set_ylabel("reward (0 = upright, still)")
ax.legend(fontsize=8)
fig.tight_layout()
print({name: round(float(reward.sum()), 1) for name, reward in curves.items()})
print("prior candidates among the last elites:", policies["horizon 3 + IQL value and prior"].last_prior_elites.tolist())

# %%
# At this seed the value lifts the 3-step plan (about −282 against −334) but does not reach the
# 15-step plan (about −246): IQL's value of 2000 random transitions is a coarse guide, and a
# plan 3 steps long leans on it for everything past them. TorchRL's TD-MPC2 planner with the
# same value and prior scores about as the library's valued plan (about −280). The measured tables on HalfCheetah,
# with their costs, are in :doc:`/solving`.
