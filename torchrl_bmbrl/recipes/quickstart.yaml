# CPU-sized end-to-end run on HalfCheetah: explore with subnet Laplace + entropy, then evaluate
# running and flipping. Paper-scale settings are in the method recipes (e.g. LapMCEnt.yaml).
method: LapMCEnt
run_dir: runs/quickstart/${method}/seed${seed}
env: HalfCheetah-v5
seed: 0
device: cpu
exploration:
  mode: active
  steps: 600
  warmup_steps: 200
  replan_every: 100
  save_every: 200
  model:
    kind: laplace
    hidden_sizes: [64, 64]
    subnet_size: 200
    epochs: 20
  utility:
    name: entropy
  policy:
    episodes: 4
    horizon: 20
    num_actors: 32
    warmup_episodes: 1
    reactive_updates: 20
    sac:
      hidden_sizes: [64, 64]
      batch_size: 256
evaluation:
  steps: [600]
  episodes: 1
  model:
    kind: laplace
    hidden_sizes: [64, 64]
    subnet_size: 200
    epochs: 40
  policy:
    episodes: 10
    horizon: 50
    num_actors: 32
    warmup_episodes: 1
    sac:
      hidden_sizes: [64, 64]
      batch_size: 256
      alpha: 0.2
