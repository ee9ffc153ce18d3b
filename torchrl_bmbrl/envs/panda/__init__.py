"""Franka Panda tabletop scene on PyBullet: PushButton and MoveBlockToTarget from one buffer.

Importing this package registers the gymnasium id :data:`ENV_ID` and the tasks
``"panda-push-button"`` and ``"panda-move-block"`` (linear shaping) and
``"panda-push-button-sigmoid"`` and ``"panda-move-block-sigmoid"`` (the authors' shaping) in
:mod:`torchrl_bmbrl.envs.tasks`. All four share the one scene, so one exploration buffer
serves them all. Scores are the best reward of an episode (``score="max"``), as in the paper.

Example:
    >>> import gymnasium as gym
    >>> from torchrl_bmbrl.envs.panda import ENV_ID
    >>> from torchrl_bmbrl.envs.tasks import get_task
    >>> task = get_task("panda-move-block")
    >>> env = gym.make(task.env_id, **task.env_kwargs)
    >>> obs, _ = env.reset(seed=0)
    >>> next_obs, reward, *_ = env.step(env.action_space.sample() * 0)
    >>> bool(abs(task.reward(obs, None, next_obs) - reward) < 1e-9)
    True
    >>> env.close()
"""

from __future__ import annotations

import gymnasium

from torchrl_bmbrl.envs.panda.layout import OBS_DIM, PANDA_LAYOUT, ROBOT_DIM
from torchrl_bmbrl.envs.panda.rewards import (
    move_block_reward,
    move_block_success,
    move_block_transition_reward,
    push_button_reward,
    push_button_success,
    push_button_transition_reward,
    sigmoid_move_block_transition_reward,
    sigmoid_push_button_transition_reward,
)
from torchrl_bmbrl.envs.tasks import Task, register_task
from torchrl_bmbrl.metrics.coverage import ExplorationProbe, GridAxis, StateGrid, register_probe

ENV_ID = "torchrl_bmbrl/PandaTabletop-v0"
EPISODE_LENGTH = 100

if ENV_ID not in gymnasium.registry:
    gymnasium.register(
        id=ENV_ID,
        entry_point="torchrl_bmbrl.envs.panda.env:PandaTabletopEnv",
        max_episode_steps=EPISODE_LENGTH,
    )

for _name, _fn, _kwargs in (
    ("panda-push-button", push_button_transition_reward, {"task": "push_button"}),
    ("panda-move-block", move_block_transition_reward, {"task": "move_block"}),
    (
        "panda-push-button-sigmoid",
        sigmoid_push_button_transition_reward,
        {"task": "push_button", "shaping": "sigmoid"},
    ),
    (
        "panda-move-block-sigmoid",
        sigmoid_move_block_transition_reward,
        {"task": "move_block", "shaping": "sigmoid"},
    ),
):
    register_task(
        Task(
            _name,
            env_id=ENV_ID,
            reward_fn=_fn,
            episode_length=EPISODE_LENGTH,
            score="max",
            env_kwargs=_kwargs,
        ),
        overwrite=True,
    )

def pressing_button(observation, next_observation):
    """Whether the button cap is pressed down (by more than 0.5 mm) after the step."""
    return next_observation[..., PANDA_LAYOUT["button_depth"]][..., 0] > 5e-4


def moving_block(observation, next_observation):
    """Whether the block moved (by more than 0.5 mm in the table plane) during the step."""
    block = PANDA_LAYOUT["block_position"]
    return (next_observation[..., block][..., :2] - observation[..., block][..., :2]).norm(dim=-1) > 5e-4


# Coverage: tool tip in 10 cm cells over the reachable tabletop volume, × block position in the
# table plane in 10 cm cells (it moves only when pushed).
_tip, _block = PANDA_LAYOUT["tip_position"].start, PANDA_LAYOUT["block_position"].start
register_probe(
    ENV_ID,
    ExplorationProbe(
        grid=StateGrid([
            GridAxis("tip_x", _tip, -0.8, 0.4, 12),
            GridAxis("tip_y", _tip + 1, -0.6, 0.6, 12),
            GridAxis("tip_z", _tip + 2, 0.6, 1.2, 6),
            GridAxis("block_x", _block, -0.5, 0.5, 10),
            GridAxis("block_y", _block + 1, -0.5, 0.5, 10),
        ]),
        behaviours={"button_pressed_steps": pressing_button, "block_moved_steps": moving_block},
    ),
)

__all__ = [
    "ENV_ID",
    "EPISODE_LENGTH",
    "OBS_DIM",
    "PANDA_LAYOUT",
    "ROBOT_DIM",
    "PandaTabletopEnv",
    "ScriptedPandaController",
    "move_block_reward",
    "move_block_success",
    "push_button_reward",
    "push_button_success",
]


def __getattr__(name: str):
    # Registering the tasks must not import pybullet (it prints a banner on stdout, e.g. into
    # `bmbrl config`'s YAML); the simulator loads with the env or controller classes.
    if name == "PandaTabletopEnv":
        from torchrl_bmbrl.envs.panda.env import PandaTabletopEnv

        return PandaTabletopEnv
    if name == "ScriptedPandaController":
        from torchrl_bmbrl.envs.panda.scripted import ScriptedPandaController

        return ScriptedPandaController
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
