# Shared settings of the Panda recipes: the PyBullet tabletop scene, whose two tasks are scored
# from the same exploration buffer with the paper's score (best reward of each 100-step episode).
env: torchrl_bmbrl/PandaTabletop-v0
run_dir: runs/panda/${method}/seed${seed}
exploration:
  episode_length: 100
  observation_noise: 0.0
evaluation:
  tasks: [panda-push-button, panda-move-block]
