# @package _global_
# env=panda: the PyBullet Panda tabletop scene, whose two tasks are scored
# from the same exploration buffer. The authors' Panda settings: observation
# noise 2e-6 while exploring and none at evaluation; training-input noise 0.002 on normalised
# states, actions and targets; score = the best reward of each episode, summed over the episodes.
# A method's own Panda settings are in method_env/<method>_panda.yaml, applied after this file.
env: torchrl_bmbrl/PandaTabletop-v0
run_dir: runs/panda/${method}/seed${seed}
exploration:
  episode_length: 100
  observation_noise: 2.0e-6
  model:
    train_noise: {state: 0.002, action: 0.002, target: 0.002}
evaluation:
  tasks: [panda-push-button, panda-move-block]
  observation_noise: 0.0
  score: sum_of_best
