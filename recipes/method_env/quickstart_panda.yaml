# @package _global_
# quickstart env=panda (applied after env/panda.yaml), a CPU-sized Panda run: explore the tabletop scene with subnet Laplace + entropy, then score both
# tasks (push button, move block) from the same buffer. Expect low scores at this size: random
# actions rarely touch the objects, which is what exploration has to overcome.
run_dir: runs/panda_quickstart/${method}/seed${seed}
evaluation:
  policy:
    horizon: 100
