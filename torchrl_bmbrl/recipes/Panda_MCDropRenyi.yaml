# MCDropRenyi on the Panda tabletop scene (paper scale; see MCDropRenyi.yaml and _panda.yaml).
defaults:
  - MCDropRenyi
  - _panda
  - _self_
