# @package _global_
# scale=cpu: the sizes of the CPU study (2000 real steps, about two hours for every method x 3 seeds
# on 2 cores), the same for every method over its own recipe: only the sizes below change, the
# method's model kind, utility and sampling stay. Refit every 100 steps with a fresh SAC agent,
# models of 8 x (2 x 128), evaluation at 1000 and 2000 steps by MPC in an ensemble fitted on the
# buffer. `evaluation.solver.kind=sac evaluation.solver.penalty=0 evaluation.model=method`
# restores the authors' evaluation.
# Why each setting: docs/recipes.md#scale-cpu
scale: cpu
threads: 1
exploration:
  steps: 2000
  warmup_steps: 200
  replan_every: 100
  save_every: 200
  # Two hidden layers: MC-dropout follows the second (the method recipes' third of four).
  model: {num_samples: 8, hidden_sizes: [128, 128], dropout_after: 2, subnet_size: 200, epochs: 20}
  policy:  # 30 reactive + 6 imagined episodes x 40 steps = 270 SAC updates per fresh agent
    episodes: 6
    warmup_episodes: 1
    horizon: 40
    num_actors: 32
    reactive_updates: 30
    sac: {hidden_sizes: [64, 64], batch_size: 256}
evaluation:
  steps: [1000, 2000]
  episodes: 1
  epochs: 60
  min_updates: 4680  # what 60 epochs give on 20k transitions
  ensemble: {num_samples: 8, hidden_sizes: [128, 128]}
  model: ensemble
  solver: {kind: mpc, particles: 8, candidates: 500, elites: 50, iterations: 3, penalty: 1.0, uncertainty: particles}
  policy:  # the in-model SAC of evaluation.solver.kind=sac
    episodes: 15
    warmup_episodes: 1
    horizon: 40
    num_actors: 32
    sac: {hidden_sizes: [64, 64], batch_size: 256}
