"""Objectives: TorchRL ``LossModule``s (the world model's training loss) and SAC assembled from
TorchRL's ``SACLoss`` with the authors' defaults."""

from torchrl_bmbrl.objectives.sac import SACAgent, SACConfig, make_sac
from torchrl_bmbrl.objectives.world_model import WorldModelLoss

__all__ = ["SACAgent", "SACConfig", "WorldModelLoss", "make_sac"]
