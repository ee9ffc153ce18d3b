"""Pipelines: the commands a run is made of (:mod:`.commands`), and the procedures they assemble
from trainers, agents and models: training agents in a model (:mod:`.training`), evaluating a buffer
(:mod:`.evaluation`), the model-free baseline (:mod:`.model_free`)."""

from torchrl_bmbrl._exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "commands": ["evaluate", "explore", "report", "run"],
        "exploration": ["EnvironmentStepError", "ExplorationRun"],
        "evaluation": ["EvaluationRun"],
        "model_free": ["ModelFreeRun"],
        "training": ["make_agent", "make_imagined_env", "train_in_model"],
    },
)
