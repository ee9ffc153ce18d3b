"""The calibration study's outputs: the CSV, the printed table and the sparsification figure."""

from __future__ import annotations

import dataclasses
import logging
import pathlib

from torchrl_bmbrl.experiments.calibration.schema import VARIANTS, CalibrationRow
from torchrl_bmbrl.storage.run_files import replace_atomically
from torchrl_bmbrl.storage.run_files import write_csv as write_csv_file

logger = logging.getLogger(__name__)


# --- outputs -----------------------------------------------------------------------------------
def write_csv(rows: list[CalibrationRow], path: pathlib.Path) -> pathlib.Path:
    """Writes one line per row, columns named as the :class:`CalibrationRow` fields."""
    write_csv_file(path, [dataclasses.asdict(row) for row in rows], fields=[f.name for f in dataclasses.fields(CalibrationRow)])
    return path


def _count(n: int) -> str:
    return f"{n / 1e6:.2f}M" if n >= 1e6 else f"{n / 1e3:.1f}k" if n >= 1e3 else str(n)


def format_calibration_table(rows: list[CalibrationRow], *, source: str = "") -> str:
    """The paper's table as plain text: AUSE (both variants), times, stored parameters (both counts).

    The notes under the table name the error space, the split, what the inference columns
    time, and the data of each model (``source``, when given, replaces that last note).

    Example:
        >>> row = CalibrationRow(model="MAX", kind="ensemble", utility="jrd", data="runs/MAX/seed0",
        ...     ause_gustafsson=0.1, ause_authors=0.05, train_time_s=12.0, inference_time_s=6e-3,
        ...     inference_transitions=2000, batch_inference_time_s=1e-3, inference_batch=128,
        ...     stored_parameters_authors=2_000_000, stored_parameters=2_000_000, mean_error=0.3,
        ...     error_space="raw", num_train=18000, num_test=2000)
        >>> print(format_calibration_table([row]).splitlines()[2])  # doctest: +NORMALIZE_WHITESPACE
        MAX  jrd  0.1000  0.0500  12.00  6.00e-03  1.00e-03  2.00M (2000000)  2.00M (2000000)
    """
    if not rows:
        return "(no rows)"
    first = rows[0]
    header = ["Method", "Utility", "AUSE gustafsson", "AUSE authors", "Training (s)",
              f"Inference (s/{first.inference_transitions} test)", f"Inference (s/{first.inference_batch})",
              "Stored (authors)", "Stored (ours)"]
    body = [
        [r.model, r.utility, f"{r.ause_gustafsson:.4f}", f"{r.ause_authors:.4f}", f"{r.train_time_s:.2f}",
         f"{r.inference_time_s:.2e}", f"{r.batch_inference_time_s:.2e}",
         f"{_count(r.stored_parameters_authors)} ({r.stored_parameters_authors})",
         f"{_count(r.stored_parameters)} ({r.stored_parameters})"]
        for r in rows
    ]
    widths = [max(len(line[i]) for line in [header, *body]) for i in range(len(header))]
    fmt = lambda line: "  ".join(cell.ljust(w) for cell, w in zip(line, widths)).rstrip()  # noqa: E731
    lines = [fmt(header), "  ".join("-" * w for w in widths), *map(fmt, body)]
    notes = [
        f"error: per-transition MAE of the mean prediction ({first.error_space} units), "
        f"train {first.num_train} / test {first.num_test} transitions",
        "AUSE: trapezoid areas over the curve points (np.trapz); 'authors' = the authors' variant",
        f"inference: median s to predict and score all {first.inference_transitions} test transitions "
        f"(the paper's column); s/{first.inference_batch}: one batch",
        "stored: authors = weights + S^2 (full subnet covariance); ours = weights + S + S(S+1)/2 "
        "(subnet MAP and Cholesky factor); equal for ensembles and dropout",
    ]
    if source:
        notes.append(f"data: {source}")
    else:
        by_data: dict[str, list[str]] = {}
        for r in rows:
            models = by_data.setdefault(r.data, [])
            if r.model not in models:
                models.append(r.model)
        if len(by_data) == 1:
            notes.append(f"data: {first.data}")
        else:
            notes.extend(f"data of {', '.join(models)}: {data}" for data, models in by_data.items())
    return "\n".join(lines + [""] + notes)


def plot_sparsification(curves: dict, path: pathlib.Path) -> pathlib.Path:
    """One panel per AUSE variant: each model × utility curve (solid) and its model's oracle (dashed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(VARIANTS), figsize=(6 * len(VARIANTS), 4.5), squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    models = list(dict.fromkeys(model for model, _ in curves))
    styles = ["-", "-.", ":", (0, (5, 1, 1, 1, 1, 1))]
    for ax, variant in zip(axes[0], VARIANTS):
        for m, model in enumerate(models):
            # One colour per model; its utilities differ by line style, its oracle is dashed
            # (the oracle depends on the model's errors only).
            color = colors[m % len(colors)]
            own = [(u, by_variant[variant]) for (name, u), by_variant in curves.items() if name == model]
            for k, (utility, c) in enumerate(own):
                ax.plot(c.fractions.cpu(), c.model.cpu(), color=color, linestyle=styles[k % len(styles)],
                        label=f"{model} / {utility} (AUSE {c.ause:.3f})")
            oracle = own[0][1]
            ax.plot(oracle.fractions.cpu(), oracle.oracle.cpu(), color=color, linestyle="--", alpha=0.7,
                    label=f"{model} oracle")
        ax.set_title({"gustafsson": "Gustafsson et al. (normalised RMSE of the kept points)",
                      "authors": "authors' variant (share of the total error left)"}[variant], fontsize=10)
        ax.set_xlabel("fraction of the most uncertain test transitions removed")
        ax.set_ylabel("normalised RMSE" if variant == "gustafsson" else "remaining error share")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    try:
        replace_atomically(path, lambda tmp: fig.savefig(tmp, dpi=120, format="png"))
    finally:
        plt.close(fig)
    return path
