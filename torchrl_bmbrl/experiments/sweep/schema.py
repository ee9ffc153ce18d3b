"""What a sweep is: its cells (recipe x seed x overrides), their run dirs and the state file's fields."""

from __future__ import annotations

import dataclasses
import logging
import pathlib

from torchrl_bmbrl.configs.recipes import ConfigError, load_config

logger = logging.getLogger(__name__)

#: Columns of ``sweep.csv``: ``status`` is ``queued``, ``running``, ``done`` (completed by this
#: invocation), ``skipped`` (already complete when it started), ``failed`` or ``cancelled``
#: (the driver was interrupted); ``attempts`` counts the
#: task's starts in the invocation that ran it (2 after one retry); ``wall_s`` is the time from
#: its first start to its end.
STATE_FIELDS = ("cell", "recipe", "seed", "run_dir", "status", "attempts", "wall_s", "host", "started", "finished", "error")
#: Columns of ``summary.csv``: ``mean``/``std`` over seeds of each seed's mean episode return.
SUMMARY_FIELDS = ("cell", "method", "env", "task", "step", "mean", "std", "seeds")
ATTEMPTS = "sweep_attempts.jsonl"
INSTALL_HINT = "bmbrl sweep needs Ray: pip install -e .[ray]  (or: pip install 'ray>=2.9,<3')"


class RayMissingError(ImportError):
    """Ray is not installed; the message says how to install it."""


@dataclasses.dataclass(frozen=True)
class Cell:
    """One (recipe, seed) of a sweep: its run dir and the overrides that make its config."""

    recipe: str
    seed: int
    name: str
    run_dir: pathlib.Path
    overrides: tuple[str, ...]

    @property
    def key(self) -> str:
        return f"{self.name}/seed{self.seed}"


@dataclasses.dataclass
class SweepResult:
    """What :func:`run_sweep` did: the state row of every cell, the summary, the figure."""

    sweep_dir: pathlib.Path
    cells: list[dict]
    summary: list[dict]
    figure: pathlib.Path | None
    wall_s: float

    @property
    def failed(self) -> list[dict]:
        return [c for c in self.cells if c["status"] == "failed"]


def parse_seeds(spec: str | int | list[int]) -> list[int]:
    """Seeds from ``"0-4"``, ``"0,2,5"``, ``"0-2,7"`` or ``3``, in order, without repeats.

    Raises:
        ValueError: naming a malformed part.

    Example:
        >>> parse_seeds("0-2,7")
        [0, 1, 2, 7]
    """
    if isinstance(spec, int):
        return [spec]
    if isinstance(spec, (list, tuple)):
        return list(dict.fromkeys(int(s) for s in spec))
    seeds = []
    for part in str(spec).split(","):
        lo, _, hi = part.strip().partition("-")
        try:
            first, last = int(lo), int(hi or lo)
        except ValueError:
            raise ValueError(f"--seeds {spec!r}: {part.strip()!r} is not a seed >= 0 or a range like 0-4.") from None
        if first < 0 or last < first:
            raise ValueError(f"--seeds {spec!r}: {part.strip()!r} is an empty range.")
        seeds.extend(range(first, last + 1))
    return list(dict.fromkeys(seeds))


def cell_name(recipe: str, overrides: list[str] | tuple[str, ...] = ()) -> str:
    """The run-dir name of a recipe's cells: the recipe, ``Panda_<recipe>`` with ``env=panda``
    (``studies/cpu_study.sh``'s names), ``<env>_<recipe>`` with another ``env=`` value.

    Example:
        >>> cell_name("MAX", ["env=panda", "scale=cpu"])
        'Panda_MAX'
    """
    name = pathlib.Path(recipe).stem if str(recipe).endswith((".yaml", ".yml")) else str(recipe)
    env = next((o.split("=", 1)[1] for o in reversed(overrides) if o.startswith("env=")), "halfcheetah")
    if env == "halfcheetah":
        return name
    label = env.capitalize() if env == "panda" else env.replace("/", "_")
    return f"{label}_{name}"


def make_cells(recipes, seeds, overrides=(), *, sweep_dir, num_cpus: float = 1, num_gpus: float = 0) -> list[tuple[Cell, object]]:
    """Every (recipe, seed) cell with its validated config, seed by seed (every recipe at the
    first seed first, so a partial sweep has a full first column).

    ``progress=false``, ``threads=<num_cpus>`` and, with GPUs, ``device=cuda`` come before
    ``overrides`` (which win); ``seed`` and ``run_dir`` are the sweep's.

    Raises:
        ConfigError: a bad recipe or override, naming the recipe of the cell.
        ValueError: ``seed=`` or ``run_dir=`` among the overrides, or no recipe / no seed.
    """
    if not recipes:
        raise ValueError("bmbrl sweep: give at least one recipe (bmbrl recipes lists them).")
    if not seeds:
        raise ValueError("bmbrl sweep: --seeds selects no seed.")
    for item in overrides:
        key = item.split("=", 1)[0]
        if key in ("seed", "run_dir"):
            raise ValueError(f"Override {item!r}: a sweep sets {key} itself (--seeds, --sweep-dir).")
    sweep_dir = pathlib.Path(sweep_dir).resolve()
    # Ray hands a task its GPUs through CUDA_VISIBLE_DEVICES, so "cuda" is the task's own GPU.
    base = ["progress=false", f"threads={max(1, int(num_cpus))}", *(["device=cuda"] if num_gpus > 0 else [])]
    names: dict[str, str] = {}
    cells = []
    for seed in seeds:
        for recipe in recipes:
            name = cell_name(recipe, overrides)
            if names.setdefault(name, str(recipe)) != str(recipe):
                raise ValueError(f"Recipes {names[name]!r} and {recipe!r} would share the run dirs {sweep_dir / name}.")
            run_dir = sweep_dir / name / f"seed{seed}"
            cell_overrides = (*base, *overrides, f"seed={seed}", f"run_dir={run_dir}")
            try:
                cfg = load_config(recipe, list(cell_overrides))
            except ConfigError as err:
                raise ConfigError(f"Recipe {str(recipe)!r} (seed {seed}): {err}") from None
            cells.append((Cell(str(recipe), seed, name, run_dir, cell_overrides), cfg))
    return cells
