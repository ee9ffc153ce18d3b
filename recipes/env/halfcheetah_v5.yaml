# @package _global_
# env=halfcheetah_v5: gymnasium's stock HalfCheetah-v5 observation (17 entries, the raw body
# angle at 1; torchrl_bmbrl.envs.halfcheetah_v5) with its own running and flipping tasks, for
# users of the stock environment and for run dirs saved before env=halfcheetah became the
# authors' 19-D layout. Every other setting is env=halfcheetah's.
env: HalfCheetah-v5
run_dir: runs/halfcheetah_v5/${method}/seed${seed}
evaluation:
  tasks: [halfcheetah_v5-running, halfcheetah_v5-flipping]
