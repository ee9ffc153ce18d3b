"""Configs: the typed schema of a run (:mod:`.schema`, whose dataclasses check themselves:
:mod:`.checks`), the shipped recipe files (:mod:`.options`), composing and validating recipes
(:mod:`.recipes`), the factories that build and fit models and utilities from config
sections (:mod:`.factories`), and the registries of model kinds, utilities and solver kinds
(:mod:`.registry`)."""

from torchrl_bmbrl._exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "recipes": ["ConfigError", "compose_recipe", "load_config", "to_yaml", "validate"],
        "options": ["env_options", "list_recipes", "list_scales"],
        "schema": [
            "DropoutConfig",
            "EnsembleConfig",
            "EvaluationConfig",
            "ExplorationConfig",
            "LaplaceConfig",
            "MPCSolverConfig",
            "PolicyConfig",
            "RunConfig",
            "SACSolverConfig",
            "UtilityConfig",
        ],
        "factories": ["fit_model", "make_model", "make_utility_module"],
        "registry": ["register_model_kind", "register_solver", "register_utility"],
    },
)
