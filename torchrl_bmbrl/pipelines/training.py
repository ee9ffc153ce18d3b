"""Deprecated: in-model training lives in :mod:`torchrl_bmbrl.trainers.in_model`.

Each name this module had is still found here, with a ``FutureWarning``: import it from
:mod:`torchrl_bmbrl.trainers.in_model` (or :mod:`torchrl_bmbrl.trainers`) instead.

Example:
    >>> import warnings
    >>> from torchrl_bmbrl.pipelines import training
    >>> with warnings.catch_warnings(record=True) as caught:
    ...     warnings.simplefilter("always")
    ...     train_in_model = training.train_in_model
    >>> train_in_model.__module__, caught[0].category.__name__
    ('torchrl_bmbrl.trainers.in_model', 'FutureWarning')
"""

import warnings

from torchrl_bmbrl.trainers import in_model

#: The names of the old module, each now in :mod:`torchrl_bmbrl.trainers.in_model`.
MOVED = (
    "NORMALIZED_OBSERVATION_KEY", "check_finite_agent", "imagined_start_states", "make_agent", "make_imagined_env",
    "observation_norm", "relabel", "rewarded_transitions", "sac_config", "task_relabel", "train_in_model",
    "train_reactive",
)


def __getattr__(name: str):
    if name not in MOVED:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    warnings.warn(f"torchrl_bmbrl.pipelines.training.{name} moved to torchrl_bmbrl.trainers.in_model.{name}; "
                  "the old path will be removed.", FutureWarning, stacklevel=2)
    return getattr(in_model, name)
