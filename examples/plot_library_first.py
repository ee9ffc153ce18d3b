"""
The library on an env it does not ship
======================================

A start from the library alone, on gymnasium's ``Pendulum-v1``, which the library knows nothing
about: collect random transitions, fit a Bayesian world model, check that it is
more uncertain off the data than on it, define and register a task, solve it with
model-predictive control, then explore a few hundred real steps with an imagined env, an
exploration utility and the library's TorchRL trainer hooks. Every block runs as it is in a
script. :doc:`/library` walks through it.
"""

import matplotlib.pyplot as plt
import torch
from torchrl.collectors import Collector
from torchrl.envs import StepCounter, TransformedEnv
from torchrl.trainers import Trainer

from torchrl_bmbrl.agents.sac import SACConfig, make_sac
from torchrl_bmbrl.envs import BayesianModelEnv, Task, make_env, register_task
from torchrl_bmbrl.metrics.health import epistemic_share
from torchrl_bmbrl.models import DeepEnsemble
from torchrl_bmbrl.solvers import MPCSolver
from torchrl_bmbrl.storage.buffers import TRANSITION_KEYS, new_buffer, transitions
from torchrl_bmbrl.trainers.exploration import PlanningState
from torchrl_bmbrl.trainers.hooks import AppendTransitions, ExplorationPolicy, RefitWorldModel, Replan
from torchrl_bmbrl.trainers.sac import train_policy_in_env
from torchrl_bmbrl.utilities import UtilityReward, make_utility

# %%
# Data: random actions in a real env
# ----------------------------------
# ``make_env`` wraps any gymnasium id as a TorchRL env (float32 observations, a step counter, a
# guard that refuses a NaN action before the simulator sees it). Its ``seed`` covers the
# simulator's resets; random actions come from torch's generator, seeded here.
torch.manual_seed(0)
torch.set_num_threads(2)
ENV = "Pendulum-v1"
env = make_env(ENV, seed=0, max_episode_steps=100)
data = env.rollout(1500, break_when_any_done=False).reshape(-1)  # [1500]: observation, action, ("next", ...)
print(data["observation"].shape, data["action"].shape)

# %%
# A world model that knows what it does not know
# ----------------------------------------------
# A deep ensemble predicts a Gaussian over the next state per member; its members disagree
# where the data did not reach. Random torques barely lift the pendulum from hanging down, so
# fast spins near the top are off the data.
model = DeepEnsemble(3, 1, num_members=5, hidden_sizes=(32, 32))
model.fit(data, epochs=40, seed=0)
on_data = model.predict_moments(data["observation"][:200], data["action"][:200])
angle = torch.linspace(-0.5, 0.5, 50)  # near upright, spinning fast: cos θ, sin θ, θ'
top = torch.stack([torch.cos(angle), torch.sin(angle), torch.full((50,), 7.0)], -1)
off_data = model.predict_moments(top, torch.zeros(50, 1))


def epistemic(moments):
    return moments.epistemic_cov.diagonal(dim1=-2, dim2=-1).sum(-1)


print(f"epistemic variance: on the data {epistemic(on_data).mean():.2e}, spinning at the top {epistemic(off_data).mean():.2e}")

# %%
# A task, registered
# ------------------
# A task is a reward of the transition, ``reward(s, a, s')`` on batched tensors, so one function
# scores imagined and real steps alike. Registered, it has a name recipes and solvers can use.


def upright(s, a, s_next):
    """Gymnasium's pendulum cost as a reward of the transition: the angle from upright, its speed, the torque."""
    theta = torch.atan2(s_next[..., 1], s_next[..., 0])
    return -(theta**2 + 0.1 * s_next[..., 2] ** 2 + 0.001 * a[..., 0] ** 2)


task = register_task(Task("pendulum-upright", env_id=ENV, reward_fn=upright, episode_length=50), overwrite=True)

# %%
# Solving it in the model
# -----------------------
# ``MPCSolver`` plans in the model at every real step (CEM here) and returns a TorchRL policy.
solver = MPCSolver(horizon=10, candidates=64, iterations=3, elites=8, particles=5)
policy = solver.solve(model, task, action_spec=env.action_spec, seed=0)
planned = make_env(ENV, seed=1, max_episode_steps=50).rollout(50, policy)
randomly = make_env(ENV, seed=1, max_episode_steps=50).rollout(50)
score = {name: task.reward(r["observation"], r["action"], r["next", "observation"]).sum().item()
         for name, r in (("MPC in the model", planned), ("random actions", randomly))}
print(score)

# %%
# Exploring with an imagined env, a utility and the trainer hooks
# ---------------------------------------------------------------
# The imagined env (a TorchRL ``ModelBasedEnvBase``) steps through the model; a utility
# transform rewards each imagined step with the model's Jensen–Rényi divergence (unsquashed).
# A fresh SAC agent trained there from the current real state acts in the real env; the hooks
# append each real transition, refit the model every 50 steps and plan a new agent after each.
steps, warmup = 300, 100
buffer = new_buffer(steps)
utility = make_utility("jrd", squash=False)
shares = []


def refit(step):
    model.fit(transitions(buffer), epochs=20, batch_size=64, reinitialize=True, seed=step)
    shares.append((step, epistemic_share(model, buffer.storage[:step]["observation"], buffer.storage[:step]["action"])))


def plan(observation, fallback):
    imagined = TransformedEnv(BayesianModelEnv(model, observation.reshape(1, -1), action_low=-2.0, action_high=2.0,
                                               batch_size=32), StepCounter(10))
    imagined.append_transform(UtilityReward(utility))
    agent = make_sac(3, imagined.action_spec, config=SACConfig(hidden_sizes=(32, 32), batch_size=64))
    train_policy_in_env(imagined, agent, episodes=3, steps_per_episode=10, warmup_episodes=1)
    return agent.policy(deterministic=True)


real = make_env(ENV, seed=2, max_episode_steps=100)
explorer = ExplorationPolicy("cpu")
collector = Collector(real, explorer, frames_per_batch=1, total_frames=steps, init_random_frames=warmup,
                      use_buffers=False, track_traj_ids=False, trust_policy=True, auto_register_policy_transforms=False)
trainer = Trainer(collector=collector, total_frames=steps, frame_skip=1, optim_steps_per_batch=0, loss_module=None,
                  progress_bar=False)
AppendTransitions(lambda t: buffer.extend(t.unsqueeze(0)), TRANSITION_KEYS, check=lambda t, step: None).register(trainer)
state = PlanningState(model=model, utility=utility)
trainer.register_module("planning_state", state)
refit_hook = RefitWorldModel(refit, state, warmup_steps=warmup, every=50)
refit_hook.register(trainer)
Replan(plan, explorer, refit_hook).register(trainer)
trainer.train()
explored = transitions(buffer)
print(f"{len(explored)} real transitions; epistemic share at each refit: {[round(s, 3) for _, s in shares]}")
for name, td in (("random actions", data), ("explorer", explored)):
    speed = td["observation"][:, 2].abs()
    print(f"{name}: |angular velocity| up to {speed.max():.2f}, above 3 in {(speed > 3).float().mean():.0%} of the steps")

# %%
# Where the data went
# -------------------
# Angle and angular velocity of the random data and of the explorer's, and each policy's return.
fig, (left, right) = plt.subplots(1, 2, figsize=(9, 3.4))
for name, td in (("random actions", data), ("explorer", explored)):
    obs = td["observation"]
    left.scatter(torch.atan2(obs[:, 1], obs[:, 0]), obs[:, 2], s=3, label=name)
left.set_xlabel("angle from upright")
left.set_ylabel("angular velocity")
left.legend()
right.bar(list(score), list(score.values()))
right.set_ylabel("return of one real episode")
fig.tight_layout()
plt.show()
