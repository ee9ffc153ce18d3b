# CPU-sized calibration run (docs/calibration.md): the three models of the paper's table, small
# nets and few epochs, on 3000 + 500 random-action HalfCheetah steps collected on the fly (or on
# a saved buffer: data=runs/<method>/seed0). About a minute on 2 cores.
#   bmbrl calibrate calibration_quick
#   bmbrl calibrate calibration_quick data=runs/LapMCEnt/seed0 output_dir=runs/calibration_quick
data: null
env: HalfCheetah-v5
episode_length: 100
train_size: 3000
test_size: 500
error_space: normalized
seed: 0
device: cpu
output_dir: runs/calibration_quick
models:
  MAX:
    kind: ensemble
    num_samples: 8
    hidden_sizes: [64, 64]
    epochs: 30
    utilities:
      - {name: jrd, decay: 0.1}
      - {name: predictive_std}
  LapMCEnt:
    kind: laplace
    num_samples: 8
    hidden_sizes: [64, 64]
    subnet_size: 200
    epochs: 30
    utilities:
      - {name: entropy}
      - {name: predictive_std}
  MCDropRenyi:
    kind: dropout
    num_samples: 8
    hidden_sizes: [64, 64]
    dropout_after: 1
    epochs: 30
    utilities:
      - {name: jrd}
      - {name: predictive_std}
