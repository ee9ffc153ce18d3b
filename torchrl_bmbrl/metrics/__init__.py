"""Calibration metrics: sparsification curves and AUSE (see ``docs/metrics.md``), and the
calibration-and-cost run of world models (see ``docs/calibration.md``)."""

from torchrl_bmbrl.metrics.calibration import (
    CalibrationConfig,
    CalibrationResult,
    CalibrationRow,
    load_calibration_config,
    run_calibration,
)
from torchrl_bmbrl.metrics.sparsification import SparsificationCurves, ause, sparsification_curves

__all__ = [
    "CalibrationConfig",
    "CalibrationResult",
    "CalibrationRow",
    "SparsificationCurves",
    "ause",
    "load_calibration_config",
    "run_calibration",
    "sparsification_curves",
]
