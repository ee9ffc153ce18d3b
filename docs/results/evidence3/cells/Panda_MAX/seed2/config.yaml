method: MAX
scale: cpu
env: torchrl_bmbrl/PandaTabletop-v0
seed: 2
device: cpu
threads: 1
run_dir: /work/runs/evidence3/Panda_MAX/seed2
logger: csv
progress: false
exploration:
  mode: active
  steps: 2000
  warmup_steps: 200
  replan_every: 100
  save_every: 200
  episode_length: 100
  observation_noise: 2.0e-06
  fsync: false
  deploy: deterministic
  model:
    _target_: torchrl_bmbrl.configs.factories.ensemble_model
    kind: ensemble
    num_samples: 8
    hidden_sizes:
    - 128
    - 128
    activation: silu
    init: authors
    objective: nll
    epochs: 20
    max_updates: null
    batch_size: 256
    lr: 0.001
    weight_decay: 0.0
    reinitialize: true
    train_noise:
      state: 0.002
      action: 0.002
      target: 0.002
  utility:
    _target_: torchrl_bmbrl.configs.factories.jrd_utility
    name: jrd
    squash: false
    squash_scale: 3.5
    squash_temperature: 100.0
    covariance: diagonal
    decay: 0.1
    error_space: state
  planner: sac
  mpc:
    kind: mpc
    backend: fast
    planner: cem
    horizon: 20
    candidates: 300
    iterations: 5
    elites: 30
    init_std: 0.5
    min_std: 0.05
    momentum: 0.0
    noise_beta: 0.0
    keep_elites: 0.0
    temperature: 1.0
    propagation: ts_inf
    particles: 1
    penalty: 0.0
    uncertainty: members
    warm_start: true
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
  - 1000
  - 2000
  tasks:
  - panda-push-button
  - panda-move-block
  episodes: 3
  model: ensemble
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
  score: sum_of_best
  observation_noise: 0.0
  video: false
  video_episodes: null
  solver:
    kind: mpc
    backend: fast
    planner: cem
    horizon: 20
    candidates: 500
    iterations: 3
    elites: 50
    init_std: 0.5
    min_std: 0.05
    momentum: 0.0
    noise_beta: 0.0
    keep_elites: 0.0
    temperature: 1.0
    propagation: ts_inf
    particles: 8
    penalty: 1.0
    uncertainty: particles
    warm_start: true
  policy:
    episodes: 15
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
      - 64
      - 64
      activation: leaky_relu
      lr: 0.001
      alpha: 0.4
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
compare: {}
extra: null
