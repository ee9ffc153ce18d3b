"""The paper-style figure: task return vs real steps, mean ± std over seeds, one line per method."""

from __future__ import annotations

import pathlib
from collections import defaultdict

from torchrl_bmbrl.storage.results import read_rows
from torchrl_bmbrl.storage.run_files import replace_atomically


def collect_rows(paths: list[str | pathlib.Path]) -> list[dict]:
    """Rows of every ``evaluation.csv`` found in or under ``paths`` (run dirs or CSV files).

    A ``seed`` field is added from the run dir (its ``config.yaml``) or the folder name.
    """
    rows = []
    for path in map(pathlib.Path, paths):
        files = [path] if path.suffix == ".csv" else sorted(path.rglob("evaluation.csv"))
        for f in files:
            for r in read_rows(f):
                rows.append({**r, "seed": str(f.parent)})
    return rows


def plot_returns(rows: list[dict], out: str | pathlib.Path) -> pathlib.Path:
    """Draws one panel per task: for each method, the mean over seeds of the per-seed mean
    return at each step, with a ± std band across seeds (across the episodes when a method
    has a single seed). A task evaluated at a single step is a bar chart instead (one bar per
    method, the ± std as its error bar, the individual scores as dots): a line of one point
    per method shows nothing. Writes a PNG and returns its path.

    Raises:
        ValueError: if there is nothing to plot.

    Example:
        >>> import tempfile
        >>> rows = [{"method": m, "task": "reach", "step": s, "episode": 0, "return": r, "seed": "0"}
        ...         for m, s, r in [("MAX", 500, 1.0), ("MAX", 1000, 2.0), ("Random", 500, 0.5), ("Random", 1000, 0.7)]]
        >>> out = plot_returns(rows, pathlib.Path(tempfile.mkdtemp()) / "returns.png")
        >>> out.name, out.stat().st_size > 0
        ('returns.png', True)
    """
    if not rows:
        raise ValueError("No evaluation rows to plot: expected run dirs holding evaluation.csv.")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    per_seed: dict[tuple, list[float]] = defaultdict(list)
    for r in rows:
        per_seed[(r["task"], r["method"], int(r["step"]), r["seed"])].append(float(r["return"]))
    curves: dict[tuple, dict[int, list[float]]] = defaultdict(lambda: defaultdict(list))
    seeds: dict[tuple, set] = defaultdict(set)
    for (task, method, step, seed), values in per_seed.items():
        seeds[(task, method)].add(seed)
    for (task, method, step, _), values in per_seed.items():
        if len(seeds[(task, method)]) > 1:
            curves[(task, method)][step].append(float(np.mean(values)))
        else:
            curves[(task, method)][step].extend(values)
    tasks = sorted({t for t, _ in curves})
    fig, axes = plt.subplots(1, len(tasks), figsize=(5 * len(tasks), 3.6), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        task_curves = {m: by_step for (t, m), by_step in sorted(curves.items()) if t == task}
        if len({s for by_step in task_curves.values() for s in by_step}) == 1:
            for x, (method, by_step) in enumerate(task_curves.items()):
                (step, values), = by_step.items()
                spread = "seeds" if len(seeds[(task, method)]) > 1 else "episodes"
                ax.bar(x, np.mean(values), yerr=np.std(values), capsize=4, alpha=0.7,
                             label=f"{method} (± std over {spread})")
                ax.plot([x] * len(values), values, "o", color="k", ms=3)
            ax.set_xticks(range(len(task_curves)), list(task_curves))
            ax.axhline(0.0, color="k", lw=0.6)
            ax.set_title(f"{task}, {step} real steps")
            ax.set_ylabel("task return")
            ax.grid(alpha=0.3, axis="y")
            ax.legend(fontsize=8)
            continue
        for (t, method), by_step in sorted(curves.items()):
            if t != task:
                continue
            steps = sorted(by_step)
            mean = np.array([np.mean(by_step[s]) for s in steps])
            std = np.array([np.std(by_step[s]) for s in steps])
            spread = "seeds" if len(seeds[(t, method)]) > 1 else "episodes"
            (line,) = ax.plot(steps, mean, marker="o", label=f"{method} (± std over {spread})")
            ax.fill_between(steps, mean - std, mean + std, color=line.get_color(), alpha=0.2)
        ax.set_title(task)
        ax.set_xlabel("real steps")
        ax.set_ylabel("task return")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    out = pathlib.Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        replace_atomically(out, lambda tmp: fig.savefig(tmp, dpi=120, format=out.suffix.lstrip(".") or "png"))
    finally:
        plt.close(fig)
    return out


def format_coverage(configs) -> str:
    """A plain-text table of each run's exploration quality (:mod:`torchrl_bmbrl.metrics.coverage`):
    occupied cells of the env's grid, the cells beyond every other run of the table, and the
    behaviour counts, from the run dirs' transition logs."""
    import torch

    from torchrl_bmbrl.metrics.coverage import exploration_metrics, get_probe
    from torchrl_bmbrl.storage.buffers import load_buffer, transitions

    data = {}
    for cfg in configs:
        if cfg.exploration.mode != "model_free" and (pathlib.Path(cfg.run_dir) / "transitions.bin").exists():
            data[cfg.method] = (cfg.env, transitions(load_buffer(cfg.run_dir)))
    lines = []
    for method, (env, td) in data.items():
        probe = get_probe(env)
        others = [probe.grid.occupied(o["next", "observation"]) for m, (e, o) in data.items() if m != method and e == env] if probe else []
        reference = torch.unique(torch.cat(others)) if others else None
        quality = exploration_metrics(env, td, reference=reference)
        if not lines:
            names = [k for k in quality if k != "transitions"]
            header = "".join(f"{('beyond others' if k == 'beyond' else k):>20}" for k in names)
            lines.append(f"{'method':<14}{'real steps':>12}{header}")
        lines.append(f"{method:<14}{quality['transitions']:>12}" + "".join(f"{quality[k]:>20}" for k in names))
    if not lines:
        return "coverage: no exploration log"
    grid = get_probe(next(iter(data.values()))[0])
    return f"exploration coverage ({grid.grid if grid else 'no grid'}):\n" + "\n".join(lines)


def format_health(configs) -> str:
    """A plain-text table of each model-based run's health figures at its last refit
    (:mod:`torchrl_bmbrl.metrics.health`, from ``exploration_metrics.csv``); empty when no run
    has refitted."""
    from torchrl_bmbrl.metrics.health import HEALTH_LABELS as columns
    from torchrl_bmbrl.storage.results import METRICS_CSV, read_rows

    lines = []
    for cfg in configs:
        rows = [r for r in read_rows(pathlib.Path(cfg.run_dir) / METRICS_CSV) if r.get("epistemic_share")]
        if not rows:
            continue
        last = max(rows, key=lambda r: int(r["step"]))
        cells = "".join(f"{_number(last.get(k, '')):>20}" for k in columns)
        lines.append(f"{cfg.method:<14}{last['step']:>12}{cells}")
    if not lines:
        return ""
    header = f"{'method':<14}{'refit step':>12}" + "".join(f"{name:>20}" for name in columns.values())
    return "model health at the last refit (exploration_metrics.csv):\n" + "\n".join([header, *lines])


def _number(text: str) -> str:
    try:
        value = float(text)
    except ValueError:
        return "-"
    return "-" if value != value else f"{value:.3g}"


def plot_coverage(configs, out: str | pathlib.Path) -> pathlib.Path | None:
    """Where each run's real states fall: one panel per run (side by side, shared axes), the
    next states of its transition log on the first two axes of its env's coverage grid (for
    HalfCheetah: body angle × x-velocity), coloured by real step, the grid's cells as lines and
    the occupied cells of the full grid in the title. Writes a PNG; ``None`` when no run has a
    log or the env has no coverage grid.

    Args:
        configs: the runs' configs (their ``method``, ``env`` and ``run_dir``).
        out: the PNG to write.

    Example:
        >>> import tempfile, torch
        >>> from types import SimpleNamespace
        >>> from tensordict import TensorDict
        >>> from torchrl_bmbrl.metrics.coverage import ExplorationProbe, GridAxis, StateGrid, register_probe
        >>> from torchrl_bmbrl.storage import TransitionLog
        >>> _ = register_probe("Plane-v0", ExplorationProbe(StateGrid([GridAxis("y", 1, -1.0, 1.0, 4),
        ...                                                            GridAxis("x", 0, -1.0, 1.0, 4)])))
        >>> run = pathlib.Path(tempfile.mkdtemp())
        >>> log = TransitionLog.create(run, TensorDict({("next", "observation"): torch.zeros(2)}, []))
        >>> for k in range(5):
        ...     log.append(TensorDict({("next", "observation"): torch.full((2,), k / 5)}, []))
        >>> plot_coverage([SimpleNamespace(method="MAX", env="Plane-v0", run_dir=str(run))], run / "coverage.png").name
        'coverage.png'
        >>> print(plot_coverage([SimpleNamespace(method="MAX", env="Pendulum-v1", run_dir=str(run))], run / "none.png"))
        None
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from torchrl_bmbrl.metrics.coverage import get_probe
    from torchrl_bmbrl.storage.buffers import load_buffer, transitions

    runs = []
    for cfg in configs:
        probe = get_probe(cfg.env)
        if probe is None or len(probe.grid.axes) < 2 or not (pathlib.Path(cfg.run_dir) / "transitions.bin").exists():
            continue
        runs.append((cfg.method, probe.grid, transitions(load_buffer(cfg.run_dir))["next", "observation"]))
    if not runs:
        return None
    fig, axes = plt.subplots(1, len(runs), figsize=(4.6 * len(runs), 4.0), squeeze=False, sharex=True, sharey=True)
    for ax, (method, grid, states) in zip(axes[0], runs):
        y_axis, x_axis = grid.axes[0], grid.axes[1]
        values = [axis.values(states).numpy() for axis in (x_axis, y_axis)]
        points = ax.scatter(values[0], values[1], c=np.arange(len(states)), s=4, cmap="viridis", alpha=0.7)
        for axis, draw in ((x_axis, ax.axvline), (y_axis, ax.axhline)):
            for edge in np.linspace(axis.low, axis.high, axis.bins + 1):
                draw(edge, color="grey", lw=0.3, alpha=0.5)
        ax.set_xlim(x_axis.low, x_axis.high)
        ax.set_ylim(y_axis.low, y_axis.high)
        ax.set_title(f"{method}: {int(grid.occupied(states).numel())} cells, {len(states)} steps", fontsize=9)
        ax.set_xlabel(x_axis.label)
        ax.set_ylabel(y_axis.label)
    fig.colorbar(points, ax=axes[0].tolist(), label="real step")
    out = pathlib.Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out
