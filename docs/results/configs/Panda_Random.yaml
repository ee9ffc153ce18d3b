method: Random
scale: cpu
env: torchrl_bmbrl/PandaTabletop-v0
seed: 0
device: cpu
threads: 1
run_dir: runs/study_cpu/Panda_Random/seed0
logger: csv
progress: false
exploration:
  mode: random
  steps: 2000
  warmup_steps: 200
  replan_every: 100
  save_every: 200
  episode_length: 100
  observation_noise: 2.0e-06
  fsync: false
  model:
    kind: laplace
    num_samples: 8
    hidden_sizes:
    - 128
    - 128
    activation: silu
    dropout: 0.25
    dropout_after: 2
    subnet_size: 200
    subnet_selection: magnitude
    prior_precision: marglik
    noise_multiplier: 1.0
    marglik_prior_init: 5.0
    marglik_noise_init: 1.0
    marglik_carry_over: true
    objective: nll
    predictive: mc
    epochs: 20
    batch_size: 256
    lr: 0.001
    weight_decay: 0.0
    reinitialize: true
    train_noise:
      state: 0.002
      action: 0.002
      target: 0.002
  utility:
    name: entropy
    squash: true
    covariance: diagonal
    decay: null
    error_space: state
  policy:
    episodes: 6
    horizon: 40
    num_actors: 32
    warmup_episodes: 1
    updates_per_step: 1
    reactive_updates: 30
    start_states: current
    reset_replay: true
    normalize_observations: true
    sampling: ts1
    moments_covariance: diagonal
    sac:
      hidden_sizes:
      - 64
      - 64
      lr: 0.001
      alpha: 0.02
      fixed_alpha: true
      gamma: 0.99
      tau: 0.005
      batch_size: 256
      replay_capacity: 10000000
      version: 2
evaluation:
  steps:
  - 1000
  - 2000
  tasks:
  - panda-push-button
  - panda-move-block
  episodes: 1
  model: ensemble
  ensemble:
    kind: ensemble
    num_samples: 8
    hidden_sizes:
    - 128
    - 128
    activation: silu
    dropout: 0.25
    dropout_after: null
    subnet_size: 1000
    subnet_selection: magnitude
    prior_precision: marglik
    noise_multiplier: 1.0
    marglik_prior_init: 5.0
    marglik_noise_init: 1.0
    marglik_carry_over: true
    objective: nll
    predictive: mc
    epochs: 50
    batch_size: 256
    lr: 0.001
    weight_decay: 0.0
    reinitialize: true
    train_noise:
      state: 0.0
      action: 0.0
      target: 0.0
  epochs: 60
  score: sum_of_best
  observation_noise: 0.0
  policy:
    episodes: 15
    horizon: 40
    num_actors: 32
    warmup_episodes: 1
    updates_per_step: 1
    reactive_updates: 100
    start_states: current
    reset_replay: false
    normalize_observations: true
    sampling: ts1
    moments_covariance: diagonal
    sac:
      hidden_sizes:
      - 64
      - 64
      lr: 0.001
      alpha: 0.4
      fixed_alpha: true
      gamma: 0.99
      tau: 0.005
      batch_size: 256
      replay_capacity: 10000000
      version: 2
compare: {}
extra: null
