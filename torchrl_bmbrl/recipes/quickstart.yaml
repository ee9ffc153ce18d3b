# CPU-sized end-to-end run on HalfCheetah (a few minutes on 2 cores): explore 1000 real steps with
# subnetwork Laplace + entropy, following the authors' algorithm (docs/fidelity.md) at a small size:
# a fresh SAC agent per refit and per real episode, imagined actors starting from the current real
# state. Then, from the buffer at 500 and at 1000 steps, fit the method's own model and train
# running and flipping policies inside it, each from the real episode's reset state; score each
# on 2 real episodes. Paper-scale settings: the method recipes (e.g. LapMCEnt.yaml).
method: LapMCEnt
run_dir: runs/quickstart/${method}/seed${seed}
env: HalfCheetah-v5
seed: 0
device: cpu
exploration:
  mode: active
  steps: 1000
  warmup_steps: 200
  replan_every: 100
  save_every: 200
  model:
    kind: laplace
    hidden_sizes: [64, 64]
    subnet_size: 200
    noise_multiplier: 5.0
    epochs: 20
  utility:
    name: entropy
  policy:
    episodes: 4
    horizon: 20
    num_actors: 32
    warmup_episodes: 1
    reactive_updates: 20
    sampling: moments
    sac:
      hidden_sizes: [64, 64]
      batch_size: 256
evaluation:
  steps: [500, 1000]
  episodes: 2
  epochs: 60
  ensemble:
    num_samples: 5
    hidden_sizes: [128, 128]
  policy:
    episodes: 15
    horizon: 40
    num_actors: 32
    warmup_episodes: 1
    sac:
      hidden_sizes: [64, 64]
      batch_size: 256
      alpha: 0.1
