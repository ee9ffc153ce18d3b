"""Bayesian world models: ``(s, a) ↦`` N Gaussians over the next state; and the one engine that
propagates imagined states through them (:func:`~torchrl_bmbrl.models.propagation.propagate`)."""

from torchrl_bmbrl.models.base import BayesianWorldModel, GaussianPrediction, PredictiveMoments
from torchrl_bmbrl.models.dropout import MCDropout
from torchrl_bmbrl.models.ensemble import DeepEnsemble
from torchrl_bmbrl.models.laplace import SubnetLaplace
from torchrl_bmbrl.models.networks import EnsembleLinear, GaussianMLP
from torchrl_bmbrl.models.normalizer import Normalizer
from torchrl_bmbrl.models.propagation import PROPAGATIONS, propagate

__all__ = [
    "BayesianWorldModel",
    "DeepEnsemble",
    "EnsembleLinear",
    "GaussianMLP",
    "GaussianPrediction",
    "MCDropout",
    "Normalizer",
    "PROPAGATIONS",
    "PredictiveMoments",
    "SubnetLaplace",
    "propagate",
]
