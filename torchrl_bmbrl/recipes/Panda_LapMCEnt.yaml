# LapMCEnt on the Panda tabletop scene (paper scale; see LapMCEnt.yaml and _panda.yaml).
defaults:
  - LapMCEnt
  - _panda
  - _self_
