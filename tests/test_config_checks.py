"""Every config dataclass checks each of its fields as it is built, and a recipe's error names the full key."""

from __future__ import annotations

import dataclasses
import re
import typing

import pytest
from omegaconf import DictConfig, OmegaConf

from torchrl_bmbrl.agents.sac import SACConfig
from torchrl_bmbrl.configs import schema
from torchrl_bmbrl.configs.checks import Checked, field_types
from torchrl_bmbrl.configs.recipes import ConfigError, load_config
from torchrl_bmbrl.experiments.calibration import schema as calibration

#: Per class, an in-type value out of each checked field's range (a subclass inherits its bases').
OUT_OF_RANGE = {
    schema.TrainingNoise: {"state": -1.0, "action": -1.0, "target": -1.0},
    schema.ModelConfig: {"kind": "gp", "num_samples": 1, "hidden_sizes": [], "activation": "swish2", "init": "xavier",
                         "objective": "mle", "epochs": -1, "max_updates": 0, "min_updates": 0, "batch_size": 0, "lr": 0.0,
                         "weight_decay": -1.0},
    schema.DropoutConfig: {"dropout": 1.0, "dropout_after": 9},
    schema.LaplaceConfig: {"subnet_size": 0, "subnet_selection": "random", "prior_precision": "high",
                           "noise_multiplier": 0.0, "marglik_prior_init": 0.0, "marglik_noise_init": 0.0,
                           "prior_precision_init": 0.0, "noise_std_init": -1.0, "predictive": "exact"},
    schema.UtilityConfig: {"name": "curiosity", "squash_scale": 0.0, "squash_temperature": 0.0,
                           "covariance": "low_rank", "decay": 2.0, "error_space": "pixel"},
    schema.PolicyConfig: {"episodes": -1, "horizon": 0, "num_actors": 0, "warmup_episodes": -1, "updates_per_step": -1,
                          "reactive_updates": -1, "update_schedule": "batch", "start_states": "random",
                          "sampling": "ts2", "moments_covariance": "low", "precision": "fp8"},
    schema.ExplorationConfig: {"mode": "passive", "steps": 0, "warmup_steps": -1, "replan_every": 0, "save_every": 0,
                               "episode_length": 0, "observation_noise": -0.1, "max_env_faults": -1, "deploy": "greedy",
                               "planner": "random"},
    schema.SolverConfig: {"kind": "dp"},
    schema.SACSolverConfig: {"penalty": -1.0},
    schema.MPCSolverConfig: {"backend": "jax", "planner": "random", "horizon": 0, "candidates": 0, "iterations": 0,
                             "elites": 1, "init_std": 0.0, "min_std": -1.0, "momentum": 1.0, "noise_beta": -1.0,
                             "keep_elites": 2.0, "temperature": 0.0, "propagation": "ts2", "particles": 0,
                             "penalty": -1.0, "uncertainty": "spread", "terminal_value": "critic", "discount": 0.0,
                             "prior_candidates": -1},
    schema.OfflineSolverConfig: {"updates": 0, "batch_size": 0, "lr": 0.0, "hidden_sizes": [0], "expectile": 1.0,
                                 "beta": 0.0, "gamma": 1.0, "tau": 0.0},
    schema.EvaluationConfig: {"steps": [0], "tasks": ["halfcheetah-running"] * 2, "episodes": 0,
                              "model": "best", "epochs": -1, "min_updates": 0, "score": "max",
                              "observation_noise": -1.0, "video_episodes": 0},
    schema.RunConfig: {"logger": "stdout", "threads": 0, "device": "tpu"},
    SACConfig: {"hidden_sizes": [0], "activation": "swish2", "lr": 0.0, "alpha": 0.0, "target_entropy": "high",
                "gamma": 1.5, "tau": 0.0, "batch_size": 0, "replay_capacity": 0, "loss_function": "l3", "version": 3,
                "init": "xavier", "log_std": "exp", "grad_clip": 0.0, "action_penalty": -1.0},
    calibration.CalibrationUtilityConfig: {"name": "prediction_error"},
    calibration.CalibrationModelConfig: {"utilities": []},
    calibration.CalibrationConfig: {"train_size": 1, "test_size": 1, "episode_length": 0, "error_space": "cooked",
                                    "num_fractions": 1, "inference_batch": 0, "inference_repeats": 0,
                                    "num_threads": 0, "device": "tpu", "select": ["nope"]},
}
#: Fields any value of their type fits: names, paths, seeds.
FREE = {"method", "scale", "env", "run_dir", "seed", "data", "output_dir", "label"}


def _configs() -> list[type]:
    out, todo = [], list(Checked.__subclasses__())
    while todo:
        cls = todo.pop()
        out.append(cls)
        todo.extend(cls.__subclasses__())
    return sorted({c for c in out if c.__module__.startswith("torchrl_bmbrl")}, key=lambda c: c.__qualname__)


def _out_of_range(cls: type) -> dict:
    out = {}
    for base in reversed(cls.__mro__):
        out.update(OUT_OF_RANGE.get(base, {}))
    return out


def _wrong_type(hint):
    """A value no field of annotation ``hint`` accepts (None: every value fits)."""
    if hint is typing.Any:
        return None
    args = set(typing.get_args(hint)) if typing.get_origin(hint) is typing.Union else {hint}
    for value in ("x", 3, "yes", [1.5], 2.5):
        if not any(_fits(value, arg) for arg in args):
            return value
    return None


def _fits(value, hint) -> bool:
    if hint is str:
        return isinstance(value, str)
    if hint is float:
        return isinstance(value, (int, float))
    if hint is int:
        return isinstance(value, int)
    if hint is type(None):
        return value is None
    return False  # bool, list, dict, dataclass: none of the probes is one


CONFIGS = _configs()


def test_every_config_dataclass_is_checked():
    names = {cls.__name__ for cls in CONFIGS}
    assert {"RunConfig", "ExplorationConfig", "EvaluationConfig", "PolicyConfig", "TrainingNoise", "UtilityConfig",
            "EnsembleConfig", "DropoutConfig", "LaplaceConfig", "AnyModelConfig", "MPCSolverConfig", "SACSolverConfig",
            "AnySolverConfig", "SACConfig", "CalibrationConfig", "CalibrationModelConfig",
            "CalibrationUtilityConfig"} <= names
    for cls in CONFIGS:
        cls()  # the defaults are valid


@pytest.mark.parametrize("cls", CONFIGS, ids=lambda c: c.__name__)
def test_each_field_refuses_a_value_of_another_type(cls):
    for name, hint in field_types(cls).items():
        value = _wrong_type(hint)
        if value is None:
            continue
        with pytest.raises(ValueError, match=rf"^{re.escape(name)}={re.escape(repr(value))}: expected "):
            cls(**{name: value})


@pytest.mark.parametrize("cls", CONFIGS, ids=lambda c: c.__name__)
def test_each_ranged_field_refuses_a_value_out_of_its_range(cls):
    bad = _out_of_range(cls)
    for name, value in bad.items():
        with pytest.raises(ValueError, match=rf"^{re.escape(name)}=") as err:
            cls(**{name: value})
        assert "expected" in str(err.value)
    # A numeric or string field either has a range here or is a free name; a new one must say which.
    scalar = {name for name, hint in field_types(cls).items()
              if hint in (int, float, str) or typing.get_args(hint) and set(typing.get_args(hint)) <= {int, float, str, type(None)}}
    assert scalar - set(bad) - FREE == set(), cls.__name__


def _sections(node: DictConfig, prefix: str = ""):
    for key in node:
        child = node[key]
        if isinstance(child, DictConfig) and dataclasses.is_dataclass(OmegaConf.get_type(child)):
            yield from _sections(child, f"{prefix}{key}.")
    yield prefix.rstrip("."), OmegaConf.get_type(node)


@pytest.mark.parametrize("scale", ["paper", "cpu"])
@pytest.mark.slow  # every recipe at a scale
def test_a_recipe_names_the_full_key_of_a_bad_field(scale):
    cfg = load_config("LapMCEnt", [f"scale={scale}"])
    for path, cls in _sections(cfg):
        # One field of the section's own class (its last-listed), set by an override.
        own = OUT_OF_RANGE.get(cls) or _out_of_range(cls)
        name, value = list(own.items())[-1]
        key = f"{path}.{name}" if path else name
        with pytest.raises(ConfigError, match=rf"^{re.escape(key)}="):
            load_config("LapMCEnt", [f"scale={scale}", f"{key}={OmegaConf.to_yaml({'v': value}).split(': ', 1)[1].strip()}"])


def test_cross_field_checks_name_the_key_of_the_field_they_refuse():
    with pytest.raises(ConfigError, match=r"^evaluation\.steps=\[30000\]: expected steps in \(0, exploration\.steps=20000\]"):
        load_config("LapMCEnt", ["evaluation.steps=[30000]"])
    with pytest.raises(ConfigError, match=r"^exploration\.policy\.cudagraphs=True: expected false on device 'cpu'"):
        load_config("LapMCEnt", ["exploration.policy.cudagraphs=true"])
    with pytest.raises(ConfigError, match=r"^exploration\.mpc\.propagation='ts_inf'"):
        load_config("LapMCEnt", ["exploration.planner=mpc", "exploration.model.predictive=linearized"])
    with pytest.raises(ValueError, match=r"^utilities\.1\.label=None: expected a label distinct"):
        calibration.CalibrationModelConfig(utilities=[calibration.CalibrationUtilityConfig(name="jrd"),
                                                      calibration.CalibrationUtilityConfig(name="jrd")])
