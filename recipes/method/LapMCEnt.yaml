# @package _global_
# Subnetwork Laplace (MC predictive) + Gaussian entropy (the paper's method) — paper-scale HalfCheetah recipe (docs/fidelity.md): 20k real steps, 256 warm-up, refit every 25,
# a fresh SAC agent per refit and per real episode (100 reactive updates, then 3 random + 47 imagined episodes x 50 steps x
# 128 actors from the current real state); evaluation every 2000 steps with the method's own model. Sized for a GPU.
# Authors' settings: SiLU network by maximum likelihood, posterior noise x5, marglik from prior 5 / noise 1 carried
# over between refits, moment-matched imagination.   bmbrl run LapMCEnt device=cuda seed=0
defaults:
  - /model@exploration.model: laplace
  - /utility@exploration.utility: entropy
  - _self_
method: LapMCEnt
exploration:
  model: {noise_multiplier: 5.0}
  utility: {squash: true}
  policy: {sampling: moments}
# The task policies imagine with the method's own predictive too (the authors' get_model(method=eval_method)).
evaluation:
  policy: {sampling: moments}
