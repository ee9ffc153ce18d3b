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
:func:`~torchrl_bmbrl.storage.buffers.load_buffer` reads (a run dir's durable transition
log or its ``buffer`` snapshot). Models with neither use ``train_size + test_size``
random-action steps of ``env`` in episodes of ``episode_length`` steps, collected once and
saved to ``<output_dir>/buffer`` so later runs can reuse them with ``data=``.

Example:
    >>> from torchrl_bmbrl.experiments.calibration.schema import load_calibration_config
    >>> cfg = load_calibration_config("calibration_quick", ["train_size=300", "test_size=100"])
    >>> list(cfg.models), cfg.train_size, cfg.test_size
    (['MAX', 'LapMCEnt', 'MCDropRenyi'], 300, 100)

    :func:`run_calibration` runs it (its example: toy sizes) and ``result.table`` is the table.
"""

from __future__ import annotations

import dataclasses
import logging
import pathlib
import statistics
import time
import zlib
from typing import Callable

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase

from torchrl_bmbrl.configs.recipes import ConfigError
from torchrl_bmbrl.experiments.calibration.report import format_calibration_table, plot_sparsification, write_csv
from torchrl_bmbrl.experiments.calibration.schema import (
    PREDICTIVE_STD,
    CalibrationConfig,
    CalibrationRow,
    _read_saved,
    data_of,
    validate_calibration_config,
)
from torchrl_bmbrl.metrics.sparsification import SparsificationCurves, sparsification_curves
from torchrl_bmbrl.seeding import stream_generator
from torchrl_bmbrl.storage.run_files import write_text

logger = logging.getLogger(__name__)
_EVAL_CHUNK = 4096
# Untimed calls before each timing: lazy initialisation, allocator growth, CUDA kernel loading.
WARMUP_CALLS = 2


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
        seed: seeds the env; the actions are the seed's warm-up stream (:class:`~torchrl_bmbrl.trainers.hooks.RandomActions`).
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
    from torchrl_bmbrl.envs.real import action_bounds, make_env
    from torchrl_bmbrl.storage.buffers import TRANSITION_KEYS
    from torchrl_bmbrl.trainers.hooks import RandomActions

    env = make_env(env_id, seed=seed, max_episode_steps=episode_length, device=device)
    try:
        # The exploration's warm-up actions of that seed (its "warmup" stream).
        rollout = env.rollout(num_steps, RandomActions(*action_bounds(env.action_spec), seed=seed), break_when_any_done=False)
    finally:
        env.close()
    keys = [k for k in TRANSITION_KEYS if k in rollout.keys(include_nested=True)]
    return rollout.select(*keys)


def _load_data(cfg, names: list[str], output_dir: pathlib.Path) -> tuple[dict, dict]:
    """Per model name, its ``train_size + test_size`` transitions and a description of them.

    Each distinct path is read once; random transitions are collected (once) only for the
    models without any data.
    """
    from torchrl_bmbrl.storage.buffers import new_buffer, save_buffer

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
    return model.authors_parameter_count(), model.num_stored_parameters()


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
    from torchrl_bmbrl.configs.factories import make_utility_module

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
        >>> from torchrl_bmbrl.experiments.calibration.schema import load_calibration_config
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
    from torchrl_bmbrl.storage.run_lock import locked_run_dir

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
    from torchrl_bmbrl.configs.factories import fit_model, make_model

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
            init = stream_generator(cfg.seed, "model_init", index=zlib.crc32(name.encode()), device=device)
            models[name] = make_model(cfg.models[name], obs_dim, act_dim, device=device, generator=init)
        except ValueError as err:
            raise ConfigError(f"models.{name}: {err}") from None

    rows, errors, uncertainties, curves = [], {}, {}, {}
    for name in names:
        mcfg, model = cfg.models[name], models[name]
        train = data[name][: cfg.train_size].to(device)
        test = data[name][cfg.train_size : cfg.train_size + cfg.test_size].to(device)
        timing_batch = test[: cfg.inference_batch]
        logger.info("%s (%s): training on %d transitions of %s.", name, mcfg.kind, cfg.train_size, sources[name])
        _synchronize(device)
        start = time.perf_counter()
        fit_model(model, train, mcfg, seed=cfg.seed)
        _synchronize(device)
        train_time = time.perf_counter() - start
        # The test draw's dropout masks and posterior samples: the seed's own stream, per model.
        model.sample_generator = stream_generator(cfg.seed, "posterior", index=zlib.crc32(name.encode()), device=device)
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
