# CPU-sized Panda run: explore the tabletop scene with subnet Laplace + entropy, then score both
# tasks (push button, move block) from the same buffer. Expect low scores at this size: random
# actions rarely touch the objects, which is what exploration has to overcome.
defaults:
  - quickstart
  - _panda
  - _self_
run_dir: runs/panda_quickstart/${method}/seed${seed}
evaluation:
  policy:
    horizon: 100
