"""Bayesian world models: ``(s, a) ↦`` N Gaussians over the next state."""

from torchrl_bmbrl.models.base import BayesianWorldModel, GaussianPrediction, PredictiveMoments
from torchrl_bmbrl.models.dropout import MCDropout
from torchrl_bmbrl.models.ensemble import DeepEnsemble
from torchrl_bmbrl.models.laplace import SubnetLaplace
from torchrl_bmbrl.models.networks import EnsembleLinear, GaussianMLP
from torchrl_bmbrl.models.normalizer import Normalizer

__all__ = [
    "BayesianWorldModel",
    "DeepEnsemble",
    "EnsembleLinear",
    "GaussianMLP",
    "GaussianPrediction",
    "MCDropout",
    "Normalizer",
    "PredictiveMoments",
    "SubnetLaplace",
]
