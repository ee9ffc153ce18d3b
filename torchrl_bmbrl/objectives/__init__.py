"""Objectives: SAC assembled from TorchRL's ``SACLoss`` with the authors' defaults."""

from torchrl_bmbrl.objectives.sac import SACAgent, SACConfig, make_sac

__all__ = ["SACAgent", "SACConfig", "make_sac"]
