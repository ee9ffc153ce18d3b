"""Exploration quality: state-space coverage on a fixed grid, and how often named behaviours occur.

A :class:`StateGrid` cuts a few named state dimensions into equal bins (values outside the
bounds fall into the edge bins; an angle can be wrapped to ``[−π, π)`` first, or read from its
sine and cosine). The coverage of
a set of states is the number of occupied cells. Random actions fill many cells near rest, so
a comparison should also count the cells a run reaches that a reference (e.g. every Random
run) never does: :func:`coverage`'s ``beyond``.

Each environment registers an :class:`ExplorationProbe` (its grid and its behaviour counters)
under its env id: HalfCheetah, both layouts (x-velocity × body angle × angular velocity; steps upside down)
and the Panda scene (tool-tip xyz × block xy; steps pressing the button, steps moving the
block). :func:`exploration_metrics` applies the probe of an env to a batch of transitions.

Example:
    >>> import torch
    >>> grid = StateGrid([GridAxis("x", 0, 0.0, 1.0, 4), GridAxis("y", 1, 0.0, 1.0, 2)])
    >>> states = torch.tensor([[0.1, 0.1], [0.2, 0.2], [0.9, 0.9], [5.0, -3.0]])
    >>> grid.num_cells, coverage(grid, states)["cells"]
    (8, 3)
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, Sequence

import torch
from tensordict import TensorDictBase

__all__ = [
    "ExplorationProbe",
    "GridAxis",
    "StateGrid",
    "coverage",
    "exploration_metrics",
    "get_probe",
    "register_probe",
    "wrap_angle",
]


def wrap_angle(angle: torch.Tensor) -> torch.Tensor:
    """``angle`` wrapped to ``[−π, π)``."""
    return torch.remainder(angle + math.pi, 2 * math.pi) - math.pi


@dataclasses.dataclass(frozen=True)
class GridAxis:
    """One dimension of a :class:`StateGrid`.

    Args:
        name: what the dimension is (for reports).
        index: its position in the state's feature dim.
        low, high: the range cut into ``bins`` equal cells.
        bins: number of cells, >= 1.
        wrap: wrap the value to ``[−π, π)`` before binning (an unbounded angle).
        cos_index: the state holds an angle as its sine (at ``index``) and its cosine (here):
            the axis bins ``atan2(sin, cos)``.

    Example:
        >>> axis = GridAxis("angle", 0, -math.pi, math.pi, 4, cos_index=1)
        >>> axis.values(torch.tensor([[1.0, 0.0]])), axis.label
        (tensor([1.5708], dtype=torch.float64), 'angle (atan2(s[0], s[1]))')
    """

    name: str
    index: int
    low: float
    high: float
    bins: int
    wrap: bool = False
    cos_index: int | None = None

    def __post_init__(self):
        if not (isinstance(self.bins, int) and self.bins >= 1):
            raise ValueError(f"GridAxis {self.name!r}: bins={self.bins!r}, expected an int >= 1.")
        if not self.high > self.low:
            raise ValueError(f"GridAxis {self.name!r}: low={self.low}, high={self.high}, expected high > low.")
        if self.wrap and self.cos_index is not None:
            raise ValueError(f"GridAxis {self.name!r}: wrap=True and cos_index={self.cos_index}: an angle read from its sine and "
                             "cosine needs no wrapping.")

    @property
    def indices(self) -> tuple[int, ...]:
        """The state entries the axis reads."""
        return (self.index,) if self.cos_index is None else (self.index, self.cos_index)

    @property
    def label(self) -> str:
        """The name and what it reads, e.g. ``"x_velocity (s[8])"``."""
        read = f"s[{self.index}]" if self.cos_index is None else f"atan2(s[{self.index}], s[{self.cos_index}])"
        return f"{self.name} ({read})"

    def values(self, states: torch.Tensor) -> torch.Tensor:
        """The binned quantity of ``states`` ``[*batch, D]``, ``[*batch]`` float64 (wrapped or
        read from sine and cosine)."""
        states = torch.as_tensor(states)
        value = states[..., self.index].double()
        if self.cos_index is not None:
            return torch.atan2(value, states[..., self.cos_index].double())
        return wrap_angle(value) if self.wrap else value


class StateGrid:
    """A fixed grid over named state dimensions; :meth:`cells` maps states to cell ids.

    Args:
        axes: the dimensions, in order (cell id = mixed-radix number of the bin indices).
    """

    def __init__(self, axes: Sequence[GridAxis]):
        if not axes:
            raise ValueError("StateGrid: expected at least one axis.")
        self.axes = tuple(axes)

    @property
    def num_cells(self) -> int:
        return math.prod(axis.bins for axis in self.axes)

    def cells(self, states: torch.Tensor) -> torch.Tensor:
        """The cell id of each state, ``[*batch]`` long, for ``states`` ``[*batch, D]``."""
        states = torch.as_tensor(states)
        need = max(max(axis.indices) for axis in self.axes) + 1
        if states.shape[-1] < need:
            raise ValueError(f"states have {states.shape[-1]} features; the grid reads index {need - 1}.")
        cell = torch.zeros(states.shape[:-1], dtype=torch.long, device=states.device)
        for axis in self.axes:
            value = axis.values(states)
            index = ((value - axis.low) / (axis.high - axis.low) * axis.bins).floor().long()
            cell = cell * axis.bins + index.clamp(0, axis.bins - 1)
        return cell

    def occupied(self, states: torch.Tensor) -> torch.Tensor:
        """The sorted ids of the cells ``states`` occupy."""
        return torch.unique(self.cells(states).reshape(-1))

    def __repr__(self) -> str:
        axes = ", ".join(f"{a.name}[{','.join(map(str, a.indices))}]:{a.bins}" for a in self.axes)
        return f"StateGrid({axes}; {self.num_cells} cells)"


def coverage(grid: StateGrid, states: torch.Tensor, *, reference: torch.Tensor | None = None) -> dict:
    """Occupied cells of ``states``, and those beyond a reference set of cells.

    Args:
        grid: the grid.
        states: ``[*batch, D]`` visited states.
        reference: cell ids (e.g. the union of every Random run's :meth:`StateGrid.occupied`).

    Returns:
        ``{"cells": n}``, plus ``"beyond": m`` (occupied cells not in ``reference``) when a
        reference is given.

    Example:
        >>> grid = StateGrid([GridAxis("x", 0, 0.0, 1.0, 4)])
        >>> reference = grid.occupied(torch.tensor([[0.0]]))  # the first cell only
        >>> coverage(grid, torch.tensor([[0.1], [0.2], [0.9]]), reference=reference)
        {'cells': 2, 'beyond': 1}
    """
    occupied = grid.occupied(states)
    out = {"cells": int(occupied.numel())}
    if reference is not None:
        out["beyond"] = int((~torch.isin(occupied, torch.as_tensor(reference, device=occupied.device))).sum())
    return out


@dataclasses.dataclass(frozen=True)
class ExplorationProbe:
    """What exploration quality means in one environment.

    Args:
        grid: the coverage grid.
        behaviours: name → ``fn(observation, next_observation) -> [batch] bool``, counted
            over the transitions (e.g. steps upside down).
    """

    grid: StateGrid
    behaviours: dict[str, Callable[[torch.Tensor, torch.Tensor], torch.Tensor]] = dataclasses.field(default_factory=dict)


_PROBES: dict[str, ExplorationProbe] = {}


def register_probe(env_id: str, probe: ExplorationProbe) -> ExplorationProbe:
    """Registers the :class:`ExplorationProbe` of ``env_id`` (replacing any earlier one)."""
    _PROBES[env_id] = probe
    return probe


def get_probe(env_id: str) -> ExplorationProbe | None:
    """The probe registered for ``env_id``, or None."""
    # Against the layers (metrics below envs; torchrl_bmbrl/_layers.py ALLOWED): the probes are
    # registered by the env modules, which only this lookup knows must be loaded.
    from torchrl_bmbrl.envs.tasks import load_builtin_envs

    load_builtin_envs()
    return _PROBES.get(env_id)


def exploration_metrics(env_id: str, transitions: TensorDictBase, *, reference: torch.Tensor | None = None) -> dict:
    """Coverage (of the next states) and behaviour counts of ``transitions`` in ``env_id``.

    Returns:
        ``{"cells", ["beyond",] <behaviour>: count, "transitions": n}``; only ``transitions``
        for an env without a probe.

    Example:
        >>> from tensordict import TensorDict
        >>> probe = register_probe("Line-v0", ExplorationProbe(
        ...     StateGrid([GridAxis("x", 0, 0.0, 1.0, 4)]),
        ...     {"moving_right": lambda obs, nxt: nxt[:, 0] > obs[:, 0]}))
        >>> data = TensorDict({"observation": torch.tensor([[0.1], [0.3], [0.6]]),
        ...                    ("next", "observation"): torch.tensor([[0.3], [0.6], [0.2]])}, [3])
        >>> exploration_metrics("Line-v0", data)
        {'transitions': 3, 'cells': 3, 'moving_right': 2}
    """
    n = transitions.numel()
    probe = get_probe(env_id)
    if probe is None or n == 0:
        return {"transitions": n}
    obs = transitions["observation"].reshape(n, -1)
    nxt = transitions["next", "observation"].reshape(n, -1)
    out = {"transitions": n, **coverage(probe.grid, nxt, reference=reference)}
    for name, fn in probe.behaviours.items():
        out[name] = int(torch.as_tensor(fn(obs, nxt)).sum())
    return out
