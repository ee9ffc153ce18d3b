"""The typed schema of a run, and loading recipes (Hydra YAML) with ``key=value`` overrides.

Every recipe is merged into :class:`RunConfig`, so an unknown key, a value of the wrong type
or an inconsistent setting fails in :func:`load_config`, naming the key, before any
environment is built.

Example:
    >>> cfg = load_config("quickstart", ["exploration.steps=400", "device=cpu"])
    >>> cfg.exploration.steps
    400
"""

from __future__ import annotations

import dataclasses
import pathlib
from typing import Any, Dict, List, Optional

from omegaconf import MISSING, DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

RECIPES_DIR = pathlib.Path(__file__).resolve().parent.parent / "recipes"

MODEL_KINDS = ("ensemble", "dropout", "laplace")
MODES = ("active", "reactive", "random", "model_free")
START_STATES = ("current", "buffer")
EVALUATION_MODELS = ("method", "ensemble")
SCORES = ("mean", "sum_of_best")
OBJECTIVES = ("nll", "map")


@dataclasses.dataclass
class TrainingNoise:
    """Gaussian noise added to each training minibatch, in normalised units (authors' Panda: 0.002)."""

    state: float = 0.0
    action: float = 0.0
    target: float = 0.0


@dataclasses.dataclass
class ModelConfig:
    """World model: which kind, its size, and how it is fitted (see :mod:`torchrl_bmbrl.models`)."""

    kind: str = "laplace"
    num_samples: int = 32
    hidden_sizes: List[int] = dataclasses.field(default_factory=lambda: [512, 512, 512, 512])
    activation: str = "silu"
    dropout: float = 0.25
    # 1-based hidden layer the dropout follows; null: the third (the authors' 0-based index 2
    # of four layers), or the last of fewer.
    dropout_after: Optional[int] = None
    subnet_size: int = 1000
    subnet_selection: str = "magnitude"
    prior_precision: str = "marglik"  # "marglik", "validation" or a number
    noise_multiplier: float = 1.0  # the authors' Laplace recipes widen the posterior with 5.0
    # Where the marginal-likelihood fit starts (authors: prior 5, noise 1) and whether each
    # refit starts from the values the previous one found.
    marglik_prior_init: float = 5.0
    marglik_noise_init: float = 1.0
    marglik_carry_over: bool = True
    # "nll": mean Gaussian NLL; "map" (Laplace only): summed NLL + Gaussian prior at the current
    # prior precision, the authors' LapMCRenyi objective.
    objective: str = "nll"
    predictive: str = "mc"
    epochs: int = 50
    batch_size: int = 256
    lr: float = 1e-3
    weight_decay: float = 0.0
    reinitialize: bool = True
    train_noise: TrainingNoise = dataclasses.field(default_factory=TrainingNoise)


@dataclasses.dataclass
class UtilityConfig:
    """Exploration utility (see :func:`torchrl_bmbrl.utilities.make_utility`)."""

    name: str = "entropy"
    squash: bool = True
    covariance: str = "diagonal"
    decay: Optional[float] = None
    # prediction_error only: "state" is the authors' PERX error (next state normalised with the
    # state std); "delta" normalises the state change as the models' targets are.
    error_space: str = "state"


@dataclasses.dataclass
class SACSettings:
    """SAC hyper-parameters (see :class:`torchrl_bmbrl.trainers.sac.SACConfig`)."""

    hidden_sizes: List[int] = dataclasses.field(default_factory=lambda: [256, 256])
    lr: float = 1e-3
    alpha: float = 0.02
    fixed_alpha: bool = True
    gamma: float = 0.99
    tau: float = 0.005
    batch_size: int = 4096
    # The authors' 1e7 never overwrites; the storage is sized to what a re-plan adds.
    replay_capacity: int = 10_000_000
    # 2: twin Q networks (TorchRL's default); 1: with a state-value network, as the authors' code.
    version: int = 2


@dataclasses.dataclass
class PolicyConfig:
    """Training a policy inside the model (imagined env + SAC)."""

    episodes: int = 47  # + 3 random warm-up episodes: the authors' 50, the first 3 random
    horizon: int = 50
    num_actors: int = 128
    warmup_episodes: int = 3
    updates_per_step: int = 1
    reactive_updates: int = 100
    # "current": every imagined actor starts from the real state the policy is about to act
    # in (exploration) or the real episode's reset state (evaluation), as the authors do;
    # "buffer": from states drawn from the real buffer.
    start_states: str = "current"
    # Empty the replay after the reactive updates, so only imagined data trains the policy
    # (the authors' exploration); evaluation keeps the real transitions.
    reset_replay: bool = True
    # SAC reads states standardised with the world model's input normaliser.
    normalize_observations: bool = True
    sampling: str = "ts1"
    # sampling="moments": the authors' diagonal predictive, or "full" epistemic covariance.
    moments_covariance: str = "diagonal"
    sac: SACSettings = dataclasses.field(default_factory=SACSettings)


@dataclasses.dataclass
class ExplorationConfig:
    """The exploration pipeline: warm-up, then refit / re-plan / act every ``replan_every`` steps."""

    mode: str = "active"
    steps: int = 20_000
    warmup_steps: int = 256
    replan_every: int = 25
    save_every: int = 1000
    episode_length: int = 100
    observation_noise: float = 0.02
    fsync: bool = False  # also survive a power cut (each real step waits for the disk)
    model: ModelConfig = dataclasses.field(default_factory=ModelConfig)
    utility: UtilityConfig = dataclasses.field(default_factory=UtilityConfig)
    policy: PolicyConfig = dataclasses.field(default_factory=PolicyConfig)


@dataclasses.dataclass
class EvaluationConfig:
    """Offline evaluation of saved buffers: evaluation model, task policies, real episodes."""

    steps: List[int] = dataclasses.field(default_factory=lambda: list(range(2000, 20_001, 2000)))
    tasks: List[str] = dataclasses.field(default_factory=lambda: ["halfcheetah-running", "halfcheetah-flipping"])
    episodes: int = 3
    # "method": the exploration's own model class (the authors' code; a method without a model,
    # e.g. Random, uses ``ensemble``); "ensemble": ``ensemble`` for every method (the paper's text).
    model: str = "method"
    ensemble: ModelConfig = dataclasses.field(default_factory=lambda: ModelConfig(kind="ensemble"))
    epochs: int = 200  # the evaluation model's epochs, whichever model it is
    # The headline score per (task, step): "mean" over episodes, or the authors' Panda score
    # "sum_of_best" (each episode's score summed over the episodes); summary.csv holds both.
    score: str = "mean"
    # The authors keep HalfCheetah's exploration noise while evaluating; the Panda uses none.
    observation_noise: float = 0.02
    policy: PolicyConfig = dataclasses.field(
        default_factory=lambda: PolicyConfig(episodes=250, horizon=100, reset_replay=False, sac=SACSettings(alpha=0.4))
    )


@dataclasses.dataclass
class RunConfig:
    """One run: a method preset on an environment, exploration then evaluation."""

    method: str = MISSING
    # The size preset merged over the recipe (``recipes/scale/<name>.yaml``): "paper" (the
    # recipe's own sizes) or "cpu" (the CPU study's); set with the ``scale=cpu`` override.
    scale: str = "paper"
    env: str = "HalfCheetah-v5"
    seed: int = 0
    device: str = "cpu"
    threads: Optional[int] = None  # torch CPU threads (None: torch's default)
    run_dir: str = "runs/${method}/seed${seed}"
    logger: str = "csv"
    progress: bool = True
    exploration: ExplorationConfig = dataclasses.field(default_factory=ExplorationConfig)
    evaluation: EvaluationConfig = dataclasses.field(default_factory=EvaluationConfig)
    # Methods `bmbrl run` runs beside this one at the same sizes: name -> the settings that
    # differ (e.g. ``{Random: {exploration: {mode: random}}}``), each in a sibling run dir.
    compare: Dict[str, Any] = dataclasses.field(default_factory=dict)
    extra: Any = None  # free-form notes carried into the saved config


class ConfigError(ValueError):
    """A recipe or override that does not fit the schema; the message names the key."""


def list_recipes(kind: str = "run") -> list[str]:
    """Names of the shipped recipes of ``kind``: ``"run"`` (explore/evaluate) or ``"calibration"``."""
    names = [p.stem for p in RECIPES_DIR.glob("*.yaml") if not p.stem.startswith("_")]
    return sorted(n for n in names if n.startswith("calibration") == (kind == "calibration"))


def list_scales() -> list[str]:
    """Names of the size presets accepted by the ``scale=`` override (``recipes/scale/``)."""
    return sorted(p.stem for p in (RECIPES_DIR / "scale").glob("*.yaml"))


def compose_recipe(recipe: str | pathlib.Path, overrides: list[str] | None, schema, *, kind: str = "run") -> DictConfig:
    """Composes a recipe with Hydra and merges it and ``key=value`` overrides into ``schema``.

    A ``scale=NAME`` override merges ``recipes/scale/NAME.yaml`` over the recipe first (a size
    preset, e.g. ``scale=cpu``). Overrides are merged into the typed schema (not into the recipe), so any schema key can be
    overridden and an unknown key or a wrong type is reported with its full name; a list
    element is addressed by its index (``models.MAX.utilities.0.name=jrd``).

    Args:
        recipe: a shipped recipe name of ``kind`` (see :func:`list_recipes`) or a YAML path.
        overrides: ``key=value`` strings.
        schema: the dataclass the result must fit (e.g. :class:`RunConfig`).

    Raises:
        ConfigError: unknown recipe or key, wrong type, or a malformed override.
    """
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.errors import HydraException

    path = pathlib.Path(recipe)
    if path.suffix in (".yaml", ".yml"):
        if not path.exists():
            raise ConfigError(f"Recipe file {str(path)!r} does not exist.")
        config_dir, name = path.resolve().parent, path.stem
    else:
        shipped = list_recipes(kind)
        if str(recipe) not in shipped:
            raise ConfigError(f"Unknown {'calibration ' if kind == 'calibration' else ''}recipe {str(recipe)!r}; available: {shipped}.")
        config_dir, name = RECIPES_DIR, str(recipe)
    for item in overrides or []:
        if "=" not in item:
            raise ConfigError(f"Override {item!r}: expected key=value.")
    scales = [item.split("=", 1)[1] for item in overrides or [] if item.split("=", 1)[0] == "scale"]
    overrides = [item for item in overrides or [] if item.split("=", 1)[0] != "scale"]
    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(config_dir=str(config_dir), version_base=None):
            composed = compose(config_name=name)
    except (HydraException, OmegaConfBaseException) as err:
        raise ConfigError(f"Recipe {name!r}: {err}") from None
    finally:
        GlobalHydra.instance().clear()
    # A plain copy drops Hydra's struct flag, which would also lock free-form dicts (e.g. the
    # calibration ``models``) against new names; the schema still rejects unknown fields.
    composed = OmegaConf.create(OmegaConf.to_container(composed))
    if scales:
        scale = scales[-1]
        available = list_scales()
        if scale not in available:
            raise ConfigError(f"scale={scale!r}: expected one of {available}.")
        # The scale sits between the recipe and the overrides: it resizes, overrides still win.
        composed = OmegaConf.merge(composed, OmegaConf.load(RECIPES_DIR / "scale" / f"{scale}.yaml") or {}, {"scale": scale})
    try:
        cfg = OmegaConf.merge(OmegaConf.structured(schema), composed)
        for item in overrides or []:
            key, value = item.split("=", 1)
            if any(part.isdigit() for part in key.split(".")):
                # Merging a dotlist would turn a list index into a dict key: update in place.
                OmegaConf.update(cfg, key, OmegaConf.from_dotlist([f"value={value}"])["value"], merge=True)
            else:
                cfg = OmegaConf.merge(cfg, OmegaConf.from_dotlist([item]))
        OmegaConf.resolve(cfg)
    except OmegaConfBaseException as err:
        key = getattr(err, "full_key", None)
        raise ConfigError(f"Recipe {name!r}, key {key!r}: {str(err).splitlines()[0]}") from None
    return cfg


def load_config(recipe: str | pathlib.Path, overrides: list[str] | None = None) -> RunConfig:
    """Composes a run recipe with Hydra, applies ``key=value`` overrides and validates it.

    Args:
        recipe: a shipped recipe name (see :func:`list_recipes`) or a path to a YAML file.
        overrides: overrides such as ``["device=cuda", "exploration.steps=1000"]``.

    Returns:
        The validated config as a typed :class:`RunConfig` object (an OmegaConf structured
        config: attribute access, typed fields).

    Raises:
        ConfigError: unknown recipe or key, wrong type, or an inconsistent setting.
    """
    cfg = compose_recipe(recipe, overrides, RunConfig)
    validate(cfg)
    comparison_configs(cfg)  # a bad `compare` entry fails here too, naming its key
    return cfg


def comparison_configs(cfg: DictConfig) -> list[DictConfig]:
    """The configs of the methods in ``cfg.compare``: ``cfg`` with each entry's settings merged,
    ``method`` set to the entry's name and a sibling run dir (``.../<name>/seed<k>`` beside
    ``.../<method>/seed<k>``, else ``<run_dir>_<name>``); each validated.

    Raises:
        ConfigError: an entry with an unknown key, a wrong type or an inconsistent value,
            named ``compare.<name>.<key>``.
    """
    out = []
    run_dir = pathlib.Path(cfg.run_dir)
    for name, settings in (cfg.compare or {}).items():
        if run_dir.parent.name == cfg.method:
            sibling = run_dir.parent.parent / name / run_dir.name
        else:
            sibling = run_dir.with_name(f"{run_dir.name}_{name}")
        try:
            other = OmegaConf.merge(cfg, settings or {}, {"method": name, "run_dir": str(sibling), "compare": {}})
            validate(other)
        except (OmegaConfBaseException, ConfigError) as err:
            raise ConfigError(f"compare.{name}: {err}") from None
        out.append(other)
    return out


def validate(cfg: DictConfig | RunConfig) -> None:
    """Checks the settings that types alone cannot (ranges, names, consistency).

    Raises:
        ConfigError: naming the first offending key.
    """
    from torchrl_bmbrl.utilities import utility_names

    if OmegaConf.is_missing(cfg, "method") if isinstance(cfg, DictConfig) else cfg.method is MISSING:
        fail("method", None, "a method name (the recipe must set it)")
    ex, ev = cfg.exploration, cfg.evaluation
    if ex.mode not in MODES:
        fail("exploration.mode", ex.mode, f"one of {MODES}")
    if ex.steps < 1:
        fail("exploration.steps", ex.steps, "a positive number of real steps")
    if ex.mode != "model_free" and not 0 <= ex.warmup_steps <= ex.steps:
        fail("exploration.warmup_steps", ex.warmup_steps, f"between 0 and exploration.steps={ex.steps}")
    if ex.mode in ("active", "reactive") and ex.warmup_steps < 2:
        fail("exploration.warmup_steps", ex.warmup_steps, "at least 2 random steps before the first model fit")
    for key, value in (("exploration.replan_every", ex.replan_every), ("exploration.save_every", ex.save_every),
                       ("exploration.episode_length", ex.episode_length), ("evaluation.episodes", ev.episodes)):
        if value < 1:
            fail(key, value, "a positive integer")
    if ex.observation_noise < 0:
        fail("exploration.observation_noise", ex.observation_noise, "a non-negative std")
    if ev.observation_noise < 0:
        fail("evaluation.observation_noise", ev.observation_noise, "a non-negative std")
    if ex.utility.name not in utility_names():
        fail("exploration.utility.name", ex.utility.name, f"one of {utility_names()}")
    if ex.utility.name == "prediction_error" and ex.mode == "active":
        fail("exploration.mode", ex.mode, "'reactive' for the prediction_error utility (it needs the true next state)")
    if ex.utility.error_space not in ("state", "delta"):
        fail("exploration.utility.error_space", ex.utility.error_space, "'state' or 'delta'")
    if ev.model not in EVALUATION_MODELS:
        fail("evaluation.model", ev.model, f"one of {EVALUATION_MODELS}")
    if ev.score not in SCORES:
        fail("evaluation.score", ev.score, f"one of {SCORES}")
    if ev.epochs < 0:
        fail("evaluation.epochs", ev.epochs, "a non-negative integer")
    validate_model(ex.model, "exploration.model")
    validate_model(ev.ensemble, "evaluation.ensemble")
    for prefix, section in (("exploration", ex), ("evaluation", ev)):
        policy = section.policy
        if policy.sampling not in ("ts1", "moments"):
            fail(f"{prefix}.policy.sampling", policy.sampling, "'ts1' or 'moments'")
        if policy.sac.version not in (1, 2):
            fail(f"{prefix}.policy.sac.version", policy.sac.version, "1 (with a value network, the authors') or 2")
        if policy.moments_covariance not in ("diagonal", "full"):
            fail(f"{prefix}.policy.moments_covariance", policy.moments_covariance, "'diagonal' or 'full'")
        if policy.start_states not in START_STATES:
            fail(f"{prefix}.policy.start_states", policy.start_states, f"one of {START_STATES}")
        for key in ("horizon", "num_actors"):
            if getattr(policy, key) < 1:
                fail(f"{prefix}.policy.{key}", getattr(policy, key), "a positive integer")
        for key in ("episodes", "warmup_episodes", "updates_per_step", "reactive_updates"):
            if getattr(policy, key) < 0:
                fail(f"{prefix}.policy.{key}", getattr(policy, key), "a non-negative integer")
    if not ev.tasks:
        fail("evaluation.tasks", list(ev.tasks), "at least one task")
    from torchrl_bmbrl.envs.tasks import list_tasks

    for task in ev.tasks:
        if task not in list_tasks():
            fail("evaluation.tasks", task, f"registered task names {list_tasks()}")
    bad = [s for s in ev.steps if not 0 < s <= ex.steps]
    if bad:
        fail("evaluation.steps", list(ev.steps), f"steps in (0, exploration.steps={ex.steps}]")
    if cfg.logger not in ("csv", "tensorboard", "wandb", "none"):
        fail("logger", cfg.logger, "'csv', 'tensorboard', 'wandb' or 'none'")
    if cfg.threads is not None and cfg.threads < 1:
        fail("threads", cfg.threads, "a positive number of CPU threads or null")
    if not (cfg.device == "cpu" or cfg.device.startswith("cuda")):
        fail("device", cfg.device, "'cpu' or 'cuda[:i]'")


def fail(key: str, value, expected: str):
    """Raises the :class:`ConfigError` of one bad setting."""
    raise ConfigError(f"{key}={value!r}: expected {expected}.")


def validate_model(model: ModelConfig, prefix: str) -> None:
    """Checks one world-model section; ``prefix`` is its key (e.g. ``exploration.model``)."""
    if model.kind not in MODEL_KINDS:
        fail(f"{prefix}.kind", model.kind, f"one of {MODEL_KINDS}")
    if model.num_samples < 2:
        fail(f"{prefix}.num_samples", model.num_samples, "N >= 2 members/samples")
    if not model.hidden_sizes or min(model.hidden_sizes) < 1:
        fail(f"{prefix}.hidden_sizes", list(model.hidden_sizes), "a non-empty list of positive widths")
    if model.predictive not in ("mc", "linearized"):
        fail(f"{prefix}.predictive", model.predictive, "'mc' or 'linearized'")
    if model.prior_precision not in ("marglik", "validation"):
        try:
            float(model.prior_precision)
        except ValueError:
            fail(f"{prefix}.prior_precision", model.prior_precision, "'marglik', 'validation' or a number")
    if model.epochs < 0:
        fail(f"{prefix}.epochs", model.epochs, "a non-negative integer")
    if model.batch_size < 1:
        fail(f"{prefix}.batch_size", model.batch_size, "a positive integer")
    if not model.lr > 0:
        fail(f"{prefix}.lr", model.lr, "a positive learning rate")
    if model.kind == "dropout" and model.dropout_after is not None and not 1 <= model.dropout_after <= len(model.hidden_sizes):
        fail(f"{prefix}.dropout_after", model.dropout_after, f"a hidden layer index in [1, {len(model.hidden_sizes)}] (or null)")
    if model.objective not in OBJECTIVES:
        fail(f"{prefix}.objective", model.objective, f"one of {OBJECTIVES}")
    if model.objective == "map" and model.kind != "laplace":
        fail(f"{prefix}.objective", model.objective, "'nll' for a non-Laplace model (the MAP prior is the Laplace prior precision)")
    if model.kind == "laplace" and not (model.marglik_prior_init > 0 and model.marglik_noise_init > 0):
        fail(f"{prefix}.marglik_prior_init", [model.marglik_prior_init, model.marglik_noise_init], "positive initial prior precision and noise std")
    for name in ("state", "action", "target"):
        if getattr(model.train_noise, name) < 0:
            fail(f"{prefix}.train_noise.{name}", getattr(model.train_noise, name), "a non-negative std")


def to_yaml(cfg) -> str:
    return OmegaConf.to_yaml(cfg)
