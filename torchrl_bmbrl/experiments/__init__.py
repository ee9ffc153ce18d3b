"""Experiments across runs: Ray sweeps (:mod:`.sweep`), the calibration study
(:mod:`.calibration`), each as schema, measurement and report, and the figures of run dirs
(:mod:`.figures`). The repository's top-level ``studies/`` holds the scripts of the studies
in docs/results/ (one page each); this package is what ``bmbrl sweep``, ``calibrate`` and ``plot`` run."""
