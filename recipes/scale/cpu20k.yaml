# @package _global_
# scale=cpu20k: 20k real steps on a 2-core CPU, the size of the 20k study (docs/results.md,
# "20k real steps"). The same for every method over each method's own recipe, as scale=cpu.
# The trade, measured on this CPU at 20k transitions (one thread; docs/results.md has the table):
# the authors' refit every 25 steps means ~790 re-plans per run, 5-12 s each at these sizes,
# ~17 core-hours for the study's 9 active runs, more than 8 hours on 2 cores. Sizes were shrunk
# first: scale=cpu's models and explorer SAC, and each refit capped at 400 minibatch updates
# (max_updates: 20 epochs up to ~5k transitions, 5 at 20k; the authors train 50 epochs at every
# size). What was still missing came from the schedule: a refit every 50 steps (the authors' 25),
# with a fresh exploration agent at every refit and every real episode end (100 steps) as theirs.
# Evaluation at 2k, 10k and 20k, one real episode per task and seed, planned by MPC (below;
# about 50-75 s per real episode). For `evaluation.solver.kind=sac`, the task-policy budget
# the learnability check (studies/learnability.py, docs/results.md) chose: in an ensemble fitted
# on 20k varied transitions, scale=cpu's 700 SAC updates per task agent stay negative on both
# tasks (running -3.1, flipping -10.0 over 3 episodes); 50 imagined episodes (2100 updates, ~18 s
# per agent here) are positive in every episode (running 7.7, flipping 47.4). More updates
# (6100, 12100; horizon 100) did not raise running (12.8, -0.8, -12.1): the policy exploits the
# model. Model-free SAC reaches running 203, flipping 100 after 20k real steps per task.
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
  # At least the 4680 minibatch updates that 60 epochs give on 20k transitions: on a smaller
  # buffer 60 epochs underfit (5000 transitions: 1140 updates). On a Random buffer of 5000 (seed
  # 92) the planner ran 99.2 instead of 32.0 and flipped 14.6 instead of 20.0 (240 epochs,
  # docs/results.md); on 20k it changes nothing.
  min_updates: 4680
  ensemble: {num_samples: 8, hidden_sizes: [128, 128]}
  # The task solver (docs/solving.md): MPC in an ensemble fitted on the buffer, for every method
  # (the paper's text; the authors' code evaluates each method with its own model, and an MPC
  # plan in a Laplace model's held posterior samples costs every sample for every candidate).
  # On the 19-D learnability data (docs/results.md, "Task solving") this planner, CEM with 500
  # candidates x 20 steps x 3 iterations, each candidate's return the mean of 8 TS-inf particles
  # (one per member), each step's reward minus 1 x the spread of the candidate's particles (a
  # pessimism that costs no extra prediction), reached 132.2 running and 169.8 flipping (3 model
  # seeds x 3 episodes) at 42-54 s per episode here, and 32.0 running / 20.0 flipping on 5000
  # fresh random transitions (without the penalty: 114.3 / 150.9 and -0.4 / 38.7);
  # the in-model SAC below ran 5.5 and flipped 184.9 on the learnability data.
  # `evaluation.solver.kind=sac evaluation.solver.penalty=0 evaluation.model=method` restores the
  # authors' evaluation.
  model: ensemble
  solver: {kind: mpc, particles: 8, candidates: 500, elites: 50, iterations: 3, penalty: 1.0, uncertainty: particles}
  # The in-model SAC of `evaluation.solver.kind=sac`.
  policy:
    episodes: 50
    warmup_episodes: 1
    horizon: 40
    num_actors: 32
    sac: {hidden_sizes: [64, 64], batch_size: 256}
