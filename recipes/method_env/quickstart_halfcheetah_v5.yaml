# @package _global_
# quickstart env=halfcheetah_v5 (applied after env/halfcheetah_v5.yaml): the quickstart on
# gymnasium's 17-D layout, in its own run dirs.
run_dir: runs/halfcheetah_v5_quickstart/${method}/seed${seed}
