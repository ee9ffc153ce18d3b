"""The recipe scripts and their Hydra YAMLs, installed as ``torchrl_bmbrl.recipes``.

``explore.py``, ``evaluate.py``, ``run.py`` (primary config ``config.yaml``: groups ``method/``,
``env/``, ``method_env/``, ``scale/``) and ``calibrate.py`` (``calibration_*.yaml``) are
``@hydra.main`` scripts around the library's commands (:mod:`torchrl_bmbrl.pipelines.commands`,
:mod:`torchrl_bmbrl.experiments.calibration.command`), which ``bmbrl explore|evaluate|run|calibrate``
call too. The library never imports these scripts. From a checkout or an installed package::

    python recipes/run.py scale=cpu
    python recipes/explore.py -m method=LapMCEnt env=panda scale=cpu seed=0,1
    python -m torchrl_bmbrl.recipes.calibrate --config-name calibration_quick
"""
