"""Experiments across runs: Ray sweeps (:mod:`.sweep`), the calibration study
(:mod:`.calibration`), each as schema, measurement and report, and the figures of run dirs
(:mod:`.figures`). The repository's top-level ``studies/`` holds the scripts of the studies
in docs/results/ (one page each); this package is what ``bmbrl sweep``, ``calibrate`` and ``plot`` run."""

from torchrl_bmbrl._exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "sweep.scheduler": ["run_sweep"],
        "calibration.measure": ["run_calibration"],
        "calibration.schema": ["load_calibration_config"],
        "figures": ["plot_coverage", "plot_returns"],
    },
)
