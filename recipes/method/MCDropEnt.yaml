# @package _global_
# MC-dropout + Gaussian entropy — paper-scale HalfCheetah recipe (docs/fidelity.md): 20k real steps, 256 warm-up, refit every 25,
# a fresh SAC agent per refit and per real episode (100 reactive updates, then 3 random + 47 imagined episodes x 50 steps x
# 128 actors from the current real state); evaluation every 2000 steps with the method's own model. Sized for a GPU.
# Authors' settings: dropout p=0.25 after the third hidden layer, moment-matched imagination.
#   bmbrl run MCDropEnt device=cuda seed=0
defaults:
  - /model@exploration.model: dropout
  - /utility@exploration.utility: entropy
  - _self_
method: MCDropEnt
exploration:
  model: {dropout: 0.25, dropout_after: 3}
  utility: {squash: true}
  policy: {sampling: moments}
# The task policies imagine with the method's own predictive too (the authors' get_model(method=eval_method)).
evaluation:
  policy: {sampling: moments}
