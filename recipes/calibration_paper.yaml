# The paper's calibration and cost table (docs/calibration.md) at paper scale:
# 32 members / masks / posterior samples of 4x512 SiLU MLPs, 200 epochs (the evaluation
# models'), each trained on the first 18k transitions of its own method's 20k exploration
# buffer and tested on the last 2k. Error: per-transition MAE of the mean next state in raw
# units (error_space: normalized is the alternative). Sized for a GPU:
#   bmbrl calibrate calibration_paper models.MAX.data=runs/MAX/seed0 \
#     models.LapMCEnt.data=runs/LapMCEnt/seed0 models.MCDropRenyi.data=runs/MCDropRenyi/seed0
#   bmbrl calibrate calibration_paper data=runs/LapMCEnt/seed0    # one buffer for all models
#   ... device=cpu                                                  # many hours on 2 cores
# A model without its own `data` uses the global `data`; with neither, 20k random-action
# HalfCheetah steps are collected instead (not the paper's buffers: random actions cover a
# narrower state distribution than exploration).
# Per-method settings as the method recipes: JRD with MAX's variance decay
# 0.1 for every Renyi utility, the fitted Laplace noise x5, dropout p = 0.25 after the third
# hidden layer (the ModelConfig default, dropout_after: null).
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
