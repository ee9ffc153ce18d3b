# @package _global_
# MuJoCo HalfCheetah as the authors observe it (torchrl_bmbrl.envs.halfcheetah): gymnasium's
# HalfCheetah-v5 physics, 19 entries with the body angle as its sine and cosine and the
# step-averaged x velocity first; running and flipping are scored from the same exploration
# buffer. The schema's defaults are its settings. Gymnasium's stock 17-D layout: env=halfcheetah_v5.
env: torchrl_bmbrl/MagellanHalfCheetah-v5
