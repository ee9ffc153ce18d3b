"""Tables and figures of the CPU study (docs/results.md) from its run dirs.

Reads every ``<study>/<method>/seed<k>`` run dir (its ``config.yaml``, ``transitions.bin`` and
``evaluation.csv``) and writes into ``--out`` (default ``docs/results``):

- ``coverage.csv``: per env, method and real step, the occupied cells of the env's coverage
  grid (``torchrl_bmbrl.metrics.coverage``), the cells no Random run of that env reached by
  then (``beyond_random``) and the behaviour counts, as mean ± std over seeds;
- ``returns.csv``: per method, task and step, the task score (each seed's mean over its real
  episodes), mean ± std over seeds;
- ``heldout_error.csv``: each method's evaluation model (its last evaluation step) scored on
  every method's buffers: the mean per-transition MAE of the mean next state in raw units, and
  the median transition's MAE in units of each dim's std over the env's buffers (robust to the
  Panda's contact-force spikes), mean ± std over the model's seeds (a model fitted on a wider buffer should predict others' better);
- ``coverage.png`` and ``returns.png``: the same as figures;
- ``configs/<recipe>.yaml``: the resolved config of each recipe's runs (the seed-0 one);
- ``tables.md``: the tables at the last step, in Markdown.

Usage::

    python studies/report.py runs/study_cpu --out docs/results
"""

from __future__ import annotations

import argparse
import csv
import pathlib
import statistics
from collections import defaultdict

import torch
from omegaconf import OmegaConf

from torchrl_bmbrl.metrics.coverage import exploration_metrics, get_probe
from torchrl_bmbrl.storage.buffers import load_buffer, transitions
from torchrl_bmbrl.storage.results import read_rows
from torchrl_bmbrl.studies.figures import collect_rows, plot_returns


def runs(study: pathlib.Path) -> list[dict]:
    """The study's complete runs: every evaluation row written (runs still going are left out)."""
    out = []
    for config in sorted(study.glob("*/seed*/config.yaml")):
        cfg = OmegaConf.load(config)
        ev = cfg.evaluation
        written = {(int(r["step"]), r["task"], int(r["episode"])) for r in read_rows(config.parent / "evaluation.csv")}
        expected = {(s, t, k) for s in ev.steps for t in ev.tasks for k in range(ev.episodes)}
        if not expected <= written:
            print(f"incomplete, left out: {config.parent} ({len(expected - written)} evaluation rows missing)")
            continue
        out.append({"dir": config.parent, "method": cfg.method, "env": cfg.env, "seed": int(cfg.seed),
                    "mode": cfg.exploration.mode, "save_every": int(cfg.exploration.save_every)})
    return out


def mean_std(values: list[float]) -> tuple[float, float]:
    return statistics.fmean(values), statistics.pstdev(values) if len(values) > 1 else 0.0


def coverage_rows(all_runs: list[dict]) -> list[dict]:
    states, steps = {}, defaultdict(set)
    for run in all_runs:
        if run["mode"] == "model_free" or not (run["dir"] / "transitions.bin").exists():
            continue
        data = transitions(load_buffer(run["dir"]))
        states[run["method"], run["env"], run["seed"]] = data
        steps[run["env"]].update(range(run["save_every"], len(data) + 1, run["save_every"]))
    out = []
    for env in sorted(steps):
        probe = get_probe(env)
        if probe is None:
            continue
        for step in sorted(steps[env]):
            # Random's reference: every cell any Random run of this env had reached by this step.
            random_cells = [probe.grid.occupied(d["next", "observation"][:step]) for (m, e, _), d in states.items()
                            if e == env and m.endswith("Random") and len(d) >= step]
            reference = torch.unique(torch.cat(random_cells)) if random_cells else None
            per_method = defaultdict(list)
            for (method, e, seed), data in sorted(states.items()):
                if e == env and len(data) >= step:
                    per_method[method].append(exploration_metrics(env, data[:step], reference=reference))
            for method, metrics in sorted(per_method.items()):
                row = {"env": env, "method": method, "step": step, "seeds": len(metrics)}
                for key in metrics[0]:
                    if key != "transitions":
                        row[f"{key}_mean"], row[f"{key}_std"] = mean_std([m[key] for m in metrics])
                out.append(row)
    return out


def return_rows(all_runs: list[dict]) -> list[dict]:
    per_seed = defaultdict(list)
    for run in all_runs:
        for r in read_rows(run["dir"] / "evaluation.csv"):
            per_seed[r["method"], r["task"], int(r["step"]), run["seed"]].append(float(r["return"]))
    grouped = defaultdict(list)
    for (method, task, step, _), values in per_seed.items():
        grouped[method, task, step].append(statistics.fmean(values))
    return [{"method": m, "task": t, "step": s, "seeds": len(v), "mean": mean_std(v)[0], "std": mean_std(v)[1]}
            for (m, t, s), v in sorted(grouped.items())]


def evaluation_model(run: dict, step: int, data):
    """The run's evaluation model at ``step``: loaded from ``evaluation_model_<step>.pt``, or
    fitted again on the first ``step`` transitions when the file is missing."""
    from torchrl_bmbrl.configs.factories import make_model
    from torchrl_bmbrl.configs.recipes import load_config
    from torchrl_bmbrl.pipelines.evaluation import evaluation_model_config
    from torchrl_bmbrl.pipelines.planning import fit_model

    cfg = load_config(run["dir"] / "config.yaml", ["progress=false"])
    model_cfg = evaluation_model_config(cfg)
    model = make_model(model_cfg, data["observation"].shape[-1], data["action"].shape[-1])
    path = run["dir"] / f"evaluation_model_{step}.pt"
    if path.exists():
        model.load_state_dict(torch.load(path, weights_only=True)["model"])
    else:
        fit_model(model, data[:step], model_cfg, seed=cfg.seed + step)
    return model


def heldout_error_rows(all_runs: list[dict]) -> list[dict]:
    """Per env: each method's evaluation model (at its last evaluation step, per seed) scored on
    every method's buffers: the per-transition MAE of the mean next state in raw units, averaged
    over the buffer's transitions, then mean ± std over the model's seeds."""
    buffers, models = {}, {}
    for run in all_runs:
        if run["mode"] == "model_free" or not (run["dir"] / "transitions.bin").exists():
            continue
        data = transitions(load_buffer(run["dir"]))
        buffers[run["env"], run["method"], run["seed"]] = data
        steps = sorted(int(p.stem.rsplit("_", 1)[1]) for p in run["dir"].glob("evaluation_model_*.pt"))
        step = steps[-1] if steps else len(data)
        models[run["env"], run["method"], run["seed"]] = evaluation_model(run, step, data)
    out = []
    # Raw MAE is dominated by the widest dims (e.g. the Panda's joint torques on contact); the
    # standardised MAE divides each dim by its std over all of the env's buffers, floored at
    # 1e-3 so that a dim that never moved (the Panda's block: noise of 2e-6) does not dominate.
    scale = {env: torch.cat([d["next", "observation"] for (e, _, _), d in buffers.items() if e == env]).std(0).clamp_min(1e-3)
             for env in {e for e, _, _ in buffers}}
    pairs = defaultdict(list)
    for (env, method, seed), model in models.items():
        for (env_b, method_b, _), data in buffers.items():
            if env_b == env:
                with torch.no_grad():
                    error = (model.predict_moments(data["observation"], data["action"]).loc - data["next", "observation"]).abs()
                # The median transition: a few contact spikes in the Panda's forces (10^5) make
                # the mean follow one transition.
                pairs[env, method, method_b, seed].append((error.mean(-1).mean().item(), (error / scale[env]).mean(-1).median().item()))
    per_seed = defaultdict(list)
    for (env, method, method_b, seed), values in pairs.items():
        per_seed[env, method, method_b].append(tuple(statistics.fmean(v) for v in zip(*values)))
    for (env, method, method_b), values in sorted(per_seed.items()):
        raw, standardised = zip(*values)
        out.append({"env": env, "model_of": method, "buffer_of": method_b, "seeds": len(values),
                    "mae_mean": mean_std(raw)[0], "mae_std": mean_std(raw)[1],
                    "median_std_mae_mean": mean_std(standardised)[0], "median_std_mae_std": mean_std(standardised)[1]})
    return out


def write_csv(rows: list[dict], path: pathlib.Path) -> None:
    fields = list(dict.fromkeys(k for r in rows for k in r))
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows({k: (f"{v:.4g}" if isinstance(v, float) else v) for k, v in r.items()} for r in rows)


def plot_coverage(rows: list[dict], path: pathlib.Path) -> None:
    """Occupied cells and cells beyond Random vs real steps, one panel pair per env."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [(env, field) for env in sorted({r["env"] for r in rows}) for field in ("cells", "beyond")]
    fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 3.8), squeeze=False)
    for ax, (env, field) in zip(axes[0], panels):
        lines = defaultdict(list)
        for r in rows:
            if r["env"] == env and f"{field}_mean" in r:
                lines[r["method"]].append((r["step"], r[f"{field}_mean"], r[f"{field}_std"]))
        for method, points in sorted(lines.items()):
            x, y, s = zip(*sorted(points))
            (line,) = ax.plot(x, y, marker="o", markersize=3, label=method)
            ax.fill_between(x, [a - b for a, b in zip(y, s)], [a + b for a, b in zip(y, s)], color=line.get_color(), alpha=0.15)
        ax.set_title(f"{env}: {'occupied cells' if field == 'cells' else 'cells no Random run reached'}", fontsize=9)
        ax.set_xlabel("real steps")
        ax.set_ylabel("cells (mean ± std over seeds)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def markdown_tables(cov: list[dict], ret: list[dict], heldout: list[dict]) -> str:
    """The last step of each table as Markdown, for docs/results.md."""
    lines = []
    for env in sorted({r["env"] for r in cov}):
        rows = [r for r in cov if r["env"] == env]
        last = max(r["step"] for r in rows)
        rows = [r for r in rows if r["step"] == last]
        keys = [k[:-5] for k in rows[0] if k.endswith("_mean")]
        lines += [f"**{env}, coverage after {last} real steps** (mean ± std over seeds)", "",
                  "| method | seeds | " + " | ".join(keys) + " |", "|---|---|" + "---|" * len(keys)]
        for r in sorted(rows, key=lambda r: -r["cells_mean"]):
            lines.append(f"| {r['method']} | {r['seeds']} | " + " | ".join(
                f"{r[k + '_mean']:.1f} ± {r[k + '_std']:.1f}" if k + "_mean" in r else "–" for k in keys) + " |")
        lines.append("")
    for task in sorted({r["task"] for r in ret}):
        rows = [r for r in ret if r["task"] == task]
        steps = sorted({r["step"] for r in rows})
        lines += [f"**{task}, task score** (each seed's mean over its real episodes; mean ± std over seeds)", "",
                  "| method | seeds | " + " | ".join(f"{s} steps" for s in steps) + " |", "|---|---|" + "---|" * len(steps)]
        by_method = defaultdict(dict)
        for r in rows:
            by_method[r["method"]][r["step"]] = r
        for method, by_step in sorted(by_method.items(), key=lambda kv: -kv[1][max(kv[1])]["mean"]):
            seeds = max(r["seeds"] for r in by_step.values())
            lines.append(f"| {method} | {seeds} | " + " | ".join(
                f"{by_step[s]['mean']:.2f} ± {by_step[s]['std']:.2f}" if s in by_step else "–" for s in steps) + " |")
        lines.append("")
    for env in sorted({r["env"] for r in heldout}):
        rows = [r for r in heldout if r["env"] == env]
        models, buffers = sorted({r["model_of"] for r in rows}), sorted({r["buffer_of"] for r in rows})
        cell = {(r["model_of"], r["buffer_of"]): r["median_std_mae_mean"] for r in rows}
        lines += [f"**{env}, prediction error of each method's evaluation model (rows) on each method's buffer "
                  "(columns)**: the median transition's MAE in units of each dim's std, mean over seeds; the "
                  "diagonal is in-sample", "",
                  "| model of \\ buffer of | " + " | ".join(buffers) + " | mean off-diagonal |", "|---|" + "---|" * (len(buffers) + 1)]
        for m in models:
            off = [cell[m, b] for b in buffers if b != m and (m, b) in cell]
            mean_off = f"{statistics.fmean(off):.3f}" if off else "–"
            lines.append(f"| {m} | " + " | ".join(f"{cell[m, b]:.3f}" if (m, b) in cell else "–" for b in buffers)
                         + f" | {mean_off} |")
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> None:
    import logging

    import torchrl  # noqa: F401  (sets its logger's level on import; keep the report readable)

    logging.getLogger("torchrl").setLevel(logging.WARNING)
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("study", type=pathlib.Path)
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("docs/results"))
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    all_runs = runs(args.study)
    cov, ret = coverage_rows(all_runs), return_rows(all_runs)
    write_csv(cov, args.out / "coverage.csv")
    write_csv(ret, args.out / "returns.csv")
    heldout = heldout_error_rows(all_runs)
    write_csv(heldout, args.out / "heldout_error.csv")
    (args.out / "tables.md").write_text(markdown_tables(cov, ret, heldout))
    # The resolved config of each method's runs (the seeds differ only in `seed` and `run_dir`).
    (args.out / "configs").mkdir(exist_ok=True)
    for run in sorted(all_runs, key=lambda r: -r["seed"]):
        (args.out / "configs" / f"{run['dir'].parent.name}.yaml").write_text((run["dir"] / "config.yaml").read_text())
    if cov:
        plot_coverage(cov, args.out / "coverage.png")
    if ret:
        plot_returns(collect_rows([run["dir"] for run in all_runs]), args.out / "returns.png")
    print(f"{len(all_runs)} runs: {args.out / 'coverage.csv'}, {args.out / 'returns.csv'}, figures in {args.out}")


if __name__ == "__main__":
    main()
