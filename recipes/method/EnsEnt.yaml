# @package _global_
# Deep ensemble + Gaussian entropy — paper-scale HalfCheetah recipe (docs/fidelity.md): 20k real steps, 256 warm-up, refit every 25,
# a fresh SAC agent per refit and per real episode (100 reactive updates, then 3 random + 47 imagined episodes x 50 steps x
# 128 actors from the current real state); evaluation every 2000 steps with the method's own model. Sized for a GPU.
# Authors' settings: moment-matched imagination.   bmbrl run EnsEnt device=cuda seed=0
defaults:
  - /model@exploration.model: ensemble
  - /utility@exploration.utility: entropy
  - _self_
method: EnsEnt
exploration:
  utility: {squash: true}
  policy: {sampling: moments}
# The task policies imagine with the method's own predictive too (the authors' get_model(method=eval_method)).
evaluation:
  policy: {sampling: moments}
