"""Sweeps: a grid of recipes x seeds, one Ray task per cell (``bmbrl sweep``): what a sweep is
(:mod:`.schema`), running it (:mod:`.scheduler`), its summary (:mod:`.report`)."""
