"""Studies across runs: Ray sweeps (:mod:`.sweep`), the calibration study (:mod:`.calibration`),
each as schema, measurement and report, and the figures of run dirs (:mod:`.figures`)."""
