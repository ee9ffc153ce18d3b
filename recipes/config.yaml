# The primary config of explore.py, evaluate.py and run.py (and of `bmbrl explore|evaluate|run|config`):
# the typed schema (run_config, torchrl_bmbrl/configs/schema.py), a method, an environment, the
# method's own settings on that environment when it has some (method_env/<method>_<env>.yaml, e.g.
# LapMCEnt_panda) and a size; later command-line overrides win.
#   python recipes/run.py                                  # the quickstart
#   python recipes/explore.py method=MAX env=panda scale=cpu seed=1
#   python recipes/explore.py -m method=LapMCEnt scale=cpu seed=0,1,2
defaults:
  - run_config
  - method: quickstart
  - env: halfcheetah
  - optional method_env: ${method}_${env}
  - scale: paper
  - _self_
