# @package _global_
# PERX: reactive exploration on the ensemble's prediction error — paper-scale HalfCheetah recipe (docs/fidelity.md):
# 20k real steps, 256 warm-up, refit every 25; a fresh SAC agent per refit and per real episode,
# trained only by 100 updates on the real transitions relabelled by the error. Authors' settings: the error of the
# members' mean next state, standardised with the state std and summed over dims; alpha 0.02.
#   bmbrl run PERX device=cuda seed=0
defaults:
  - /model@exploration.model: ensemble
  - /utility@exploration.utility: prediction_error
  - _self_
method: PERX
exploration:
  mode: reactive
  utility: {squash: false, error_space: state}
  policy: {sampling: ts1, sac: {alpha: 0.02}}
