# @package _global_
# Random exploration: uniform actions for every step — paper-scale HalfCheetah recipe: 20k real steps;
# evaluated every 2000 steps with MAX's ensemble as the evaluation model (the authors' code). Sized for a GPU.
#   bmbrl run Random device=cuda seed=0
method: Random
exploration:
  mode: random
evaluation:
  model: ensemble
