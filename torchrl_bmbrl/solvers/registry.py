"""From an ``evaluation.solver`` section to its task solver: the registered kind's builder.

A solver kind is registered with :func:`~torchrl_bmbrl.configs.registry.register_solver`
(its config, its builder); the built-in ones' builders are the functions below, which
:mod:`torchrl_bmbrl.configs.schema` registers by their dotted paths.
"""

from __future__ import annotations

import dataclasses

from omegaconf import OmegaConf

from torchrl_bmbrl.configs.registry import resolve, solver_kinds
from torchrl_bmbrl.solvers.base import TaskSolver
from torchrl_bmbrl.solvers.mpc import MPCSolver
from torchrl_bmbrl.solvers.offline import OfflineSolver
from torchrl_bmbrl.solvers.sac import SACSolver

__all__ = ["make_solver", "mpc_solver", "offline_solver", "sac_solver"]


def make_solver(solver, policy) -> TaskSolver:
    """The solver of an ``evaluation.solver`` section: its registered kind's builder, called
    with the section's fields and ``policy`` (the ``evaluation.policy`` section). The built-in
    kinds: ``sac`` trains ``policy``; ``mpc`` plans, and with ``terminal_value: sac_in_model``
    trains ``policy``'s agent first for its critic and actor; ``offline`` trains IQL on the
    relabelled real data, no model, ``policy`` unused.

    Raises:
        ValueError: for an unregistered kind, naming the registered ones.

    Example:
        >>> from torchrl_bmbrl.configs.recipes import load_config
        >>> cfg = load_config("LapMCEnt", ["evaluation.solver.kind=mpc", "evaluation.solver.horizon=30"])
        >>> solver = make_solver(cfg.evaluation.solver, cfg.evaluation.policy)
        >>> type(solver).__name__, solver.options["horizon"]
        ('MPCSolver', 30)
        >>> cfg = load_config("LapMCEnt", ["evaluation.solver.kind=offline", "evaluation.solver.updates=500"])
        >>> make_solver(cfg.evaluation.solver, cfg.evaluation.policy).options["updates"]
        500
    """
    fields = OmegaConf.to_container(solver) if OmegaConf.is_config(solver) else dict(vars(solver))
    kind = fields.pop("kind")
    if kind not in solver_kinds():
        raise ValueError(f"solver kind={kind!r}: expected one of {tuple(solver_kinds())}.")
    entry = solver_kinds()[kind]
    # A section not narrowed to its kind (an AnySolverConfig built in code) holds every
    # kind's fields: each solver takes its own.
    own = {f.name for f in dataclasses.fields(entry.config)}
    return resolve(entry.build)(policy=policy, **{k: v for k, v in fields.items() if k in own})


def sac_solver(*, policy, penalty: float = 0.0) -> SACSolver:
    """``kind: sac``: a :class:`~torchrl_bmbrl.solvers.SACSolver` training ``policy``'s agent."""
    return SACSolver(policy, penalty=penalty)


def mpc_solver(*, policy, **options) -> MPCSolver:
    """``kind: mpc``: an :class:`~torchrl_bmbrl.solvers.MPCSolver` with the section's options."""
    return MPCSolver(**options, policy=policy)


def offline_solver(*, policy, **options) -> OfflineSolver:
    """``kind: offline``: an :class:`~torchrl_bmbrl.solvers.OfflineSolver`; ``policy`` is unused."""
    return OfflineSolver(**options)
