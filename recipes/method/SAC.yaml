# @package _global_
# Model-free SAC on the real env with the task reward, same real-step budget (per task) — paper-scale HalfCheetah recipe: 20k real steps, 256 warm-up, re-plan every 25,
# 32 members/samples of 4x512, SAC 50 episodes x 50 steps x 128 actors; evaluation every 2000 steps.
# Sized for a GPU: `bmbrl run SAC device=cuda seed=0`.
method: SAC
exploration:
  mode: model_free
evaluation:
  policy: {updates_per_step: 1, sac: {batch_size: 256, alpha: 0.2, fixed_alpha: false}}
