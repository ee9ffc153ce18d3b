"""AUSE, training/inference time and storage per world model (``bmbrl calibrate``).

Example::

    python recipes/calibrate.py                                      # calibration_quick
    python recipes/calibrate.py --config-name calibration_paper data=runs/LapMCEnt/seed0 device=cuda
    python recipes/calibrate.py +models.EnsDis.kind=ensemble "+models.EnsDis.utilities=[{name: disagreement}]"
"""

from __future__ import annotations

import logging
import time

import hydra

logger = logging.getLogger("torchrl_bmbrl")


def calibrate(cfg) -> str:
    """Runs the calibration of a validated ``cfg``; returns the table and the output paths."""
    from torchrl_bmbrl.trainers.calibration import run_calibration

    start = time.perf_counter()
    result = run_calibration(cfg)
    return f"{result.table}\n\ncsv:    {result.csv_path}\nfigure: {result.figure_path}\nwall time: {time.perf_counter() - start:.0f} s"


@hydra.main(config_path=".", config_name="calibration_quick", version_base="1.3")
def main(composed) -> None:
    from torchrl_bmbrl.trainers.calibration import CalibrationConfig, validate_calibration_config
    from torchrl_bmbrl.trainers.config import typed_config

    from torchrl_bmbrl.recipes import exit_status

    cfg = typed_config(composed, [], CalibrationConfig)
    validate_calibration_config(cfg)
    with exit_status():
        logger.info("\n%s", calibrate(cfg))


if __name__ == "__main__":
    main()
