# @package _global_
# CPU-sized end-to-end run on HalfCheetah (about 3 minutes on 2 idle cores) that shows what the
# library is for: explore 2000 real steps with subnetwork Laplace + entropy (the authors'
# algorithm at a small size, docs/fidelity.md: their SAC, a fresh agent per refit and per real
# episode, imagined actors starting from the current real state), and, side by side, 2000 steps
# of random actions. Two settings depart from the authors' (docs/results.md, "Why the small
# explorer stalled"): at this size the model's aleatoric noise is ~95% of its predictive
# variance, so moment-sampled imagined states diffuse whatever the policy does and the imagined
# utility barely depends on the actions; and the deterministic mean of a policy trained for 100
# updates is close to a constant action, which parks the real cheetah in one posture. So the
# imagined step follows the predictive mean (policy.sampling: mean) and the real env gets the
# stochastic policy's samples (exploration.deploy: stochastic); `exploration.policy.sampling=moments
# exploration.deploy=deterministic` restores the authors' (it stalls at 41-43 cells here).
# A third departure, the utility's squash 3.5·σ(H/10) instead of the authors' σ(H/100): the
# entropy of this small model spans a few nats between states (std 4-9), which σ(H/100) turns
# into ~0.05 of reward, a third of SAC's entropy bonus α·H(π) ≈ 0.17; with the temperature at
# 10 it spans ~0.33, and the policy then seeks uncertain states (on 9 untuned seeds the real
# transitions it collects score 1.90 under the model against the warm-up's 1.49, where σ(H/100)
# gave 1.75 against 1.72); `exploration.utility.squash_temperature=100` restores the authors'.
# Then print the state-space coverage of both, fit an evaluation ensemble on each buffer, solve
# running and flipping in it by model-predictive control (the CPU presets' pessimistic CEM at a
# smaller size), and score 2 real episodes per task. At this size the exploration policy trains
# for under 20 s in all: see docs/results.md for the study.
# Paper-scale settings: the method recipes (e.g. LapMCEnt.yaml); CPU study sizes: scale=cpu;
# the Panda scene: env=panda (method_env/quickstart_panda.yaml).
defaults:
  - /model@exploration.model: laplace
  - /utility@exploration.utility: entropy
  - _self_
method: LapMCEnt
run_dir: runs/quickstart/${method}/seed${seed}
seed: 0
device: cpu
compare:
  # Random is evaluated with MAX's model, as the authors do: an ensemble imagining with TS1.
  Random: {exploration: {mode: random}, evaluation: {model: ensemble, policy: {sampling: ts1}}}
exploration:
  mode: active
  # 2000 steps since issue 31: from 1000 transitions no solver tried scored positive on both tasks
  # for both methods (docs/results.md, "The quickstart, before and after").
  steps: 2000
  warmup_steps: 200
  replan_every: 100
  save_every: 200
  deploy: stochastic
  model:
    hidden_sizes: [64, 64]
    subnet_size: 200
    noise_multiplier: 5.0
    epochs: 20
  utility:
    squash_temperature: 10.0
  # The policy budget per fresh agent: 20 reactive updates + 4 episodes x 20 imagined steps
  # (one update per step after each frozen-policy episode) = 100 SAC updates, from 32 imagined
  # actors (the authors': 100 + 47 x 50 = 2450 from 128). Issue 20's speed round made it ~2x
  # cheaper, and the budget curve (docs/results.md, studies/budget.py, 3 seeds) says not to spend
  # that on it: at 1000 real steps LapMCEnt covers 84 / 123 / 82 / 71 cells at 40 / 100 / 320 /
  # 1050 updates per agent (a longer-trained SAC policy is less random, and at this size its
  # randomness is what covers). 100 is the best of the curve at this run's length. The curve
  # grows horizon and actors with the updates (320: 30 steps; 1050: 50 steps x 64 actors), so
  # it does not tell them apart: they stay the quickstart's. With the squash at temperature 10,
  # 310 (at this horizon), 320 and 1050 updates per agent stall on the tuning seeds (27-44 cells):
  # the longer-trained policy's entropy falls and its samples stop moving the cheetah
  # (docs/results.md).
  policy:
    episodes: 4
    horizon: 20
    num_actors: 32
    warmup_episodes: 1
    reactive_updates: 20
    sampling: mean
    sac:
      hidden_sizes: [64, 64]
      batch_size: 256
evaluation:
  steps: [2000]
  episodes: 2
  # At least 3500 minibatch updates: 500 epochs of the 2000 transitions (7 full batches each),
  # near the 4680 of scale=cpu20k's 60 epochs of 20k. 60 epochs here would be 420. On a
  # 1000-step tuning buffer the planner scored negative on both tasks after 60 epochs (180
  # updates) and positive after 1000 (3000).
  epochs: 60
  min_updates: 3500
  model: ensemble
  ensemble:
    num_samples: 5
    hidden_sizes: [128, 128]
  # One clip per method and task, of its first episode: <run_dir>/videos/*.gif (logger=none:
  # none). Rendering its 50 frames adds about 1.5 s per recorded episode on 2026-12-24's
  # machine (software EGL, no GPU; 2.7 s when the env rendered all 100).
  video: true
  video_episodes: 1
  # The CPU presets' solver (scale=cpu: CEM, TS-inf particles one per member, each step's reward
  # minus 1 x the particles' spread) at a quarter of its model evaluations: 200 candidates x 20
  # steps x 3 iterations x 5 particles, about 10 s per episode. Tuned on quickstart buffers of
  # seeds 51-54 only (docs/results.md). `exploration.steps=1000 evaluation.steps=[1000]
  # evaluation.solver.kind=sac evaluation.solver.penalty=0 evaluation.model=method
  # evaluation.min_updates=null` restores the quickstart before issue 31: the authors' in-model
  # SAC below, which scored negative on both tasks.
  solver: {kind: mpc, particles: 5, candidates: 200, elites: 20, iterations: 3, horizon: 20, penalty: 1.0,
           uncertainty: particles}
  # The in-model SAC of `evaluation.solver.kind=sac`.
  policy:
    episodes: 12
    horizon: 40
    num_actors: 32
    warmup_episodes: 1
    sampling: moments
    sac:
      hidden_sizes: [64, 64]
      batch_size: 256
      alpha: 0.1
