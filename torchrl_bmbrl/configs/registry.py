"""The extension points: world-model kinds, exploration utilities and task solvers, by name.

Each is added by one registration, and the built-in ones (``ensemble``, ``dropout``,
``laplace``; ``entropy``, ``jrd``, ...; ``sac``, ``mpc``, ``offline``) are registered the same
way, by :mod:`torchrl_bmbrl.configs.schema` on import. What a registration feeds:

- config validation (an unregistered ``kind`` / ``name`` is refused at load, naming the
  registered ones);
- Hydra's ConfigStore (the ``model/`` and ``utility/`` groups);
- narrowing a composed section to its kind's config (its fields, its own checks), and the
  union section a recipe composes into (a kind's own fields can be set on it);
- the factories: :func:`~torchrl_bmbrl.configs.factories.make_model` instantiates the
  config's ``_target_``, :func:`~torchrl_bmbrl.configs.factories.make_utility_module` the
  utility's builder and :func:`~torchrl_bmbrl.solvers.make_solver` the solver's.

A model kind's capabilities are the model class's own (``holds_draws``, ``objectives``, ...),
read by the configs through the registered class: no code elsewhere tests kind strings.

Example:
    >>> import torchrl_bmbrl.configs.schema  # which registers the built-in ones
    >>> sorted(model_kinds()), solver_kinds()["mpc"].config.__name__
    (['dropout', 'ensemble', 'laplace'], 'MPCSolverConfig')
    >>> register_model_kind("ensemble", model_kinds()["ensemble"].config, model=model_kinds()["ensemble"].model)
    Traceback (most recent call last):
        ...
    ValueError: model kind 'ensemble' is registered already (registered: ['ensemble', 'dropout', 'laplace']).
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import typing
from types import MappingProxyType
from typing import Any, Callable, Mapping, NamedTuple

from torchrl_bmbrl.models.base import BayesianWorldModel

__all__ = [
    "ModelKind",
    "SolverKind",
    "Utility",
    "model_kind",
    "model_kinds",
    "register_model_kind",
    "register_solver",
    "register_utility",
    "resolve",
    "solver_kinds",
    "union_of",
    "utilities",
]


class ModelKind(NamedTuple):
    """A registered world-model kind.

    Attributes:
        name: the ``kind`` a model section names.
        config: its config dataclass (a :class:`~torchrl_bmbrl.configs.schema.ModelConfig`),
            whose ``_target_`` builds the model.
        model: the :class:`~torchrl_bmbrl.models.base.BayesianWorldModel` class it builds, whose
            class-level capabilities (:meth:`~torchrl_bmbrl.models.base.BayesianWorldModel.holds_draws`,
            ``objectives``) the config checks read.
    """

    name: str
    config: type
    model: type


class Utility(NamedTuple):
    """A registered exploration utility.

    Attributes:
        name: the ``name`` a utility section names.
        target: the dotted path of its builder, a section's ``_target_``, called as
            ``builder(model=..., **fields)``.
    """

    name: str
    target: str


class SolverKind(NamedTuple):
    """A registered task-solver kind.

    Attributes:
        name: the ``kind`` an ``evaluation.solver`` section names.
        config: its config dataclass (a :class:`~torchrl_bmbrl.configs.schema.SolverConfig`).
        build: ``build(policy=<evaluation.policy section>, **fields) -> TaskSolver``, or its
            dotted path (a solver lives above the configs: the built-ins name theirs).
    """

    name: str
    config: type
    build: Callable | str


_MODELS: dict[str, ModelKind] = {}
_UTILITIES: dict[str, Utility] = {}
_SOLVERS: dict[str, SolverKind] = {}


def _refuse_twice(what: str, name: str, registry: Mapping) -> None:
    if not isinstance(name, str) or not name:
        raise ValueError(f"{what} name={name!r}: expected a non-empty string.")
    if name in registry:
        raise ValueError(f"{what} {name!r} is registered already (registered: {list(registry)}).")


def _check_config(what: str, name: str, config, fields: tuple[str, ...]) -> None:
    # Duck-typed (the config classes import this module): a dataclass with the fields a
    # section of this sort has, whose `kind` defaults to the name registered.
    have = {f.name: f for f in dataclasses.fields(config)} if isinstance(config, type) and dataclasses.is_dataclass(config) else {}
    if not all(field in have for field in fields):
        raise ValueError(f"{what} {name!r}: config={config!r}: expected a config dataclass with the fields {list(fields)}.")
    if have["kind"].default != name:
        # A section built from the config's defaults must name its own kind.
        raise ValueError(f"{what} {name!r}: {config.__name__}.kind defaults to {have['kind'].default!r}; expected {name!r}.")


def register_model_kind(name: str, config: type, *, model: type) -> ModelKind:
    """Registers a world-model kind: ``exploration.model.kind=<name>`` then builds ``model``.

    Args:
        name: the kind's name.
        config: its config dataclass, a subclass of
            :class:`~torchrl_bmbrl.configs.schema.ModelConfig` whose ``kind`` defaults to
            ``name`` and whose ``_target_`` defaults to the dotted path of what builds the
            model (the model class itself, or a factory). That is called with
            ``observation_dim, action_dim``, ``device=``, ``generator=`` and the section's
            fields other than the fit's (:data:`~torchrl_bmbrl.configs.factories.FIT_FIELDS`)
            and ``kind``.

    Keyword Args:
        model: the :class:`~torchrl_bmbrl.models.base.BayesianWorldModel` subclass it builds.

    Raises:
        ValueError: a name registered already, or a config or model of the wrong kind.

    Example:
        >>> import dataclasses
        >>> from torchrl_bmbrl.configs.schema import EnsembleConfig
        >>> from torchrl_bmbrl.models import DeepEnsemble
        >>> @dataclasses.dataclass
        ... class WideConfig(EnsembleConfig):
        ...     kind: str = "wide"
        >>> register_model_kind("wide", WideConfig, model=DeepEnsemble).model.__name__
        'DeepEnsemble'
        >>> from torchrl_bmbrl.configs.recipes import load_config
        >>> from omegaconf import OmegaConf
        >>> OmegaConf.get_type(load_config("MAX", ["exploration.model.kind=wide"]).exploration.model).__name__
        'WideConfig'
        >>> _MODELS.pop("wide").name  # (a doctest cleans up; a user's kind stays)
        'wide'
    """
    _refuse_twice("model kind", name, _MODELS)
    _check_config("model kind", name, config, ("_target_", "kind", "num_samples", "objective", "epochs"))
    if not (isinstance(model, type) and issubclass(model, BayesianWorldModel)):
        raise ValueError(f"model kind {name!r}: model={model!r}: expected a BayesianWorldModel subclass.")
    target = {f.name: f.default for f in dataclasses.fields(config)}["_target_"]
    entry = _MODELS[name] = ModelKind(name, config, model)
    # The group's node names the kind; the schema's union section gives every other field.
    _store("model", name, {"_target_": target, "kind": name})
    return entry


def register_utility(name: str, builder: Callable | str) -> Utility:
    """Registers an exploration utility: ``exploration.utility.name=<name>`` then builds it.

    Args:
        name: the utility's name.
        builder: a module-level function (or its dotted path) called as ``builder(model=<the
            fitted world model>, **fields)`` with the fields of
            :class:`~torchrl_bmbrl.configs.schema.UtilityConfig`, returning a
            :class:`~torchrl_bmbrl.utilities.UtilityModule`; it takes the fields it reads and
            ``**unused``. Its dotted path becomes the section's ``_target_``.

    Raises:
        ValueError: a name registered already, or a builder without a dotted path.

    Example:
        >>> from torchrl_bmbrl.configs.factories import disagreement_utility
        >>> register_utility("spread", disagreement_utility).target
        'torchrl_bmbrl.configs.factories.disagreement_utility'
        >>> _UTILITIES.pop("spread").name  # (a doctest cleans up; a user's utility stays)
        'spread'
    """
    _refuse_twice("utility", name, _UTILITIES)
    entry = _UTILITIES[name] = Utility(name, _path(builder))
    _store("utility", name, {"_target_": entry.target, "name": name})
    return entry


def register_solver(name: str, config: type, build: Callable | str) -> SolverKind:
    """Registers a task-solver kind: ``evaluation.solver.kind=<name>`` then solves with it.

    Args:
        name: the kind's name.
        config: its config dataclass, a subclass of
            :class:`~torchrl_bmbrl.configs.schema.SolverConfig` whose ``kind`` defaults to ``name``.
        build: ``build(policy=<the evaluation.policy section>, **fields)`` (the section's
            fields but ``kind``) returning a :class:`~torchrl_bmbrl.solvers.TaskSolver`, or its
            dotted path.

    Raises:
        ValueError: a name registered already, or a config of the wrong kind.

    Example:
        >>> import dataclasses
        >>> from torchrl_bmbrl.configs.schema import SACSolverConfig
        >>> @dataclasses.dataclass
        ... class CautiousConfig(SACSolverConfig):
        ...     kind: str = "cautious"
        ...     penalty: float = 1.0
        >>> register_solver("cautious", CautiousConfig, "torchrl_bmbrl.solvers.registry.sac_solver").name
        'cautious'
        >>> _SOLVERS.pop("cautious").name  # (a doctest cleans up; a user's solver stays)
        'cautious'
    """
    _refuse_twice("solver kind", name, _SOLVERS)
    _check_config("solver kind", name, config, ("kind",))
    if not (callable(build) or isinstance(build, str)):
        raise ValueError(f"solver kind {name!r}: build={build!r}: expected a callable or its dotted path.")
    entry = _SOLVERS[name] = SolverKind(name, config, build)
    return entry


def model_kinds() -> Mapping[str, ModelKind]:
    """The registered model kinds, name → :class:`ModelKind` (a live, read-only view)."""
    return MappingProxyType(_MODELS)


def utilities() -> Mapping[str, Utility]:
    """The registered utilities, name → :class:`Utility` (a live, read-only view)."""
    return MappingProxyType(_UTILITIES)


def solver_kinds() -> Mapping[str, SolverKind]:
    """The registered solver kinds, name → :class:`SolverKind` (a live, read-only view)."""
    return MappingProxyType(_SOLVERS)


def model_kind(name: str) -> ModelKind:
    """The registered kind ``name``.

    Raises:
        ValueError: for an unregistered name, naming the registered ones.

    Example:
        >>> model_kind("laplace").model.__name__
        'SubnetLaplace'
    """
    try:
        return _MODELS[name]
    except KeyError:
        raise ValueError(f"kind={name!r}: expected one of {tuple(_MODELS)}.") from None


def union_of(base: type, registered: Mapping) -> type:
    """``base`` (a union config: e.g. :class:`~torchrl_bmbrl.configs.schema.AnyModelConfig`,
    the built-in kinds' fields) if the ``registered`` kinds add no field to it; else a
    subclass of it that adds those, with their kinds' defaults, so that an override may set a
    kind's own field before the section is narrowed to that kind's config
    (:func:`~torchrl_bmbrl.configs.schema.model_union`).

    Example:
        >>> import dataclasses
        >>> @dataclasses.dataclass
        ... class Base:
        ...     kind: str = "a"
        >>> @dataclasses.dataclass
        ... class B(Base):
        ...     kind: str = "b"
        ...     width: int = 3
        >>> union_of(Base, {}) is Base, union_of(Base, {"b": SolverKind("b", B, print)})().width
        (True, 3)
    """
    known = {f.name for f in dataclasses.fields(base)}
    extra = []
    for entry in registered.values():
        hints = typing.get_type_hints(entry.config)
        for f in dataclasses.fields(entry.config):
            if f.name not in known:
                known.add(f.name)
                extra.append((f.name, hints[f.name], _default(f)))
    return _union(base, tuple(extra)) if extra else base


def _default(f: dataclasses.Field) -> tuple[str, Any]:
    if f.default_factory is not dataclasses.MISSING:
        return "default_factory", f.default_factory
    return "default", f.default


@functools.cache
def _union(base: type, extra: tuple) -> type:
    fields = [(name, hint, dataclasses.field(**{how: value})) for name, hint, (how, value) in extra]
    union = dataclasses.make_dataclass(base.__name__, fields, bases=(base,))
    union.__module__ = base.__module__
    return union


def resolve(target: Callable | str) -> Callable:
    """A builder given as a callable or its dotted path (``"package.module.name"``).

    Example:
        >>> resolve("torchrl_bmbrl.configs.registry.resolve") is resolve
        True
    """
    if callable(target):
        return target
    module, _, attr = target.rpartition(".")
    return getattr(importlib.import_module(module), attr)


def _path(builder: Callable | str) -> str:
    if isinstance(builder, str):
        return builder
    path = f"{getattr(builder, '__module__', '')}.{getattr(builder, '__qualname__', '')}"
    if "<" in path or not callable(builder) or resolve(path) is not builder:
        raise ValueError(f"builder={builder!r}: expected a module-level function (a `_target_` names it by its dotted path).")
    return path


def _store(group: str, name: str, node) -> None:
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(group=group, name=name, node=node)
