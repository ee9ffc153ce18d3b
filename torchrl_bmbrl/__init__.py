"""Bayesian model-based reinforcement learning with active exploration, on TorchRL."""

__version__ = "0.1.0"
