"""The public API, walked from each package's exports: every exported name is importable,
documented, and (when it is a callable to call, not an error to catch) shows an example."""

import importlib
import inspect
import pkgutil

import pytest

import torchrl_bmbrl

PACKAGES = sorted(
    f"torchrl_bmbrl.{info.name}" for info in pkgutil.iter_modules(torchrl_bmbrl.__path__) if info.ispkg
)


def _own_doc(obj) -> str:
    # A class's own docstring, not one inherited from torch or TorchRL.
    return (obj.__dict__.get("__doc__") if inspect.isclass(obj) else obj.__doc__) or ""


def _undocumented_methods(cls) -> list[str]:
    out = []
    for name, attr in vars(cls).items():
        if name.startswith("_"):
            continue
        func = attr.fget if isinstance(attr, property) else getattr(attr, "__func__", attr)
        # Written in the class's own source (not generated, as a tensorclass's methods are), and
        # not an override of a documented base method, which keeps the base's contract.
        written_here = inspect.isfunction(func) and func.__qualname__.startswith(f"{cls.__qualname__}.")
        if written_here and func.__module__ == cls.__module__ and not inspect.getdoc(
            attr if isinstance(attr, property) else getattr(cls, name)
        ):
            out.append(name)
    return out


def problems(module) -> list[str]:
    """What the exports of ``module`` lack: a missing ``__all__``, a name that does not import, a
    missing docstring or example, an undocumented public method of an exported class."""
    names = getattr(module, "__all__", None)
    if not names:
        return [f"{module.__name__} exports nothing (no __all__)"]
    out = []
    for name in names:
        where = f"{module.__name__}.{name}"
        try:
            obj = getattr(module, name)
        except AttributeError as err:
            out.append(f"{where} does not import: {err}")
            continue
        if not callable(obj):
            continue
        doc = _own_doc(obj)
        if not doc.strip():
            out.append(f"{where} has no docstring")
        elif ">>>" not in doc and not (inspect.isclass(obj) and issubclass(obj, BaseException)):
            out.append(f"{where} has no example")
        if inspect.isclass(obj):
            out += [f"{where}.{m} has no docstring" for m in _undocumented_methods(obj)]
    return out


def test_the_walk_finds_what_is_missing():
    # The walker must be able to fail: a module whose exports lack each thing it checks.
    import types

    fake = types.ModuleType("fake")

    def documented():
        """Does a thing.

        Example:
            >>> documented()
        """

    class Undocumented:
        def method(self):
            return None

    fake.documented, fake.undocumented = documented, Undocumented
    assert problems(fake) == ["fake exports nothing (no __all__)"]
    fake.__all__ = ["documented", "undocumented", "absent"]
    found = problems(fake)
    assert "fake.undocumented has no docstring" in found
    assert "fake.undocumented.method has no docstring" in found
    assert any(p.startswith("fake.absent does not import") for p in found)
    assert not any(p.startswith("fake.documented") for p in found)
    documented.__doc__ = "Does a thing."
    assert "fake.documented has no example" in problems(fake)


@pytest.mark.parametrize("package", PACKAGES)
def test_every_exported_name_is_documented_with_an_example(package):
    found = problems(importlib.import_module(package))
    assert not found, "\n".join(found)
