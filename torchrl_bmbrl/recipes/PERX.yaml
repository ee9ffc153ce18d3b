# PERX: reactive exploration on the ensemble's prediction error (SAC on relabelled real data, alpha 0.2 as in MAX) — paper-scale HalfCheetah recipe (reference.md §3): 20k real steps, 256 warm-up, re-plan every 25,
# 32 members/samples of 4x512, SAC 50 episodes x 50 steps x 128 actors; evaluation every 2000 steps.
# Sized for a GPU: `bmbrl run PERX device=cuda seed=0`.
method: PERX
env: HalfCheetah-v5
exploration:
  mode: reactive
  model: {kind: ensemble}
  utility: {name: prediction_error, squash: false}
  policy: {sac: {alpha: 0.2}}
