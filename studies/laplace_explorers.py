"""Tables the Laplace explorers of ``studies/laplace_explorers.sh``: cells at the last step per
seed, seeds ahead of the no-utility control and of Random (paired by seed), and the health
figures averaged over each run's refits.

Usage::

    python studies/laplace_explorers.py runs/laplace_explorers --out docs/results/evidence4/laplace_explorers.csv
"""

from __future__ import annotations

import argparse
import csv
import math
import pathlib
import statistics

from torchrl_bmbrl.metrics.health import HEALTH_FIELDS
from torchrl_bmbrl.storage.results import read_rows


def run_row(run_dir: pathlib.Path) -> dict | None:
    """The run's last coverage row and its mean health figures; ``None`` while unfinished."""
    rows = read_rows(run_dir / "exploration_metrics.csv")
    covered = [r for r in rows if r.get("cells")]
    if not covered:
        return None
    last = max(covered, key=lambda r: int(r["step"]))
    out = {"step": int(last["step"]), "cells": int(last["cells"]), "upside_down_steps": int(last["upside_down_steps"])}
    for field in HEALTH_FIELDS:
        values = [float(r[field]) for r in rows if r.get(field) not in (None, "") and math.isfinite(float(r[field]))]
        out[field] = statistics.mean(values) if values else math.nan
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("root", type=pathlib.Path)
    parser.add_argument("--out", type=pathlib.Path, default=None)
    args = parser.parse_args()
    rows = []
    for run_dir in sorted(args.root.glob("*/seed*")):
        row = run_row(run_dir)
        if row is not None:
            rows.append({"variant": run_dir.parent.name, "seed": int(run_dir.name[4:]), **row})
    steps = max(r["step"] for r in rows)
    rows = [r for r in rows if r["step"] == steps]  # finished runs only
    cells = {(r["variant"], r["seed"]): r["cells"] for r in rows}
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    print(f"| variant | cells per seed at {steps} | mean | ahead of control | ahead of Random | upside down | "
          "posterior/prior var | epistemic share | utility std / size of the entropy bonus |")
    print("|---|---|---|---|---|---|---|---|---|")
    for variant in variants:
        mine = sorted((r for r in rows if r["variant"] == variant), key=lambda r: r["seed"])
        per_seed = [r["cells"] for r in mine]

        def ahead(other: str) -> str:
            pairs = [(r["cells"], cells[(other, r["seed"])]) for r in mine if (other, r["seed"]) in cells]
            return f"{sum(a > b for a, b in pairs)}/{len(pairs)}" if pairs and other != variant else "-"

        health = [statistics.mean(r[f] for r in mine) for f in ("posterior_shrinkage", "epistemic_share", "utility_to_entropy")]
        print(f"| {variant} | {' / '.join(map(str, per_seed))} | {statistics.mean(per_seed):.1f} | {ahead('control')} | "
              f"{ahead('Random')} | {statistics.mean(r['upside_down_steps'] for r in mine):.0f} | "
              + " | ".join("-" if math.isnan(h) else f"{h:.3g}" for h in health) + " |")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        with args.out.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(sorted(rows, key=lambda r: (r["variant"], r["seed"])))


if __name__ == "__main__":
    main()
