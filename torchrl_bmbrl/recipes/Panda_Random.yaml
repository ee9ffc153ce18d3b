# Random on the Panda tabletop scene (paper scale; see Random.yaml and _panda.yaml).
defaults:
  - Random
  - _panda
  - _self_
