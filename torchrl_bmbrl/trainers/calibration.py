"""Calibration and cost of world models: AUSE, training and inference time, stored parameters.

The paper's table (``docs/calibration.md``) compares Bayesian world models on
the buffers of their exploration runs: each model is trained on the first ``train_size``
transitions of its data and tested on the next ``test_size`` (the paper: 18k, then the last
2k of a 20k buffer). Per test transition the *error* is the mean absolute error of the
model's mean prediction, ``mean_d |ŝ'_d − s'_d|`` in raw next-state units (the default,
``error_space="raw"``) or ``mean_d |μ̂_d − y_d|`` in the normalised ``Δs`` space
(``error_space="normalized"``), and the *uncertainty* is an exploration utility (JRD,
entropy, ...) or the predictive standard deviation. Both enter the sparsification curves of
:mod:`~torchrl_bmbrl.metrics.sparsification` in both variants, whose areas are taken by the
trapezoid rule (:attr:`~torchrl_bmbrl.metrics.SparsificationCurves.ause`); the table adds the training time, the time to
predict and score the whole test set, and the numbers each model stores to predict, counted
as the authors count them and as this library stores them.

Data, per model: its own ``models.<name>.data`` (the run dir of that method's exploration),
else the global ``data``; both are any path
:func:`~torchrl_bmbrl.trainers.buffers.load_buffer` reads (a run dir's durable transition
log or its ``buffer`` snapshot). Models with neither use ``train_size + test_size``
random-action steps of ``env`` in episodes of ``episode_length`` steps, collected once and
saved to ``<output_dir>/buffer`` so later runs can reuse them with ``data=``.

Example:
    >>> cfg = load_calibration_config("calibration_quick", ["train_size=300", "test_size=100"])
    >>> list(cfg.models), cfg.train_size, cfg.test_size
    (['MAX', 'LapMCEnt', 'MCDropRenyi'], 300, 100)

    :func:`run_calibration` runs it (its example: toy sizes) and ``result.table`` is the table.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import pathlib
import statistics
import sys
import time
from typing import Callable, Dict, List, Optional

import torch
from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase

from torchrl_bmbrl.metrics.sparsification import SparsificationCurves, sparsification_curves
from torchrl_bmbrl.trainers.run_files import replace_atomically, write_text
from torchrl_bmbrl.trainers.run_files import write_csv as write_csv_file
from torchrl_bmbrl.trainers.config import ConfigError, ModelConfig, UtilityConfig, compose_recipe, fail, validate_model

__all__ = [
    "CalibrationConfig",
    "CalibrationModelConfig",
    "CalibrationResult",
    "CalibrationRow",
    "CalibrationUtilityConfig",
    "ConfigError",
    "collect_random_transitions",
    "data_of",
    "format_calibration_table",
    "load_calibration_config",
    "main",
    "run_calibration",
    "stored_parameter_counts",
]

logger = logging.getLogger(__name__)

PREDICTIVE_STD = "predictive_std"
ERROR_SPACES = ("normalized", "raw")
VARIANTS = ("gustafsson", "authors")
_EVAL_CHUNK = 4096
# Untimed calls before each timing: lazy initialisation, allocator growth, CUDA kernel loading.
WARMUP_CALLS = 2


# --- schema ------------------------------------------------------------------------------
@dataclasses.dataclass
class CalibrationUtilityConfig(UtilityConfig):
    """One uncertainty score of a model (the fields of :class:`~torchrl_bmbrl.trainers.config.UtilityConfig`).

    ``name`` is a ``utility/`` option (``jrd``, ``entropy``, ``disagreement``) or
    ``predictive_std``: ``mean_d sqrt(Σ_dd)`` of the total
    predictive covariance ``Σ = epistemic_cov + diag(aleatoric_var)``, in the error's space.
    ``squash`` is off by default: it is monotone, so it cannot change the ranking, but a
    saturated sigmoid would turn distinct values into ties.
    """

    label: Optional[str] = None  # column name in the table; defaults to ``name``
    squash: bool = False


@dataclasses.dataclass
class CalibrationModelConfig(ModelConfig):
    """A world model (the fields of :class:`~torchrl_bmbrl.trainers.config.ModelConfig`), its data and scores.

    ``data`` is the run dir (or buffer dir) this model is trained and tested on, e.g. the
    exploration run of its own method (``models.MAX.data=runs/MAX/seed0``); ``None`` uses the
    global ``data`` of :class:`CalibrationConfig`.
    """

    data: Optional[str] = None
    utilities: List[CalibrationUtilityConfig] = dataclasses.field(
        default_factory=lambda: [CalibrationUtilityConfig()]
    )


@dataclasses.dataclass
class CalibrationConfig:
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
    from torchrl_bmbrl.utilities import utility_names

    for key in ("train_size", "test_size"):
        if getattr(cfg, key) < 2:
            fail(key, getattr(cfg, key), "at least 2 transitions")
    if cfg.episode_length < 1:
        fail("episode_length", cfg.episode_length, "a positive number of steps")
    if cfg.error_space not in ERROR_SPACES:
        fail("error_space", cfg.error_space, f"one of {ERROR_SPACES}")
    if cfg.num_fractions < 2:
        fail("num_fractions", cfg.num_fractions, "an integer >= 2")
    for key in ("inference_batch", "inference_repeats"):
        if getattr(cfg, key) < 1:
            fail(key, getattr(cfg, key), "a positive integer")
    if cfg.num_threads is not None and cfg.num_threads < 1:
        fail("num_threads", cfg.num_threads, "a positive number of threads or null")
    if not (cfg.device == "cpu" or cfg.device.startswith("cuda")):
        fail("device", cfg.device, "'cpu' or 'cuda[:i]'")
    if cfg.device.startswith("cuda") and not torch.cuda.is_available():
        fail("device", cfg.device, "'cpu' on this machine (CUDA is not available)")
    if not cfg.models:
        fail("models", {}, "at least one named model, e.g. models.MAX.kind=ensemble")
    for name in cfg.select:
        if name not in cfg.models:
            fail("select", list(cfg.select), f"names among models {sorted(cfg.models)}")
    utilities = utility_names()
    for name, model in cfg.models.items():
        prefix = f"models.{name}"
        validate_model(model, prefix)
        if not model.utilities:
            fail(f"{prefix}.utilities", [], "at least one utility, e.g. [{name: jrd}]")
        labels = set()
        for i, utility in enumerate(model.utilities):
            key = f"{prefix}.utilities.{i}"
            if utility.name == "prediction_error":
                fail(f"{key}.name", utility.name, "an uncertainty that does not read the true next state "
                     "(prediction_error is the error itself)")
            if utility.name not in (*utilities, PREDICTIVE_STD):
                fail(f"{key}.name", utility.name,
                     f"one of {[u for u in utilities if u != 'prediction_error'] + [PREDICTIVE_STD]}")
            if utility.covariance not in ("diagonal", "full"):
                fail(f"{key}.covariance", utility.covariance, "'diagonal' or 'full'")
            if utility.decay is not None and not 0.0 <= utility.decay <= 1.0:
                fail(f"{key}.decay", utility.decay, "a value in [0, 1] or null")
            label = utility.label or utility.name
            if label in labels:
                fail(f"{key}.label", utility.label, f"a label distinct from the other utilities of {name} "
                     f"({label!r} is taken)")
            labels.add(label)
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


def _read_saved(data: str, *, key: str = "data") -> TensorDictBase:
    """The transitions saved at ``data``, in collection order (a few MB even at paper scale).

    ``key`` names the config key in the error of a missing or unreadable path.
    """
    from torchrl_bmbrl.trainers.buffers import load_buffer, transitions
    from torchrl_bmbrl.trainers.snapshot import UnsafeSnapshotError
    from torchrl_bmbrl.trainers.transition_log import CorruptLogError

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


# --- data ----------------------------------------------------------------------------------
def collect_random_transitions(
    env_id: str, num_steps: int, *, seed: int, episode_length: int = 100, device: torch.device | str = "cpu"
) -> TensorDictBase:
    """``num_steps`` transitions of uniformly random actions, in collection order.

    Episodes are truncated after ``episode_length`` steps and the env resets itself, so the
    transitions are consecutive within each episode.

    Args:
        env_id: any id :func:`~torchrl_bmbrl.envs.real.make_env` accepts.
        num_steps: number of transitions.

    Keyword Args:
        seed: seeds the env and the actions (the global RNG is left as it was).
        episode_length: steps per episode.
        device: device of the returned TensorDict.

    Returns:
        A TensorDict ``[num_steps]`` with the keys the exploration buffers hold
        (``observation``, ``action``, ``("next", "observation")``, reward and done flags).

    Example:
        >>> td = collect_random_transitions("HalfCheetah-v5", 150, seed=0)
        >>> td["observation"].shape, td["next", "truncated"].sum().item()
        (torch.Size([150, 17]), 1)
    """
    from torchrl_bmbrl.envs.real import make_env
    from torchrl_bmbrl.trainers.buffers import TRANSITION_KEYS

    env = make_env(env_id, seed=seed, max_episode_steps=episode_length, device=device)
    try:
        devices = [torch.device(device)] if torch.device(device).type == "cuda" else []
        with torch.random.fork_rng(devices=devices):
            torch.manual_seed(seed)
            rollout = env.rollout(num_steps, break_when_any_done=False)
    finally:
        env.close()
    keys = [k for k in TRANSITION_KEYS if k in rollout.keys(include_nested=True)]
    return rollout.select(*keys)


def _load_data(cfg, names: list[str], output_dir: pathlib.Path) -> tuple[dict, dict]:
    """Per model name, its ``train_size + test_size`` transitions and a description of them.

    Each distinct path is read once; random transitions are collected (once) only for the
    models without any data.
    """
    from torchrl_bmbrl.trainers.buffers import new_buffer, save_buffer

    needed = cfg.train_size + cfg.test_size
    loaded: dict = {}
    data, sources = {}, {}
    for name in names:
        path, key = data_of(cfg, name)
        if path not in loaded:
            if path is not None:
                saved = _read_saved(path, key=key)
                loaded[path] = saved[:needed], f"{path} (first {needed} of {len(saved)} transitions)"
            else:
                logger.info("No data for %s: collecting %d random-action steps of %s.", name, needed, cfg.env)
                generated = collect_random_transitions(
                    cfg.env, needed, seed=cfg.seed, episode_length=cfg.episode_length
                )
                buffer = new_buffer(needed)
                buffer.extend(generated)
                saved_to = output_dir / "buffer"
                save_buffer(buffer, saved_to)
                loaded[path] = generated, f"{needed} random-action steps of {cfg.env} (saved to {saved_to})"
        data[name], sources[name] = loaded[path]
    return data, sources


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


@dataclasses.dataclass
class CalibrationResult:
    """What :func:`run_calibration` measured and wrote.

    Attributes:
        rows: one :class:`CalibrationRow` per model × utility, in config order.
        errors: per model, the per-test-transition errors ``[test_size]``.
        uncertainties: per ``(model, utility)``, the per-test-transition scores.
        curves: per ``(model, utility)``, the sparsification curves of both variants (their
            table AUSE is :attr:`~torchrl_bmbrl.metrics.SparsificationCurves.ause` of them).
        models: the fitted world models, by name.
        table: the plain-text table.
        csv_path, figure_path, output_dir: where the outputs are.
        data_source: the distinct data sources, ``"; "``-joined.
        data_sources: per model, where its transitions came from.
    """

    rows: list[CalibrationRow]
    errors: dict[str, torch.Tensor]
    uncertainties: dict[tuple[str, str], torch.Tensor]
    curves: dict[tuple[str, str], dict[str, SparsificationCurves]]
    models: dict
    table: str
    csv_path: pathlib.Path
    figure_path: pathlib.Path
    output_dir: pathlib.Path
    data_source: str
    data_sources: dict[str, str] = dataclasses.field(default_factory=dict)


def stored_parameter_counts(model) -> tuple[int, int]:
    """The numbers ``model`` stores to predict: ``(as the authors count them, as stored here)``.

    For a subnet Laplace model with ``S`` subnet weights and ``w`` network weights, the
    authors' count is ``w + S²`` (laplace-torch keeps the full ``S × S`` posterior matrix;
    ``θ_MAP`` is part of the weights) and ours ``w + S + S(S+1)/2``
    (``num_stored_parameters()``: ``θ_MAP`` over the subnet and the Cholesky triangle).
    Ensembles and MC-dropout store only their weights, so both counts are equal.

    Args:
        model: a :class:`~torchrl_bmbrl.models.base.BayesianWorldModel`.

    Returns:
        ``(authors, ours)``.
    """
    from torchrl_bmbrl.models.laplace import SubnetLaplace

    ours = model.num_stored_parameters()
    if not isinstance(model, SubnetLaplace):
        return ours, ours
    s = model.subnet_index.numel() if model.posterior_fitted else model.subnet_size
    return sum(p.numel() for p in model.parameters()) + s * s, ours


# --- measuring ----------------------------------------------------------------------------
def _synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _median_time(fn: Callable[[], object], *, repeats: int, device: torch.device) -> float:
    for _ in range(WARMUP_CALLS):
        fn()
    times = []
    for _ in range(repeats):
        _synchronize(device)
        start = time.perf_counter()
        fn()
        _synchronize(device)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def _scorers(model, utilities) -> dict:
    """Per utility label, its module: it reads a forward pass of the model (normalised ``Δs``
    per sample) and writes ``"utility"`` ``[B, 1]``. ``predictive_std`` has none (see :func:`_moments`)."""
    from torchrl_bmbrl.trainers.builders import make_utility_module

    out = {}
    for ucfg in utilities:
        if ucfg.name == PREDICTIVE_STD:
            continue
        module = make_utility_module(ucfg, model)
        out[ucfg.label or ucfg.name] = module
    return out


def _chunks(td: TensorDictBase):
    for start in range(0, td.shape[0], _EVAL_CHUNK):
        yield td[start : start + _EVAL_CHUNK]


@torch.no_grad()
def _moments(model, td: TensorDictBase, error_space: str) -> tuple[torch.Tensor, torch.Tensor]:
    """``(error [B], predictive std [B])`` of the model's mean prediction, in ``error_space``."""
    obs, act, next_obs = td["observation"], td["action"], td["next", "observation"]
    moments = model.predict_moments(obs, act, normalized=True)
    target = model.normalize_delta(obs, next_obs)
    abs_err = (moments.loc - target).abs()
    var = torch.diagonal(moments.epistemic_cov, dim1=-2, dim2=-1) + moments.aleatoric_var
    std = var.clamp_min(0).sqrt()
    if error_space == "raw":
        # Δs is standardised per dim, so raw units are the normalised ones times the target
        # std: |Δŝ − Δs| · σ = |ŝ' − s'|.
        scale = model.normalizer.target_scale
        abs_err, std = abs_err * scale, std * scale
    return abs_err.mean(-1), std.mean(-1)


@torch.no_grad()
def _score_test_set(model, ucfgs, test: TensorDictBase, *, error_space: str) -> tuple[torch.Tensor, dict]:
    scorers = _scorers(model, ucfgs)
    errors, stds, scores = [], [], {label: [] for label in scorers}
    for chunk in _chunks(test):
        err, std = _moments(model, chunk, error_space)
        errors.append(err)
        stds.append(std)
        if scorers:
            pred = model(chunk.select("observation", "action"))
            for label, module in scorers.items():
                scores[label].append(module(pred)["utility"].squeeze(-1))
    out = {}
    for ucfg in ucfgs:
        label = ucfg.label or ucfg.name
        out[label] = torch.cat(stds) if ucfg.name == PREDICTIVE_STD else torch.cat(scores[label])
    return torch.cat(errors), out


def _inference_time(model, ucfg, inputs: TensorDictBase, *, cfg, device) -> float:
    """Median seconds to score every transition of ``inputs``: model prediction plus the utility.

    ``inputs`` is scored in chunks of at most ``_EVAL_CHUNK`` transitions (one call for the
    paper's 2000), as :func:`_score_test_set` does.
    """
    if ucfg.name == PREDICTIVE_STD:
        def fn():
            return [_moments(model, chunk, cfg.error_space) for chunk in _chunks(inputs)]
    else:
        module = next(iter(_scorers(model, [ucfg]).values()))

        @torch.no_grad()
        def fn():
            return [module(model(chunk.select("observation", "action")))["utility"] for chunk in _chunks(inputs)]
    return _median_time(fn, repeats=cfg.inference_repeats, device=device)


def run_calibration(cfg: DictConfig | CalibrationConfig) -> CalibrationResult:
    """Trains each model on the first ``train_size`` transitions of its data and scores the next ``test_size``.

    Per model × utility it measures AUSE in both variants (``gustafsson``, ``authors``; by
    :attr:`~torchrl_bmbrl.metrics.SparsificationCurves.ause`), the training time (``fit``, including a Laplace posterior), the
    median time to predict and score the whole test set (and, beside it, one batch of
    ``inference_batch``), and the stored parameters counted both ways
    (:func:`stored_parameter_counts`); it writes ``calibration.csv``, ``sparsification.png``,
    ``table.txt`` and ``config.yaml`` to ``output_dir``.

    Args:
        cfg: a config from :func:`load_calibration_config` (validated again here).

    Returns:
        A :class:`CalibrationResult`.

    Raises:
        ConfigError: an invalid config (including missing or short data), before any
            training.

    Example:
        Toy sizes (a few seconds on a CPU): 60 + 20 random-action steps and 8-unit networks.

        >>> import logging, tempfile
        >>> logging.getLogger("torchrl").setLevel(logging.WARNING)  # TorchRL logs storages on stdout
        >>> tiny = [f"models.{m}.{k}" for m in ("MAX", "LapMCEnt", "MCDropRenyi")
        ...         for k in ("hidden_sizes=[8]", "epochs=1", "num_samples=2")]
        >>> cfg = load_calibration_config("calibration_quick", ["train_size=60", "test_size=20",
        ...     "episode_length=40", "models.LapMCEnt.subnet_size=10", f"output_dir={tempfile.mkdtemp()}", *tiny])
        >>> [(r.model, r.utility) for r in run_calibration(cfg).rows]  # doctest: +NORMALIZE_WHITESPACE
        [('MAX', 'jrd'), ('MAX', 'predictive_std'), ('LapMCEnt', 'entropy'),
         ('LapMCEnt', 'predictive_std'), ('MCDropRenyi', 'jrd'), ('MCDropRenyi', 'predictive_std')]
    """
    if not isinstance(cfg, DictConfig):
        cfg = OmegaConf.structured(cfg)
    from torchrl_bmbrl.trainers.run_lock import locked_run_dir

    validate_calibration_config(cfg)
    threads = torch.get_num_threads()
    with locked_run_dir(cfg.output_dir, command="calibrate"):
        if cfg.num_threads is not None:
            torch.set_num_threads(cfg.num_threads)
        try:
            return _run(cfg)
        finally:
            torch.set_num_threads(threads)


def _run(cfg: DictConfig) -> CalibrationResult:
    from torchrl_bmbrl.trainers.builders import fit_model, make_model

    device = torch.device(cfg.device)
    output_dir = pathlib.Path(cfg.output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    write_text(output_dir / "config.yaml", OmegaConf.to_yaml(cfg))

    names = list(cfg.select) or list(cfg.models)
    data, sources = _load_data(cfg, names, output_dir)
    # Built before any training, so a bad model setting fails in seconds, not after a fit.
    models = {}
    for name in names:
        obs_dim, act_dim = data[name]["observation"].shape[-1], data[name]["action"].shape[-1]
        try:
            models[name] = make_model(cfg.models[name], obs_dim, act_dim, device=device)
        except ValueError as err:
            raise ConfigError(f"models.{name}: {err}") from None

    rows, errors, uncertainties, curves = [], {}, {}, {}
    for name in names:
        mcfg, model = cfg.models[name], models[name]
        train = data[name][: cfg.train_size].to(device)
        test = data[name][cfg.train_size : cfg.train_size + cfg.test_size].to(device)
        timing_batch = test[: cfg.inference_batch]
        logger.info("%s (%s): training on %d transitions of %s.", name, mcfg.kind, cfg.train_size, sources[name])
        torch.manual_seed(cfg.seed)
        _synchronize(device)
        start = time.perf_counter()
        fit_model(model, train, mcfg, seed=cfg.seed)
        _synchronize(device)
        train_time = time.perf_counter() - start
        # Dropout masks and posterior samples come from the global RNG: seed the test draw.
        torch.manual_seed(cfg.seed + 1)
        err, scores = _score_test_set(model, mcfg.utilities, test, error_space=cfg.error_space)
        errors[name] = err.cpu()
        stored_authors, stored = stored_parameter_counts(model)
        for ucfg in mcfg.utilities:
            label = ucfg.label or ucfg.name
            unc = scores[label].cpu()
            uncertainties[name, label] = unc
            curves[name, label] = {
                "gustafsson": sparsification_curves(
                    errors[name], unc, variant="gustafsson", num_fractions=cfg.num_fractions
                ),
                "authors": sparsification_curves(errors[name], unc, variant="authors"),
            }
            rows.append(
                CalibrationRow(
                    model=name, kind=mcfg.kind, utility=label, data=sources[name],
                    ause_gustafsson=curves[name, label]["gustafsson"].ause,
                    ause_authors=curves[name, label]["authors"].ause,
                    train_time_s=train_time,
                    inference_time_s=_inference_time(model, ucfg, test, cfg=cfg, device=device),
                    inference_transitions=test.shape[0],
                    batch_inference_time_s=_inference_time(model, ucfg, timing_batch, cfg=cfg, device=device),
                    inference_batch=timing_batch.shape[0],
                    stored_parameters_authors=stored_authors,
                    stored_parameters=stored,
                    mean_error=float(errors[name].mean()),
                    error_space=cfg.error_space,
                    num_train=cfg.train_size,
                    num_test=cfg.test_size,
                )
            )
            logger.info("%s / %s: AUSE %.4f (gustafsson), %.4f (authors).", name, label,
                        rows[-1].ause_gustafsson, rows[-1].ause_authors)

    source = "; ".join(dict.fromkeys(sources.values()))
    table = format_calibration_table(rows)
    csv_path = write_csv(rows, output_dir / "calibration.csv")
    figure_path = plot_sparsification(curves, output_dir / "sparsification.png")
    write_text(output_dir / "table.txt", table + "\n")
    return CalibrationResult(
        rows=rows, errors=errors, uncertainties=uncertainties, curves=curves, models=models, table=table,
        csv_path=csv_path, figure_path=figure_path, output_dir=output_dir, data_source=source,
        data_sources=sources,
    )


# --- outputs -----------------------------------------------------------------------------------
def write_csv(rows: list[CalibrationRow], path: pathlib.Path) -> pathlib.Path:
    """Writes one line per row, columns named as the :class:`CalibrationRow` fields."""
    write_csv_file(path, [dataclasses.asdict(row) for row in rows], fields=[f.name for f in dataclasses.fields(CalibrationRow)])
    return path


def _count(n: int) -> str:
    return f"{n / 1e6:.2f}M" if n >= 1e6 else f"{n / 1e3:.1f}k" if n >= 1e3 else str(n)


def format_calibration_table(rows: list[CalibrationRow], *, source: str = "") -> str:
    """The paper's table as plain text: AUSE (both variants), times, stored parameters (both counts).

    The notes under the table name the error space, the split, what the inference columns
    time, and the data of each model (``source``, when given, replaces that last note).

    Example:
        >>> row = CalibrationRow(model="MAX", kind="ensemble", utility="jrd", data="runs/MAX/seed0",
        ...     ause_gustafsson=0.1, ause_authors=0.05, train_time_s=12.0, inference_time_s=6e-3,
        ...     inference_transitions=2000, batch_inference_time_s=1e-3, inference_batch=128,
        ...     stored_parameters_authors=2_000_000, stored_parameters=2_000_000, mean_error=0.3,
        ...     error_space="raw", num_train=18000, num_test=2000)
        >>> print(format_calibration_table([row]).splitlines()[2])  # doctest: +NORMALIZE_WHITESPACE
        MAX  jrd  0.1000  0.0500  12.00  6.00e-03  1.00e-03  2.00M (2000000)  2.00M (2000000)
    """
    if not rows:
        return "(no rows)"
    first = rows[0]
    header = ["Method", "Utility", "AUSE gustafsson", "AUSE authors", "Training (s)",
              f"Inference (s/{first.inference_transitions} test)", f"Inference (s/{first.inference_batch})",
              "Stored (authors)", "Stored (ours)"]
    body = [
        [r.model, r.utility, f"{r.ause_gustafsson:.4f}", f"{r.ause_authors:.4f}", f"{r.train_time_s:.2f}",
         f"{r.inference_time_s:.2e}", f"{r.batch_inference_time_s:.2e}",
         f"{_count(r.stored_parameters_authors)} ({r.stored_parameters_authors})",
         f"{_count(r.stored_parameters)} ({r.stored_parameters})"]
        for r in rows
    ]
    widths = [max(len(line[i]) for line in [header, *body]) for i in range(len(header))]
    fmt = lambda line: "  ".join(cell.ljust(w) for cell, w in zip(line, widths)).rstrip()  # noqa: E731
    lines = [fmt(header), "  ".join("-" * w for w in widths), *map(fmt, body)]
    notes = [
        f"error: per-transition MAE of the mean prediction ({first.error_space} units), "
        f"train {first.num_train} / test {first.num_test} transitions",
        "AUSE: trapezoid areas over the curve points (np.trapz); 'authors' = the authors' variant",
        f"inference: median s to predict and score all {first.inference_transitions} test transitions "
        f"(the paper's column); s/{first.inference_batch}: one batch",
        "stored: authors = weights + S^2 (full subnet covariance); ours = weights + S + S(S+1)/2 "
        "(subnet MAP and Cholesky factor); equal for ensembles and dropout",
    ]
    if source:
        notes.append(f"data: {source}")
    else:
        by_data: dict[str, list[str]] = {}
        for r in rows:
            models = by_data.setdefault(r.data, [])
            if r.model not in models:
                models.append(r.model)
        if len(by_data) == 1:
            notes.append(f"data: {first.data}")
        else:
            notes.extend(f"data of {', '.join(models)}: {data}" for data, models in by_data.items())
    return "\n".join(lines + [""] + notes)


def plot_sparsification(curves: dict, path: pathlib.Path) -> pathlib.Path:
    """One panel per AUSE variant: each model × utility curve (solid) and its model's oracle (dashed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(VARIANTS), figsize=(6 * len(VARIANTS), 4.5), squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    models = list(dict.fromkeys(model for model, _ in curves))
    styles = ["-", "-.", ":", (0, (5, 1, 1, 1, 1, 1))]
    for ax, variant in zip(axes[0], VARIANTS):
        for m, model in enumerate(models):
            # One colour per model; its utilities differ by line style, its oracle is dashed
            # (the oracle depends on the model's errors only).
            color = colors[m % len(colors)]
            own = [(u, by_variant[variant]) for (name, u), by_variant in curves.items() if name == model]
            for k, (utility, c) in enumerate(own):
                ax.plot(c.fractions.cpu(), c.model.cpu(), color=color, linestyle=styles[k % len(styles)],
                        label=f"{model} / {utility} (AUSE {c.ause:.3f})")
            oracle = own[0][1]
            ax.plot(oracle.fractions.cpu(), oracle.oracle.cpu(), color=color, linestyle="--", alpha=0.7,
                    label=f"{model} oracle")
        ax.set_title({"gustafsson": "Gustafsson et al. (normalised RMSE of the kept points)",
                      "authors": "authors' variant (share of the total error left)"}[variant], fontsize=10)
        ax.set_xlabel("fraction of the most uncertain test transitions removed")
        ax.set_ylabel("normalised RMSE" if variant == "gustafsson" else "remaining error share")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    try:
        replace_atomically(path, lambda tmp: fig.savefig(tmp, dpi=120, format="png"))
    finally:
        plt.close(fig)
    return path


# --- command line --------------------------------------------------------------------------------
def main(argv: list[str] | None = None) -> int:
    """``bmbrl calibrate <recipe> key=value ...``: runs, prints the table and the output paths.

    Returns:
        0 on success; 2 on a config error or an ``output_dir`` in use by another command, 1 when
        a file could not be written (a full disk); the message goes to stderr.

    Example:
        A bad override is a config error (exit status 2), reported before any work:

        >>> main(["calibration_quick", "train_size=0"])
        2

        A run at toy sizes is the example of :func:`run_calibration`.
    """
    parser = argparse.ArgumentParser(prog="bmbrl calibrate", description="AUSE, training/inference time and storage per model.")
    parser.add_argument("recipe", help="calibration_quick, calibration_paper or a YAML file")
    parser.add_argument("overrides", nargs="*", help="key=value, e.g. models.MAX.data=runs/MAX/seed0 device=cuda")
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    from torchrl_bmbrl.recipes.calibrate import calibrate

    from torchrl_bmbrl.trainers.run_files import RunWriteError
    from torchrl_bmbrl.trainers.run_lock import RunDirLockedError

    try:
        cfg = load_calibration_config(args.recipe, args.overrides)
        report = calibrate(cfg)
    except (ConfigError, RunDirLockedError) as err:
        print(f"bmbrl calibrate: error: {err}", file=sys.stderr)
        return 2
    except RunWriteError as err:
        print(f"bmbrl calibrate: error: {err}", file=sys.stderr)
        return 1
    print(report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
