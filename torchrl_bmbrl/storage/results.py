"""A run's result CSVs: evaluation rows, their summary and table, and per-step metric rows.

``evaluation.csv`` has one row per scored real episode (``step, method, task, episode,
return``), appended as episodes finish, so an interrupted evaluation resumes;
``summary.csv`` aggregates it per (method, task, step); ``exploration_metrics.csv`` has one row
per exploration snapshot and per refit (coverage, and the model's health figures,
:mod:`torchrl_bmbrl.metrics.health`); ``model_hyperparameters.csv`` one row per refit of a Laplace model
(the ``prior_precision`` and ``noise_std`` it carries on, :func:`carried_hyperparameters`);
``env_faults.csv`` one row per real step the exploration refused because the env returned a
non-finite value (``step, fault, entries``).

Example:
    >>> rows = [{"method": "m", "task": "t", "step": 10, "episode": k, "return": r}
    ...         for k, r in enumerate([1.0, 3.0])]
    >>> summarize(rows)[0]["mean"], summarize(rows)[0]["sum_of_best"]
    (2.0, 4.0)
"""

from __future__ import annotations

import csv
import io
import logging
import pathlib
from typing import Sequence

import torch

from torchrl_bmbrl.storage.run_files import append_text, write_csv, write_text

logger = logging.getLogger(__name__)

__all__ = [
    "CSV_FIELDS", "FAULTS_CSV", "FAULT_FIELDS", "HYPERPARAMETERS_CSV", "METRICS_CSV", "append_rows", "carried_hyperparameters",
    "format_table", "read_rows", "rename_legacy_tasks", "summarize", "write_metrics_row", "write_summary",
]

CSV_FIELDS = ("step", "method", "task", "episode", "return")
#: Per refit, the Laplace hyperparameters the exploration carries on (its fitted λ and 5·σ).
HYPERPARAMETERS_CSV = "model_hyperparameters.csv"
#: Per snapshot and per refit of an exploration: coverage and the model's health figures.
METRICS_CSV = "exploration_metrics.csv"
#: Per real step an exploration refused (the env returned a non-finite observation or reward).
FAULTS_CSV = "env_faults.csv"
#: Its columns: the log index the step would have had, the run's count of faults with it, and
#: the offending entries (``next.observation[3]=nan``).
FAULT_FIELDS = ("step", "fault", "entries")


def append_rows(path: pathlib.Path, rows: list[dict], *, fields: Sequence[str] = CSV_FIELDS) -> None:
    """Appends rows to the CSV at ``path`` (with a header if it is new), in one write: a failed
    append (a full disk) is cut back off, so the file always ends on a whole row. ``fields``: the
    columns (default: the evaluation's)."""
    out = io.StringIO(newline="")
    writer = csv.DictWriter(out, fieldnames=fields)
    if not path.exists() or path.stat().st_size == 0:
        writer.writeheader()
    writer.writerows(rows)
    append_text(path, out.getvalue())


def read_rows(path: pathlib.Path) -> list[dict]:
    """The rows of a CSV (an empty list if it does not exist).

    A last line without its newline was cut short (a kill or a full disk mid-write, before this
    library wrote each row in one write): it is left out, so it is computed again.

    Example:
        >>> import tempfile
        >>> path = pathlib.Path(tempfile.mkdtemp()) / "evaluation.csv"
        >>> _ = path.write_text("step,return\\n10,1.5\\n20,2.")  # the last row was cut short
        >>> read_rows(path), read_rows(path.with_name("absent.csv"))
        ([{'step': '10', 'return': '1.5'}], [])
    """
    if not path.exists():
        return []
    with path.open(newline="") as f:
        text = f.read()
    if text and not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]
    return list(csv.DictReader(io.StringIO(text, newline="")))


def rename_legacy_tasks(run_dir: str | pathlib.Path) -> int:
    """Gives a run dir saved on gymnasium's 17-D HalfCheetah before it became ``env=halfcheetah_v5``
    its tasks' names of today (``halfcheetah-running`` -> ``halfcheetah_v5-running``, ...: the
    old names now belong to the authors' 19-D env), in ``evaluation.csv``, ``summary.csv`` and
    ``config.yaml`` (each replaced atomically, ``config.yaml`` last, so a cut-short upgrade is
    redone) and in the model-free baseline's ``buffer_<task>`` folders. Any other run dir is
    left as it is.

    Returns:
        The number of evaluation rows renamed.
    """
    from omegaconf import OmegaConf

    # The envs import torch and gymnasium's MuJoCo registry: only when a run dir is upgraded.
    from torchrl_bmbrl.envs.halfcheetah_v5 import ENV_ID, LEGACY_TASK_NAMES

    run_dir = pathlib.Path(run_dir)
    config_path = run_dir / "config.yaml"
    if not config_path.exists():
        return 0
    cfg = OmegaConf.load(config_path)
    tasks = list(OmegaConf.select(cfg, "evaluation.tasks", default=None) or [])
    if cfg.get("env") != ENV_ID or not any(t in LEGACY_TASK_NAMES for t in tasks):
        return 0
    renamed = 0
    for name in ("evaluation.csv", "summary.csv"):
        path = run_dir / name
        rows = read_rows(path)
        if not rows:
            continue
        for row in rows:
            renamed += name == "evaluation.csv" and row["task"] in LEGACY_TASK_NAMES
            row["task"] = LEGACY_TASK_NAMES.get(row["task"], row["task"])
        write_csv(path, rows, fields=list(rows[0]))
    for old, new in LEGACY_TASK_NAMES.items():  # the model-free baseline's buffer per task
        if (run_dir / f"buffer_{old}").is_dir() and not (run_dir / f"buffer_{new}").exists():
            (run_dir / f"buffer_{old}").rename(run_dir / f"buffer_{new}")
    cfg.evaluation.tasks = [LEGACY_TASK_NAMES.get(t, t) for t in tasks]
    write_text(config_path, OmegaConf.to_yaml(cfg))
    logger.info("%s holds gymnasium's 17-D HalfCheetah: its tasks are now named %s (%d rows).",
                                     run_dir, sorted(LEGACY_TASK_NAMES.values()), renamed)
    return renamed


def write_metrics_row(path: pathlib.Path, row: dict, *, merge: bool = False, trailing: Sequence[str] = ()) -> None:
    """Writes ``row`` into the CSV at ``path``, replacing the rows of its step and later ones
    (a resumed run recomputes them).

    Keyword Args:
        merge: keep the other columns of the row of the same step: several writers (a refit's
            health figures, a snapshot's coverage) fill one row per step.
        trailing: columns that go after every other, whichever writer came first.

    Example:
        >>> import tempfile
        >>> path = pathlib.Path(tempfile.mkdtemp()) / "metrics.csv"
        >>> write_metrics_row(path, {"step": 100, "cells": 7})
        >>> write_metrics_row(path, {"step": 100, "shrinkage": 0.5}, merge=True)
        >>> read_rows(path)
        [{'step': '100', 'cells': '7', 'shrinkage': '0.5'}]
    """
    kept = read_rows(path)
    same = [r for r in kept if int(r["step"]) == row["step"]] if merge else []
    rows = [r for r in kept if int(r["step"]) < row["step"]]
    rows.append({**same[-1], **row} if same else row)
    fields = dict.fromkeys(k for r in rows for k in r)
    write_csv(path, rows, fields=[*(k for k in fields if k not in trailing), *(k for k in trailing if k in fields)])


def carried_hyperparameters(run_dir: pathlib.Path, step: int) -> dict[str, float] | None:
    """The Laplace ``{prior_precision, noise_std}`` of the exploration's last refit before real
    step ``step`` (the authors' evaluation model reads them from the buffer saved at ``step``,
    before that step's refit), or ``None`` when the run fitted no Laplace model by then.

    Example:
        >>> import tempfile
        >>> d = pathlib.Path(tempfile.mkdtemp())
        >>> for s, p in ((200, 3.0), (300, 4.0)):
        ...     write_metrics_row(d / HYPERPARAMETERS_CSV, {"step": s, "prior_precision": p, "noise_std": 0.5})
        >>> carried_hyperparameters(d, 300), carried_hyperparameters(d, 200)
        ({'prior_precision': 3.0, 'noise_std': 0.5}, None)
    """
    rows = [r for r in read_rows(pathlib.Path(run_dir) / HYPERPARAMETERS_CSV) if int(r["step"]) < step]
    if not rows:
        return None
    last = max(rows, key=lambda r: int(r["step"]))
    return {"prior_precision": float(last["prior_precision"]), "noise_std": float(last["noise_std"])}


def summarize(rows: list[dict]) -> list[dict]:
    """Mean, std, count and sum of the episode scores per (method, task, step).

    The sum is the authors' Panda score (``sum_of_best``): each episode's score is its best
    reward there, summed over the episodes.

    Example:
        >>> rows = [{"method": "m", "task": "t", "step": "10", "episode": k, "return": r} for k, r in enumerate(["1", "3"])]
        >>> summarize(rows)  # rows as read_rows gives them: strings
        [{'method': 'm', 'task': 't', 'step': 10, 'mean': 2.0, 'std': 1.0, 'n': 2, 'sum_of_best': 4.0}]
    """
    groups: dict[tuple, list[float]] = {}
    for r in rows:
        groups.setdefault((r["method"], r["task"], int(r["step"])), []).append(float(r["return"]))
    out = []
    for (method, task, step), values in sorted(groups.items()):
        t = torch.tensor(values, dtype=torch.float64)
        out.append({"method": method, "task": task, "step": step, "mean": t.mean().item(),
                    "std": t.std(unbiased=False).item(), "n": len(values), "sum_of_best": t.sum().item()})
    return out


def write_summary(rows: list[dict], path: pathlib.Path) -> list[dict]:
    """Writes :func:`summarize` of ``rows`` to ``path``; returns it."""
    summary = summarize(rows)
    write_csv(path, summary, fields=("method", "task", "step", "mean", "std", "n", "sum_of_best"))
    return summary


def format_table(summary: list[dict], *, score: str = "mean") -> str:
    """A plain-text table of the summary, one line per (method, task, step).

    Args:
        score: ``"mean"`` (mean ± std over episodes) or ``"sum_of_best"`` (the sum over
            episodes, the authors' Panda score), shown after the mean.

    Example:
        >>> summary = [{"method": "MAX", "task": "running", "step": 500, "mean": 2.0, "std": 1.0, "n": 2, "sum_of_best": 4.0}]
        >>> print(format_table(summary))
        method        task                       step      return     ± std   n
        MAX           running                     500        2.00      1.00   2
    """
    extra = score == "sum_of_best"
    lines = [f"{'method':<14}{'task':<24}{'step':>7}{'return':>12}{'± std':>10}{'n':>4}" + (f"{'sum_of_best':>13}" if extra else "")]
    for s in summary:
        line = f"{s['method']:<14}{s['task']:<24}{s['step']:>7}{s['mean']:>12.2f}{s['std']:>10.2f}{s['n']:>4}"
        lines.append(line + (f"{s['sum_of_best']:>13.2f}" if extra else ""))
    return "\n".join(lines)
