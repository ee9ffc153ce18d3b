"""What active exploration needs (issue 20, item 4): coverage after 1000 and 2000 real steps
against the policy budget of each fresh agent, for LapMCEnt and MAX at the quickstart's size,
with Random as the line to beat and LapMCEnt without its utility as the control.

Every run is the quickstart's exploration (its model sizes and its two departures from the
authors: the imagined step follows the predictive mean, the stochastic policy acts; see
``studies/stall.py``) for 2000 real steps, with the method's model and utility and one of the
budgets below, into ``<out>/<method>/<budget>/seed<k>``; each also writes the per-agent
diagnostics of ``studies/stall.py`` (``agents.csv``).

``--report`` writes ``<report>/budget.csv`` (per method, budget and step: the SAC updates per
fresh agent, the coverage cells mean ± std over seeds) and ``<report>/budget.png``.
Resumable: finished runs are skipped.

Usage::

    python studies/budget.py --seeds 0 1 2 --out runs/budget [--budgets b40 b100]
    python studies/budget.py --report --out runs/budget --report-dir docs/results
    python studies/budget.py --replot --report-dir docs/results   # the figure again, from budget.csv
"""

from __future__ import annotations

import argparse
import csv
import pathlib
import statistics
import sys

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from stall import run_one  # noqa: E402  (the diagnosed exploration of the stall study)

#: Policy budget per fresh agent: (reactive updates, imagined episodes after 1 random, horizon,
#: actors); with the per-episode schedule an agent makes reactive + episodes × horizon updates.
BUDGETS = {
    "b40": (10, 2, 15, 32),  # below the quickstart's: does even less policy explore more?
    "b100": (20, 4, 20, 32),  # the quickstart's
    "b320": (50, 9, 30, 32),
    "b1050": (100, 19, 50, 64),
    "b2100": (100, 40, 50, 64),
}
METHODS = {
    "LapMCEnt": [],
    "MAX": ["exploration.model.kind=ensemble", "exploration.utility.name=jrd", "exploration.utility.squash=false",
            "exploration.utility.decay=0.1"],
    # The control: LapMCEnt's policy loop with its utility scaled to ~0 (SAC maximises its
    # entropy bonus alone). What LapMCEnt gains over it is the utility's part (docs/results/policy-budget.md).
    "NoUtility": ["exploration.utility.squash_scale=1e-6"],
    "Random": ["exploration.mode=random"],
}


def updates(budget: str) -> int:
    reactive, episodes, horizon, _ = BUDGETS[budget]
    return reactive + episodes * horizon


def overrides(method: str, budget: str) -> list[str]:
    reactive, episodes, horizon, actors = BUDGETS[budget]
    return [
        # The curve was measured with the squash σ(H/100), before the quickstart's σ(H/10).
        "exploration.steps=2000", "evaluation.steps=[2000]", "exploration.utility.squash_temperature=100", *METHODS[method],
        f"exploration.policy.reactive_updates={reactive}", f"exploration.policy.episodes={episodes}",
        f"exploration.policy.horizon={horizon}", f"exploration.policy.num_actors={actors}",
    ]


def cells_at(run_dir: pathlib.Path) -> dict[int, int]:
    with (run_dir / "exploration_metrics.csv").open() as f:
        return {int(r["step"]): int(r["cells"]) for r in csv.DictReader(f)}


def budget_rows(out: pathlib.Path) -> list[dict]:
    """Per method, budget and step: the updates per fresh agent and the cells, mean ± std over seeds."""
    rows = []
    for method in METHODS:
        for budget in BUDGETS if method != "Random" else ["b100"]:
            dirs = [p.parent for p in sorted((out / method / budget).glob("seed*/agents.csv"))]
            for step in (1000, 2000):
                values = [cells_at(d)[step] for d in dirs if step in cells_at(d)]
                if values:
                    rows.append({"method": method, "budget": budget, "updates_per_agent": updates(budget) if method != "Random" else 0,
                                 "step": step, "cells_mean": round(statistics.fmean(values), 2),
                                 "cells_std": round(statistics.pstdev(values), 2), "seeds": len(values),
                                 "per_seed": " ".join(map(str, values))})
    return rows


def plot(rows: list[dict], path: pathlib.Path) -> None:
    """Coverage against the updates per fresh agent, a panel per step, one legend below both
    (sized like ``studies/report.py``'s figures for the docs' column)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(8.4, 3.6), sharey=True)
    for ax, step in zip(axes, (1000, 2000)):
        for colour, method in zip(("C0", "C1", "C2", "k"), METHODS):  # Random: black, the line to beat
            points = [r for r in rows if r["method"] == method and int(r["step"]) == step]
            if not points:
                continue
            seeds = ", ".join(str(r["seeds"]) for r in points)
            if method == "Random":
                mean, std = float(points[0]["cells_mean"]), float(points[0]["cells_std"])
                ax.axhline(mean, color=colour, ls="--", label=f"Random ({seeds} seeds)")
                ax.axhspan(mean - std, mean + std, color=colour, alpha=0.08)
                continue
            ax.errorbar([int(r["updates_per_agent"]) for r in points], [float(r["cells_mean"]) for r in points],
                        yerr=[float(r["cells_std"]) for r in points], marker="o", capsize=3, color=colour,
                        label=f"{method} (seeds: {seeds})")
        ax.set_xscale("log")
        ax.set_xlabel("SAC updates per fresh agent (log)", fontsize=9)
        ax.set_title(f"coverage after {step} real steps", fontsize=10)
        ax.tick_params(labelsize=8)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("occupied coverage cells", fontsize=9)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=2, fontsize=9, frameon=False)
    fig.tight_layout(rect=(0, 0.16, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def report(out: pathlib.Path, report_dir: pathlib.Path) -> None:
    rows = budget_rows(out)
    report_dir.mkdir(parents=True, exist_ok=True)
    plot(rows, report_dir / "budget.png")
    with (report_dir / "budget.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else ["method"])
        writer.writeheader()
        writer.writerows(rows)
    print(f"wrote {report_dir / 'budget.csv'} and {report_dir / 'budget.png'}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("runs/budget"))
    parser.add_argument("--budgets", nargs="+", default=list(BUDGETS), choices=list(BUDGETS))
    parser.add_argument("--report", action="store_true")
    parser.add_argument("--report-dir", type=pathlib.Path, default=pathlib.Path("docs/results"))
    parser.add_argument("--replot", action="store_true", help="only redraw <report-dir>/budget.png from its budget.csv")
    args = parser.parse_args()
    if args.replot:
        with (args.report_dir / "budget.csv").open(newline="") as f:
            plot(list(csv.DictReader(f)), args.report_dir / "budget.png")
        return
    if args.report:
        report(args.out, args.report_dir)
        return
    # Budget by budget, cheap ones first, every seed of a budget before the next: a partial
    # study reports whole points of the curve.
    for budget in args.budgets:
        for seed in args.seeds:
            for method in METHODS:
                if method == "Random" and budget != "b100":
                    continue
                run_one(args.out / method / budget / f"seed{seed}", seed, overrides(method, budget))


if __name__ == "__main__":
    main()
