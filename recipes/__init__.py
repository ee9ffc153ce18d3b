"""The recipe scripts and their Hydra YAMLs, installed as ``torchrl_bmbrl.recipes``.

``explore.py``, ``evaluate.py``, ``run.py`` (primary config ``config.yaml``: groups ``method/``,
``env/``, ``method_env/``, ``scale/``) and ``calibrate.py`` (``calibration_*.yaml``) are
``@hydra.main`` scripts, and ``bmbrl explore|evaluate|run|calibrate`` call the same entry
points. From a checkout or an installed package::

    python recipes/run.py scale=cpu
    python recipes/explore.py -m method=LapMCEnt env=panda scale=cpu seed=0,1
    python -m torchrl_bmbrl.recipes.calibrate --config-name calibration_quick
"""

from __future__ import annotations

import contextlib
import logging
import sys

from omegaconf import DictConfig

from torchrl_bmbrl.trainers.config import RunConfig, checked, typed_config


def hydra_run_config(composed: DictConfig) -> DictConfig:
    """What ``@hydra.main`` composed, typed, bound and validated as ``bmbrl`` does (see
    :func:`~torchrl_bmbrl.trainers.config.load_config`), with the run's torch threads set.

    Raises:
        ConfigError: naming the offending key.
    """
    cfg = checked(typed_config(composed, [], RunConfig))
    start(cfg)
    return cfg


@contextlib.contextmanager
def exit_status():
    """Ends a recipe script as ``bmbrl`` ends: a run dir in use by another command exits with
    status 2, a run file that could not be written (a full disk) with status 1, each with its
    message and no traceback."""
    from torchrl_bmbrl.trainers.run_files import RunWriteError
    from torchrl_bmbrl.trainers.run_lock import RunDirLockedError

    try:
        yield
    except RunDirLockedError as err:
        logging.getLogger("torchrl_bmbrl").error("%s", err)
        sys.exit(2)
    except RunWriteError as err:
        logging.getLogger("torchrl_bmbrl").error("%s", err)
        sys.exit(1)


def start(cfg) -> None:
    """Process-wide settings of a run: torch's CPU threads, and a quiet TorchRL logger."""
    import torch
    import torchrl  # noqa: F401  (it sets its logger's level on import)

    if cfg.threads is not None:
        torch.set_num_threads(cfg.threads)
    # TorchRL announces every storage it allocates; keep the report readable.
    if not logging.getLogger("torchrl_bmbrl").isEnabledFor(logging.DEBUG):
        logging.getLogger("torchrl").setLevel(logging.WARNING)
