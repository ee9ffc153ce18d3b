"""Explore, evaluate, print the table and draw the figure (``bmbrl run``); with the methods of
the config's ``compare`` section alongside.

Example::

    python recipes/run.py                       # the quickstart (about a minute on 2 cores)
    python recipes/run.py scale=cpu             # the quickstart at the CPU study's size
    python recipes/run.py method=MAX env=panda scale=cpu seed=1
"""

from __future__ import annotations

import contextlib
import logging
import pathlib
import time

import hydra

from torchrl_bmbrl.recipes import exit_status, hydra_run_config
from torchrl_bmbrl.recipes.evaluate import evaluate
from torchrl_bmbrl.recipes.explore import explore

logger = logging.getLogger("torchrl_bmbrl")


def run(cfg) -> str:
    """Explores, evaluates, plots (with the methods of ``cfg.compare`` alongside), holding the lock
    of every run dir throughout; returns the printed report."""
    from torchrl_bmbrl.trainers.config import comparison_configs
    from torchrl_bmbrl.trainers.plotting import collect_rows, format_coverage, plot_coverage, plot_returns
    from torchrl_bmbrl.trainers.results import format_table, summarize

    from torchrl_bmbrl.trainers.run_lock import locked_run_dir

    start = time.perf_counter()
    configs = [cfg, *comparison_configs(cfg)]
    run_dirs = [pathlib.Path(c.run_dir) for c in configs]
    with contextlib.ExitStack() as locks:
        # Every run dir first, so a second `bmbrl run` stops before any work.
        for run_dir in run_dirs:
            locks.enter_context(locked_run_dir(run_dir, command="run"))
        rows = []
        for c in configs:
            explore(c)
            rows += evaluate(c)
        figure = plot_returns(collect_rows(run_dirs), run_dirs[0] / "returns.png")
        states = plot_coverage(configs, run_dirs[0] / "coverage.png")
    dirs = "\n".join(f"run dir: {d}  (evaluation.csv, summary.csv, exploration_metrics.csv, logs/)" for d in run_dirs)
    return (
        f"{format_table(summarize(rows), score=cfg.evaluation.score)}\n\n"
        f"{format_coverage(configs)}\n\n"
        f"{dirs}\nfigures: {figure}" + (f", {states}" if states else "") + f"\nwall time: {time.perf_counter() - start:.0f} s"
    )


@hydra.main(config_path=".", config_name="config", version_base="1.3")
def main(composed) -> None:
    cfg = hydra_run_config(composed)
    with exit_status():
        logger.info("\n%s", run(cfg))


if __name__ == "__main__":
    main()
