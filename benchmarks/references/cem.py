"""A plain-PyTorch CEM planner over a fitted world model: the speed and quality floor of the task solvers.

The planner is a tensor loop, with no TensorDict and no TorchRL env. It uses one thing of the library, the
world model's ``predict(observation [B, D], action [B, A]).loc``: the mean next state of each of the model's
``N`` members or posterior samples, ``[B, N, D]``.

One call of :func:`plan` from one real state runs ``iterations`` rounds of the cross-entropy method:

1. draw ``candidates`` action sequences from a diagonal Gaussian over ``[horizon, act_dim]`` (its mean
   the warm start, its std 0.5 at first) and clip them to ``[low, high]``;
2. roll each out through the model: every member predicts every candidate, and each candidate follows the
   mean prediction of one member, drawn at random at the first step and kept for the whole horizon;
3. score each candidate by the sum of ``reward_fn(s, a, s')`` over its steps;
4. refit the Gaussian to the ``elites`` best (sample mean and std, the std floored at 0.05).

It returns the last mean: act with its first row, then :func:`shift` it into the next call's warm start.
Randomness comes from ``generator`` (torch's global one when ``None``).

Run alone (the library installed; one thread, CPU)::

    python benchmarks/references/cem.py [transitions=5000] [task=halfcheetah-running] [horizon=20]

It draws random transitions from the task's env (``torch.manual_seed(0)``, env seed 10, observation noise
0.02), fits an 8-member 2 x 128 DeepEnsemble on them for 60 epochs, plays one real episode with the
planner and prints its return and the seconds per real step.
"""

from __future__ import annotations

import sys
import time

import torch

#: The planner's sizes: candidates per round, rounds per call, elites refitted, the std floor, the first std.
CANDIDATES = 300
ITERATIONS = 5
ELITES = 30
MIN_STD = 0.05
INIT_STD = 0.5


@torch.no_grad()
def imagined_returns(model, state, actions, reward_fn, *, generator=None):
    """The return of each action sequence ``actions`` ``[C, H, A]`` from ``state`` ``[1, D]``: ``[C]``.

    Candidate ``c`` follows the mean prediction of one member, drawn for it at the first step.
    """
    count, horizon = actions.shape[0], actions.shape[1]
    index = torch.arange(count, device=actions.device)
    obs = state.expand(count, state.shape[-1])
    total = torch.zeros(count, device=actions.device)
    follow = None
    for t in range(horizon):
        act = actions[:, t]
        means = model.predict(obs, act).loc  # [C, N, D]
        if follow is None:
            follow = torch.randint(means.shape[1], (count,), generator=generator, device=actions.device)
        nxt = means[index, follow]
        total += torch.as_tensor(reward_fn(obs, act, nxt)).reshape(count)
        obs = nxt
    return total


@torch.no_grad()
def plan(model, state, reward_fn, mean, *, candidates=CANDIDATES, iterations=ITERATIONS, elites=ELITES,
         low=-1.0, high=1.0, generator=None):
    """One planning call from ``state`` ``[1, D]``, warm-started at ``mean`` ``[H, A]``; returns the refitted ``[H, A]`` mean."""
    std = torch.full_like(mean, INIT_STD)
    for _ in range(iterations):
        noise = torch.randn((candidates, *mean.shape), generator=generator, device=mean.device, dtype=mean.dtype)
        actions = torch.clamp(mean + std * noise, low, high)
        scores = imagined_returns(model, state, actions, reward_fn, generator=generator)
        elite = actions[scores.topk(elites).indices]
        mean, std = elite.mean(0), elite.std(0).clamp_min(MIN_STD)
    return mean


def shift(mean):
    """The next call's warm start: the executed first row dropped, a row of zeros appended."""
    return torch.cat([mean[1:], mean.new_zeros(1, mean.shape[1])])


def main(argv: list[str]) -> None:
    from torchrl.envs.utils import step_mdp

    from torchrl_bmbrl.envs.real import make_env
    from torchrl_bmbrl.envs.tasks import get_task
    from torchrl_bmbrl.models import DeepEnsemble

    transitions = int(argv[0]) if argv else 5000
    task = get_task(argv[1] if len(argv) > 1 else "halfcheetah-running")
    horizon = int(argv[2]) if len(argv) > 2 else 20
    torch.set_num_threads(1)
    torch.manual_seed(0)
    env = make_env(task.env_id, seed=10, max_episode_steps=task.episode_length, observation_noise_std=0.02)
    data = env.rollout(transitions, break_when_any_done=False).reshape(-1)
    model = DeepEnsemble(data["observation"].shape[-1], data["action"].shape[-1], num_members=8, hidden_sizes=(128, 128))
    model.fit(data, epochs=60)
    td = env.reset()
    mean = torch.zeros(horizon, data["action"].shape[-1])
    total, start = 0.0, time.perf_counter()
    for _ in range(task.episode_length):
        mean = plan(model, td["observation"].reshape(1, -1), task.reward, mean)
        td["action"] = mean[0].clone()
        td = env.step(td)
        total += float(task.reward(td["observation"], td["action"], td["next", "observation"]))
        td = step_mdp(td)
        mean = shift(mean)
    seconds = (time.perf_counter() - start) / task.episode_length
    print(f"plain CEM reference, {task.name}, {transitions} random transitions, horizon {horizon}: "
          f"return {total:.1f}, {seconds:.3f} s per real step")


if __name__ == "__main__":
    main(sys.argv[1:])
