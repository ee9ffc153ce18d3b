# SAC on the Panda tabletop scene (paper scale; see SAC.yaml and _panda.yaml).
defaults:
  - SAC
  - _panda
  - _self_
