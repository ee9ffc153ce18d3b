"""Why the in-model SAC fails on good data: the three-part diagnosis of the task-solving issue.

On the learnability data (``studies/learnability.py``), with ``scale=cpu20k``'s evaluation
model fitted at each seed (the models ``studies/solvers.py`` caches) and its task agent
(``evaluation.policy``), the gap between the in-model SAC and the model-free SAC that made the
data is split into:

- ``budget``: the same agent, schedule and prefill trained in the *real* env instead of the
  model, for the same number of updates (``x1``) and ten times as many (``x10``). If the real
  env does not help at ``x1``, SAC's own budget is the limit, not the model.
- ``error``: the evaluation model's open-loop error along the in-model policy's own real
  trajectory (100 steps), ``k = 1, 5, 20, 100`` steps ahead, each step predicted by the
  ensemble's mean from the previous prediction and the real action: the RMS over state
  entries in units of the data's std, and the mean absolute error of the task's reward entry
  (the x velocity for running, the rooty angular velocity for flipping) at step ``k``; and,
  for reference, the same along the data's own best 100-step episode for the task.
- ``exploitation``: the in-model agent's imagined return (its last imagined episode, per 100
  steps) against its real return as its imagined episodes (and so its updates) grow.

Rows (part, seed, task, setting, metric, value) go to the CSV as they come; a (part, seed,
task, setting) already there is skipped, so the study resumes. ``--report`` prints the tables.

Usage::

    python studies/diagnosis.py --env halfcheetah --seeds 10 11 12
    python studies/diagnosis.py --report
"""

from __future__ import annotations

import argparse
import csv
import logging
import pathlib
import statistics

import torch
from solvers import LEARNABILITY_DIRS, load_or_fit, study_config
from torchrl.envs import Compose, TransformedEnv

from torchrl_bmbrl.envs.real import make_env
from torchrl_bmbrl.envs.tasks import TaskReward, get_task
from torchrl_bmbrl.pipelines.commands import start as start_run
from torchrl_bmbrl.pipelines.evaluation import run_real_episode
from torchrl_bmbrl.seeding import as_default_generator, evaluation_seeds, generator_of
from torchrl_bmbrl.solvers import SACSolver
from torchrl_bmbrl.storage.buffers import load_buffer, transitions
from torchrl_bmbrl.trainers.in_model import make_agent, task_relabel
from torchrl_bmbrl.trainers.sac import train_policy_in_env

FIELDS = ["data", "part", "seed", "task", "setting", "metric", "value"]
HORIZONS = (1, 5, 20, 100)
#: The in-model agent's imagined episodes in the exploitation part (cpu20k: 50).
EPISODES = (10, 25, 50, 100, 150)
#: The task's reward entry per task kind (19-D layout, then gymnasium's 17-D one).
REWARD_ENTRY = {"halfcheetah": {"running": 0, "flipping": 12}, "halfcheetah_v5": {"running": 8, "flipping": 10}}

logger = logging.getLogger("diagnosis")


def real_scores(policy, task, cfg, seed, n, episodes):
    """The policy's real returns on the evaluation's streams of ``seed`` (episodes 0, 1, ...)."""
    scores = []
    for episode in range(episodes):
        seeds = evaluation_seeds(seed, n, task.name, episode)
        env = make_env(task.env_id, seed=seeds["env"], observation_noise_std=cfg.evaluation.observation_noise,
                       max_episode_steps=task.episode_length)
        with as_default_generator(generator_of(seeds["solver"])):
            scores.append(run_real_episode(env, policy, task, device="cpu"))
        env.close()
    return scores


def in_model_agent(model, task, cfg, data, seed, n):
    """The evaluation's in-model SAC policy for episode 0 of ``seed``, its stats, its env and the reset it starts from."""
    seeds = evaluation_seeds(seed, n, task.name, 0)
    env = make_env(task.env_id, seed=seeds["env"], observation_noise_std=cfg.evaluation.observation_noise,
                   max_episode_steps=task.episode_length)
    reset = env.reset()
    solver = SACSolver(cfg.evaluation.policy)
    policy = solver.solve(model, task, start_state=reset["observation"], data=data, action_spec=env.action_spec,
                          seed=seeds["solver"])
    return policy, solver.last_stats, env, reset


def budget(model, task, cfg, data, seed, n, multiplier):
    """The in-model agent's schedule run in the real env (the task's reward), ``multiplier`` x its episodes."""
    p = cfg.evaluation.policy
    seeds = evaluation_seeds(seed, n, task.name, 0)
    agent = make_agent(model, make_env(task.env_id).action_spec, p, device="cpu",
                       capacity=len(data) + (p.warmup_episodes + multiplier * p.episodes) * p.horizon)
    transforms = [TaskReward(task)] + ([agent.observation_transform.clone()] if agent.observation_transform is not None else [])
    env = TransformedEnv(make_env(task.env_id, seed=seeds["env"], observation_noise_std=cfg.evaluation.observation_noise,
                                  max_episode_steps=task.episode_length), Compose(*transforms))
    prefill = task_relabel(data, task.reward)
    if agent.observation_transform is not None:
        prefill = agent.normalize(prefill)
    with as_default_generator(generator_of(seeds["solver"])):
        stats = train_policy_in_env(
            env, agent, episodes=multiplier * p.episodes, steps_per_episode=p.horizon, warmup_episodes=p.warmup_episodes,
            updates_per_step=p.updates_per_step, update_schedule=p.update_schedule, prefill=prefill,
            reactive_updates=p.reactive_updates,
        )
    return agent.policy(deterministic=True), stats


def best_episode(data, task, length: int = 100):
    """The ``length``-step window of contiguous transitions in ``data`` with the highest task return."""
    contiguous = (data["observation"][1:] - data["next", "observation"][:-1]).abs().amax(-1) < 1e-6
    starts = torch.cat([torch.zeros(1, dtype=torch.long), (~contiguous).nonzero().flatten() + 1])
    ends = torch.cat([starts[1:], torch.tensor([len(data)])])
    windows = [(a, b) for a, b in zip(starts.tolist(), ends.tolist()) if b - a >= length]
    reward = task.reward(data["observation"], data["action"], data["next", "observation"])
    a, _ = max(windows, key=lambda w: float(reward[w[0]: w[0] + length].sum()))
    return data[a: a + length]


@torch.no_grad()
def open_loop_errors(model, observations, actions, scale, entry):
    """``{k: (state RMS error in data stds, |error| of the reward entry)}`` of k-step mean predictions
    along one real trajectory (``observations [T + 1, D]``, ``actions [T, A]``), over every start."""
    steps = actions.shape[0]
    out = {}
    for k in HORIZONS:
        if k > steps:
            continue
        starts = torch.arange(steps - k + 1)
        state = observations[starts]
        for j in range(k):
            state = model.predict(state, actions[starts + j]).loc.mean(-2)
        error = state - observations[starts + k]
        out[k] = (float((error / scale).square().mean(-1).sqrt().mean()), float(error[:, entry].abs().mean()))
    return out


def trajectory_errors(model, task, trajectory, scale, entry) -> dict:
    """The real return of one trajectory (transitions ``[T]``) and its k-step errors (:func:`open_loop_errors`)."""
    observations = torch.cat([trajectory["observation"], trajectory["next", "observation"][-1:]])
    errors = open_loop_errors(model, observations, trajectory["action"], scale, entry)
    real = float(task.reward(trajectory["observation"], trajectory["action"], trajectory["next", "observation"]).sum())
    return {"real_return": real} | {f"rms_k{k}": e[0] for k, e in errors.items()} | {f"entry_k{k}": e[1] for k, e in errors.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("runs/solvers"))
    parser.add_argument("--csv", type=pathlib.Path, default=pathlib.Path("docs/results/solvers/diagnosis.csv"))
    parser.add_argument("--env", default="halfcheetah", choices=list(LEARNABILITY_DIRS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[10, 11, 12])
    parser.add_argument("--episodes", type=int, default=3, help="real episodes per score")
    parser.add_argument("--parts", nargs="+", default=["budget", "error", "exploitation"])
    parser.add_argument("--report", action="store_true", help="print the tables of --csv and stop")
    args = parser.parse_args()
    if args.report:
        report(args.csv)
        return
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    label = "learnability" if args.env == "halfcheetah_v5" else f"learnability_{args.env}"
    source = args.out.parent / LEARNABILITY_DIRS[args.env] / "varied"
    data = transitions(load_buffer(source))
    n = len(data)
    scale = data["next", "observation"].std(0)
    done = set()
    if args.csv.exists():
        with open(args.csv) as f:
            done = {(r["data"], r["part"], int(r["seed"]), r["task"], r["setting"]) for r in csv.DictReader(f)}
    args.csv.parent.mkdir(parents=True, exist_ok=True)

    def write(part, seed, task, setting, values):
        new = not args.csv.exists()
        with open(args.csv, "a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=FIELDS)
            if new:
                writer.writeheader()
            for metric, value in values.items():
                writer.writerow({"data": label, "part": part, "seed": seed, "task": task, "setting": setting,
                                 "metric": metric, "value": round(value, 4)})
        logger.info("%s %s seed %d %s: %s", part, setting, seed, task, values)

    tasks = list(study_config(10, args.out / label / "model_seed10", n, args.env, []).evaluation.tasks)
    for seed in args.seeds:
        model_dir = args.out / label / f"model_seed{seed}"
        cfg = study_config(seed, model_dir, n, args.env, [])
        start_run(cfg)  # one torch thread, as the study's runs
        model = load_or_fit(cfg, data, n)
        for task_name in tasks:
            task = get_task(task_name)
            kind = task.name.rsplit("-", 1)[-1]
            if "budget" in args.parts:
                for multiplier in (1, 10):
                    if (label, "budget", seed, task.name, f"x{multiplier}") in done:
                        continue
                    policy, stats = budget(model, task, cfg, data, seed, n, multiplier)
                    scores = real_scores(policy, task, cfg, seed, n, args.episodes)
                    write("budget", seed, task.name, f"x{multiplier}",
                          {"real_return": statistics.mean(scores), "updates": stats["updates"], "real_steps": stats["env_steps"]})
            if "error" in args.parts and (label, "error", seed, task.name, "in_model_sac") not in done:
                policy, _, env, reset = in_model_agent(model, task, cfg, data, seed, n)
                with as_default_generator(generator_of(evaluation_seeds(seed, n, task.name, 0)["solver"])):
                    rollout = env.rollout(task.episode_length, policy, tensordict=reset, auto_reset=False, break_when_any_done=True)
                write("error", seed, task.name, "in_model_sac", trajectory_errors(model, task, rollout, scale, REWARD_ENTRY[args.env][kind]))
            if "error" in args.parts and (label, "error", seed, task.name, "data_best_episode") not in done:
                # The reference: the same errors along the data's own best episode for the task (in distribution).
                episode = best_episode(data, task)
                write("error", seed, task.name, "data_best_episode", trajectory_errors(model, task, episode, scale, REWARD_ENTRY[args.env][kind]))
            if "exploitation" in args.parts:
                for episodes in EPISODES:
                    if (label, "exploitation", seed, task.name, f"episodes{episodes}") in done:
                        continue
                    longer = study_config(seed, model_dir, n, args.env, [f"evaluation.policy.episodes={episodes}"])
                    policy, stats, _, _ = in_model_agent(model, task, longer, data, seed, n)
                    scores = real_scores(policy, task, cfg, seed, n, args.episodes)
                    imagined = 100 * stats["episode_returns"][-1] / cfg.evaluation.policy.horizon
                    write("exploitation", seed, task.name, f"episodes{episodes}",
                          {"real_return": statistics.mean(scores), "imagined_per_100": imagined, "updates": stats["updates"]})


def report(path: pathlib.Path) -> None:
    """The three tables: mean over seeds of each (part, task, setting, metric), with the per-seed values."""
    with open(path) as f:
        rows = list(csv.DictReader(f))
    cells: dict = {}
    for r in rows:
        cells.setdefault((r["data"], r["part"], r["task"], r["setting"]), {}).setdefault(r["metric"], []).append(
            (int(r["seed"]), float(r["value"])))
    for key, metrics in cells.items():
        parts = []
        for metric, values in metrics.items():
            values = [v for _, v in sorted(values)]
            digits = 0 if metric in ("updates", "real_steps") else 1 if "return" in metric or "imagined" in metric else 3
            parts.append(f"{metric} {statistics.mean(values):.{digits}f} [{', '.join(f'{v:.{digits}f}' for v in values)}]")
        print(" | ".join(key), "|", "; ".join(parts))


if __name__ == "__main__":
    main()
