"""Cost of one exploration cycle (refit + re-plan), with a breakdown, and imagination speed.

Run: ``python benchmarks/pipeline.py [recipe] [key=value ...]`` (default: the quickstart's
sizes; ``LapMCEnt device=cuda`` for paper sizes on a GPU; ``threads=1`` beside other jobs).

Prints, for the recipe's exploration settings on a buffer of random HalfCheetah transitions:
the model fit time, the imagination time (imagined env steps incl. utility), the SAC update
time, the whole cycle, and imagined transitions per second against real MuJoCo transitions
per second measured in the same run.
"""

from __future__ import annotations

import sys
import time

import torch

from torchrl_bmbrl.configs.factories import fit_model, make_model, make_utility_module
from torchrl_bmbrl.configs.recipes import load_config
from torchrl_bmbrl.envs.real import make_env
from torchrl_bmbrl.trainers.in_model import relabel, train_in_model


def main(argv: list[str]) -> None:
    recipe, overrides = (argv[0], argv[1:]) if argv and "=" not in argv[0] else ("quickstart", argv)
    cfg = load_config(recipe, ["logger=none", "progress=false", *overrides])
    if cfg.threads is not None:
        # On a machine whose cores are busy, torch's default threads oversubscribe them: on 2
        # cores beside two study jobs a cycle swung between 5.5 and 57 s with 2 threads.
        torch.set_num_threads(cfg.threads)
    ex = cfg.exploration
    torch.manual_seed(0)
    env = make_env(cfg.env, seed=0, max_episode_steps=ex.episode_length)
    n = max(ex.warmup_steps, 1000)
    start = time.perf_counter()
    data = env.rollout(n, break_when_any_done=False)
    real_rate = n / (time.perf_counter() - start)
    obs_dim, act_dim = data["observation"].shape[-1], data["action"].shape[-1]
    device = torch.device(cfg.device)

    model = make_model(ex.model, obs_dim, act_dim, device=device)
    start = time.perf_counter()
    fit_model(model, data, ex.model, seed=0)
    t_fit = time.perf_counter() - start
    utility = make_utility_module(ex.utility, model)
    start = time.perf_counter()
    prefill = relabel(model, utility, data)
    t_relabel = time.perf_counter() - start
    start = time.perf_counter()
    _, stats = train_in_model(model, data["observation"], env.action_spec, ex.policy, utility=utility, prefill=prefill, device=device, seed=0)
    t_plan = time.perf_counter() - start
    cycle = t_fit + t_relabel + t_plan
    imagined_rate = stats["env_steps"] / stats["time_env_s"]
    print(f"recipe {recipe} ({ex.model.kind} {list(ex.model.hidden_sizes)} x{ex.model.num_samples}, {ex.utility.name}), "
          f"{n} transitions, device {cfg.device}, threads {torch.get_num_threads()}")
    print(f"one refit + re-plan cycle: {cycle:.1f} s")
    for name, t in (("model fit", t_fit), ("relabel real data", t_relabel), ("imagination (env + utility)", stats["time_env_s"]),
                    ("SAC updates", stats["time_update_s"]), ("other", t_plan - stats["time_env_s"] - stats["time_update_s"])):
        print(f"  {name:<28} {t:8.2f} s  {100 * t / cycle:5.1f}%")
    print(f"imagined transitions/s: {imagined_rate:,.0f} ({stats['env_steps']} in {stats['time_env_s']:.2f} s) "
          f"vs real MuJoCo transitions/s {real_rate:,.0f} -> x{imagined_rate / real_rate:.2f}")
    print(f"SAC updates: {stats['updates']} ({stats['time_update_s'] / max(stats['updates'], 1) * 1e3:.1f} ms each)")


if __name__ == "__main__":
    main(sys.argv[1:])
