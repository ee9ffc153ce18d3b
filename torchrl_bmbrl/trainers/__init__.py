"""Trainers: TorchRL ``Trainer`` subclasses, their hooks and the SAC optimisation stepper."""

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
            "RelabelWithUtility",
            "RenewAgent",
            "SaveSnapshots",
        ],
        "sac": ["SACOptimizationStepper", "make_sac_trainer", "train_policy_in_env"],
    },
)
