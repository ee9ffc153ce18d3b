# LapLinEnt on the Panda tabletop scene (see LapLinEnt.yaml and _panda.yaml); like LapMCEnt,
# trained without action noise.
defaults:
  - LapLinEnt
  - _panda
  - _self_
exploration:
  model:
    train_noise: {action: 0.0}
