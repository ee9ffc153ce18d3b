# @package _global_
# Model-free SAC reference with a 10x larger budget (200k real steps per task) — paper-scale HalfCheetah recipe: 20k real steps, 256 warm-up, re-plan every 25,
# 32 members/samples of 4x512, SAC 50 episodes x 50 steps x 128 actors; evaluation every 2000 steps.
# Sized for a GPU: `bmbrl run SAC_200k device=cuda seed=0`.
method: SAC_200k
exploration:
  mode: model_free
  steps: 200000
evaluation:
  steps: [2000, 10000, 20000, 50000, 100000, 150000, 200000]
  policy: {updates_per_step: 1, sac: {batch_size: 256, alpha: 0.2, fixed_alpha: false}}
