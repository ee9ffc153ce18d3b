"""How much of the plain planner's score is its random data? (issue 31's random-data target)

The plain CEM reference (``benchmarks/references/cem.py``) run alone scores one real episode from one
draw: 5000 random transitions (``torch.manual_seed(0)``, env seed 10), an 8-member 2 x 128 ensemble
fitted 60 epochs, its CEM (300 x 20 x 5, 30 elites, TS1 member means). Its flipping return, 68.7 on
the 17-D layout, is issue 31's target for random data. This study replays exactly that protocol
with its ``plan`` and ``shift``, at data seed ``k`` (``torch.manual_seed(k)``, env seed
``10 + k``; ``k = 0`` is the reference's own draw and must print its figures), and writes
beside each return what the data held: the best 100-step random episode under the task's
reward and the steps spent upside down (the env's exploration probe, as the runs count them).

Rows (layout, task, data_seed, return, best_data_episode, upside_down_steps, seconds) go to
the CSV as they come; rows already there are skipped, so the study resumes.

Usage::

    python studies/reference_seeds.py --tasks halfcheetah_v5-flipping halfcheetah_v5-running --seeds 0 1 2 3 4 5 6 7 8 9
"""

from __future__ import annotations

import argparse
import logging
import pathlib
import runpy
import time

import torch
from torchrl.envs.utils import step_mdp

from torchrl_bmbrl.envs.real import make_env
from torchrl_bmbrl.envs.tasks import get_task
from torchrl_bmbrl.metrics.coverage import exploration_metrics
from torchrl_bmbrl.models import DeepEnsemble
from torchrl_bmbrl.storage.results import append_rows, read_rows

REFERENCE = pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / "references" / "cem.py"
FIELDS = ["task", "data_seed", "return", "best_data_episode", "upside_down_steps", "seconds"]

logger = logging.getLogger("reference_seeds")


def best_episode(data, task) -> float:
    """The best return under ``task`` of the data's 100-step episodes (they end at ``done``)."""
    rewards = torch.as_tensor(task.reward(data["observation"], data["action"], data["next", "observation"])).reshape(-1)
    ends = torch.nonzero(data["next", "done"].reshape(-1)).reshape(-1).tolist()
    starts = [0, *(e + 1 for e in ends[:-1])]
    return max(float(rewards[s:e + 1].sum()) for s, e in zip(starts, ends))


def reference_rollout(env_id: str, seed: int, *, n: int = 5000, episode_length: int = 100):
    """The reference's random transitions at data seed ``seed`` (``0``: its own), and its env."""
    torch.manual_seed(seed)
    env = make_env(env_id, seed=10 + seed, max_episode_steps=episode_length, observation_noise_std=0.02)
    return env, env.rollout(n, break_when_any_done=False).reshape(-1)


def replay(reference: dict, task_name: str, seed: int, *, n: int = 5000, horizon: int = 20) -> dict:
    """The reference's ``__main__`` at data seed ``seed``: one real episode's return."""
    task = get_task(task_name)
    env, data = reference_rollout(task.env_id, seed, n=n, episode_length=task.episode_length)
    obs_dim, act_dim = data["observation"].shape[-1], data["action"].shape[-1]
    model = DeepEnsemble(obs_dim, act_dim, num_members=8, hidden_sizes=(128, 128))
    model.fit(data, epochs=60)
    td, mean, total, start = env.reset(), torch.zeros(horizon, act_dim), 0.0, time.perf_counter()
    for _ in range(task.episode_length):
        mean = reference["plan"](model, td["observation"].reshape(1, -1), task.reward, mean)
        td["action"] = mean[0].clone()
        td = env.step(td)
        total += float(task.reward(td["observation"], td["action"], td["next", "observation"]))
        td = step_mdp(td)
        mean = reference["shift"](mean)
    return {"task": task_name, "data_seed": seed, "return": round(total, 2), "best_data_episode": round(best_episode(data, task), 2),
            "upside_down_steps": exploration_metrics(task.env_id, data)["upside_down_steps"], "seconds": round(time.perf_counter() - start, 1)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=["halfcheetah_v5-flipping"])
    parser.add_argument("--seeds", nargs="+", type=int, default=list(range(10)))
    parser.add_argument("--csv", type=pathlib.Path, default=pathlib.Path("docs/results/solvers/reference_seeds.csv"))
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    torch.set_num_threads(1)  # as the reference measures
    reference = runpy.run_path(str(REFERENCE))
    done = {(r["task"], int(r["data_seed"])) for r in read_rows(args.csv)}
    for task_name in args.tasks:
        for seed in args.seeds:
            if (task_name, seed) in done:
                continue
            row = replay(reference, task_name, seed)
            append_rows(args.csv, [row], fields=FIELDS)
            logger.info("%s", row)


if __name__ == "__main__":
    main()
