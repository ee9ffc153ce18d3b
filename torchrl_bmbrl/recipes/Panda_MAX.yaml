# MAX on the Panda tabletop scene (paper scale; see MAX.yaml and _panda.yaml).
defaults:
  - MAX
  - _panda
  - _self_
