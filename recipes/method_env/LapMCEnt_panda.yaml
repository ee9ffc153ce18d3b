# @package _global_
# LapMCEnt with env=panda (applied after env/panda.yaml): the authors' entropy-Laplace model is
# trained without action noise.
exploration:
  model:
    train_noise: {action: 0.0}
