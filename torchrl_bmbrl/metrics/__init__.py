"""Calibration metrics: sparsification curves and AUSE (see ``docs/metrics.md``)."""

from torchrl_bmbrl.metrics.sparsification import SparsificationCurves, ause, sparsification_curves

__all__ = ["SparsificationCurves", "ause", "sparsification_curves"]
