"""AUSE, training/inference time and storage per world model (``bmbrl calibrate``).

Example::

    python recipes/calibrate.py                                      # calibration_quick
    python recipes/calibrate.py --config-name calibration_paper data=runs/LapMCEnt/seed0 device=cuda
    python recipes/calibrate.py +models.EnsDis.kind=ensemble "+models.EnsDis.utilities=[{name: disagreement}]"
"""

from __future__ import annotations

import logging

import hydra

logger = logging.getLogger("torchrl_bmbrl")


@hydra.main(config_path=".", config_name="calibration_quick", version_base="1.3")
def main(composed) -> None:
    from torchrl_bmbrl.configs.recipes import typed_config
    from torchrl_bmbrl.experiments.calibration.command import calibrate
    from torchrl_bmbrl.experiments.calibration.schema import CalibrationConfig, validate_calibration_config
    from torchrl_bmbrl.pipelines.commands import exit_status

    cfg = typed_config(composed, [], CalibrationConfig)
    validate_calibration_config(cfg)
    with exit_status():
        logger.info("\n%s", calibrate(cfg))


if __name__ == "__main__":
    main()
