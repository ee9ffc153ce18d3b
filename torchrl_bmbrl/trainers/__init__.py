"""Trainers: TorchRL ``Trainer`` subclasses, their hooks, the SAC optimisation stepper, and
training a fresh SAC policy inside a world model (:mod:`.in_model`)."""

from torchrl_bmbrl._exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "exploration": ["ExplorationRecorder", "ExplorationTrainer"],
        "hooks": [
            "AppendTransitions",
            "EvaluateTasks",
            "ExplorationPolicy",
            "RandomActions",
            "RefitWorldModel",
            "Replan",
            "SaveSnapshots",
            "next_observation",
        ],
        "in_model": [
            "PolicyConfig",
            "make_agent",
            "make_imagined_env",
            "relabel",
            "task_relabel",
            "train_in_model",
            "train_reactive",
        ],
        "sac": ["SACOptimizationStepper", "make_sac_trainer", "train_policy_in_env"],
    },
)
