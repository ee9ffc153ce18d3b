"""The calibration study (``bmbrl calibrate``): its config (:mod:`.schema`), the measurement
(:mod:`.measure`), its outputs (:mod:`.report`) and the command (:mod:`.command`)."""
