# @package _global_
# quickstart env=panda (applied after env/panda.yaml), a CPU-sized Panda run: explore the tabletop scene with subnet Laplace + entropy, then score both
# tasks (push button, move block) from the same buffer. Expect low scores at this size: random
# actions rarely touch the objects, which is what exploration has to overcome.
# It keeps the quickstart's size and solver from before issue 31 (1000 steps, each method's own
# model, the in-model SAC): the HalfCheetah quickstart's planner was tuned and measured on
# HalfCheetah only.
run_dir: runs/panda_quickstart/${method}/seed${seed}
exploration:
  steps: 1000
evaluation:
  steps: [1000]
  epochs: 60
  min_updates: null
  model: method
  solver: {kind: sac, penalty: 0.0}
  policy:
    horizon: 100
