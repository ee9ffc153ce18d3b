"""The calibration study's config: which models, utilities and data, validated before any work."""

from __future__ import annotations

import dataclasses
import logging
import pathlib
from typing import Dict, List, Optional

import torch
from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase

from torchrl_bmbrl.configs.checks import check_device
from torchrl_bmbrl.configs.recipes import ConfigError, check_sections, compose_recipe, fail
from torchrl_bmbrl.configs.schema import UTILITY_CONFIGS, AnyModelConfig, Checked, UtilityConfig, bad, check_choice, check_positive

logger = logging.getLogger(__name__)
ERROR_SPACES = ("normalized", "raw")
VARIANTS = ("gustafsson", "authors")


# --- schema ------------------------------------------------------------------------------
@dataclasses.dataclass
class CalibrationUtilityConfig(UtilityConfig):
    """One uncertainty score of a model (the fields of :class:`~torchrl_bmbrl.configs.schema.UtilityConfig`).

    ``name`` is a ``utility/`` option (``jrd``, ``entropy``, ``disagreement``) or
    ``predictive_std``: ``mean_d sqrt(Σ_dd)`` of the total
    predictive covariance ``Σ = epistemic_cov + diag(aleatoric_var)``, in the error's space.
    ``squash`` is off by default: it is monotone, so it cannot change the ranking, but a
    saturated sigmoid would turn distinct values into ties.
    """

    label: Optional[str] = None  # column name in the table; defaults to ``name``
    squash: bool = False

    def check_name(self) -> None:
        if self.name == "prediction_error":
            bad("name", self.name, "an uncertainty that does not read the true next state "
                "(prediction_error is the error itself)")
        check_choice(self, "name", (*(u for u in UTILITY_CONFIGS if u != "prediction_error"), PREDICTIVE_STD))


@dataclasses.dataclass
class CalibrationModelConfig(AnyModelConfig):
    """A world model (the fields of every kind, :class:`~torchrl_bmbrl.configs.schema.AnyModelConfig`), its data and scores.

    ``data`` is the run dir (or buffer dir) this model is trained and tested on, e.g. the
    exploration run of its own method (``models.MAX.data=runs/MAX/seed0``); ``None`` uses the
    global ``data`` of :class:`CalibrationConfig`.
    """

    data: Optional[str] = None
    utilities: List[CalibrationUtilityConfig] = dataclasses.field(
        default_factory=lambda: [CalibrationUtilityConfig()]
    )

    def check(self) -> None:
        super().check()
        if not self.utilities:
            bad("utilities", [], "at least one utility, e.g. [{name: jrd}]")
        labels = set()
        for i, utility in enumerate(self.utilities):
            label = utility.label or utility.name
            if label in labels:
                bad(f"utilities.{i}.label", utility.label, f"a label distinct from the model's other utilities "
                    f"({label!r} is taken)")
            labels.add(label)


@dataclasses.dataclass
class CalibrationConfig(Checked):
    """A calibration run: data, split, models with their utilities, timing and outputs."""

    # A run dir or a buffer dir, for the models without their own ``models.<name>.data``;
    # None: those models use generated random transitions.
    data: Optional[str] = None
    env: str = "HalfCheetah-v5"  # the env of generated data
    episode_length: int = 100
    train_size: int = 18_000
    test_size: int = 2_000
    models: Dict[str, CalibrationModelConfig] = dataclasses.field(default_factory=dict)
    select: List[str] = dataclasses.field(default_factory=list)  # run only these models; [] = all
    error_space: str = "raw"
    num_fractions: int = 100
    # The inference column times the whole test set; this batch size gives a second,
    # per-batch figure.
    inference_batch: int = 128
    inference_repeats: int = 20
    seed: int = 0
    device: str = "cpu"
    # CPU threads of torch during the run (None: leave torch's setting). On a shared CPU, one
    # thread keeps small-op timings from being inflated by threads waiting on each other.
    num_threads: Optional[int] = None
    output_dir: str = "runs/calibration"

    def check(self) -> None:
        for key in ("train_size", "test_size"):
            if getattr(self, key) < 2:
                bad(key, getattr(self, key), "at least 2 transitions")
        check_positive(self, "episode_length", what="a positive number of steps")
        check_choice(self, "error_space", ERROR_SPACES)
        if self.num_fractions < 2:
            bad("num_fractions", self.num_fractions, "an integer >= 2")
        check_positive(self, "inference_batch", "inference_repeats")
        if self.num_threads is not None and self.num_threads < 1:
            bad("num_threads", self.num_threads, "a positive number of threads or null")
        check_device(self)
        for name in self.select:
            if name not in self.models:
                bad("select", list(self.select), f"names among models {sorted(self.models)}")


ConfigStore.instance().store(name="calibration_config", node=CalibrationConfig)


def load_calibration_config(recipe: str | pathlib.Path, overrides: list[str] | None = None) -> DictConfig:
    """Composes a calibration recipe with Hydra, applies ``key=value`` overrides, validates it.

    Args:
        recipe: a shipped recipe name (``calibration_quick``, ``calibration_paper``) or a path
            to a YAML file.
        overrides: e.g. ``["device=cuda", "models.MAX.data=runs/MAX/seed0", "models.MAX.epochs=10"]``.

    Returns:
        The validated config, typed by :class:`CalibrationConfig` (an OmegaConf structured
        config).

    Raises:
        ConfigError: unknown recipe or key, wrong type, or a bad value (the message names
            the key); also a missing ``data`` / ``models.<name>.data`` or one too short for
            ``train_size + test_size``.

    Example:
        >>> cfg = load_calibration_config("calibration_quick", ["test_size=300"])
        >>> cfg.test_size, sorted(cfg.models)
        (300, ['LapMCEnt', 'MAX', 'MCDropRenyi'])
    """
    cfg = compose_recipe(recipe, overrides, CalibrationConfig, kind="calibration")
    validate_calibration_config(cfg)
    return cfg


def validate_calibration_config(cfg: DictConfig | CalibrationConfig) -> None:
    """Checks what types alone cannot: ranges, names, the data of each model, the device.

    The data of every model that will run (``select``, or all) is read once to count its
    transitions (a few MB at paper scale), so a missing or short run dir fails here, before
    any fitting.

    Raises:
        ConfigError: naming the first offending key (``data`` or ``models.<name>.data`` for
            the data).
    """
    # As a run's method, the models are what a recipe must name: the default has none.
    if not cfg.models:
        fail("models", {}, "at least one named model, e.g. models.MAX.kind=ensemble")
    check_sections(cfg if isinstance(cfg, DictConfig) else OmegaConf.structured(cfg))
    if cfg.device.startswith("cuda") and not torch.cuda.is_available():
        fail("device", cfg.device, "'cpu' on this machine (CUDA is not available)")
    needed = cfg.train_size + cfg.test_size
    lengths: dict[str, int] = {}
    for name in list(cfg.select) or list(cfg.models):
        path, key = data_of(cfg, name)
        if path is None:
            continue
        if path not in lengths:
            lengths[path] = len(_read_saved(path, key=key))
        if needed > lengths[path]:
            raise ConfigError(
                f"train_size={cfg.train_size} + test_size={cfg.test_size} = {needed}: expected at most the "
                f"{lengths[path]} transitions of {key}={path!r}."
            )


def data_of(cfg: DictConfig | CalibrationConfig, name: str) -> tuple[Optional[str], Optional[str]]:
    """Where model ``name`` takes its transitions from, and the config key that says so.

    Returns:
        ``(models.<name>.data, "models.<name>.data")`` when the model has its own data, else
        ``(data, "data")`` when the global one is set, else ``(None, None)`` (random
        transitions).
    """
    own = cfg.models[name].data
    if own is not None:
        return own, f"models.{name}.data"
    if cfg.data is not None:
        return cfg.data, "data"
    return None, None


PREDICTIVE_STD = "predictive_std"


# --- results ---------------------------------------------------------------------------------
@dataclasses.dataclass
class CalibrationRow:
    """One line of the table: a model scored by one utility.

    Attributes:
        model, kind, utility: the model's name and kind, the utility's label.
        data: where the model's transitions came from (:func:`data_of`).
        ause_gustafsson, ause_authors: :attr:`~torchrl_bmbrl.metrics.SparsificationCurves.ause` of both variants.
        train_time_s: seconds of ``fit`` (shared by the rows of a model).
        inference_time_s: median seconds to predict and score all ``inference_transitions``
            test transitions (the paper's inference column).
        inference_transitions: the test transitions of one timed call (``test_size``).
        batch_inference_time_s: median seconds for one batch of ``inference_batch`` test
            transitions.
        inference_batch: the size of that batch (``min(inference_batch, test_size)``).
        stored_parameters_authors: the numbers stored as the authors count them (subnet
            Laplace: weights + ``S²``, the full posterior covariance).
        stored_parameters: ``model.num_stored_parameters()`` (subnet Laplace: weights +
            ``S + S(S+1)/2``, ``θ_MAP`` over the subnet and the Cholesky triangle).
        mean_error: the mean of the per-transition errors, in ``error_space`` units.
        error_space: ``raw`` or ``normalized``.
        num_train, num_test: the split.
    """

    model: str
    kind: str
    utility: str
    data: str
    ause_gustafsson: float
    ause_authors: float
    train_time_s: float
    inference_time_s: float
    inference_transitions: int
    batch_inference_time_s: float
    inference_batch: int
    stored_parameters_authors: int
    stored_parameters: int
    mean_error: float
    error_space: str
    num_train: int
    num_test: int



def _read_saved(data: str, *, key: str = "data") -> TensorDictBase:
    """The transitions saved at ``data``, in collection order (a few MB even at paper scale).

    ``key`` names the config key in the error of a missing or unreadable path.
    """
    from torchrl_bmbrl.storage.buffers import load_buffer, transitions
    from torchrl_bmbrl.storage.snapshot import UnsafeSnapshotError
    from torchrl_bmbrl.storage.transition_log import CorruptLogError

    path = pathlib.Path(data)
    try:
        try:
            buffer = load_buffer(path)
        except FileNotFoundError:
            # A run dir that kept only its buffer/ snapshot.
            if not (path / "buffer").is_dir():
                raise
            buffer = load_buffer(path / "buffer")
    except (FileNotFoundError, CorruptLogError) as err:
        raise ConfigError(
            f"{key}={data!r}: expected a run dir, a transition log or a replay-buffer snapshot ({err})"
        ) from None
    except UnsafeSnapshotError as err:
        raise ConfigError(f"{key}={data!r}: {err}") from None
    return transitions(buffer)
