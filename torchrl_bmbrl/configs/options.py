"""The shipped recipe files: where they are installed and which options each group has.

Read by the schema's checks (an ``env=`` option's env id) as well as by the recipes' composer.
"""

from __future__ import annotations

import importlib.resources
import pathlib

from omegaconf import OmegaConf

#: The package the recipe YAMLs and scripts are installed as (the checkout's ``recipes/``).
RECIPES_PACKAGE = "torchrl_bmbrl.recipes"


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
    explore/evaluate/run) or ``"calibration"``.

    Example:
        >>> {"MAX", "Random", "quickstart"} <= set(list_recipes()), "calibration_quick" in list_recipes("calibration")
        (True, True)
    """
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
    """Names of the size presets accepted by the ``scale=`` override (``recipes/scale/``).

    Example:
        >>> {"paper", "cpu"} <= set(list_scales())
        True
    """
    return list_options("scale")
