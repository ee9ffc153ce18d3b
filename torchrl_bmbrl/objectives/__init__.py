"""Objectives: TorchRL ``LossModule``s of the library (the world model's training loss)."""

from torchrl_bmbrl.objectives.world_model import WorldModelLoss

__all__ = ["WorldModelLoss"]
