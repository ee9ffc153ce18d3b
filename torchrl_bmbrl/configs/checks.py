"""Config dataclasses that check themselves as they are built (:class:`Checked`).

Kept apart from :mod:`torchrl_bmbrl.configs.schema`, which imports the agent's
:class:`~torchrl_bmbrl.agents.sac.SACConfig`: that config checks itself the same way.

Example:
    >>> import dataclasses
    >>> @dataclasses.dataclass
    ... class Fit(Checked):
    ...     epochs: int = 1
    ...     def check(self):
    ...         check_positive(self, "epochs")
    >>> Fit(epochs=0)
    Traceback (most recent call last):
    ...
    ValueError: epochs=0: expected a positive integer.
"""

from __future__ import annotations

import dataclasses
import functools
import typing
from typing import Any, NoReturn, Union

from omegaconf import MISSING, DictConfig, ListConfig, OmegaConf

__all__ = ["Checked", "bad", "check_choice", "check_device", "check_non_negative", "check_positive"]


def bad(name: str, value, expected: str) -> NoReturn:
    """Raises the ``ValueError`` of one bad field, ``name=value: expected ...``."""
    raise ValueError(f"{name}={value!r}: expected {expected}.")


def check_positive(obj, *names: str, what: str = "a positive integer") -> None:
    """Raises :func:`bad` for the first of ``names`` whose value is not ``> 0``."""
    for name in names:
        if not getattr(obj, name) > 0:
            bad(name, getattr(obj, name), what)


def check_non_negative(obj, *names: str, what: str = "a non-negative integer") -> None:
    """Raises :func:`bad` for the first of ``names`` whose value is not ``>= 0``."""
    for name in names:
        if not getattr(obj, name) >= 0:
            bad(name, getattr(obj, name), what)


def check_choice(obj, name: str, choices) -> None:
    """Raises :func:`bad` if field ``name`` is not one of ``choices``."""
    if getattr(obj, name) not in choices:
        bad(name, getattr(obj, name), f"one of {tuple(choices)}")


def check_device(obj, name: str = "device") -> None:
    """Raises :func:`bad` unless field ``name`` names a torch device this library runs on."""
    device = getattr(obj, name)
    if not (device == "cpu" or device.startswith("cuda")):
        bad(name, device, "'cpu' or 'cuda[:i]'")


class Checked:
    """A config dataclass that checks itself in ``__post_init__``: each field's type (what
    OmegaConf also checks for a composed recipe; here for one built in code too), then
    :meth:`check`, the ranges and the consistency that types cannot say."""

    def __post_init__(self):
        for name, hint in field_types(type(self)).items():
            value = getattr(self, name)
            if not (value == MISSING and hint is str) and not has_type(value, hint):
                bad(name, value, type_name(hint))
        self.check()

    def check(self) -> None:
        """Raises ``ValueError`` (:func:`bad`) naming the first field out of its range."""


@functools.cache
def field_types(cls: type) -> dict[str, Any]:
    """The annotated type of each public field of dataclass ``cls``."""
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls) if not f.name.startswith("_")}


def has_type(value, hint) -> bool:
    """Whether ``value`` fits the annotation ``hint`` (an int fits a float; a tuple or a
    ListConfig a list; a dataclass field holds an instance of that dataclass)."""
    origin = typing.get_origin(hint)
    if hint is Any:
        return True
    if origin is Union:
        return any(has_type(value, arg) for arg in typing.get_args(hint))
    if hint is type(None):
        return value is None
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if hint is str:
        return isinstance(value, str)
    if origin is list:
        (item,) = typing.get_args(hint) or (Any,)
        return isinstance(value, (list, tuple, ListConfig)) and all(has_type(v, item) for v in value)
    if origin is dict:
        return isinstance(value, (dict, DictConfig))
    if dataclasses.is_dataclass(hint):
        kind = OmegaConf.get_type(value) if isinstance(value, DictConfig) else type(value)
        return isinstance(kind, type) and issubclass(kind, hint)
    return True


def type_name(hint) -> str:
    """What a value of annotation ``hint`` is, in words (for :func:`bad`)."""
    if typing.get_origin(hint) is Union:
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        names = " or ".join(type_name(a) for a in args)
        return names + (" or null" if len(args) < len(typing.get_args(hint)) else "")
    if typing.get_origin(hint) is list:
        (item,) = typing.get_args(hint) or (Any,)
        return f"a list of {type_name(item).removeprefix('a ').removeprefix('an ')}s"
    names = {bool: "true or false", int: "an integer", float: "a number", str: "a string", type(None): "null"}
    if hint in names:
        return names[hint]
    return f"a {getattr(hint, '__name__', hint)}"
