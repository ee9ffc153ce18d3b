# PERX on the Panda tabletop scene (paper scale; see PERX.yaml and _panda.yaml).
defaults:
  - PERX
  - _panda
  - _self_
