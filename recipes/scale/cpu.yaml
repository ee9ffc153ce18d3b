# @package _global_
# scale=cpu: the largest common size at which the CPU study (docs/results.md) fits in about two
# hours on 2 cores. The same for every method; a method recipe keeps its own settings (model
# kind, utility, sampling, ...), only the sizes below change. 2000 real steps, refit every 100
# (and, with 100-step real episodes, a fresh agent every 100 steps), 8 members / samples of
# 2 x 128, SAC 2 x 64 trained by 30 reactive updates + 6 imagined episodes x 40 steps x 32
# actors per fresh agent (plus 1 random); evaluation at 1000 and 2000 steps, one real
# episode per task and seed (the spread is over seeds), planned by MPC. About 5 minutes per
# active run before its evaluation, which adds about 50-75 s per real episode (4 per run).
scale: cpu
threads: 1
exploration:
  steps: 2000
  warmup_steps: 200
  replan_every: 100
  save_every: 200
  # Two hidden layers: MC-dropout follows the second (the method recipes' third of four).
  model: {num_samples: 8, hidden_sizes: [128, 128], dropout_after: 2, subnet_size: 200, epochs: 20}
  # 30 reactive + 6 policy episodes x 40 steps = 270 SAC updates per fresh agent, from 32 actors.
  # Kept after issue 20's speed round (the update is ~2x cheaper): the quickstart-sized budget
  # curve (docs/results.md) covers less at 320 updates per agent than at 100, for LapMCEnt and
  # for the no-utility control, so more budget here would not buy exploration. The curve ran
  # with the quickstart's two departures (mean imagination, stochastic deployment); this scale
  # keeps the method recipes' settings, which the curve does not measure.
  policy:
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
  # scale=cpu20k's in-model SAC (50 imagined episodes, more than this scale's 15 below) ran 5.5
  # and flipped 184.9 on the learnability data.
  # `evaluation.solver.kind=sac evaluation.solver.penalty=0 evaluation.model=method` restores the
  # authors' evaluation.
  model: ensemble
  solver: {kind: mpc, particles: 8, candidates: 500, elites: 50, iterations: 3, penalty: 1.0, uncertainty: particles}
  # The in-model SAC of `evaluation.solver.kind=sac`.
  policy:
    episodes: 15
    warmup_episodes: 1
    horizon: 40
    num_actors: 32
    sac: {hidden_sizes: [64, 64], batch_size: 256}
