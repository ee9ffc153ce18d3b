"""Explore a real environment with a method and save its buffer (``bmbrl explore``).

Example::

    python recipes/explore.py method=MAX env=panda scale=cpu seed=1
    python recipes/explore.py -m method=LapMCEnt scale=cpu seed=0,1,2   # one run dir per seed
"""

from __future__ import annotations

import logging
import pathlib

import hydra

from torchrl_bmbrl.recipes import exit_status, hydra_run_config

logger = logging.getLogger("torchrl_bmbrl")


def explore(cfg):
    """Runs the exploration of ``cfg`` (the model-free baseline trains and evaluates here), holding
    its run dir's lock (:func:`~torchrl_bmbrl.trainers.run_lock.locked_run_dir`); returns its
    buffer (model-free: its evaluation rows)."""
    from torchrl_bmbrl.trainers.run_lock import locked_run_dir

    with locked_run_dir(cfg.run_dir, command="explore"):
        if cfg.exploration.mode == "model_free":
            from torchrl_bmbrl.trainers.model_free import ModelFreeTrainer

            return ModelFreeTrainer(cfg).run()
        from torchrl_bmbrl.trainers.exploration import ExplorationTrainer

        return ExplorationTrainer(cfg).run()


@hydra.main(config_path=".", config_name="config", version_base="1.3")
def main(composed) -> None:
    cfg = hydra_run_config(composed)
    with exit_status():
        explore(cfg)
    logger.info("buffer: %s", pathlib.Path(cfg.run_dir) / "buffer")


if __name__ == "__main__":
    main()
