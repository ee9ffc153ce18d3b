"""Run configs as Hydra structured configs, and composing recipes with ``key=value`` overrides.

The dataclasses below are the typed schema of a run; the ones that describe an object carry a
``_target_`` (as TorchRL's ``torchrl/trainers/algorithms/configs``) and are built with
:func:`hydra.utils.instantiate` (see :func:`~torchrl_bmbrl.trainers.builders.make_model`). They
are registered in Hydra's :class:`~hydra.core.config_store.ConfigStore`: ``run_config`` (the
schema), the groups ``model/`` (``ensemble``, ``dropout``, ``laplace``) and ``utility/``
(``entropy``, ``jrd``, ``disagreement``, ``prediction_error``). The YAML groups ``method/``,
``env/``, ``method_env/`` and ``scale/`` live in the ``recipes`` folder, installed as
:mod:`torchrl_bmbrl.recipes` and found through the package.

Every recipe is composed over :class:`RunConfig`, so an unknown key, a value of the wrong type
or an inconsistent setting fails in :func:`load_config`, naming the key, before any
environment is built.

Example:
    >>> cfg = load_config("quickstart", ["exploration.steps=1200", "env=panda"])
    >>> cfg.exploration.steps, cfg.env, cfg.exploration.model._target_
    (1200, 'torchrl_bmbrl/PandaTabletop-v0', 'torchrl_bmbrl.trainers.builders.laplace_model')
"""

from __future__ import annotations

import dataclasses
import functools
import importlib.resources
import pathlib
from typing import Any, Dict, List, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, ListConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from torchrl_bmbrl.models.precision import PRECISIONS

#: The package the recipe YAMLs and scripts are installed as (the checkout's ``recipes/``).
RECIPES_PACKAGE = "torchrl_bmbrl.recipes"
#: Groups an override selects (``env=panda``, ``scale=cpu``) rather than sets.
SELECTED_GROUPS = ("env", "scale")

MODES = ("active", "reactive", "random", "model_free")
START_STATES = ("current", "buffer")
EVALUATION_MODELS = ("method", "ensemble")
SCORES = ("mean", "sum_of_best")
OBJECTIVES = ("nll", "map")
_BUILDERS = "torchrl_bmbrl.trainers.builders"


@dataclasses.dataclass
class TrainingNoise:
    """Gaussian noise added to each training minibatch, in normalised units (authors' Panda: 0.002)."""

    state: float = 0.0
    action: float = 0.0
    target: float = 0.0


@dataclasses.dataclass
class ModelConfig:
    """World model: which kind, its size, and how it is fitted (see :mod:`torchrl_bmbrl.models`).

    ``kind`` names the ``model/`` group option; ``_target_`` is that option's factory and follows
    ``kind`` (:func:`bind_targets`), so ``exploration.model.kind=dropout`` switches both. One
    schema holds every kind's fields, so a size preset (``scale=cpu``) fits every method.

    Example:
        >>> from hydra.utils import instantiate
        >>> model = instantiate(MODEL_CONFIGS["ensemble"], observation_dim=3, action_dim=2)
        >>> type(model).__name__, model.num_samples
        ('DeepEnsemble', 32)
    """

    _target_: str = f"{_BUILDERS}.laplace_model"
    kind: str = "laplace"
    num_samples: int = 32
    hidden_sizes: List[int] = dataclasses.field(default_factory=lambda: [512, 512, 512, 512])
    activation: str = "silu"
    # "authors": zero biases, Xavier-uniform (SiLU) or Kaiming-normal hidden layers, Xavier-normal
    # heads (their models.py); "torch": nn.Linear's default.
    init: str = "authors"
    dropout: float = 0.25
    # 1-based hidden layer the dropout follows; null: the third (the authors' 0-based index 2
    # of four layers), or the last of fewer.
    dropout_after: Optional[int] = None
    subnet_size: int = 1000
    subnet_selection: str = "magnitude"
    prior_precision: str = "marglik"  # "marglik", "validation" or a number
    noise_multiplier: float = 1.0  # the authors' Laplace recipes widen the posterior with 5.0
    # Where every marginal-likelihood fit starts (authors: log λ = log σ = 1, i.e. e and e), and
    # whether a refit starts from the values the previous one found instead.
    marglik_prior_init: float = 2.718281828459045
    marglik_noise_init: float = 2.718281828459045
    marglik_carry_over: bool = False
    # The Laplace model's carried (λ, σ) before its first fit (authors: prior 5, noise 1). After
    # each fit they become the fitted λ and noise_multiplier · σ, and feed the MAP prior, the
    # variance head's log σ² offset, the next refit and the evaluation model.
    prior_precision_init: float = 5.0
    noise_std_init: float = 1.0
    carry_hyperparameters: bool = True
    variance_offset: bool = True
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
    """Exploration utility (see :mod:`torchrl_bmbrl.utilities`), built for a model with
    ``instantiate(cfg, model=model)``.

    ``name`` names the ``utility/`` group option; ``_target_`` is its factory and follows
    ``name`` (:func:`bind_targets`).
    """

    _target_: str = f"{_BUILDERS}.entropy_utility"
    name: str = "entropy"
    squash: bool = True
    # The squash u -> squash_scale · sigmoid(u / squash_temperature) (authors: 3.5, 100).
    squash_scale: float = 3.5
    squash_temperature: float = 100.0
    covariance: str = "diagonal"
    decay: Optional[float] = None
    # prediction_error only: "state" is the authors' PERX error (next state normalised with the
    # state std); "delta" normalises the state change as the models' targets are.
    error_space: str = "state"


@dataclasses.dataclass
class SACSettings:
    """SAC hyper-parameters (see :class:`torchrl_bmbrl.trainers.sac.SACConfig`); the defaults
    are the authors' SAC (MAX's ``sac.py``). TorchRL's SAC v2 as it comes: ``version=2
    activation=relu init=torchrl log_std=softplus grad_clip=null action_penalty=0``."""

    hidden_sizes: List[int] = dataclasses.field(default_factory=lambda: [256, 256])
    activation: str = "leaky_relu"
    lr: float = 1e-3
    alpha: float = 0.02
    fixed_alpha: bool = True
    gamma: float = 0.99
    tau: float = 0.005
    batch_size: int = 4096
    # The authors' 1e7 never overwrites; the storage is sized to what a re-plan adds.
    replay_capacity: int = 10_000_000
    # 1: with a state-value network, as the authors' code; 2: TorchRL's twin-Q SAC.
    version: int = 1
    # "orthogonal": orthogonal weights, zero biases (authors); "torchrl": the layers' defaults.
    init: str = "orthogonal"
    # "tanh_range": log-std squashed into [-20, 2], -9 at a zero input (authors); "softplus": TorchRL's.
    log_std: str = "tanh_range"
    grad_clip: Optional[float] = 5.0  # by value, every network (authors); null disables
    action_penalty: float = 0.001  # c · (mean tanh(μ)² + mean log σ²) on the actor loss (authors)
    # v1's losses through FusedSACv1Loss (SACLoss's math on plain tensors, 2.3x faster at 2x64); false: SACLoss itself.
    fused: bool = True


@dataclasses.dataclass
class PolicyConfig:
    """Training a policy inside the model (imagined env + SAC)."""

    episodes: int = 47  # + 3 random warm-up episodes: the authors' 50, the first 3 random
    horizon: int = 50
    num_actors: int = 128
    warmup_episodes: int = 3
    updates_per_step: int = 1
    reactive_updates: int = 100
    # "episode": each imagined episode runs with the policy frozen, then updates_per_step x horizon
    # updates (the authors' SAC.episode); "step": updates_per_step updates after every step.
    update_schedule: str = "episode"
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
    # "bf16": the imagined model's forward and SAC's forward/backward under bfloat16 autocast
    # (a win where the hardware has bf16 matmuls: AMX CPUs, recent GPUs); the model fit stays fp32.
    precision: str = "fp32"
    # torch.compile the imagined model's forward (compiled on a re-plan's first step).
    compile: bool = False
    # device=cuda only: replay the imagined model's forward as a CUDA graph.
    cudagraphs: bool = False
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
    # The real env's actions: the policy's deterministic mean (the authors') or samples of it.
    deploy: str = "deterministic"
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
    # The evaluation model's training noise: none in the authors' code (their Panda's 0.002 is
    # exploration's only).
    train_noise: TrainingNoise = dataclasses.field(default_factory=TrainingNoise)
    # The headline score per (task, step): "mean" over episodes, or the authors' Panda score
    # "sum_of_best" (each episode's score summed over the episodes); summary.csv holds both.
    score: str = "mean"
    # The authors keep HalfCheetah's exploration noise while evaluating; the Panda uses none.
    observation_noise: float = 0.02
    policy: PolicyConfig = dataclasses.field(
        # 3 random + 247 policy episodes: the authors' 250 in all.
        default_factory=lambda: PolicyConfig(episodes=247, horizon=100, reset_replay=False, sac=SACSettings(alpha=0.4))
    )


@dataclasses.dataclass
class RunConfig:
    """One run: a method preset on an environment, exploration then evaluation."""

    method: str = MISSING
    # The size preset composed over the recipe (``recipes/scale/<name>.yaml``): "paper" (the
    # recipe's own sizes) or "cpu" (the CPU study's); selected with the ``scale=cpu`` override.
    scale: str = "paper"
    # The env id (``env=panda`` selects ``recipes/env/panda.yaml``, which sets it with the
    # Panda settings; ``env=<id>`` of a registered env sets only the id).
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


#: ``model/`` group: kind -> its node (the factory ``_target_`` builds, and the defaults).
MODEL_CONFIGS: Dict[str, ModelConfig] = {
    kind: ModelConfig(_target_=f"{_BUILDERS}.{kind}_model", kind=kind) for kind in ("ensemble", "dropout", "laplace")
}
#: ``utility/`` group: name -> its node.
UTILITY_CONFIGS: Dict[str, UtilityConfig] = {
    name: UtilityConfig(_target_=f"{_BUILDERS}.{name}_utility", name=name)
    for name in ("entropy", "jrd", "disagreement", "prediction_error")
}


def recipes_dir() -> pathlib.Path:
    """The installed recipes (:mod:`torchrl_bmbrl.recipes`), found through the package.

    Example:
        >>> (recipes_dir() / "config.yaml").exists()
        True
    """
    return pathlib.Path(str(importlib.resources.files(RECIPES_PACKAGE)))


def list_options(group: str) -> list[str]:
    """Names of the YAML options of a recipe group (``method``, ``env``, ``scale``, ...)."""
    return sorted(p.stem for p in (recipes_dir() / group).glob("*.yaml"))


def list_recipes(kind: str = "run") -> list[str]:
    """Names of the shipped recipes of ``kind``: ``"run"`` (the ``method/`` options, for
    explore/evaluate/run) or ``"calibration"``."""
    if kind == "run":
        return list_options("method")
    return sorted(p.stem for p in recipes_dir().glob("calibration*.yaml"))


def list_scales() -> list[str]:
    """Names of the size presets accepted by the ``scale=`` override (``recipes/scale/``)."""
    return list_options("scale")


def register_configs() -> None:
    """Stores the schema and the ``model/`` and ``utility/`` nodes in Hydra's ConfigStore
    (idempotent; done on import)."""
    cs = ConfigStore.instance()
    cs.store(name="run_config", node=RunConfig)
    for kind, node in MODEL_CONFIGS.items():
        cs.store(group="model", name=kind, node=node)
    for name, node in UTILITY_CONFIGS.items():
        cs.store(group="utility", name=name, node=node)


def compose_recipe(recipe: str | pathlib.Path, overrides: list[str] | None, schema, *, kind: str = "run") -> DictConfig:
    """Composes a recipe with Hydra and merges ``key=value`` overrides into ``schema``.

    A run recipe is the option ``method=<recipe>`` of ``recipes/config.yaml``; ``env=NAME`` and
    ``scale=NAME`` overrides select the groups' options (``env=panda``, ``scale=cpu``: the
    scale sits between the recipe and the other overrides, which still win). An ``env=`` value
    that is no ``env/`` option is an env id. The other overrides are merged into the typed
    schema (not into the recipe), so any schema key can be overridden and an unknown key or a
    wrong type is reported with its full name; a list element is addressed by its index
    (``models.MAX.utilities.0.name=jrd``).

    Args:
        recipe: a shipped recipe name of ``kind`` (see :func:`list_recipes`) or a YAML path.
        overrides: ``key=value`` strings.
        schema: the dataclass the result must fit (e.g. :class:`RunConfig`).

    Raises:
        ConfigError: unknown recipe, option or key, wrong type, or a malformed override.

    Example:
        >>> compose_recipe("MAX", ["scale=cpu"], RunConfig).exploration.model.num_samples
        8
    """
    from hydra import compose, initialize_config_dir, initialize_config_module
    from hydra.core.global_hydra import GlobalHydra
    from hydra.errors import HydraException

    for item in overrides or []:
        if "=" not in item:
            raise ConfigError(f"Override {item!r}: expected key=value.")
    selected, values = [], []
    for item in overrides or []:
        key, value = item.split("=", 1)
        if kind == "run" and key == "scale" and value not in list_scales():
            raise ConfigError(f"scale={value!r}: expected one of {list_scales()}.")
        is_option = kind == "run" and key in SELECTED_GROUPS and value in list_options(key)
        (selected if is_option else values).append(item)
    path = pathlib.Path(recipe)
    if path.suffix in (".yaml", ".yml"):
        if not path.exists():
            raise ConfigError(f"Recipe file {str(path)!r} does not exist.")
        if selected:
            raise ConfigError(f"{selected}: a recipe file composes no groups; use a shipped recipe or set the keys.")
        name, hydra_overrides = path.stem, []
        init = functools.partial(initialize_config_dir, config_dir=str(path.resolve().parent), version_base=None)
    else:
        shipped = list_recipes(kind)
        if str(recipe) not in shipped:
            hint = f" (the Panda scene is env=panda: {str(recipe)[6:]} env=panda)" if str(recipe).startswith("Panda_") else ""
            raise ConfigError(f"Unknown {'calibration ' if kind == 'calibration' else ''}recipe {str(recipe)!r}{hint}; available: {shipped}.")
        name = "config" if kind == "run" else str(recipe)
        hydra_overrides = [f"method={recipe}", *selected] if kind == "run" else []
        init = functools.partial(initialize_config_module, config_module=RECIPES_PACKAGE, version_base=None)
    GlobalHydra.instance().clear()
    try:
        with init():
            composed = compose(config_name=name, overrides=hydra_overrides)
    except (HydraException, OmegaConfBaseException) as err:
        raise ConfigError(f"Recipe {name!r}: {err}") from None
    finally:
        GlobalHydra.instance().clear()
    return typed_config(composed, values, schema, name=name)


def typed_config(composed: DictConfig, overrides: list[str], schema, *, name: str = "config") -> DictConfig:
    """``composed`` (e.g. what ``@hydra.main`` hands a script) merged into ``schema`` with
    ``overrides``, its ``_target_`` bound (:func:`bind_targets`) and interpolations resolved.

    Raises:
        ConfigError: an unknown key or a wrong type, naming the key.
    """
    # A plain copy drops Hydra's struct flag, which would also lock free-form dicts (e.g. the
    # calibration ``models``) against new names; the schema still rejects unknown fields.
    composed = OmegaConf.create(OmegaConf.to_container(composed))
    try:
        cfg = OmegaConf.merge(OmegaConf.structured(schema), composed)
        for item in overrides:
            key, value = item.split("=", 1)
            if any(part.isdigit() for part in key.split(".")):
                # Merging a dotlist would turn a list index into a dict key: update in place.
                OmegaConf.update(cfg, key, OmegaConf.from_dotlist([f"value={value}"])["value"], merge=True)
            else:
                cfg = OmegaConf.merge(cfg, OmegaConf.from_dotlist([item]))
        bind_targets(cfg)
        OmegaConf.resolve(cfg)
    except OmegaConfBaseException as err:
        key = getattr(err, "full_key", None)
        raise ConfigError(f"Recipe {name!r}, key {key!r}: {str(err).splitlines()[0]}") from None
    return cfg


def bind_targets(cfg: DictConfig | ListConfig) -> None:
    """Sets the ``_target_`` of every model and utility section of ``cfg`` to that of its
    ``kind`` / ``name`` option (an unknown one is left for :func:`validate` to name)."""
    if isinstance(cfg, ListConfig):
        for item in cfg:
            if isinstance(item, (DictConfig, ListConfig)):
                bind_targets(item)
        return
    node_type = OmegaConf.get_type(cfg)
    option = None
    if isinstance(node_type, type) and issubclass(node_type, ModelConfig):
        option = MODEL_CONFIGS.get(cfg.kind)
    elif isinstance(node_type, type) and issubclass(node_type, UtilityConfig):
        option = UTILITY_CONFIGS.get(cfg.name)
    if option is not None:
        cfg._target_ = option._target_
    for key in cfg:
        value = cfg._get_node(key)
        if isinstance(value, (DictConfig, ListConfig)) and not value._is_none() and not value._is_missing():
            bind_targets(value)


def load_config(recipe: str | pathlib.Path, overrides: list[str] | None = None) -> RunConfig:
    """Composes a run recipe with Hydra, applies ``key=value`` overrides and validates it.

    Args:
        recipe: a shipped recipe name (see :func:`list_recipes`) or a path to a YAML file.
        overrides: overrides such as ``["env=panda", "scale=cpu", "exploration.steps=1000"]``.

    Returns:
        The validated config as a typed :class:`RunConfig` object (an OmegaConf structured
        config: attribute access, typed fields).

    Raises:
        ConfigError: unknown recipe or key, wrong type, or an inconsistent setting.

    Example:
        >>> load_config("LapMCEnt", ["env=panda"]).exploration.model.train_noise.action
        0.0
    """
    return checked(compose_recipe(recipe, overrides, RunConfig))


def checked(cfg: DictConfig) -> DictConfig:
    """Validates a typed run config and its ``compare`` entries (each failing naming its key)."""
    validate(cfg)
    comparison_configs(cfg)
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
            bind_targets(other)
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
    from torchrl_bmbrl.trainers.policy import UPDATE_SCHEDULES
    from torchrl_bmbrl.trainers.sac import ACTIVATIONS, INITS, LOG_STD_MAPPINGS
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
    if ex.deploy not in ("deterministic", "stochastic"):
        fail("exploration.deploy", ex.deploy, "'deterministic' or 'stochastic'")
    if ex.observation_noise < 0:
        fail("exploration.observation_noise", ex.observation_noise, "a non-negative std")
    if ev.observation_noise < 0:
        fail("evaluation.observation_noise", ev.observation_noise, "a non-negative std")
    if ex.utility.name not in utility_names():
        fail("exploration.utility.name", ex.utility.name, f"one of {utility_names()}")
    if ex.utility.name == "prediction_error" and ex.mode == "active":
        fail("exploration.mode", ex.mode, "'reactive' for the prediction_error utility (it needs the true next state)")
    for key in ("squash_scale", "squash_temperature"):
        if not getattr(ex.utility, key) > 0:
            fail(f"exploration.utility.{key}", getattr(ex.utility, key), "a positive number")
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
    validate_train_noise(ev.train_noise, "evaluation.train_noise")
    for prefix, section in (("exploration", ex), ("evaluation", ev)):
        policy = section.policy
        if policy.sampling not in ("ts1", "moments", "mean"):
            fail(f"{prefix}.policy.sampling", policy.sampling, "'ts1', 'moments' or 'mean'")
        if policy.sac.version not in (1, 2):
            fail(f"{prefix}.policy.sac.version", policy.sac.version, "1 (with a value network, the authors') or 2")
        if policy.update_schedule not in UPDATE_SCHEDULES:
            fail(f"{prefix}.policy.update_schedule", policy.update_schedule, f"one of {UPDATE_SCHEDULES}")
        for key, allowed in (("activation", tuple(ACTIVATIONS)), ("init", INITS), ("log_std", LOG_STD_MAPPINGS)):
            if getattr(policy.sac, key) not in allowed:
                fail(f"{prefix}.policy.sac.{key}", getattr(policy.sac, key), f"one of {allowed}")
        if policy.sac.grad_clip is not None and not policy.sac.grad_clip > 0:
            fail(f"{prefix}.policy.sac.grad_clip", policy.sac.grad_clip, "a positive clip value or null")
        if policy.sac.action_penalty < 0:
            fail(f"{prefix}.policy.sac.action_penalty", policy.sac.action_penalty, "a non-negative coefficient")
        if policy.moments_covariance not in ("diagonal", "full"):
            fail(f"{prefix}.policy.moments_covariance", policy.moments_covariance, "'diagonal' or 'full'")
        if policy.cudagraphs and not str(cfg.device).startswith("cuda"):
            fail(f"{prefix}.policy.cudagraphs", policy.cudagraphs, f"false on device {cfg.device!r} (CUDA graphs need device=cuda)")
        if policy.precision not in PRECISIONS:
            fail(f"{prefix}.policy.precision", policy.precision, f"one of {PRECISIONS}")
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
    if model.kind not in MODEL_CONFIGS:
        fail(f"{prefix}.kind", model.kind, f"one of {tuple(MODEL_CONFIGS)}")
    if model.num_samples < 2:
        fail(f"{prefix}.num_samples", model.num_samples, "N >= 2 members/samples")
    if not model.hidden_sizes or min(model.hidden_sizes) < 1:
        fail(f"{prefix}.hidden_sizes", list(model.hidden_sizes), "a non-empty list of positive widths")
    if model.init not in ("authors", "torch"):
        fail(f"{prefix}.init", model.init, "'authors' or 'torch'")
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
    if model.kind == "laplace" and not (model.prior_precision_init > 0 and model.noise_std_init > 0):
        fail(f"{prefix}.prior_precision_init", [model.prior_precision_init, model.noise_std_init], "positive prior precision and noise std")
    validate_train_noise(model.train_noise, f"{prefix}.train_noise")


def validate_train_noise(noise: TrainingNoise, prefix: str) -> None:
    """Checks a training-noise section (three non-negative stds)."""
    for name in ("state", "action", "target"):
        if getattr(noise, name) < 0:
            fail(f"{prefix}.{name}", getattr(noise, name), "a non-negative std")


def to_yaml(cfg) -> str:
    """``cfg`` as YAML (what ``bmbrl config`` prints and runs save as ``config.yaml``)."""
    return OmegaConf.to_yaml(cfg)


register_configs()
