"""Explore a real environment with a method and save its buffer (``bmbrl explore``).

Example::

    python recipes/explore.py method=MAX env=panda scale=cpu seed=1
    python recipes/explore.py -m method=LapMCEnt scale=cpu seed=0,1,2   # one run dir per seed
"""

from __future__ import annotations

import logging
import pathlib

import hydra

from torchrl_bmbrl.pipelines.commands import exit_status, explore, hydra_run_config

logger = logging.getLogger("torchrl_bmbrl")


@hydra.main(config_path=".", config_name="config", version_base="1.3")
def main(composed) -> None:
    cfg = hydra_run_config(composed)
    with exit_status():
        explore(cfg)
    logger.info("buffer: %s", pathlib.Path(cfg.run_dir) / "buffer")


if __name__ == "__main__":
    main()
