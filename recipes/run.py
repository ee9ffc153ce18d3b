"""Explore, evaluate, print the table and draw the figure (``bmbrl run``); with the methods of
the config's ``compare`` section alongside.

Example::

    python recipes/run.py                       # the quickstart (about a minute on 2 cores)
    python recipes/run.py scale=cpu             # the quickstart at the CPU study's size
    python recipes/run.py method=MAX env=panda scale=cpu seed=1
"""

from __future__ import annotations

import logging

import hydra

from torchrl_bmbrl.pipelines.commands import exit_status, hydra_run_config, run

logger = logging.getLogger("torchrl_bmbrl")


@hydra.main(config_path=".", config_name="config", version_base="1.3")
def main(composed) -> None:
    cfg = hydra_run_config(composed)
    with exit_status():
        logger.info("\n%s", run(cfg))


if __name__ == "__main__":
    main()
