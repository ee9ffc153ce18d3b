# @package _global_
# Beyond the paper: subnetwork Laplace with the linearised predictive and the closed-form entropy
# of its epistemic covariance, ½ log|2πe J H⁻¹ Jᵀ| (full covariance, squashed as LapMCEnt's), so
# the utility and the moment-matched imagination use no sampled weights. Otherwise LapMCEnt's
# settings (SiLU, maximum likelihood, posterior noise x5, marglik 5 / 1 carried over).
#   bmbrl run LapLinEnt device=cuda seed=0        bmbrl run LapLinEnt scale=cpu seed=0
defaults:
  - /model@exploration.model: laplace
  - /utility@exploration.utility: entropy
  - _self_
method: LapLinEnt
exploration:
  model: {predictive: linearized, noise_multiplier: 5.0}
  utility: {squash: true, covariance: full}
  policy: {sampling: moments}
# The task policies imagine with the method's own predictive too (the authors' get_model(method=eval_method)).
evaluation:
  policy: {sampling: moments}
