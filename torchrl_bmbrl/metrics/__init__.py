"""Metrics, as pure functions of tensors: sparsification curves and AUSE (``docs/metrics.md``),
exploration coverage of a state grid, and the health figures of a Bayesian model at a refit
(``docs/laplace.md``). The calibration-and-cost run of world models that uses them is
:mod:`torchrl_bmbrl.experiments.calibration.measure` (``docs/calibration.md``)."""

from torchrl_bmbrl.metrics.coverage import coverage, exploration_metrics
from torchrl_bmbrl.metrics.health import epistemic_share, model_health, utility_health
from torchrl_bmbrl.metrics.sparsification import SparsificationCurves, ause, sparsification_curves

__all__ = [
    "SparsificationCurves", "ause", "coverage", "epistemic_share", "exploration_metrics", "model_health",
    "sparsification_curves", "utility_health",
]
