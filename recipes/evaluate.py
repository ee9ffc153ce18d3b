"""Score a run's saved buffer on its tasks (``bmbrl evaluate``).

Example::

    python recipes/evaluate.py method=MAX seed=1 "evaluation.steps=[2000,4000]"
"""

from __future__ import annotations

import logging
import pathlib

import hydra

from torchrl_bmbrl.recipes import exit_status, hydra_run_config

logger = logging.getLogger("torchrl_bmbrl")


def evaluate(cfg) -> list[dict]:
    """The evaluation rows of ``cfg``'s run dir, computing the missing ones, holding the run dir's
    lock (:func:`~torchrl_bmbrl.trainers.run_lock.locked_run_dir`)."""
    from torchrl_bmbrl.trainers.run_lock import locked_run_dir

    with locked_run_dir(cfg.run_dir, command="evaluate"):
        if cfg.exploration.mode == "model_free":
            logger.info("%s is model-free: it was evaluated while training (bmbrl explore).", cfg.method)
            from torchrl_bmbrl.trainers.results import read_rows

            return read_rows(pathlib.Path(cfg.run_dir) / "evaluation.csv")
        from torchrl_bmbrl.trainers.evaluation import EvaluationTrainer

        return EvaluationTrainer(cfg).run()


def report(cfg) -> str:
    """Evaluates ``cfg`` and returns the table of its returns."""
    from torchrl_bmbrl.trainers.results import format_table, summarize

    return format_table(summarize(evaluate(cfg)), score=cfg.evaluation.score)


@hydra.main(config_path=".", config_name="config", version_base="1.3")
def main(composed) -> None:
    cfg = hydra_run_config(composed)
    with exit_status():
        logger.info("\n%s", report(cfg))


if __name__ == "__main__":
    main()
