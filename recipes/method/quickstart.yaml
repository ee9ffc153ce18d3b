# @package _global_
# The quickstart: LapMCEnt explores 2000 real steps of HalfCheetah beside 2000 random ones (about
# 3 minutes on 2 idle cores), prints both buffers' coverage, then solves running and flipping by
# MPC in an ensemble fitted on each buffer. Three settings depart from the authors' (the imagined
# step follows the predictive mean, the real env gets the stochastic policy, the utility's squash
# is 3.5*sigma(H/10)); the overrides that restore them, and the evidence for every size below:
# Why each setting: docs/recipes.md#quickstart
defaults:
  - /model@exploration.model: laplace
  - /utility@exploration.utility: entropy
  - _self_
method: LapMCEnt
run_dir: runs/quickstart/${method}/seed${seed}
seed: 0
device: cpu
compare:
  # Random is evaluated with MAX's model, as the authors do: an ensemble imagining with TS1.
  Random: {exploration: {mode: random}, evaluation: {model: ensemble, policy: {sampling: ts1}}}
exploration:
  mode: active
  steps: 2000
  warmup_steps: 200
  replan_every: 100
  save_every: 200
  deploy: stochastic
  model:
    hidden_sizes: [64, 64]
    subnet_size: 200
    noise_multiplier: 5.0
    epochs: 20
  utility:
    squash_temperature: 10.0
  policy:
    episodes: 4
    horizon: 20
    num_actors: 32
    warmup_episodes: 1
    reactive_updates: 20
    sampling: mean
    sac:
      hidden_sizes: [64, 64]
      batch_size: 256
evaluation:
  steps: [2000]
  episodes: 2
  epochs: 60
  min_updates: 3500  # 500 epochs of the 2000 transitions
  model: ensemble
  ensemble:
    num_samples: 5
    hidden_sizes: [128, 128]
  video: true  # one clip per method and task: <run_dir>/videos/*.gif
  video_episodes: 1
  solver: {kind: mpc, particles: 5, candidates: 200, elites: 20, iterations: 3, horizon: 20, penalty: 1.0,
           uncertainty: particles}
  policy:  # the in-model SAC of evaluation.solver.kind=sac
    episodes: 12
    horizon: 40
    num_actors: 32
    warmup_episodes: 1
    sampling: moments
    sac:
      hidden_sizes: [64, 64]
      batch_size: 256
      alpha: 0.1
