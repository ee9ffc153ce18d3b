"""The package's layers, bottom to top, and the few imports allowed to run against them.

A module may import from its own unit and from units of lower layers only: not from a unit of
its own layer (the units of one layer are siblings that do not know each other), and not from
a higher layer. A unit is a name in :data:`LAYERS`, relative to ``torchrl_bmbrl``; a module
belongs to the longest unit its name starts with (``configs.checks`` before ``configs``).

``tests/test_package_layout.py`` reads every import of every module (lazy ones inside
functions included) and refuses any that breaks the rule and is not in :data:`ALLOWED`;
``docs/concepts.md`` draws the layers. This module holds the data and two look-ups, and
imports nothing, so that the test, the docs and a reader see the same list.

Example:
    >>> from torchrl_bmbrl._layers import layer_of
    >>> layer_of("torchrl_bmbrl.solvers.mpc") > layer_of("torchrl_bmbrl.models.base")
    True
"""

from __future__ import annotations

#: Bottom to top. Each layer lists its units and says what they are.
LAYERS: tuple[tuple[str, ...], ...] = (
    # Named random streams; the value checks that every config dataclass runs, wherever it
    # lives (SACConfig lives beside its agent); the packages' lazy exports. None imports
    # anything of the package.
    ("seeding", "configs.checks", "_exports"),
    # Losses and optimisers; exploration utilities (function, module, transform); run files,
    # buffers, transition logs and loggers.
    ("objectives", "utilities", "storage"),
    # Bayesian world models and their fitting; coverage, health and calibration metrics.
    ("models", "metrics"),
    # Real envs, tasks and the imagined env.
    ("envs",),
    # The SAC agent; the imagined-episode collector.
    ("agents", "collectors"),
    # TorchRL trainers and their hooks; training a fresh SAC policy inside a world model.
    ("trainers",),
    # The typed run schema, recipes and the factories that build what lies below from it.
    ("configs",),
    # Task solvers (MPC, SAC in the model) and the explorer.
    ("solvers",),
    # Configs into runs: explore, evaluate, the model-free baseline, the commands.
    ("pipelines",),
    # Studies on top of runs: sweeps, calibration, figures.
    ("experiments",),
    # The command line, and this file (which imports nothing, so it may sit anywhere).
    ("cli", "_layers"),
)

#: ``(importing module, imported module)``, relative to ``torchrl_bmbrl``: why that import may
#: run against the layers. Each is a debt to pay, not a rule; remove an entry with its import.
ALLOWED: dict[tuple[str, str], str] = {
    ("metrics.coverage", "envs.tasks"):
        "get_probe loads the built-in env modules, which register their probes on import (lazily: no cycle)",
    ("storage.results", "envs.halfcheetah_v5"):
        "rename_legacy_tasks migrates run dirs saved under the old HalfCheetah task names, which the env defines",
    ("pipelines.commands", "experiments.figures"):
        "`bmbrl run` prints the comparison tables and draws the figure that experiments.figures makes",
}


def unit_of(module: str) -> str | None:
    """The unit of :data:`LAYERS` that ``module`` (dotted, from ``torchrl_bmbrl``) belongs to,
    or None (the package root, a module no layer names).

    Example:
        >>> unit_of("torchrl_bmbrl.configs.checks"), unit_of("torchrl_bmbrl.configs.schema")
        ('configs.checks', 'configs')
    """
    name = module.removeprefix("torchrl_bmbrl").removeprefix(".")
    units = [unit for layer in LAYERS for unit in layer if name == unit or name.startswith(unit + ".")]
    return max(units, key=len) if units else None


def layer_of(module: str) -> int | None:
    """The index in :data:`LAYERS` (0 at the bottom) of ``module``'s unit, or None.

    Example:
        >>> layer_of("torchrl_bmbrl.seeding"), layer_of("torchrl_bmbrl.cli")
        (0, 10)
    """
    unit = unit_of(module)
    return None if unit is None else next(i for i, layer in enumerate(LAYERS) if unit in layer)
