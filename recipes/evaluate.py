"""Score a run's saved buffer on its tasks (``bmbrl evaluate``).

Example::

    python recipes/evaluate.py method=MAX seed=1 "evaluation.steps=[2000,4000]"
"""

from __future__ import annotations

import logging

import hydra

from torchrl_bmbrl.pipelines.commands import exit_status, hydra_run_config, report

logger = logging.getLogger("torchrl_bmbrl")


@hydra.main(config_path=".", config_name="config", version_base="1.3")
def main(composed) -> None:
    cfg = hydra_run_config(composed)
    with exit_status():
        logger.info("\n%s", report(cfg))


if __name__ == "__main__":
    main()
