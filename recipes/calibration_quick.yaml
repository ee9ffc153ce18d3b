# CPU-sized calibration run (docs/calibration.md): the three models of the paper's table at a
# quarter of its size, on 3000 + 500 random-action HalfCheetah steps collected on the fly or on
# saved buffers (a global `data`, or one per model as in calibration_paper); about 2-2.5 minutes.
#   bmbrl calibrate calibration_quick
#   bmbrl calibrate calibration_quick data=runs/LapMCEnt/seed0 output_dir=runs/calibration_quick
# Why each setting: docs/recipes.md#calibration
defaults:
  - calibration_config
  - _self_
data: null
env: HalfCheetah-v5
episode_length: 100
train_size: 3000
test_size: 500
error_space: raw
seed: 0
device: cpu
num_threads: 1  # robust timings on a shared CPU; null uses all of torch's threads
output_dir: runs/calibration_quick
models:
  MAX:
    kind: ensemble
    num_samples: 16
    hidden_sizes: [256, 256, 256, 256]
    epochs: 50
    utilities:
      - {name: jrd, decay: 0.1}
      - {name: predictive_std}
  LapMCEnt:
    kind: laplace
    num_samples: 16
    hidden_sizes: [256, 256, 256, 256]
    subnet_size: 1000
    noise_multiplier: 5.0
    epochs: 50
    utilities:
      - {name: entropy}
      - {name: predictive_std}
  MCDropRenyi:
    kind: dropout
    num_samples: 16
    hidden_sizes: [256, 256, 256, 256]
    epochs: 50
    utilities:
      - {name: jrd, decay: 0.1}
      - {name: predictive_std}
