"""A simulator that blows up mid-run: a NaN observation at one real step of an exploration.

Runs the recipe's exploration twice from fresh run dirs, once clean and once with the real env
returning a NaN observation at step ``--fault-at`` (an
:class:`~torchrl_bmbrl.envs.faults.InjectNonFinite` appended to the run's env), and checks what
the faulty run kept: the full step count with no gap, the transitions before the fault equal to
the clean run's, the fault counted once in ``exploration_metrics.csv`` and ``env_faults.csv``,
and no non-finite number in any file of its run dir (each read as the library reads it; a file
of a kind it does not know is reported as unchecked).

Usage::

    OMP_NUM_THREADS=1 python studies/env_fault_trial.py --out docs/results/reliability/env_fault_trial.csv
    python studies/env_fault_trial.py --recipe quickstart --steps 1000 --fault-at 300
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import math
import pathlib
import re
import tempfile
import time

import torch
import yaml

from torchrl_bmbrl.configs.recipes import load_config
from torchrl_bmbrl.envs.faults import InjectNonFinite
from torchrl_bmbrl.pipelines.exploration import ExplorationRun
from torchrl_bmbrl.storage.results import FAULTS_CSV, METRICS_CSV, read_rows
from torchrl_bmbrl.storage.run_files import write_csv
from torchrl_bmbrl.storage.snapshot import read_snapshot
from torchrl_bmbrl.storage.transition_log import DATA, TransitionLog

logger = logging.getLogger("env_fault_trial")


def _numbers(value):
    if isinstance(value, dict):
        for v in value.values():
            yield from _numbers(v)
    elif isinstance(value, (list, tuple)):
        for v in value:
            yield from _numbers(v)
    elif isinstance(value, torch.Tensor):
        if value.is_floating_point():
            yield from value.reshape(-1).tolist()
    elif isinstance(value, float):
        yield value


def non_finite_files(run_dir: pathlib.Path) -> tuple[list[str], list[str]]:
    """The files (a CSV's columns) of ``run_dir`` that hold a non-finite number, and the files it
    could not read as a known kind (then scanned as text for ``nan`` / ``inf`` words)."""
    found, unchecked = set(), []
    for path in sorted(p for p in run_dir.rglob("*") if p.is_file()):
        name = str(path.relative_to(run_dir))
        if name.startswith("buffer/"):
            continue  # read whole below
        if name == DATA:
            data = TransitionLog.open(run_dir, repair=False).read()
            values = [v for v in data.values(True, True)]
        elif path.suffix == ".pt":
            values = [torch.load(path, weights_only=True)]
        elif path.suffix == ".csv":
            # Every row, the first too: the logger's scalar CSVs have no header.
            rows = list(csv.reader(path.open(newline="")))
            for row in rows:
                for j, cell in enumerate(row):
                    try:
                        number = float(cell)
                    except ValueError:
                        continue  # text: a name, or the fault's description in env_faults.csv
                    if not math.isfinite(number):
                        found.add(f"{name}:{rows[0][j] if j < len(rows[0]) else j}")
            continue
        elif path.suffix == ".jsonl":
            values = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
        elif path.suffix == ".json" or name == "run.lock":
            text = path.read_text()
            values = [json.loads(text)] if text else []
        elif path.suffix in (".yaml", ".yml"):
            values = [yaml.safe_load(path.read_text())]
        else:
            unchecked.append(name)
            if re.search(r"(?i)\b(nan|inf|infinity)\b", path.read_text(errors="replace")):
                found.add(name)
            continue
        if not all(math.isfinite(x) for x in _numbers(values)):
            found.add(name)
    if (run_dir / "buffer").exists():
        if not all(math.isfinite(x) for x in _numbers(list(read_snapshot(run_dir / "buffer").values(True, True)))):
            found.add("buffer")
    return sorted(found), unchecked


def explore(run_dir: pathlib.Path, cfg_args: list[str], fault_at: int | None) -> tuple[ExplorationRun, float]:
    run = ExplorationRun(load_config(cfg_args[0], [f"run_dir={run_dir}", *cfg_args[1:]]))
    if fault_at is not None:
        run.env.append_transform(InjectNonFinite([fault_at]))
    start = time.perf_counter()
    run.run()
    return run, time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--recipe", default="quickstart")
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--fault-at", type=int, default=300, help="the real step whose observation is NaN")
    parser.add_argument("--overrides", nargs="*", default=[])
    parser.add_argument("--work", type=pathlib.Path, default=None, help="where the run dirs go (default: a temp dir)")
    parser.add_argument("--out", type=pathlib.Path, default=None)
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(name)s: %(message)s")
    work = args.work or pathlib.Path(tempfile.mkdtemp(prefix="env_fault_trial_"))
    cfg_args = [args.recipe, f"exploration.steps={args.steps}", f"evaluation.steps=[{args.steps}]", "progress=false",
                *args.overrides]
    _, clean_s = explore(work / "clean", cfg_args, None)
    run, faulty_s = explore(work / "faulty", cfg_args, args.fault_at)
    faulty, clean = work / "faulty", work / "clean"
    log, reference = TransitionLog.open(faulty, repair=False).read(), TransitionLog.open(clean, repair=False).read()
    metrics = read_rows(faulty / METRICS_CSV)
    bad, unchecked = non_finite_files(faulty)
    clean_bad, _ = non_finite_files(clean)
    k = args.fault_at
    row = {
        "recipe": args.recipe, "steps": args.steps, "fault_at": k, "injected_at": " ".join(map(str, run.env.transform[-1].injected)),
        "steps_logged": len(log), "steps_contiguous": bool(torch.equal(log["step"], torch.arange(len(log)))),
        "faults_in_metrics_csv": metrics[-1]["env_faults"], "faults_csv_rows": len(read_rows(faulty / FAULTS_CSV)),
        "env_faults_by_snapshot": " ".join(f"{r['step']}:{r['env_faults']}" for r in metrics if r.get("env_faults")),
        "fault_entries": " | ".join(r["entries"] for r in read_rows(faulty / FAULTS_CSV)),
        "before_fault_equal_clean": bool(torch.equal(log["observation"][:k], reference["observation"][:k])),
        # The refused step ended the episode: the next transition starts from a reset.
        "reset_after_fault": not bool(torch.equal(log["observation"][k], log["next", "observation"][k - 1])),
        "files_checked": sum(1 for p in faulty.rglob("*") if p.is_file()), "files_unchecked": " ".join(unchecked),
        "non_finite_files": " ".join(bad) or "none", "clean_non_finite_files": " ".join(clean_bad) or "none",
        "cells_clean": read_rows(clean / METRICS_CSV)[-1]["cells"], "cells_faulty": metrics[-1]["cells"],
        "clean_s": round(clean_s, 1), "faulty_s": round(faulty_s, 1),
    }
    for name, value in row.items():
        print(f"{name}: {value}")
    print(f"run dirs: {work}")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        write_csv(args.out, [row], fields=list(row))


if __name__ == "__main__":
    main()
