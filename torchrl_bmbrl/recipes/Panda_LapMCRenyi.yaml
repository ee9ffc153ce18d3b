# LapMCRenyi on the Panda tabletop scene (paper scale; see LapMCRenyi.yaml and _panda.yaml).
defaults:
  - LapMCRenyi
  - _panda
  - _self_
