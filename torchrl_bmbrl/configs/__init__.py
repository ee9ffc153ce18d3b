"""Configs: the typed schema of a run (:mod:`.schema`, whose dataclasses check themselves:
:mod:`.checks`), the shipped recipe files (:mod:`.options`), composing and validating recipes
(:mod:`.recipes`), and the factories that build and fit models and utilities from config
sections (:mod:`.factories`)."""
