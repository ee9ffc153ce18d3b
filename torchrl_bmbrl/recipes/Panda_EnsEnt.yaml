# EnsEnt on the Panda tabletop scene (paper scale; see EnsEnt.yaml and _panda.yaml).
defaults:
  - EnsEnt
  - _panda
  - _self_
