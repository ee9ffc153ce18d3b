method: SAC
scale: cpu20k
env: HalfCheetah-v5
seed: 0
device: cpu
threads: 1
run_dir: runs/study_20k/SAC/seed0
logger: csv
progress: false
exploration:
  mode: model_free
  steps: 20000
  warmup_steps: 256
  replan_every: 50
  save_every: 1000
  episode_length: 100
  observation_noise: 0.02
  fsync: false
  deploy: deterministic
  model:
    _target_: torchrl_bmbrl.configs.factories.laplace_model
    kind: laplace
    num_samples: 8
    hidden_sizes:
    - 128
    - 128
    activation: silu
    init: authors
    objective: nll
    epochs: 20
    max_updates: 400
    batch_size: 256
    lr: 0.001
    weight_decay: 0.0
    reinitialize: true
    train_noise:
      state: 0.0
      action: 0.0
      target: 0.0
    subnet_size: 200
    subnet_selection: magnitude
    prior_precision: marglik
    noise_multiplier: 1.0
    marglik_prior_init: 2.718281828459045
    marglik_noise_init: 2.718281828459045
    marglik_carry_over: false
    prior_precision_init: 5.0
    noise_std_init: 1.0
    carry_hyperparameters: true
    variance_offset: true
    predictive: mc
  utility:
    _target_: torchrl_bmbrl.configs.factories.entropy_utility
    name: entropy
    squash: true
    squash_scale: 3.5
    squash_temperature: 100.0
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
    update_schedule: episode
    start_states: current
    reset_replay: true
    normalize_observations: true
    sampling: ts1
    moments_covariance: diagonal
    precision: fp32
    compile: false
    cudagraphs: false
    sac:
      hidden_sizes:
      - 64
      - 64
      activation: leaky_relu
      lr: 0.001
      alpha: 0.02
      fixed_alpha: true
      target_entropy: auto
      gamma: 0.99
      tau: 0.005
      batch_size: 256
      replay_capacity: 10000000
      loss_function: l2
      version: 1
      init: orthogonal
      log_std: tanh_range
      grad_clip: 5.0
      action_penalty: 0.001
      fused: true
evaluation:
  steps:
  - 2000
  - 10000
  - 20000
  tasks:
  - halfcheetah-running
  - halfcheetah-flipping
  episodes: 3
  model: method
  ensemble:
    _target_: torchrl_bmbrl.configs.factories.ensemble_model
    kind: ensemble
    num_samples: 8
    hidden_sizes:
    - 128
    - 128
    activation: silu
    init: authors
    objective: nll
    epochs: 50
    max_updates: null
    batch_size: 256
    lr: 0.001
    weight_decay: 0.0
    reinitialize: true
    train_noise:
      state: 0.0
      action: 0.0
      target: 0.0
  epochs: 60
  train_noise:
    state: 0.0
    action: 0.0
    target: 0.0
  score: mean
  observation_noise: 0.02
  policy:
    episodes: 50
    horizon: 40
    num_actors: 32
    warmup_episodes: 1
    updates_per_step: 1
    reactive_updates: 100
    update_schedule: episode
    start_states: current
    reset_replay: false
    normalize_observations: true
    sampling: ts1
    moments_covariance: diagonal
    precision: fp32
    compile: false
    cudagraphs: false
    sac:
      hidden_sizes:
      - 256
      - 256
      activation: leaky_relu
      lr: 0.001
      alpha: 0.2
      fixed_alpha: false
      target_entropy: auto
      gamma: 0.99
      tau: 0.005
      batch_size: 256
      replay_capacity: 10000000
      loss_function: l2
      version: 1
      init: orthogonal
      log_std: tanh_range
      grad_clip: 5.0
      action_penalty: 0.001
      fused: true
compare: {}
extra: null
