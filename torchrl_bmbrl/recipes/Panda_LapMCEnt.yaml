# LapMCEnt on the Panda tabletop scene (paper scale; see LapMCEnt.yaml and _panda.yaml). The authors'
# entropy-Laplace model is trained without action noise.
defaults:
  - LapMCEnt
  - _panda
  - _self_
exploration:
  model:
    train_noise: {action: 0.0}
