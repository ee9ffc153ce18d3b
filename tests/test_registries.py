"""The extension points: a model kind, a utility and a task solver, each one file plus one
registration (tests/extensions/), run through the command line as a built-in one is."""

import ast
import csv
import dataclasses
import importlib
import pathlib
import sys

import pytest
import yaml

from torchrl_bmbrl.cli import main
from torchrl_bmbrl.configs import registry
from torchrl_bmbrl.configs.recipes import ConfigError, load_config
from torchrl_bmbrl.models import BayesianWorldModel
from torchrl_bmbrl.storage.transition_log import TransitionLog

PACKAGE = pathlib.Path(__file__).resolve().parents[1] / "torchrl_bmbrl"

# run_quickstart.sh's 45-step exploration, cut to 30 steps (one refit, at 20, and two re-plans).
TINY = [
    "progress=false", "logger=none", "exploration.steps=30", "evaluation.steps=[30]", "exploration.warmup_steps=20",
    "exploration.replan_every=10", "exploration.save_every=10", "exploration.model.num_samples=4",
    "exploration.model.hidden_sizes=[16]", "exploration.model.subnet_size=30", "exploration.model.epochs=2",
    "exploration.policy.episodes=1", "exploration.policy.horizon=5", "exploration.policy.num_actors=8",
    "exploration.policy.warmup_episodes=1", "exploration.policy.reactive_updates=2",
    "exploration.policy.sac.hidden_sizes=[16]", "exploration.policy.sac.batch_size=32",
]


@pytest.fixture
def toy():
    """Imports a toy of tests/extensions/ (which registers it); takes the registration back after."""
    saved = {name: dict(entries) for name, entries in
             (("_MODELS", registry._MODELS), ("_UTILITIES", registry._UTILITIES), ("_SOLVERS", registry._SOLVERS))}
    imported = []

    def load(name):
        imported.append(f"extensions.{name}")
        return importlib.import_module(f"extensions.{name}")

    yield load
    for name, entries in saved.items():
        getattr(registry, name).clear()
        getattr(registry, name).update(entries)
    for name in imported:
        sys.modules.pop(name, None)


def _logged(run_dir) -> int:
    log = TransitionLog.open(run_dir, repair=False)
    try:
        return len(log)
    finally:
        log.close()


def test_a_model_kind_in_one_file_explores_through_the_cli(toy, tmp_path):
    module = toy("toy_model")
    run_dir = tmp_path / "run"
    module.ToyModel.forwards = 0
    assert main(["explore", "quickstart", f"run_dir={run_dir}", *TINY, "exploration.model.kind=toy",
                 "exploration.model.spread=0.25"]) == 0
    assert _logged(run_dir) == 30
    assert module.ToyModel.forwards > 0  # the in-model agent imagined with it
    saved = yaml.safe_load((run_dir / "config.yaml").read_text())["exploration"]["model"]
    # Narrowed to the kind's config: its own field set on the command line, no Laplace field.
    assert saved["kind"] == "toy" and saved["spread"] == 0.25 and "subnet_size" not in saved
    assert saved["_target_"] == "extensions.toy_model.ToyModel"
    # It carries nothing between fits (no hyperparameters file) and holds no draws (TS∞ is refused).
    assert not (run_dir / "model_hyperparameters.csv").exists()
    with pytest.raises(ConfigError, match=r"ts_inf.*\(toy\), whose samples are drawn anew"):
        load_config("quickstart", ["exploration.model.kind=toy", "exploration.planner=mpc"])
    # Its objectives are its class's: the MAP objective is refused for it.
    with pytest.raises(ConfigError, match=r"exploration.model.objective='map': expected one of \('nll',\)"):
        load_config("quickstart", ["exploration.model.kind=toy", "exploration.model.objective=map"])


def test_a_utility_in_one_file_explores_through_the_cli(toy, tmp_path):
    module = toy("toy_utility")
    run_dir = tmp_path / "run"
    assert main(["explore", "quickstart", f"run_dir={run_dir}", *TINY, "exploration.utility.name=toy_spread",
                 "exploration.utility.squash=false"]) == 0
    assert _logged(run_dir) == 30
    # One utility module per fitted model (the refit at 20), unsquashed as the override says.
    assert module.built and not module.built[-1].squash
    saved = yaml.safe_load((run_dir / "config.yaml").read_text())["exploration"]["utility"]
    assert saved["name"] == "toy_spread" and saved["_target_"] == "extensions.toy_utility.toy_utility"


def test_a_task_solver_in_one_file_evaluates_through_the_cli(toy, tmp_path):
    module = toy("toy_solver")
    run_dir = tmp_path / "run"
    settings = [f"run_dir={run_dir}", *TINY, "exploration.model.kind=ensemble", "evaluation.tasks=[halfcheetah-running]",
                "evaluation.episodes=1", "evaluation.solver.kind=constant", "evaluation.solver.level=0.75"]
    assert main(["explore", "quickstart", *settings]) == 0
    module.ConstantSolver.acted = 0
    assert main(["evaluate", "quickstart", *settings]) == 0
    episode_length = load_config("quickstart").exploration.episode_length
    assert module.ConstantSolver.acted == episode_length  # one real episode, every step its policy's
    with open(run_dir / "evaluation.csv") as f:
        rows = list(csv.DictReader(f))
    assert [(r["step"], r["task"]) for r in rows] == [("30", "halfcheetah-running")]
    saved = yaml.safe_load((run_dir / "config.yaml").read_text())["evaluation"]["solver"]
    assert saved == {"kind": "constant", "level": 0.75}  # narrowed to its own config


def test_an_unregistered_name_is_refused_at_load_naming_the_registered_ones():
    with pytest.raises(ConfigError, match=r"exploration.model.kind='toy': expected one of \('ensemble', 'dropout', 'laplace'\)"):
        load_config("quickstart", ["exploration.model.kind=toy"])
    with pytest.raises(ConfigError, match=r"exploration.utility.name='toy_spread': expected one of \('entropy', 'jrd', "):
        load_config("quickstart", ["exploration.utility.name=toy_spread"])
    with pytest.raises(ConfigError, match=r"evaluation.solver.kind='constant': expected one of \('sac', 'mpc', 'offline'\)"):
        load_config("quickstart", ["evaluation.solver.kind=constant"])


def test_registering_a_name_twice_is_refused(toy):
    module = toy("toy_model")
    with pytest.raises(ValueError, match="model kind 'toy' is registered already"):
        registry.register_model_kind("toy", module.ToyConfig, model=module.ToyModel)
    with pytest.raises(ValueError, match="utility 'entropy' is registered already"):
        registry.register_utility("entropy", "torchrl_bmbrl.configs.factories.entropy_utility")
    with pytest.raises(ValueError, match="solver kind 'sac' is registered already"):
        registry.register_solver("sac", registry.solver_kinds()["sac"].config, "torchrl_bmbrl.solvers.registry.sac_solver")
    # A config whose kind is another name's, and a model that is no world model, are refused too.
    with pytest.raises(ValueError, match="ToyConfig.kind defaults to 'toy'; expected 'other'"):
        registry.register_model_kind("other", module.ToyConfig, model=module.ToyModel)
    other = dataclasses.make_dataclass("OtherConfig", [("kind", str, dataclasses.field(default="other"))],
                                       bases=(module.ToyConfig,))
    with pytest.raises(ValueError, match="expected a BayesianWorldModel subclass"):
        registry.register_model_kind("other", other, model=dict)
    assert "other" not in registry.model_kinds()


def test_holds_draws_of_a_config_and_of_its_built_model_are_one_rule():
    from torchrl_bmbrl.configs.factories import make_model
    from torchrl_bmbrl.configs.schema import MODEL_KINDS, holds_draws

    for kind, config in MODEL_KINDS.items():
        for predictive in (("mc", "linearized") if kind == "laplace" else (None,)):
            own = {"predictive": predictive, "subnet_size": 10} if predictive else {}
            section = config(num_samples=2, hidden_sizes=[4], **own)
            assert holds_draws(section) == make_model(section, 3, 1).can_hold_draws() == (
                kind == "ensemble" or predictive == "mc")


# --- no isinstance of a concrete model class outside models/ ----------------------------------
def _concrete_models() -> set[str]:
    out, todo = set(), [BayesianWorldModel]
    while todo:
        cls = todo.pop()
        todo.extend(cls.__subclasses__())
        if cls.__module__.startswith("torchrl_bmbrl.models."):
            out.add(cls.__name__)
    return out - {"BayesianWorldModel"}


def _class_checks(source: str, names: set[str]) -> list[tuple[int, str]]:
    """``(line, class)`` of each ``isinstance`` / ``issubclass`` / ``type(x) is`` of one of ``names``."""
    out = []
    for node in ast.walk(ast.parse(source)):
        checked = []
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in ("isinstance", "issubclass"):
            if len(node.args) == 2:
                checked = node.args[1].elts if isinstance(node.args[1], ast.Tuple) else [node.args[1]]
        elif isinstance(node, ast.Compare) and any(isinstance(op, (ast.Is, ast.IsNot, ast.Eq, ast.NotEq)) for op in node.ops):
            checked = [node.left, *node.comparators]
        for arg in checked:
            name = arg.attr if isinstance(arg, ast.Attribute) else getattr(arg, "id", None)
            if name in names:
                out.append((node.lineno, name))
    return out


def test_no_code_outside_the_models_tests_a_concrete_model_class():
    names = _concrete_models()
    assert {"DeepEnsemble", "MCDropout", "SubnetLaplace"} <= names
    found = [f"{path.relative_to(PACKAGE)}:{line}: {name}"
             for path in sorted(PACKAGE.rglob("*.py")) if "models" not in path.relative_to(PACKAGE).parts[:1]
             for line, name in _class_checks(path.read_text(), names)]
    assert not found, "ask the model (a method or class capability) instead of testing its class:\n" + "\n".join(found)


def test_the_class_check_scan_finds_a_planted_check():
    planted = ("from torchrl_bmbrl.models import laplace\n"
               "def carried(model):\n"
               "    if isinstance(model, (int, laplace.SubnetLaplace)) or type(model) is DeepEnsemble:\n"
               "        return model.hyperparameters\n")
    assert _class_checks(planted, _concrete_models()) == [(3, "SubnetLaplace"), (3, "DeepEnsemble")]
