"""Configs: the typed schema of a run (:mod:`.schema`), composing and validating recipes
(:mod:`.recipes`), and the factories that build library objects from config sections
(:mod:`.factories`)."""
