# The paper's calibration and cost table (reference.md §5, docs/calibration.md) at paper scale:
# 32 members / masks / posterior samples of 4x512 SiLU MLPs, trained on the first 18k
# transitions of a 20k HalfCheetah exploration buffer, tested on the last 2k. Sized for a GPU:
#   bmbrl calibrate calibration_paper data=runs/LapMCEnt/seed0
#   bmbrl calibrate calibration_paper data=runs/LapMCEnt/seed0 device=cpu    # hours on 2 cores
# Without `data`, 20k random-action HalfCheetah steps are collected instead (not the paper's
# buffers: random actions cover a narrower state distribution than exploration).
data: null
env: HalfCheetah-v5
episode_length: 100
train_size: 18000
test_size: 2000
error_space: normalized
inference_batch: 128
inference_repeats: 20
seed: 0
device: cuda
output_dir: runs/calibration_paper
models:
  MAX:
    kind: ensemble
    num_samples: 32
    hidden_sizes: [512, 512, 512, 512]
    epochs: 50
    utilities:
      - {name: jrd, decay: 0.1}
      - {name: predictive_std}
  LapMCEnt:
    kind: laplace
    num_samples: 32
    hidden_sizes: [512, 512, 512, 512]
    subnet_size: 1000
    subnet_selection: magnitude
    prior_precision: marglik
    predictive: mc
    epochs: 50
    utilities:
      - {name: entropy}
      - {name: predictive_std}
  MCDropRenyi:
    kind: dropout
    num_samples: 32
    hidden_sizes: [512, 512, 512, 512]
    dropout: 0.25
    dropout_after: 2
    epochs: 50
    utilities:
      - {name: jrd}
      - {name: predictive_std}
