# @package _global_
# Subnetwork Laplace (MC predictive) + Jensen-Renyi divergence — paper-scale HalfCheetah recipe (docs/fidelity.md): 20k real steps, 256 warm-up, refit every 25,
# a fresh SAC agent per refit and per real episode (100 reactive updates, then 3 random + 47 imagined episodes x 50 steps x
# 128 actors from the current real state); evaluation every 2000 steps with the method's own model. Sized for a GPU.
# Authors' settings: a ReLU network trained with the MAP objective (summed NLL + Gaussian prior at the current prior
# precision), posterior noise x5, JRD decay 0.1, TS1 imagination.   bmbrl run LapMCRenyi device=cuda seed=0
defaults:
  - /model@exploration.model: laplace
  - /utility@exploration.utility: jrd
  - _self_
method: LapMCRenyi
exploration:
  model: {activation: relu, objective: map, noise_multiplier: 5.0}
  utility: {squash: false, decay: 0.1}
  policy: {sampling: ts1}
