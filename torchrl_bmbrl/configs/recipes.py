"""Run configs as Hydra structured configs, and composing recipes with ``key=value`` overrides.

The dataclasses of :mod:`torchrl_bmbrl.configs.schema` are the typed schema of a run; the ones
that describe an object carry a ``_target_`` (as TorchRL's ``torchrl/trainers/algorithms/configs``) and are built with
:func:`hydra.utils.instantiate` (see :func:`~torchrl_bmbrl.configs.factories.make_model`). They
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
    (1200, 'torchrl_bmbrl/PandaTabletop-v0', 'torchrl_bmbrl.configs.factories.laplace_model')
"""

from __future__ import annotations

import dataclasses
import functools
import importlib.resources
import pathlib

from omegaconf import MISSING, DictConfig, ListConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from torchrl_bmbrl.configs.schema import (
    EVALUATION_MODELS,
    MODEL_CONFIGS,
    MODEL_KINDS,
    MODES,
    OBJECTIVES,
    SCORES,
    SOLVER_KINDS,
    START_STATES,
    UTILITY_CONFIGS,
    AnyModelConfig,
    AnySolverConfig,
    ModelConfig,
    RunConfig,
    TrainingNoise,
    UtilityConfig,
    evaluation_model_key,
)
from torchrl_bmbrl.models.precision import PRECISIONS

#: The package the recipe YAMLs and scripts are installed as (the checkout's ``recipes/``).
RECIPES_PACKAGE = "torchrl_bmbrl.recipes"
#: Groups an override selects (``env=panda``, ``scale=cpu``) rather than sets.
SELECTED_GROUPS = ("env", "scale")


class ConfigError(ValueError):
    """A recipe or override that does not fit the schema; the message names the key."""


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


def env_options() -> dict[str, str]:
    """The env id each ``env=`` option sets -> that option, e.g. ``{"HalfCheetah-v5": "halfcheetah_v5", ...}``.

    Example:
        >>> env_options()["torchrl_bmbrl/PandaTabletop-v0"]
        'panda'
    """
    return {str(OmegaConf.load(recipes_dir() / "env" / f"{name}.yaml").env): name for name in list_options("env")}


def list_scales() -> list[str]:
    """Names of the size presets accepted by the ``scale=`` override (``recipes/scale/``)."""
    return list_options("scale")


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
        narrow_models(cfg)
        bind_targets(cfg)
        OmegaConf.resolve(cfg)
    except OmegaConfBaseException as err:
        key = getattr(err, "full_key", None)
        raise ConfigError(f"Recipe {name!r}, key {key!r}: {str(err).splitlines()[0]}") from None
    return cfg


def narrow_models(cfg: DictConfig | ListConfig) -> None:
    """Gives every run model section of ``cfg`` its kind's config type (:data:`MODEL_KINDS`;
    and every solver section, :data:`~torchrl_bmbrl.configs.schema.SOLVER_KINDS`),
    keeping the values of that kind's fields: a composed :class:`AnyModelConfig` (every kind's
    fields) or a section whose ``kind`` changed. An unknown kind is left for :func:`validate`.
    Calibration models (subclasses of :class:`AnyModelConfig` with their own fields) keep theirs.

    Example:
        >>> cfg = OmegaConf.structured(RunConfig(method="M"))
        >>> cfg.exploration.model.kind = "ensemble"
        >>> narrow_models(cfg)
        >>> "subnet_size" in cfg.exploration.model, cfg.exploration.model.num_samples
        (False, 32)
    """
    if isinstance(cfg, ListConfig):
        for item in cfg:
            if isinstance(item, (DictConfig, ListConfig)):
                narrow_models(item)
        return
    for key in list(cfg):
        node = cfg._get_node(key)
        if not isinstance(node, (DictConfig, ListConfig)) or node._is_none() or node._is_missing():
            continue
        node_type = OmegaConf.get_type(node) if isinstance(node, DictConfig) else None
        target = None
        for composed, kinds in ((AnyModelConfig, MODEL_KINDS), (AnySolverConfig, SOLVER_KINDS)):
            if node_type in (composed, *kinds.values()):
                target = kinds.get(node.kind)
        if target is not None and node_type is not target:
            fields = {f.name for f in dataclasses.fields(target)}
            values = {k: v for k, v in OmegaConf.to_container(node).items() if k in fields}
            cfg[key] = OmegaConf.merge(OmegaConf.structured(target), values)
        else:
            narrow_models(node)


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
            narrow_models(other)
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
    from torchrl_bmbrl.agents.sac import ACTIVATIONS, INITS, LOG_STD_MAPPINGS, SACConfig
    from torchrl_bmbrl.envs.bayesian_model_env import SAMPLINGS
    from torchrl_bmbrl.trainers.sac import UPDATE_SCHEDULES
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
    for key, section in (("evaluation.solver", ev.solver), ("exploration.mpc", ex.mpc)):
        try:  # a solver section checks itself as it is built
            OmegaConf.to_object(section) if isinstance(section, DictConfig) else section.__post_init__()
        except ValueError as err:
            raise ConfigError(f"{key}.{err}") from None
    # TS∞ holds one member or posterior sample per particle for a whole plan: refused at load,
    # before any exploration, for a model whose samples are drawn anew at every forward.
    evaluated = evaluation_model_key(cfg)
    plans = [("evaluation.solver", ev.solver, evaluated)] if ev.solver.kind == "mpc" else []
    plans += [("exploration.mpc", ex.mpc, "exploration.model")] if ex.planner == "mpc" else []
    for key, solver, model_key in plans:
        model = ex.model if model_key == "exploration.model" else ev.ensemble
        if solver.propagation == "ts_inf" and not holds_draws(model):
            fail(f"{key}.propagation", "ts_inf",
                 f"'mean', 'moments' or 'ts1' for the model of {model_key} ({model.kind}"
                 + (f", predictive={model.predictive!r}" if model.kind == "laplace" else "")
                 + "), whose samples are drawn anew at every forward"
                 + ("; or evaluation.model=ensemble" if key == "evaluation.solver" else ""))
    if ex.planner == "mpc" and ex.mpc.penalty and ex.mpc.uncertainty != "members":
        # The particles' spread is of a task plan's rewards and states; the exploring plan's reward is the utility.
        fail("exploration.mpc.uncertainty", ex.mpc.uncertainty, "'members' for the exploring planner")
    if ex.planner not in ("sac", "mpc"):
        fail("exploration.planner", ex.planner, "'sac' or 'mpc'")
    if ex.planner == "mpc" and ex.mode == "reactive":
        fail("exploration.planner", ex.planner,
             "'sac' with exploration.mode='reactive' (the planner imagines; a reactive utility needs the true next state)")
    validate_model(ex.model, "exploration.model")
    validate_model(ev.ensemble, "evaluation.ensemble")
    validate_train_noise(ev.train_noise, "evaluation.train_noise")
    for prefix, section in (("exploration", ex), ("evaluation", ev)):
        policy = section.policy
        if policy.sampling not in SAMPLINGS:
            fail(f"{prefix}.policy.sampling", policy.sampling, f"one of {SAMPLINGS}")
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
        try:  # the rest of the section, as make_sac will read it
            SACConfig(**(OmegaConf.to_container(policy.sac) if isinstance(policy.sac, DictConfig) else dataclasses.asdict(policy.sac)))
        except ValueError as err:
            raise ConfigError(str(err).replace("SACConfig.", f"{prefix}.policy.sac.")) from None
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
    from torchrl_bmbrl.envs.tasks import get_task, list_tasks

    for task in ev.tasks:
        if task not in list_tasks():
            fail("evaluation.tasks", task, f"registered task names {list_tasks()}")
        own = [name for name in list_tasks() if get_task(name).env_id == cfg.env]
        # A task scores episodes of its own env with a model of cfg.env's states. An env without
        # registered tasks may still explore; its evaluation refuses the task (EvaluationRun).
        if own and get_task(task).env_id != cfg.env:
            option = env_options().get(cfg.env)
            hint = f" (env={option} selects them)" if option else ""
            fail("evaluation.tasks", task, f"tasks of env={cfg.env!r}, {own}{hint}; {task!r} runs in {get_task(task).env_id!r}")
    bad = [s for s in ev.steps if not 0 < s <= ex.steps]
    if bad:
        fail("evaluation.steps", list(ev.steps), f"steps in (0, exploration.steps={ex.steps}]")
    if ev.get("video_episodes") is not None and ev.video_episodes < 1:
        fail("evaluation.video_episodes", ev.video_episodes, "a positive number of episodes, or null for every one")
    if cfg.logger not in ("csv", "tensorboard", "wandb", "none"):
        fail("logger", cfg.logger, "'csv', 'tensorboard', 'wandb' or 'none'")
    if cfg.threads is not None and cfg.threads < 1:
        fail("threads", cfg.threads, "a positive number of CPU threads or null")
    if not (cfg.device == "cpu" or cfg.device.startswith("cuda")):
        fail("device", cfg.device, "'cpu' or 'cuda[:i]'")


def require_device(cfg) -> None:
    """Raises the :class:`ConfigError` of a ``device`` this machine does not have.

    Kept out of :func:`validate`: a config names the device of the machine that runs it, and a
    sweep's head composes its GPU runs' configs on a machine that may have none.
    """
    import torch

    device = str(cfg.device)
    if not device.startswith("cuda"):
        return
    if not torch.cuda.is_available():
        fail("device", device, "'cpu' on this machine (torch finds no CUDA device: torch.cuda.is_available() is False)")
    index = torch.device(device).index
    if index is not None and index >= torch.cuda.device_count():
        fail("device", device, f"a CUDA index below {torch.cuda.device_count()}, the devices torch finds here")


def fail(key: str, value, expected: str):
    """Raises the :class:`ConfigError` of one bad setting."""
    raise ConfigError(f"{key}={value!r}: expected {expected}.")


def holds_draws(model: ModelConfig) -> bool:
    """Whether the model a config section builds keeps its samples between forwards (ensemble
    members, Laplace MC's posterior samples): what TS∞ propagation needs
    (:meth:`~torchrl_bmbrl.models.BayesianWorldModel.can_hold_draws`)."""
    return model.kind == "ensemble" or (model.kind == "laplace" and model.predictive == "mc")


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
    if model.kind == "laplace" and model.predictive not in ("mc", "linearized"):
        fail(f"{prefix}.predictive", model.predictive, "'mc' or 'linearized'")
    if model.kind == "laplace" and model.prior_precision not in ("marglik", "validation"):
        try:
            float(model.prior_precision)
        except ValueError:
            fail(f"{prefix}.prior_precision", model.prior_precision, "'marglik', 'validation' or a number")
    if model.epochs < 0:
        fail(f"{prefix}.epochs", model.epochs, "a non-negative integer")
    if model.get("max_updates") is not None and model.max_updates < 1:
        fail(f"{prefix}.max_updates", model.max_updates, "a positive integer or null")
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
