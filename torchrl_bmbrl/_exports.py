"""Lazy package exports: a package names its public API without importing it.

The packages above the models (configs, agents, pipelines, ...) import one another's modules
at call time in a few places; importing every module of a package when the package itself is
imported would turn those into import cycles, and would make ``import torchrl_bmbrl.storage``
pay for Hydra and the trainers.
"""

import importlib


def lazy_exports(package: str, exports: dict[str, list[str]]):
    """The ``__getattr__``, ``__dir__`` and ``__all__`` of a package whose public names live in
    its modules (PEP 562): each name is imported from its module on first access.

    Args:
        package: the package's ``__name__``.
        exports: module (relative to the package) → the public names it defines.

    Returns:
        ``(__getattr__, __dir__, __all__)``, to be assigned at the package's top level.

    Example:
        >>> getattr_, dir_, all_ = lazy_exports("torchrl_bmbrl.storage", {"transition_log": ["TransitionLog"]})
        >>> all_, getattr_("TransitionLog").__name__
        (['TransitionLog'], 'TransitionLog')
    """
    where = {name: f"{package}.{module}" for module, names in exports.items() for name in names}
    names = sorted(where)

    def __getattr__(name):
        if name not in where:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        return getattr(importlib.import_module(where[name]), name)

    def __dir__():
        return names

    return __getattr__, __dir__, names
