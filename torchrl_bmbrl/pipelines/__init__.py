"""Pipelines: the commands a run is made of (:mod:`.commands`), and the runs they assemble from
configs, solvers, trainers and models: exploring (:mod:`.exploration`), evaluating a buffer
(:mod:`.evaluation`), the model-free baseline (:mod:`.model_free`). Training agents in a model
lives below, in :mod:`torchrl_bmbrl.trainers.in_model`."""

from torchrl_bmbrl._exports import lazy_exports

_exported, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "commands": ["evaluate", "explore", "report", "run"],
        "exploration": ["EnvironmentStepError", "ExplorationRun"],
        "evaluation": ["EvaluationRun"],
        "model_free": ["ModelFreeRun"],
    },
)


def __getattr__(name: str):
    # The in-model training names this package exported before they moved to trainers.in_model:
    # found still, through pipelines.training's FutureWarning.
    if name in ("make_agent", "make_imagined_env", "train_in_model"):
        from torchrl_bmbrl.pipelines import training

        return getattr(training, name)
    return _exported(name)
