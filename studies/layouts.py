"""What the authors' 19-D HalfCheetah changes (issue 32; docs/results/fidelity-3.md).

One layout per ``--env``: the quickstart on seeds 51-53 (``bmbrl run quickstart``: LapMCEnt and
Random, explored, evaluated), and LapMCEnt, MAX and Random explored at ``scale=cpu`` on seeds
0-2 (2000 steps). Every run resumes from its run dir; ``--report`` reads two or more such
folders and prints the tables of docs/results/fidelity-3.md: per seed, the cells, the cells beyond that
seed's Random run, the steps upside down and (quickstart) the task returns at step 1000.

The cells are those of each layout's own coverage grid: the same bins of x velocity, body angle
and angular velocity, where the authors' x velocity is the step average of the torso's
displacement and gymnasium's is MuJoCo's instantaneous one.

Usage::

    python studies/layouts.py --env halfcheetah --out runs/layouts/halfcheetah
    python studies/layouts.py --env halfcheetah_v5 --out runs/layouts/halfcheetah_v5
    python studies/layouts.py --report runs/layouts/halfcheetah_v5 runs/layouts/halfcheetah
"""

from __future__ import annotations

import argparse
import csv
import logging
import pathlib
import statistics

from omegaconf import OmegaConf

from torchrl_bmbrl.configs.recipes import load_config
from torchrl_bmbrl.metrics.coverage import exploration_metrics, get_probe
from torchrl_bmbrl.pipelines import commands
from torchrl_bmbrl.storage.buffers import load_buffer, transitions
from torchrl_bmbrl.storage.results import read_rows

QUICKSTART_SEEDS = (51, 52, 53)
CPU_SEEDS = (0, 1, 2)
CPU_METHODS = ("LapMCEnt", "MAX", "Random")
CPU_CHECKPOINTS = (200, 1000, 2000)

#: The quickstart as this study ran it (issue 32): 1000 steps, each method's own model, the in-model SAC.
QUICKSTART_BEFORE_ISSUE_31 = ["exploration.steps=1000", "evaluation.steps=[1000]", "evaluation.model=method",
                              "evaluation.epochs=60", "evaluation.min_updates=null", "evaluation.solver.kind=sac",
                              "evaluation.solver.penalty=0.0"]

logger = logging.getLogger("layouts")


def run(env: str, out: pathlib.Path) -> None:
    """Runs (or resumes) every run of ``env`` under ``out``."""
    common = ["progress=false", "threads=1", f"env={env}"]
    for seed in QUICKSTART_SEEDS:
        cfg = load_config("quickstart", [*common, *QUICKSTART_BEFORE_ISSUE_31, f"seed={seed}",
                                         f"run_dir={out}/quickstart/${{method}}/seed${{seed}}"])
        commands.start(cfg)
        print(commands.run(cfg), flush=True)
    for seed in CPU_SEEDS:
        for method in CPU_METHODS:
            cfg = load_config(method, [*common, "scale=cpu", f"seed={seed}", f"run_dir={out}/cpu/{method}/seed{seed}"])
            commands.start(cfg)
            commands.explore(cfg)


def _states(run_dir: pathlib.Path):
    return transitions(load_buffer(run_dir))


def _quality(run_dir: pathlib.Path, random_dir: pathlib.Path) -> dict:
    env = OmegaConf.load(run_dir / "config.yaml").env
    reference = get_probe(env).grid.occupied(_states(random_dir)["next", "observation"])
    return exploration_metrics(env, _states(run_dir), reference=reference)


def _cells_at(run_dir: pathlib.Path) -> list[str]:
    with (run_dir / "exploration_metrics.csv").open() as f:
        by_step = {int(r["step"]): r["cells"] for r in csv.DictReader(f)}
    return [by_step.get(step, "–") for step in CPU_CHECKPOINTS]


def report(folders: list[pathlib.Path]) -> str:
    """The markdown tables of the runs under ``folders`` (one layout each)."""
    lines = ["**The quickstart** (1000 steps; returns at step 1000, the mean of 2 real episodes; "
             "beyond: cells the seed's Random run never reached, and for Random those LapMCEnt never reached)", "",
             "| layout | seed | LapMCEnt cells (beyond) | Random cells (beyond) | upside-down steps (LapMCEnt / Random) | "
             "LapMCEnt running / flipping | Random running / flipping |", "|---|---|---|---|---|---|---|"]
    for folder in folders:
        for seed in QUICKSTART_SEEDS:
            lap, rnd = (folder / "quickstart" / m / f"seed{seed}" for m in ("LapMCEnt", "Random"))
            if not (lap / "evaluation.csv").exists() or not (rnd / "evaluation.csv").exists():
                continue
            q_lap, q_rnd = _quality(lap, rnd), _quality(rnd, lap)

            def returns(run_dir):
                rows = read_rows(run_dir / "evaluation.csv")
                kinds = [next(t for t in dict.fromkeys(r["task"] for r in rows) if t.endswith(k)) for k in ("-running", "-flipping")]
                return " / ".join(f"{statistics.mean(float(r['return']) for r in rows if r['task'] == t):.1f}" for t in kinds)

            lines.append(f"| {folder.name} | {seed} | {q_lap['cells']} ({q_lap['beyond']}) | {q_rnd['cells']} ({q_rnd['beyond']}) | "
                         f"{q_lap['upside_down_steps']} / {q_rnd['upside_down_steps']} | {returns(lap)} | {returns(rnd)} |")
    lines += ["", f"**`scale=cpu`, 2000 steps** (cells at steps {' / '.join(map(str, CPU_CHECKPOINTS))}; beyond: cells at 2000 "
              "that the seed's Random run never reached)", "",
              "| layout | method | seed | cells | beyond Random | upside-down steps |", "|---|---|---|---|---|---|"]
    for folder in folders:
        for method in CPU_METHODS:
            for seed in CPU_SEEDS:
                run_dir, random_dir = folder / "cpu" / method / f"seed{seed}", folder / "cpu" / "Random" / f"seed{seed}"
                if not (run_dir / "exploration_metrics.csv").exists() or not (random_dir / "transitions.bin").exists():
                    continue
                quality = _quality(run_dir, random_dir)
                beyond = "–" if method == "Random" else quality["beyond"]
                lines.append(f"| {folder.name} | {method} | {seed} | {' / '.join(_cells_at(run_dir))} | {beyond} | "
                             f"{quality['upside_down_steps']} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="halfcheetah", choices=["halfcheetah", "halfcheetah_v5"])
    parser.add_argument("--out", type=pathlib.Path, default=None, help="default: runs/layouts/<env>")
    parser.add_argument("--report", type=pathlib.Path, nargs="+", help="print the tables of these folders instead")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    if args.report:
        logging.getLogger("torchrl").setLevel(logging.WARNING)
        print(report(args.report), end="")
        return
    run(args.env, args.out or pathlib.Path("runs/layouts") / args.env)


if __name__ == "__main__":
    main()
