"""Hydra structured configs: each group's validation, instantiate, the recipe scripts, the installed recipes."""

import importlib.resources
import pathlib
import subprocess
import sys
import zipfile

import pytest
from hydra.core.config_store import ConfigStore
from hydra.utils import instantiate
from tiny import EXPLORATION

from torchrl_bmbrl.configs.factories import make_model, make_utility_module
from torchrl_bmbrl.configs.options import list_options, recipes_dir
from torchrl_bmbrl.configs.recipes import ConfigError, load_config
from torchrl_bmbrl.configs.schema import MODEL_CONFIGS, UTILITY_CONFIGS
from torchrl_bmbrl.models import DeepEnsemble, MCDropout
from torchrl_bmbrl.models.laplace import SubnetLaplace
from torchrl_bmbrl.utilities import GaussianEntropy, JensenRenyiDivergence, PredictionError, utility_names

ROOT = pathlib.Path(__file__).resolve().parent.parent


@pytest.mark.parametrize(
    "recipe, overrides, key",
    [
        # model/: unknown key, wrong type, bad value
        ("MAX", ["exploration.model.num_samplez=3"], "exploration.model.num_samplez"),
        ("MAX", ["exploration.model.epochs=many"], "exploration.model.epochs"),
        ("MAX", ["exploration.model.kind=gp"], "exploration.model.kind"),
        ("MCDropEnt", ["exploration.model.dropout_after=9"], "exploration.model.dropout_after"),
        # utility/
        ("MAX", ["exploration.utility.decai=0.1"], "exploration.utility.decai"),
        ("MAX", ["exploration.utility.squash=sometimes"], "exploration.utility.squash"),
        ("MAX", ["exploration.utility.name=curiosity"], "exploration.utility.name"),
        # env/: the keys env=panda sets
        ("MAX", ["env=panda", "evaluation.scor=mean"], "evaluation.scor"),
        ("MAX", ["env=panda", "exploration.observation_noise=loud"], "exploration.observation_noise"),
        ("MAX", ["env=panda", "evaluation.score=best"], "evaluation.score"),
        # method/: the keys a method sets
        ("PERX", ["exploration.policy.samplin=ts1"], "exploration.policy.samplin"),
        ("PERX", ["exploration.policy.sac.alpha=high"], "exploration.policy.sac.alpha"),
        ("PERX", ["exploration.mode=active"], "exploration.mode"),
        # scale/: the keys scale=cpu sets, and the option itself
        ("LapMCEnt", ["scale=cpu", "exploration.model.subnet_sise=5"], "exploration.model.subnet_sise"),
        ("LapMCEnt", ["scale=cpu", "threads=two"], "threads"),
        ("LapMCEnt", ["scale=cpu", "threads=0"], "threads"),
        ("LapMCEnt", ["scale=gpu"], "scale"),
        ("MAX", ["scale=cpu20k", "exploration.model.max_updates=0"], "exploration.model.max_updates"),
        ("MAX", ["scale=cpu20k", "exploration.model.max_updates=some"], "exploration.model.max_updates"),
        ("quickstart", ["evaluation.min_updates=0"], "evaluation.min_updates"),
    ],
)
@pytest.mark.slow  # a recipe composed per case
def test_each_group_rejects_unknown_keys_wrong_types_and_bad_values_naming_the_key(recipe, overrides, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        load_config(recipe, overrides)


def test_unknown_method_and_panda_copies_point_to_env_panda():
    with pytest.raises(ConfigError, match="Unknown recipe 'Panda_MAX' .*MAX env=panda"):
        load_config("Panda_MAX")
    assert "Panda_MAX" not in list_options("method") and {"halfcheetah", "panda"} <= set(list_options("env"))


@pytest.mark.parametrize(
    "kind, cls, extra",
    [("ensemble", DeepEnsemble, {}), ("dropout", MCDropout, {"dropout_after": 2}),
     ("laplace", SubnetLaplace, {"subnet_size": 30})],
)
def test_instantiate_builds_each_model_with_its_sizes(kind, cls, extra):
    cfg = load_config("quickstart", [f"exploration.model.kind={kind}", "exploration.model.num_samples=3",
                                     "exploration.model.hidden_sizes=[8,8]", *(f"exploration.model.{k}={v}" for k, v in extra.items())])
    assert cfg.exploration.model._target_ == MODEL_CONFIGS[kind]._target_
    for model in (instantiate(cfg.exploration.model, observation_dim=5, action_dim=2), make_model(cfg.exploration.model, 5, 2)):
        assert type(model) is cls
        assert (model.observation_dim, model.action_dim, model.num_samples) == (5, 2, 3)
        if kind == "dropout":
            assert model.dropout_after == 2
        if kind == "laplace":
            assert model.subnet_size == 30
    # The ConfigStore holds the same nodes under model/.
    assert ConfigStore.instance().load(f"model/{kind}.yaml").node._target_ == MODEL_CONFIGS[kind]._target_


def test_instantiate_builds_each_utility_for_a_model():
    assert set(UTILITY_CONFIGS) == set(utility_names())
    model = make_model(MODEL_CONFIGS["ensemble"], 3, 2)
    for recipe, cls in (("MAX", JensenRenyiDivergence), ("EnsEnt", GaussianEntropy), ("PERX", PredictionError)):
        utility = make_utility_module(load_config(recipe).exploration.utility, model)
        assert type(utility) is cls
    assert make_utility_module(load_config("MAX").exploration.utility, model).decay == 0.1


TINY = [*EXPLORATION, "progress=false", "threads=1"]


@pytest.mark.slow  # a Hydra multirun in subprocesses: .ci/run's second call
def test_two_seed_multirun_of_the_explore_script_writes_two_run_dirs(tmp_path):
    out = subprocess.run(
        [sys.executable, str(ROOT / "recipes" / "explore.py"), "-m", "method=quickstart", "seed=0,1",
         f"run_dir={tmp_path}/runs/seed" + "${seed}", f"hydra.sweep.dir={tmp_path}/multirun", *TINY],
        cwd=tmp_path, capture_output=True, text=True, timeout=600,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    for seed in (0, 1):
        run = tmp_path / "runs" / f"seed{seed}"
        assert (run / "transitions.bin").exists() and (run / "config.yaml").exists()
        assert load_config(run / "config.yaml").seed == seed
    # A bad override fails before anything runs, naming the key.
    bad = subprocess.run([sys.executable, str(ROOT / "recipes" / "explore.py"), "exploration.model.kind=gp",
                          f"hydra.run.dir={tmp_path}/bad"], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert bad.returncode != 0 and "exploration.model.kind" in bad.stderr


@pytest.mark.slow  # builds the wheel: .ci/run's second call
def test_recipes_are_found_through_the_package_not_the_checkout(tmp_path):
    assert recipes_dir() == pathlib.Path(str(importlib.resources.files("torchrl_bmbrl.recipes")))
    assert {"config.yaml", "explore.py", "calibration_quick.yaml"} <= {p.name for p in recipes_dir().iterdir()}
    # From a directory with no checkout: the CLI and the scripts as package modules.
    out = subprocess.run(["bmbrl", "config", "LapMCEnt", "env=panda", "scale=cpu"], cwd=tmp_path, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert "PandaTabletop" in out.stdout and "num_samples: 8" in out.stdout
    job = subprocess.run([sys.executable, "-m", "torchrl_bmbrl.recipes.explore", "--cfg", "job", "method=MAX", "env=panda"],
                         cwd=tmp_path, capture_output=True, text=True)
    assert job.returncode == 0, job.stderr
    assert "method: MAX" in job.stdout and "sum_of_best" in job.stdout


@pytest.mark.slow  # builds the wheel: .ci/run's second call
def test_the_wheel_ships_every_recipe(tmp_path):
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(tmp_path), str(ROOT)],
                   check=True, capture_output=True, cwd=tmp_path)
    (wheel,) = tmp_path.glob("*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    shipped = {f"torchrl_bmbrl/recipes/{p.relative_to(ROOT / 'recipes')}" for p in (ROOT / "recipes").rglob("*")
               if p.suffix in (".py", ".yaml")}
    assert shipped and shipped <= names, sorted(shipped - names)
