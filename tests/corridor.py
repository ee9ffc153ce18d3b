"""A known-dynamics toy env: a point in a corridor whose ends random actions rarely reach."""

import gymnasium as gym
import numpy as np

from torchrl_bmbrl.envs.real import register_env
from torchrl_bmbrl.envs.tasks import Task, register_task

LENGTH, SPEED = 10.0, 0.25


class Corridor(gym.Env):
    """``x' = clip(x + 0.25·a, 0, 10)``, starting at ``x ≈ 5``.

    A random walk of 40 steps moves ~0.9 (std of the sum), so the walls at 0 and 10 are
    reached only by a policy that keeps pushing in one direction.
    """

    def __init__(self):
        self.observation_space = gym.spaces.Box(0.0, LENGTH, (1,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = np.array([self.np_random.uniform(4.9, 5.1)], np.float32)
        return self.x.copy(), {}

    def step(self, action):
        self.x = np.clip(self.x + SPEED * np.asarray(action, np.float32), 0.0, LENGTH).astype(np.float32)
        return self.x.copy(), 0.0, False, False, {}


register_env("toy-corridor", lambda **kwargs: Corridor(), overwrite=True)

# Its task: move right (the recipes' tasks must run in the recipe's env).
register_task(Task("toy-corridor-right", env_id="toy-corridor", reward_fn=lambda s, a, s2: s2[..., 0], episode_length=15), overwrite=True)


def random_return(task, episodes=4):
    """The mean return of uniform random actions over ``episodes`` corridor episodes: the bar a solver must clear."""
    from torchrl_bmbrl.envs.real import make_env
    from torchrl_bmbrl.pipelines.evaluation import run_real_episode

    scores = []
    for k in range(episodes):
        env = make_env("toy-corridor", seed=100 + k, max_episode_steps=task.episode_length)
        scores.append(run_real_episode(env, lambda td: td.set("action", env.action_spec.rand()), task, device="cpu"))
    return sum(scores) / len(scores)
