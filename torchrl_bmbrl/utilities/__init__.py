"""Exploration utilities: how interesting a transition is to a Bayesian world model.

Plain tensor functions (:mod:`~torchrl_bmbrl.utilities.functional`, member dim ``-2``), the
same as TensorDict modules that read the models' ``("prediction", ...)`` entries and write
``"utility"`` (:mod:`~torchrl_bmbrl.utilities.modules`), and a TorchRL transform that writes a
utility as the reward (:class:`UtilityReward`). See ``docs/utilities.md``.
"""

from torchrl_bmbrl.utilities.functional import (
    disagreement,
    epistemic_std,
    gaussian_entropy,
    jensen_renyi_divergence,
    mutual_information,
    prediction_error,
    squash,
)
from torchrl_bmbrl.utilities.modules import (
    DELTA_EPISTEMIC_COV_KEY,
    DELTA_LOC_KEY,
    DELTA_TARGET_KEY,
    DELTA_VAR_KEY,
    UTILITY_KEY,
    Disagreement,
    GaussianEntropy,
    JensenRenyiDivergence,
    MutualInformation,
    PredictionError,
    UtilityModule,
    make_utility,
    utility_names,
)
from torchrl_bmbrl.utilities.transforms import UncertaintyPenalty, UtilityReward

__all__ = [
    "DELTA_EPISTEMIC_COV_KEY",
    "DELTA_LOC_KEY",
    "DELTA_TARGET_KEY",
    "DELTA_VAR_KEY",
    "UTILITY_KEY",
    "Disagreement",
    "GaussianEntropy",
    "JensenRenyiDivergence",
    "MutualInformation",
    "PredictionError",
    "UncertaintyPenalty",
    "UtilityModule",
    "UtilityReward",
    "disagreement",
    "epistemic_std",
    "gaussian_entropy",
    "jensen_renyi_divergence",
    "make_utility",
    "mutual_information",
    "prediction_error",
    "squash",
    "utility_names",
]
