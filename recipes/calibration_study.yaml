# Calibration and cost on the CPU study's exploration buffers (docs/results/cpu-2k.md, docs/calibration.md):
# each model at the study's size (scale=cpu: 8 members / masks / samples of 2 x 128) is trained on
# the first 1800 transitions of its own method's 2000-step seed-0 run and tested on the last 200,
# with LapLinEnt (linearised predictive, closed-form entropy) beside LapMCEnt. Raw-space MAE.
#   bash studies/cpu_study.sh && bmbrl calibrate calibration_study
defaults:
  - calibration_config
  - _self_
data: null
env: HalfCheetah-v5
train_size: 1800
test_size: 200
error_space: raw
seed: 0
device: cpu
num_threads: 1
output_dir: runs/calibration_study
models:
  MAX:
    kind: ensemble
    data: runs/study_cpu/MAX/seed0
    num_samples: 8
    hidden_sizes: [128, 128]
    epochs: 60
    utilities:
      - {name: jrd, decay: 0.1}
      - {name: predictive_std}
  LapMCEnt:
    kind: laplace
    data: runs/study_cpu/LapMCEnt/seed0
    num_samples: 8
    hidden_sizes: [128, 128]
    subnet_size: 200
    noise_multiplier: 5.0
    epochs: 60
    utilities:
      - {name: entropy}
      - {name: predictive_std}
  LapLinEnt:
    kind: laplace
    data: runs/study_cpu/LapLinEnt/seed0
    predictive: linearized
    num_samples: 8
    hidden_sizes: [128, 128]
    subnet_size: 200
    noise_multiplier: 5.0
    epochs: 60
    utilities:
      - {name: entropy, covariance: full}
      - {name: predictive_std}
  MCDropRenyi:
    kind: dropout
    data: runs/study_cpu/MCDropRenyi/seed0
    num_samples: 8
    hidden_sizes: [128, 128]
    dropout_after: 2
    epochs: 60
    utilities:
      - {name: jrd, decay: 0.1}
      - {name: predictive_std}
