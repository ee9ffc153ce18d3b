"""Does the utility itself steer? The MPC explorer against Random and the no-utility control (issue 31).

The quickstart's exploration (1000 HalfCheetah steps, the first 200 random) with four explorers,
on seeds never tuned on (51-53):

- ``random``: random actions;
- ``control``: the quickstart's SAC explorer with the utility scaled to ~0, so SAC maximises its
  entropy bonus alone (docs/results/stall.md, item 6);
- ``quickstart``: the quickstart's SAC explorer (the utility, squashed ``3.5·σ(H/10)``);
- ``mpc``: ``exploration.planner=mpc``: no policy is trained, a CEM plan maximises the utility
  over a 10-step horizon from the current real state at every real step. A planner has no
  entropy bonus: whatever it covers beyond Random the utility steered it to.

Prints and writes (``--csv``) each run's occupied cells, the cells added after the warm-up and
the cells beyond every Random run of the study. Each run resumes (its run dir).

Usage::

    python studies/mpc_explorer.py --seeds 51 52 53 --variants random control mpc
"""

from __future__ import annotations

import argparse
import csv
import logging
import pathlib
import time

import torch

from torchrl_bmbrl.configs.recipes import load_config
from torchrl_bmbrl.metrics.coverage import exploration_metrics, get_probe
from torchrl_bmbrl.pipelines.commands import start as start_run
from torchrl_bmbrl.pipelines.exploration import ExplorationRun
from torchrl_bmbrl.storage.buffers import load_buffer, transitions

VARIANTS = {
    "random": ["exploration.mode=random"],
    "control": ["exploration.utility.squash_scale=1e-6"],
    "quickstart": [],
    "mpc": ["exploration.planner=mpc", "exploration.mpc.horizon=10", "exploration.mpc.candidates=64",
            "exploration.mpc.elites=8", "exploration.mpc.iterations=3"],
}

logger = logging.getLogger("mpc_explorer")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("runs/mpc_explorer"))
    parser.add_argument("--csv", type=pathlib.Path, default=pathlib.Path("docs/results/solvers/mpc_explorer.csv"))
    parser.add_argument("--seeds", nargs="+", type=int, default=[51, 52, 53])
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--env", default="halfcheetah_v5", choices=["halfcheetah", "halfcheetah_v5"],
                        help="the documented table ran gymnasium's 17-D layout")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    seconds = {}
    for seed in args.seeds:
        for variant in args.variants:
            # 1000 steps: the quickstart's length when the table was measured (2000 since issue 31's end).
            cfg = load_config("quickstart", [f"seed={seed}", "progress=false", "logger=none", "threads=1", f"env={args.env}",
                                             "exploration.steps=1000", "evaluation.steps=[1000]",
                                             f"run_dir={args.out / variant / f'seed{seed}'}", *VARIANTS[variant]])
            start_run(cfg)
            timing = pathlib.Path(cfg.run_dir) / "explore_seconds.txt"
            started = time.perf_counter()
            ExplorationRun(cfg).run()
            if not timing.exists():  # timed only by the process that ran the whole exploration
                timing.write_text(f"{time.perf_counter() - started:.1f}\n")
            seconds[variant, seed] = float(timing.read_text())
    env = cfg.env
    probe = get_probe(env)
    randoms = [args.out / "random" / f"seed{s}" for s in args.seeds if (args.out / "random" / f"seed{s}" / "transitions.bin").exists()]
    occupied = [probe.grid.occupied(transitions(load_buffer(d))["next", "observation"]) for d in randoms]
    reference = torch.unique(torch.cat(occupied)) if occupied else None
    rows = []
    for variant in args.variants:
        for seed in args.seeds:
            data = transitions(load_buffer(args.out / variant / f"seed{seed}"))
            quality = exploration_metrics(env, data, reference=reference)
            warmup = exploration_metrics(env, data[:200])["cells"]
            rows.append({"variant": variant, "seed": seed, "cells": quality["cells"], "added_after_warmup": quality["cells"] - warmup,
                         "beyond_every_random": quality.get("beyond", ""), "upside_down_steps": quality.get("upside_down_steps", ""),
                         "seconds": seconds.get((variant, seed), "")})
            logger.info("%s", rows[-1])
    args.csv.parent.mkdir(parents=True, exist_ok=True)
    with open(args.csv, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


if __name__ == "__main__":
    main()
