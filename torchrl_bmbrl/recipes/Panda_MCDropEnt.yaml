# MCDropEnt on the Panda tabletop scene (paper scale; see MCDropEnt.yaml and _panda.yaml).
defaults:
  - MCDropEnt
  - _panda
  - _self_
