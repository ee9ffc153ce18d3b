"""Metrics, as pure functions of tensors: sparsification curves and AUSE (``docs/metrics.md``)
and exploration coverage of a state grid. The calibration-and-cost run of world models that
uses them is :mod:`torchrl_bmbrl.experiments.calibration.measure` (``docs/calibration.md``)."""

from torchrl_bmbrl.metrics.coverage import coverage, exploration_metrics
from torchrl_bmbrl.metrics.sparsification import SparsificationCurves, ause, sparsification_curves

__all__ = ["SparsificationCurves", "ause", "coverage", "exploration_metrics", "sparsification_curves"]
