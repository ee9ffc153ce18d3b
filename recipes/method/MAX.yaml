# @package _global_
# MAX (Shyam et al. 2019): deep ensemble + Jensen-Renyi divergence — paper-scale HalfCheetah recipe (docs/fidelity.md): 20k real steps, 256 warm-up, refit every 25,
# a fresh SAC agent per refit and per real episode (100 reactive updates, then 3 random + 47 imagined episodes x 50 steps x
# 128 actors from the current real state); evaluation every 2000 steps with the method's own model. Sized for a GPU.
# Authors' settings: 32 members on their own permutations, JRD decay 0.1, TS1 imagination.
#   bmbrl run MAX device=cuda seed=0
defaults:
  - /model@exploration.model: ensemble
  - /utility@exploration.utility: jrd
  - _self_
method: MAX
exploration:
  utility: {squash: false, decay: 0.1}
  policy: {sampling: ts1}
