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
import difflib
import functools
import pathlib

from omegaconf import DictConfig, ListConfig, OmegaConf
from omegaconf.errors import ConfigKeyError, OmegaConfBaseException

from torchrl_bmbrl.configs.options import RECIPES_PACKAGE, list_options, list_recipes, list_scales
from torchrl_bmbrl.configs.schema import (
    MODEL_KINDS,
    SOLVER_KINDS,
    UTILITY_CONFIGS,
    AnyModelConfig,
    AnySolverConfig,
    ModelConfig,
    RunConfig,
    UtilityConfig,
    model_union,
    solver_union,
)

#: Groups an override selects (``env=panda``, ``scale=cpu``) rather than sets.
SELECTED_GROUPS = ("env", "scale")


class ConfigError(ValueError):
    """A recipe or override that does not fit the schema; the message names the key."""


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
        raise ConfigError(f"Recipe {path.stem if path.suffix in ('.yaml', '.yml') else str(recipe)!r}: {err}") from None
    finally:
        GlobalHydra.instance().clear()
    # Errors name the recipe the user typed (a run recipe composes as Hydra's "config").
    return typed_config(composed, values, schema, name=path.stem if path.suffix in (".yaml", ".yml") else str(recipe))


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
        hint = _valid_keys_hint(schema, key) if isinstance(err, ConfigKeyError) else ""
        raise ConfigError(f"Recipe {name!r}, key {key!r}: {str(err).splitlines()[0]}{hint}") from None
    return cfg


def _valid_keys_hint(schema, key: str | None, *, limit: int = 10) -> str:
    """Up to ``limit`` keys of the bad key's section, the closest spellings first."""
    if not key:
        return ""
    parent, _, leaf = key.rpartition(".")
    try:
        section = OmegaConf.select(OmegaConf.structured(schema), parent) if parent else OmegaConf.structured(schema)
    except OmegaConfBaseException:
        return ""
    if not isinstance(section, DictConfig):
        return ""
    keys = [str(k) for k in section.keys()]
    close = difflib.get_close_matches(leaf, keys, n=limit, cutoff=0.0)
    where = f"'{parent}'" if parent else "the config"
    return f". Valid keys of {where} (closest first): {', '.join(close)}"


def narrow_models(cfg: DictConfig | ListConfig) -> None:
    """Gives every run model section of ``cfg`` its registered kind's config type
    (:data:`~torchrl_bmbrl.configs.schema.MODEL_KINDS`; and every solver section,
    :data:`~torchrl_bmbrl.configs.schema.SOLVER_KINDS`), keeping the values of that kind's
    fields: a composed union section (:func:`~torchrl_bmbrl.configs.schema.model_union`:
    every kind's fields) or a section whose ``kind`` changed. An unknown kind is left for :func:`validate`.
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
        unions = (((AnyModelConfig, model_union()), MODEL_KINDS), ((AnySolverConfig, solver_union()), SOLVER_KINDS))
        for composed, kinds in unions:
            if node_type in (*composed, *kinds.values()):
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
        option = MODEL_KINDS.get(cfg.kind)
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
    """Builds every section of ``cfg`` as its dataclass, which checks its own values
    (:class:`~torchrl_bmbrl.configs.schema.Checked`): the ranges, names and consistency that
    types alone cannot say. This only names the key.

    Raises:
        ConfigError: naming the first offending key.

    Example:
        >>> cfg = load_config("LapMCEnt")
        >>> cfg.exploration.utility.squash_scale = -1.0  # a float, as the schema's type says
        >>> validate(cfg)
        Traceback (most recent call last):
            ...
        torchrl_bmbrl.configs.recipes.ConfigError: exploration.utility.squash_scale=-1.0: expected a positive number.
    """
    node = cfg if isinstance(cfg, DictConfig) else OmegaConf.structured(cfg)
    if OmegaConf.is_missing(node, "method"):
        fail("method", None, "a method name (the recipe must set it)")
    check_sections(node)


def check_sections(node: DictConfig) -> None:
    """Builds ``node`` as its dataclass (``OmegaConf.to_object``, which runs each section's
    ``__post_init__``); a ``ValueError`` becomes a :class:`ConfigError` whose key is the
    innermost section that refuses its own values, as ``<section key>.<field>``."""
    try:
        OmegaConf.to_object(node)
    except ValueError as err:
        _locate(node, "")
        raise ConfigError(str(err)) from None


def _locate(node, prefix: str) -> None:
    # Children are built before their parent: the first section to fail on its own values is
    # the deepest failing one, in order.
    items = enumerate(node) if isinstance(node, ListConfig) else ((key, node[key]) for key in node)
    for key, child in items:
        if isinstance(child, (DictConfig, ListConfig)):
            _locate(child, f"{prefix}{key}.")
    kind = OmegaConf.get_type(node) if isinstance(node, DictConfig) else None
    if not (isinstance(kind, type) and dataclasses.is_dataclass(kind)):
        return
    try:
        OmegaConf.to_object(node)
    except ValueError as err:
        raise ConfigError(f"{prefix}{err}") from None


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


def to_yaml(cfg) -> str:
    """``cfg`` as YAML (what ``bmbrl config`` prints and runs save as ``config.yaml``).

    Example:
        >>> text = to_yaml(load_config("LapMCEnt", ["exploration.replan_every=10"]))
        >>> text.splitlines()[0], "  replan_every: 10" in text
        ('method: LapMCEnt', True)
    """
    return OmegaConf.to_yaml(cfg)
