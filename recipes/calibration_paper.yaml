# The paper's calibration and cost table (docs/calibration.md) at paper scale, sized for a GPU:
# 32 members / masks / samples of 4x512 MLPs, 200 epochs, each model trained on the first 18k
# transitions of its own method's 20k buffer and tested on the last 2k (raw-space MAE).
#   bmbrl calibrate calibration_paper models.MAX.data=runs/MAX/seed0 \
#     models.LapMCEnt.data=runs/LapMCEnt/seed0 models.MCDropRenyi.data=runs/MCDropRenyi/seed0
#   bmbrl calibrate calibration_paper data=runs/LapMCEnt/seed0    # one buffer for all models
# Without any `data`, 20k random-action steps are collected instead (not the paper's buffers).
# Why each setting: docs/recipes.md#calibration
defaults:
  - calibration_config
  - _self_
data: null
env: HalfCheetah-v5
episode_length: 100
train_size: 18000
test_size: 2000
error_space: raw
inference_batch: 128
inference_repeats: 20
seed: 0
device: cuda
output_dir: runs/calibration_paper
models:
  MAX:
    kind: ensemble
    data: null  # e.g. runs/MAX/seed0
    num_samples: 32
    hidden_sizes: [512, 512, 512, 512]
    epochs: 200
    utilities:
      - {name: jrd, decay: 0.1}
      - {name: predictive_std}
  LapMCEnt:
    kind: laplace
    data: null  # e.g. runs/LapMCEnt/seed0
    num_samples: 32
    hidden_sizes: [512, 512, 512, 512]
    subnet_size: 1000
    subnet_selection: magnitude
    prior_precision: marglik
    noise_multiplier: 5.0
    predictive: mc
    epochs: 200
    utilities:
      - {name: entropy}
      - {name: predictive_std}
  MCDropRenyi:
    kind: dropout
    data: null  # e.g. runs/MCDropRenyi/seed0
    num_samples: 32
    hidden_sizes: [512, 512, 512, 512]
    dropout: 0.25
    epochs: 200
    utilities:
      - {name: jrd, decay: 0.1}
      - {name: predictive_std}
