"""The commands a run is made of: ``explore``, ``evaluate``, ``report`` and ``run``.

``bmbrl explore|evaluate|run`` and the recipe scripts (``recipes/explore.py`` ...) call these;
each holds its run dirs' locks (:func:`~torchrl_bmbrl.storage.run_lock.locked_run_dir`) while
it works, so a second command on the same run dir stops before any work.
"""

from __future__ import annotations

import contextlib
import logging
import pathlib
import sys
import time

from omegaconf import DictConfig

from torchrl_bmbrl.configs.recipes import checked, comparison_configs, require_device, typed_config
from torchrl_bmbrl.configs.schema import RunConfig
from torchrl_bmbrl.storage.results import format_table, read_rows, summarize
from torchrl_bmbrl.storage.run_files import RunWriteError
from torchrl_bmbrl.storage.run_lock import RunDirLockedError, locked_run_dir

logger = logging.getLogger("torchrl_bmbrl")


def start(cfg) -> None:
    """Process-wide settings of a run: torch's CPU threads, and a quiet TorchRL logger.

    Raises:
        ConfigError: for a ``device`` this machine does not have, before any work.
    """
    import torch
    import torchrl  # noqa: F401  (it sets its logger's level on import)

    require_device(cfg)
    if cfg.threads is not None:
        torch.set_num_threads(cfg.threads)
    # TorchRL announces every storage it allocates; keep the report readable.
    if not logging.getLogger("torchrl_bmbrl").isEnabledFor(logging.DEBUG):
        logging.getLogger("torchrl").setLevel(logging.WARNING)


def hydra_run_config(composed: DictConfig) -> DictConfig:
    """What ``@hydra.main`` composed, typed, bound and validated as ``bmbrl`` does (see
    :func:`~torchrl_bmbrl.configs.recipes.load_config`), with the run's torch threads set.

    Raises:
        ConfigError: naming the offending key.
    """
    cfg = checked(typed_config(composed, [], RunConfig))
    start(cfg)
    return cfg


@contextlib.contextmanager
def exit_status():
    """Ends a recipe script as ``bmbrl`` ends: a run dir in use by another command exits with
    status 2, a run file that could not be written (a full disk) with status 1, each with its
    message and no traceback."""
    try:
        yield
    except RunDirLockedError as err:
        logger.error("%s", err)
        sys.exit(2)
    except RunWriteError as err:
        logger.error("%s", err)
        sys.exit(1)


def explore(cfg):
    """Runs the exploration of ``cfg`` (the model-free baseline trains and evaluates here);
    returns its buffer (model-free: its evaluation rows).

    Example:
        >>> from torchrl_bmbrl.configs import load_config
        >>> cfg = load_config("quickstart", ["exploration.steps=1000", "evaluation.steps=[1000]"])
        >>> cfg.exploration.mode, cfg.exploration.steps, cfg.run_dir  # what explore(cfg) would run, and where
        ('active', 1000, 'runs/quickstart/LapMCEnt/seed0')
    """
    with locked_run_dir(cfg.run_dir, command="explore"):
        if cfg.exploration.mode == "model_free":
            from torchrl_bmbrl.pipelines.model_free import ModelFreeRun

            return ModelFreeRun(cfg).run()
        from torchrl_bmbrl.pipelines.exploration import ExplorationRun

        return ExplorationRun(cfg).run()


def evaluate(cfg) -> list[dict]:
    """The evaluation rows of ``cfg``'s run dir, computing the missing ones.

    Example:
        >>> import tempfile
        >>> from torchrl_bmbrl.configs import load_config
        >>> cfg = load_config("SAC", [f"run_dir={tempfile.mkdtemp()}"])  # model-free: evaluated while it trained
        >>> _ = (pathlib.Path(cfg.run_dir) / "evaluation.csv").write_text(
        ...     "step,method,task,episode,return\\n2000,SAC,halfcheetah-running,0,1.5\\n")
        >>> [(row["task"], row["return"]) for row in evaluate(cfg)]
        [('halfcheetah-running', '1.5')]
    """
    with locked_run_dir(cfg.run_dir, command="evaluate"):
        if cfg.exploration.mode == "model_free":
            logger.info("%s is model-free: it was evaluated while training (bmbrl explore).", cfg.method)
            return read_rows(pathlib.Path(cfg.run_dir) / "evaluation.csv")
        from torchrl_bmbrl.pipelines.evaluation import EvaluationRun

        return EvaluationRun(cfg).run()


def report(cfg) -> str:
    """Evaluates ``cfg`` and returns the table of its returns.

    Example:
        >>> import tempfile
        >>> from torchrl_bmbrl.configs import load_config
        >>> cfg = load_config("SAC", [f"run_dir={tempfile.mkdtemp()}"])
        >>> _ = (pathlib.Path(cfg.run_dir) / "evaluation.csv").write_text(
        ...     "step,method,task,episode,return\\n2000,SAC,halfcheetah-running,0,1.5\\n2000,SAC,halfcheetah-running,1,2.5\\n")
        >>> print(report(cfg))
        method        task                       step      return     ± std   n
        SAC           halfcheetah-running        2000        2.00      0.50   2
    """
    return format_table(summarize(evaluate(cfg)), score=cfg.evaluation.score)


def run(cfg) -> str:
    """Explores, evaluates, plots (with the methods of ``cfg.compare`` alongside), holding the lock
    of every run dir throughout; returns the printed report. With ``evaluation.tasks=[]`` (an env
    without registered tasks) it explores only, and reports coverage and health.

    Example:
        >>> from torchrl_bmbrl.configs import load_config
        >>> cfg = load_config("quickstart")
        >>> [(c.method, c.run_dir) for c in [cfg, *comparison_configs(cfg)]]  # the runs run(cfg) would make
        [('LapMCEnt', 'runs/quickstart/LapMCEnt/seed0'), ('Random', 'runs/quickstart/Random/seed0')]
    """
    from torchrl_bmbrl.experiments.figures import collect_rows, format_coverage, format_health, plot_coverage, plot_returns

    begin = time.perf_counter()
    configs = [cfg, *comparison_configs(cfg)]
    run_dirs = [pathlib.Path(c.run_dir) for c in configs]
    with contextlib.ExitStack() as locks:
        # Every run dir first, so a second `bmbrl run` stops before any work.
        for run_dir in run_dirs:
            locks.enter_context(locked_run_dir(run_dir, command="run"))
        rows = []
        scored = bool(cfg.evaluation.tasks)
        for c in configs:
            explore(c)
            if scored:
                rows += evaluate(c)
        figures = [plot_returns(collect_rows(run_dirs), run_dirs[0] / "returns.png")] if scored else []
        states = plot_coverage(configs, run_dirs[0] / "coverage.png")
    figures += [states] if states else []
    files = "evaluation.csv, summary.csv, exploration_metrics.csv, logs/" if scored else "exploration_metrics.csv, logs/"
    dirs = "\n".join(f"run dir: {d}  ({files})" for d in run_dirs)
    health = format_health(configs)
    table = format_table(summarize(rows), score=cfg.evaluation.score) if scored else "evaluation.tasks=[]: explored only."
    return (
        f"{table}\n\n{format_coverage(configs)}\n\n" + (f"{health}\n\n" if health else "") +
        f"{dirs}\n" + (f"figures: {', '.join(map(str, figures))}\n" if figures else "") +
        f"wall time: {time.perf_counter() - begin:.0f} s"
    )
