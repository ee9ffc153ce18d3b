"""A finished sweep's summary: mean and std over seeds per (cell, task, step), and its table."""

from __future__ import annotations

import logging
import pathlib
import statistics
from collections import defaultdict

from torchrl_bmbrl.experiments.sweep.schema import Cell
from torchrl_bmbrl.storage.results import read_rows

logger = logging.getLogger(__name__)


def summarize_sweep(cells: list[Cell], configs: list) -> list[dict]:
    """Per (cell name, task, step): mean and std over seeds of each seed's mean episode return.

    Only complete runs count, so a summary never mixes a finished seed with a partial one.
    """
    per_seed: dict[tuple, list[float]] = defaultdict(list)
    for cell, cfg in zip(cells, configs):
        if not cell_done(cfg):
            continue
        for r in read_rows(cell.run_dir / "evaluation.csv"):
            # Rows of the config's own steps and tasks (an earlier, longer evaluation may have left more).
            if r["method"] == cfg.method and int(r["step"]) in cfg.evaluation.steps and r["task"] in cfg.evaluation.tasks:
                per_seed[(cell.name, cfg.method, cfg.env, r["task"], int(r["step"]), cell.seed)].append(float(r["return"]))
    groups: dict[tuple, list[float]] = defaultdict(list)
    for (name, method, env, task, step, _), values in per_seed.items():
        groups[(name, method, env, task, step)].append(statistics.fmean(values))
    return [
        {"cell": name, "method": method, "env": env, "task": task, "step": step, "mean": statistics.fmean(v),
         "std": statistics.pstdev(v) if len(v) > 1 else 0.0, "seeds": len(v)}
        for (name, method, env, task, step), v in sorted(groups.items())
    ]


def format_sweep_table(summary: list[dict]) -> str:
    """A plain-text table of :func:`summarize_sweep`, one line per (recipe, task, step).

    Example:
        >>> table = format_sweep_table([{"cell": "MAX", "task": "t", "step": 10, "mean": 1.0, "std": 0.5, "seeds": 3}])
        >>> table.splitlines()[1].split()
        ['MAX', 't', '10', '1.00', '0.50', '3']
    """
    lines = [f"{'recipe':<16}{'task':<24}{'step':>7}{'return':>12}{'± std':>10}{'seeds':>7}"]
    for s in summary:
        lines.append(f"{s['cell']:<16}{s['task']:<24}{s['step']:>7}{s['mean']:>12.2f}{s['std']:>10.2f}{s['seeds']:>7}")
    return "\n".join(lines)



def missing_rows(cfg) -> int:
    """How many (step, task, episode) evaluation rows of ``cfg`` its run dir's
    ``evaluation.csv`` lacks (0: the run holds its final results, as ``studies/report.py``
    counts a run complete)."""
    ev = cfg.evaluation
    written = {(int(r["step"]), r["task"], int(r["episode"]))
               for r in read_rows(pathlib.Path(cfg.run_dir) / "evaluation.csv") if r["method"] == cfg.method}
    expected = {(s, t, k) for s in ev.steps for t in ev.tasks for k in range(ev.episodes)}
    return len(expected - written)


def cell_done(cfg) -> bool:
    """Whether ``cfg``'s run dir holds its final results: every evaluation row
    (:func:`missing_rows` is 0), from the same run (the saved ``config.yaml`` has the env,
    method, seed and exploration settings of ``cfg``) and a transition log of at least
    ``exploration.steps`` steps. A run dir of another run is not done: running it fails with the
    explorer's message naming the difference, rather than skipping stale results silently.
    """
    from omegaconf import OmegaConf

    from torchrl_bmbrl.pipelines.exploration import _resumable_part
    from torchrl_bmbrl.storage.transition_log import HEADER, TransitionLog

    run_dir = pathlib.Path(cfg.run_dir)
    if missing_rows(cfg) or not (run_dir / "config.yaml").exists():
        return False
    if _resumable_part(OmegaConf.load(run_dir / "config.yaml")) != _resumable_part(cfg):
        return False
    if (run_dir / HEADER).exists() and len(TransitionLog.open(run_dir, repair=False)) < cfg.exploration.steps:
        return False
    return True
