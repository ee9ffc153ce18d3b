# Random exploration: uniform actions for every step — paper-scale HalfCheetah recipe (reference.md §3): 20k real steps, 256 warm-up, re-plan every 25,
# 32 members/samples of 4x512, SAC 50 episodes x 50 steps x 128 actors; evaluation every 2000 steps.
# Sized for a GPU: `bmbrl run Random device=cuda seed=0`.
method: Random
env: HalfCheetah-v5
exploration:
  mode: random
