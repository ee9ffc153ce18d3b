"""Can the evaluation's task-policy budget learn the tasks at all? (docs/results/20k.md)

Before the 20k study compares what methods explored, this check trains the task policies on
data no explorer chose: a model fitted on ~20k varied real transitions, the first 10k of a
Random run and the last 5k of a model-free SAC run on each task (the SAC runs' most skilled
steps, running and flipping). Each budget of a ladder then trains the usual evaluation, the
study's evaluation pipeline unchanged (``EvaluationRun``: the ensemble fitted for
``evaluation.epochs``, a fresh task agent per real episode, pre-filled with the task-rewarded
real data, imagined episodes from the episode's reset state), and runs it in the real env. A
budget whose returns stay negative here cannot show a difference between explorers either.

The model-free SAC runs double as the true-env reference: their returns after 20k real steps
per task are in the same CSV (``budget=sac_real_env``).

Every stage resumes: the runs, the mixed buffer and each budget's evaluation skip what is done.

It runs gymnasium's 17-D layout (``--env halfcheetah_v5``), as the documented check did;
``--env halfcheetah`` runs it on the authors' 19-D observation, in another ``--out``.

Usage::

    python studies/learnability.py                        # runs/learnability, seed 10
    python studies/learnability.py --out runs/learnability --csv docs/results/20k/learnability.csv
"""

from __future__ import annotations

import argparse
import csv
import logging
import pathlib
import time

import torch
from tensordict import TensorDict

from torchrl_bmbrl.configs.recipes import load_config
from torchrl_bmbrl.pipelines.commands import start as start_run
from torchrl_bmbrl.pipelines.evaluation import EvaluationRun
from torchrl_bmbrl.pipelines.exploration import ExplorationRun
from torchrl_bmbrl.pipelines.model_free import ModelFreeRun
from torchrl_bmbrl.storage.buffers import TRANSITION_KEYS, load_buffer, transitions
from torchrl_bmbrl.storage.results import read_rows
from torchrl_bmbrl.storage.transition_log import HEADER, TransitionLog

SCALE = "cpu20k"
# The ladder: evaluation.policy overrides over the scale's. SAC updates per task agent:
# reactive_updates + episodes x horizon (one update per imagined step, the authors' schedule).
# The ladder is the in-model SAC's (scale=cpu20k plans by MPC since issue 31): the authors' solver, unpenalised.
IN_MODEL_SAC = ["evaluation.solver.kind=sac", "evaluation.solver.penalty=0.0"]
BUDGETS = {
    "cpu20k": [],
    "episodes50": ["evaluation.policy.episodes=50"],
    "episodes50_sac256": ["evaluation.policy.episodes=50", "evaluation.policy.sac.hidden_sizes=[256,256]"],
    "episodes150": ["evaluation.policy.episodes=150"],
    # The real episode is 100 steps: imagined episodes of 40 from its reset state never show the
    # policy its last 60 steps' states (the authors imagine 100).
    "horizon100_episodes60": ["evaluation.policy.episodes=60", "evaluation.policy.horizon=100"],
    "horizon100_episodes120": ["evaluation.policy.episodes=120", "evaluation.policy.horizon=100"],
}
# The model-free reference (and data source) uses the common SAC width of HalfCheetah baselines.
SAC_OVERRIDES = ["evaluation.policy.sac.hidden_sizes=[256,256]", "evaluation.steps=[2000,10000,20000]", "evaluation.episodes=3"]

logger = logging.getLogger("learnability")


def mixed_buffer(random_dir: pathlib.Path, sac_dir: pathlib.Path, out: pathlib.Path, *, env: str, tasks: list[str]) -> int:
    """Writes the varied transitions as a run's transition log in ``out``; returns their count."""
    if (out / HEADER).exists():
        return len(load_buffer(out))
    parts = [transitions(load_buffer(random_dir))[:10_000]]
    parts += [transitions(load_buffer(sac_dir / f"buffer_{task}"))[-5_000:] for task in tasks]
    n = sum(len(p) for p in parts)
    rows = []
    for part in parts:
        # The evaluation relabels every transition with the task's reward; the stored reward
        # and flags are kept only to give the log the exploration's layout.
        fields = {key: part.get(key) for key in TRANSITION_KEYS if key in part.keys(include_nested=True)}
        false = torch.zeros(len(part), 1, dtype=torch.bool)
        for key in (("next", "done"), ("next", "terminated"), ("next", "truncated")):
            fields.setdefault(key, false)
        rows.append(TensorDict(fields, [len(part)]))
    data = torch.cat(rows)
    log = TransitionLog.create(out, data[0], meta={"env": env, "sources": [str(random_dir), str(sac_dir)]})
    for k in range(n):
        log.append(data[k])
    log.close()
    return n


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=pathlib.Path, help="default: runs/learnability (halfcheetah_v5), runs/learnability_halfcheetah")
    parser.add_argument("--csv", type=pathlib.Path,
                        help="default: docs/results/20k/learnability.csv (halfcheetah_v5), docs/results/learnability_halfcheetah.csv")
    parser.add_argument("--seed", type=int, default=10, help="outside the study's seeds 0-2")
    parser.add_argument("--budgets", nargs="*", default=list(BUDGETS), choices=list(BUDGETS))
    parser.add_argument("--env", default="halfcheetah_v5", choices=["halfcheetah", "halfcheetah_v5"])
    args = parser.parse_args()
    v5 = args.env == "halfcheetah_v5"
    args.out = args.out or pathlib.Path("runs/learnability" if v5 else f"runs/learnability_{args.env}")
    args.csv = args.csv or pathlib.Path("docs/results/20k/learnability.csv" if v5 else f"docs/results/learnability_{args.env}.csv")
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    common = [f"scale={SCALE}", f"seed={args.seed}", "progress=false", "logger=csv", f"env={args.env}"]

    random_dir, sac_dir = args.out / f"Random_seed{args.seed}", args.out / f"SAC_seed{args.seed}"
    random_cfg = load_config("Random", [*common, f"run_dir={random_dir}"])
    tasks = list(random_cfg.evaluation.tasks)
    start_run(random_cfg)  # one torch thread, as the study's runs
    ExplorationRun(random_cfg).run()
    ModelFreeRun(load_config("SAC", [*common, *SAC_OVERRIDES, f"run_dir={sac_dir}"])).run()
    varied = args.out / "varied"
    n = mixed_buffer(random_dir, sac_dir, varied, env=random_cfg.env, tasks=tasks)
    logger.info("varied buffer: %d transitions", n)

    rows = [{"budget": "sac_real_env", "updates": "", "sac_hidden": "256x256", "task": r["task"], "episode": r["episode"],
             "return": r["return"], "seconds_per_agent": ""}
            for r in read_rows(sac_dir / "evaluation.csv") if int(r["step"]) == 20_000]
    for name in args.budgets:
        run_dir = args.out / f"budget_{name}"
        run_dir.mkdir(parents=True, exist_ok=True)
        for file in varied.iterdir():
            if file.is_file() and not (run_dir / file.name).exists():
                (run_dir / file.name).write_bytes(file.read_bytes())
        cfg = load_config("Random", [*common, *IN_MODEL_SAC, *BUDGETS[name], f"run_dir={run_dir}", f"evaluation.steps=[{n}]",
                                     "evaluation.episodes=3"])
        start = time.perf_counter()
        done_before = len(read_rows(run_dir / "evaluation.csv"))
        results = EvaluationRun(cfg).run()
        elapsed = time.perf_counter() - start
        new = len(results) - done_before
        timing = run_dir / "seconds_per_agent.txt"
        if new == len(results):  # timed only when every agent of the budget trained in this process
            timing.write_text(f"{elapsed / max(new, 1):.1f}\n")
        pol = cfg.evaluation.policy
        updates = pol.reactive_updates + pol.episodes * pol.horizon * pol.updates_per_step
        hidden = "x".join(str(h) for h in pol.sac.hidden_sizes)
        per_agent = timing.read_text().strip() if timing.exists() else ""
        rows += [{"budget": name, "updates": updates, "sac_hidden": hidden, "task": r["task"], "episode": r["episode"],
                  "return": r["return"], "seconds_per_agent": per_agent} for r in results]
        scores = {t: [float(r["return"]) for r in results if r["task"] == t] for t in tasks}
        logger.info("%s (%d updates, %s): %s", name, updates, hidden,
                    ", ".join(f"{t} {sum(v) / len(v):.1f}" for t, v in scores.items() if v))
    args.csv.parent.mkdir(parents=True, exist_ok=True)
    with open(args.csv, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    logger.info("wrote %s", args.csv)


if __name__ == "__main__":
    main()
