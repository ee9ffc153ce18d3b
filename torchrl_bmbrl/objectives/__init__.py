"""Objectives: the world model's training loss (a TorchRL ``LossModule``) and the fast path of
SAC v1's loss (``SACLoss``'s math on plain tensors)."""

from torchrl_bmbrl.objectives.fused_sac import FusedSACv1Loss
from torchrl_bmbrl.objectives.world_model import WorldModelLoss

__all__ = ["FusedSACv1Loss", "WorldModelLoss"]
