"""Sweeps: a grid of recipes x seeds, one Ray task per cell (``bmbrl sweep``).

Every cell ``(recipe, seed)`` is one run (exploration, then evaluation) in its own run dir,
``<sweep_dir>/<name>/seed<k>`` with ``name`` the recipe (``Panda_<recipe>`` with ``env=panda``),
the layout of ``studies/cpu_study.sh``, so ``studies/report.py`` and ``bmbrl plot`` read a
sweep dir as they read a study.

- **Validated first.** Every cell's config is composed and validated before Ray starts: a bad
  recipe or override fails at once, naming it.
- **Idempotent.** A cell is done when its ``evaluation.csv`` holds every (step, task, episode)
  its config asks for (the criterion of ``studies/report.py``), of the same run, with every real
  step (:func:`cell_done`); done cells are skipped, so rerunning a sweep completes only what is
  missing.
- **Resumable.** A task whose worker dies (SIGKILL, a lost node) or whose environment fails
  (:class:`~torchrl_bmbrl.pipelines.exploration.EnvironmentStepError`) is retried up to
  ``max_retries`` times; the retry reruns the same run dir, which resumes from its transition
  log and skips the evaluation rows already written.
- **State.** ``<sweep_dir>/sweep.csv`` has one row per cell (see :data:`STATE_FIELDS`),
  rewritten whenever a cell changes; each attempt of a task appends a line (pid, host, time) to
  ``<run_dir>/sweep_attempts.jsonl``, which is how the driver sees that a task started, on any
  node, provided the run dirs are on storage every node and the driver share.
- **Results.** ``<sweep_dir>/summary.csv`` (per recipe, task and step: mean ± std over seeds of
  each seed's mean return; the rows of other sweeps into the same dir are kept), ``<sweep_dir>/returns.png``
  (:func:`~torchrl_bmbrl.experiments.figures.plot_returns`,
  the figure of ``bmbrl plot <sweep_dir>``) and :func:`format_sweep_table`.

Ray is imported only here, lazily: install it with ``pip install -e .[ray]``.

Example::

    from torchrl_bmbrl.experiments.sweep.report import format_sweep_table
    from torchrl_bmbrl.experiments.sweep.scheduler import run_sweep

    result = run_sweep(["LapMCEnt", "Random"], seeds=[0, 1, 2], overrides=["scale=cpu"],
                       sweep_dir="runs/sweep", num_cpus=1, jobs=2)
    print(format_sweep_table(result.summary))
"""

from __future__ import annotations

import json
import logging
import os
import pathlib
import socket
import time
import uuid

from torchrl_bmbrl.configs.recipes import load_config
from torchrl_bmbrl.experiments.sweep.report import cell_done, summarize_sweep
from torchrl_bmbrl.experiments.sweep.schema import (
    ATTEMPTS,
    INSTALL_HINT,
    STATE_FIELDS,
    SUMMARY_FIELDS,
    Cell,
    RayMissingError,
    SweepResult,
    make_cells,
    parse_seeds,
)
from torchrl_bmbrl.storage.loggers import draws_live
from torchrl_bmbrl.storage.results import read_rows
from torchrl_bmbrl.storage.run_files import append_text, write_csv

logger = logging.getLogger(__name__)
#: How long a cell's task waits for its run dir's lock before failing (see :func:`run_cell`).
LOCK_WAIT_S = 10.0


def _attempts(run_dir: pathlib.Path, sweep_id: str) -> list[dict]:
    path = pathlib.Path(run_dir) / ATTEMPTS
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            record = json.loads(line)
        except json.JSONDecodeError:  # a line torn by a kill mid-write
            continue
        if record.get("sweep") == sweep_id:
            out.append(record)
    return out


def run_cell(recipe: str, overrides: tuple[str, ...], *, sweep_id: str, num_cpus: float, log_file: str) -> dict:
    """Runs one cell (exploration, then evaluation), in a Ray worker or in-process.

    Records the attempt first (``sweep_attempts.jsonl``: pid, host, time), so the driver sees it
    running and a killed attempt is counted; sets torch's threads to the task's CPUs; logs to
    ``log_file``. Rerunning it on the same run dir resumes (transition log, evaluation rows).
    """
    import torch

    cfg = load_config(recipe, list(overrides))
    run_dir = pathlib.Path(cfg.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    start_time = time.time()
    append_text(run_dir / ATTEMPTS, json.dumps({"sweep": sweep_id, "pid": os.getpid(), "host": socket.gethostname(), "time": start_time}) + "\n")
    torch.set_num_threads(cfg.threads or max(1, int(num_cpus)))
    package_logger = logging.getLogger("torchrl_bmbrl")
    handler = logging.FileHandler(log_file)
    handler.setFormatter(logging.Formatter("%(asctime)s %(name)s: %(message)s"))
    level = package_logger.level
    package_logger.addHandler(handler)
    package_logger.setLevel(logging.INFO)
    try:
        from torchrl_bmbrl.pipelines.commands import evaluate, explore, start
        from torchrl_bmbrl.storage.run_lock import locked_run_dir

        # One writer per run dir: a retry whose killed attempt is still exiting waits a moment;
        # a stale worker still running (a partitioned node) makes the cell fail, naming it.
        with locked_run_dir(run_dir, command="sweep", wait_s=LOCK_WAIT_S):
            start(cfg)
            logger.info("cell %s seed %s: pid %d on %s, %d torch threads", recipe, cfg.seed, os.getpid(),
                        socket.gethostname(), torch.get_num_threads())
            explore(cfg)
            evaluate(cfg)
        logger.info("cell %s seed %s: done in %.0f s", recipe, cfg.seed, time.time() - start_time)
    finally:
        package_logger.removeHandler(handler)
        package_logger.setLevel(level)
        handler.close()
    return {"host": socket.gethostname(), "pid": os.getpid(), "finished": time.time()}


def read_state(path: str | pathlib.Path) -> dict[str, dict]:
    """The rows of a ``sweep.csv`` by cell (``<name>/seed<k>``); empty if there is none."""
    return {r["cell"]: r for r in read_rows(pathlib.Path(path))}


def _write_state(path: pathlib.Path, rows: dict[str, dict]) -> None:
    # Whole: readers (a `watch cat`, a second driver) never see half a file.
    write_csv(path, rows.values(), fields=STATE_FIELDS, extrasaction="ignore")


def _import_ray():
    try:
        import ray
    except ImportError:
        raise RayMissingError(INSTALL_HINT) from None
    return ray


class _Display:
    """The live count of queued / running / done / failed cells: a tqdm bar on a terminal, and
    a log line whenever the counts change (what a ``ray job logs -f`` shows; the only record
    when the output is not a terminal, where a bar would keep every redraw)."""

    def __init__(self, total: int, *, enabled: bool):
        from tqdm import tqdm

        self.bar = tqdm(total=total, desc="sweep", unit="cell", disable=not (enabled and draws_live()), dynamic_ncols=True)
        self.last = None

    def update(self, counts: dict) -> None:
        finished = counts["done"] + counts["failed"] + counts["skipped"]
        self.bar.n = finished
        self.bar.set_postfix_str(", ".join(f"{k} {v}" for k, v in counts.items()), refresh=True)
        if counts != self.last:
            logger.info("sweep: %s", ", ".join(f"{k} {v}" for k, v in counts.items()))
            self.last = dict(counts)

    def close(self) -> None:
        self.bar.close()


def run_sweep(
    recipes: list[str],
    *,
    seeds,
    overrides: list[str] | tuple[str, ...] = (),
    sweep_dir: str | pathlib.Path = "runs/sweep",
    address: str | None = None,
    num_cpus: float = 1,
    num_gpus: float = 0,
    jobs: int | None = None,
    max_retries: int = 3,
    progress: bool = True,
    poll_s: float = 1.0,
) -> SweepResult:
    """Runs every (recipe, seed) cell not yet complete as a Ray task; returns the state of all.

    Args:
        recipes: recipe names (``bmbrl recipes``) or YAML paths.

    Keyword Args:
        seeds: a list, or a spec such as ``"0-4"`` (:func:`parse_seeds`).
        overrides: ``key=value`` overrides applied to every cell (``env=panda``, ``scale=cpu``).
        sweep_dir: where the run dirs, ``sweep.csv``, ``summary.csv``, ``returns.png`` and
            ``logs/`` go. On a cluster: a path every node sees (shared storage).
        address: the Ray cluster (``"auto"``, ``"ray://head:10001"``); ``None``: ``RAY_ADDRESS``
            if set, else a local Ray instance. An already initialised Ray session is reused.
        num_cpus, num_gpus: the resources of each run; torch uses ``num_cpus`` threads.
        jobs: at most this many tasks at once (``None``: as many as the cluster's resources allow).
        max_retries: retries of a task whose worker died or whose environment failed.
        progress: a live tqdm bar (the counts are logged either way).
        poll_s: how often the driver refreshes the counts.

    Raises:
        RayMissingError: Ray is not installed.
        ConfigError: a bad recipe or override (before Ray starts), naming the recipe.

    Example:
        >>> cells = make_cells(["quickstart"], parse_seeds("0"), ["scale=cpu"], sweep_dir="runs/sweep")
        >>> [(cell.key, cfg.threads, cfg.progress) for cell, cfg in cells]  # what each Ray task would run
        [('quickstart/seed0', 1, False)]
        >>> run_sweep(["quickstart"], seeds="0-4", overrides=["seed=3"])  # refused before Ray starts
        Traceback (most recent call last):
            ...
        ValueError: Override 'seed=3': a sweep sets seed itself (--seeds, --sweep-dir).
    """
    ray = _import_ray()
    seeds = parse_seeds(seeds)
    if jobs is not None and jobs < 1:
        raise ValueError(f"--jobs {jobs}: expected at least 1 concurrent task.")
    if max_retries < 0:
        raise ValueError(f"--max-retries {max_retries}: expected 0 or more.")
    if num_cpus <= 0 or num_gpus < 0:
        raise ValueError(f"--num-cpus {num_cpus} / --num-gpus {num_gpus}: expected a positive CPU count and GPUs >= 0.")
    sweep_start = time.perf_counter()
    pairs = make_cells(recipes, seeds, overrides, sweep_dir=sweep_dir, num_cpus=num_cpus, num_gpus=num_gpus)
    cells, configs = [c for c, _ in pairs], [cfg for _, cfg in pairs]
    logger.info("sweep: %d cells validated in %.1f s", len(cells), time.perf_counter() - sweep_start)
    sweep_dir = pathlib.Path(sweep_dir).resolve()
    (sweep_dir / "logs").mkdir(parents=True, exist_ok=True)
    state_path = sweep_dir / "sweep.csv"
    previous = read_state(state_path)
    state = dict(previous)  # cells of earlier sweeps into the same dir keep their rows
    todo = []
    for cell, cfg in zip(cells, configs):
        row = {"cell": cell.key, "recipe": cell.recipe, "seed": cell.seed, "run_dir": str(cell.run_dir),
               "status": "queued", "attempts": 0, "wall_s": "", "host": "", "started": "", "finished": "", "error": ""}
        if cell_done(cfg):
            old = previous.get(cell.key, {})
            row.update({k: old.get(k, "") for k in ("attempts", "wall_s", "host", "started", "finished")}, status="skipped")
            logger.info("skip %s: %s holds its final results", cell.key, cell.run_dir)
        else:
            todo.append(cell)
        state[cell.key] = row
    _write_state(state_path, state)

    if todo:
        owns_ray = not ray.is_initialized()
        if owns_ray:
            # Workers' output goes to each cell's log; the driver shows the counts.
            ray_start = time.perf_counter()
            ray.init(address=address, log_to_driver=False)
            logger.info("sweep: Ray up in %.1f s, resources %s", time.perf_counter() - ray_start, ray.cluster_resources())
        try:
            _run_tasks(ray, todo, [c.key for c in cells], state, state_path, num_cpus=num_cpus, num_gpus=num_gpus, jobs=jobs,
                       max_retries=max_retries, progress=progress, poll_s=poll_s, sweep_dir=sweep_dir)
        finally:
            _write_state(state_path, state)
            if owns_ray:
                ray.shutdown()

    summary = summarize_sweep(cells, configs)
    # Another sweep into the same dir (e.g. the same methods with env=panda) keeps its rows and
    # its curves: the dir's summary and figure cover every cell of sweep.csv.
    names = {c.name for c in cells}
    kept = [r for r in read_rows(sweep_dir / "summary.csv") if r["cell"] not in names]
    if summary or kept:
        write_csv(sweep_dir / "summary.csv", [*kept, *summary], fields=SUMMARY_FIELDS, extrasaction="ignore")
    complete = [c.run_dir for c, cfg in zip(cells, configs) if cell_done(cfg)]
    keys = {c.key for c in cells}
    complete += [pathlib.Path(r["run_dir"]) for k, r in state.items() if k not in keys and r["status"] in ("done", "skipped")]
    figure = None
    if complete:
        from torchrl_bmbrl.experiments.figures import collect_rows, plot_returns

        rows = collect_rows([d for d in complete if d.exists()])
        figure = plot_returns(rows, sweep_dir / "returns.png") if rows else None
    return SweepResult(sweep_dir, [state[c.key] for c in cells], summary, figure, time.perf_counter() - sweep_start)


def _run_tasks(ray, todo, keys, state, state_path, *, num_cpus, num_gpus, jobs, max_retries, progress, poll_s, sweep_dir):
    from torchrl_bmbrl.pipelines.exploration import EnvironmentStepError

    sweep_id = uuid.uuid4().hex
    # Ray retries a dead worker (SIGKILL, OOM killer, lost node) by itself; of the exceptions,
    # only an environment failure is worth retrying: the data is intact and a fresh simulator
    # usually steps again. A config or data error would fail the same way every time.
    task = ray.remote(run_cell).options(
        num_cpus=num_cpus, num_gpus=num_gpus, max_retries=max_retries, retry_exceptions=[EnvironmentStepError],
    )
    waiting = list(todo)
    pending: dict = {}
    display = _Display(len(keys), enabled=progress)
    limit = jobs or len(todo)
    try:
        while waiting or pending:
            while waiting and len(pending) < limit:
                cell = waiting.pop(0)
                log_file = str(sweep_dir / "logs" / f"{cell.name}_seed{cell.seed}.log")
                ref = task.remote(cell.recipe, cell.overrides, sweep_id=sweep_id, num_cpus=num_cpus, log_file=log_file)
                pending[ref] = cell
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=poll_s)
            changed = False
            for ref in ready:
                cell = pending.pop(ref)
                row = state[cell.key]
                try:
                    out = ray.get(ref)
                    row.update(status="done", host=out["host"], error="")
                    finished = out["finished"]
                    logger.info("done %s", cell.key)
                except ray.exceptions.RayError as err:
                    message = str(err).strip().splitlines()
                    row.update(status="failed", error=message[-1][:500] if message else type(err).__name__)
                    finished = time.time()
                    logger.error("failed %s after %s attempts: %s (log: %s)", cell.key, row["attempts"], row["error"],
                                 sweep_dir / "logs" / f"{cell.name}_seed{cell.seed}.log")
                _update_attempts(row, cell, sweep_id)
                row["finished"] = _stamp(finished)
                if row["started"]:
                    row["wall_s"] = f"{finished - _attempts(cell.run_dir, sweep_id)[0]['time']:.1f}"
                changed = True
            for cell in pending.values():
                row = state[cell.key]
                before = (row["status"], row["attempts"])
                _update_attempts(row, cell, sweep_id)
                if row["attempts"]:
                    row["status"] = "running"
                changed |= before != (row["status"], row["attempts"])
            if changed:
                _write_state(state_path, state)
            counts = {s: 0 for s in ("queued", "running", "done", "failed", "skipped")}
            for key in keys:
                counts[state[key]["status"]] += 1
            display.update(counts)
    except BaseException:
        for ref, cell in pending.items():  # Ctrl-C: stop the tasks too; a rerun resumes them from their logs
            ray.cancel(ref, force=True)
            state[cell.key]["status"] = "cancelled"
        raise
    finally:
        display.close()


def _update_attempts(row: dict, cell: Cell, sweep_id: str) -> None:
    attempts = _attempts(cell.run_dir, sweep_id)
    row["attempts"] = len(attempts)
    if attempts:
        row["started"] = _stamp(attempts[0]["time"])
        row["host"] = row["host"] or attempts[-1]["host"]


def _stamp(t: float) -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(t))
