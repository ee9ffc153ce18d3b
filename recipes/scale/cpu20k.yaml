# @package _global_
# scale=cpu20k: 20k real steps on a 2-core CPU, the size of the 20k studies, the same for every
# method over its own recipe, as scale=cpu. scale=cpu's models and explorer SAC, each refit capped
# at 400 minibatch updates, a refit every 50 steps (the authors' 25) with a fresh agent at every
# refit and real episode end; evaluation at 2k, 10k and 20k by MPC, as scale=cpu.
# `evaluation.solver.kind=sac evaluation.solver.penalty=0 evaluation.model=method` restores the
# authors' evaluation.
# Why each setting: docs/recipes.md#scale-cpu20k
scale: cpu20k
threads: 1
exploration:
  steps: 20000
  warmup_steps: 256
  replan_every: 50
  save_every: 1000
  model: {num_samples: 8, hidden_sizes: [128, 128], dropout_after: 2, subnet_size: 200, epochs: 20, max_updates: 400}
  # scale=cpu's explorer: 30 reactive + 6 policy episodes x 40 steps from 32 actors per fresh agent.
  policy:
    episodes: 6
    warmup_episodes: 1
    horizon: 40
    num_actors: 32
    reactive_updates: 30
    sac: {hidden_sizes: [64, 64], batch_size: 256}
evaluation:
  steps: [2000, 10000, 20000]
  episodes: 1
  epochs: 60
  min_updates: 4680  # what 60 epochs give on 20k transitions
  ensemble: {num_samples: 8, hidden_sizes: [128, 128]}
  model: ensemble
  solver: {kind: mpc, particles: 8, candidates: 500, elites: 50, iterations: 3, penalty: 1.0, uncertainty: particles}
  policy:  # the in-model SAC of evaluation.solver.kind=sac: 50 imagined episodes (2100 updates)
    episodes: 50
    warmup_episodes: 1
    horizon: 40
    num_actors: 32
    sac: {hidden_sizes: [64, 64], batch_size: 256}
