"""The package's house rules, read from its source: no import cycles, no global seeding, rooms by role."""

import ast
import pathlib

import pytest

PACKAGE = pathlib.Path(__file__).resolve().parents[1] / "torchrl_bmbrl"


def _modules() -> dict[str, pathlib.Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = ("torchrl_bmbrl", *path.relative_to(PACKAGE).with_suffix("").parts)
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def _imported(module: str, path: pathlib.Path, known: set[str]) -> set[str]:
    """The package modules ``module`` imports anywhere in its file (top level, functions, lazily)."""
    is_package = path.name == "__init__.py"
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = module.split(".")[: len(module.split(".")) - node.level + (1 if is_package else 0)]
                base = ".".join([*anchor, *([base] if base else [])])
            # `from pkg import mod` imports a module; `from mod import name` the module itself.
            names = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in known else base for alias in node.names]
        else:
            continue
        for name in names:
            # Importing a.b.c runs a and a.b first: each is a dependency.
            parts = name.split(".")
            for k in range(1, len(parts) + 1):
                prefix = ".".join(parts[:k])
                if prefix in known and prefix != module:
                    out.add(prefix)
    return out


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state, stack = {}, []

    def visit(node):
        state[node] = "open"
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == "open":
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        stack.pop()
        state[node] = "done"
        return None

    for node in sorted(graph):
        if node not in state and (found := visit(node)):
            return found
    return None


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    graph = {m: _imported(m, p, set(modules)) for m, p in modules.items()}
    # A package's __init__ re-exporting its submodules is not a cycle with them: a submodule
    # importing its own package's name resolves to the submodule already being imported.
    for module in graph:
        graph[module] = {dep for dep in graph[module] if not module.startswith(dep + ".")}
    return graph


def test_the_cycle_finder_finds_a_lazy_cycle():
    # The walker must see function-level imports, or the package test below could not fail.
    src = "def f():\n    from torchrl_bmbrl.b import x\n"
    tree = ast.parse(src)
    assert any(isinstance(n, ast.ImportFrom) for n in ast.walk(tree))
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


def test_the_package_has_no_import_cycles_lazy_imports_included():
    graph = _graph()
    assert {"torchrl_bmbrl.models.base", "torchrl_bmbrl.objectives.world_model"} <= set(graph)
    cycle = _cycle(graph)
    assert cycle is None, " -> ".join(cycle)


def test_the_library_never_imports_its_recipe_scripts():
    offenders = {m for m, deps in _graph().items() if any(d.startswith("torchrl_bmbrl.recipes") for d in deps)}
    assert not offenders, offenders


_GLOBAL_SEEDING = {
    "torch.manual_seed", "torch.random.manual_seed", "torch.cuda.manual_seed", "torch.cuda.manual_seed_all",
    "torch.seed", "torch.random.seed", "np.random.seed", "numpy.random.seed", "random.seed",
    "torch.set_rng_state", "torch.random.set_rng_state", "torch.cuda.set_rng_state",
}


def _dotted(node) -> str:
    parts = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    if isinstance(node, ast.Name):
        parts.append(node.id)
    return ".".join(reversed(parts))


@pytest.mark.parametrize("path", sorted(PACKAGE.rglob("*.py")), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_library_code_never_seeds_the_global_generators(path):
    calls = [
        (node.lineno, _dotted(node.func)) for node in ast.walk(ast.parse(path.read_text()))
        if isinstance(node, ast.Call) and _dotted(node.func) in _GLOBAL_SEEDING
    ]
    # Lending torch's default generator a stream for TorchRL's own draws lives in one place.
    forks = [
        node.lineno for node in ast.walk(ast.parse(path.read_text()))
        if isinstance(node, ast.Call) and _dotted(node.func).endswith("fork_rng") and path.name != "seeding.py"
    ]
    assert not calls and not forks, (calls, forks)


def test_trainers_hold_under_a_third_of_the_package():
    lines = {p: len(p.read_text().splitlines()) for p in PACKAGE.rglob("*.py")}
    trainers = sum(n for p, n in lines.items() if "trainers" in p.relative_to(PACKAGE).parts)
    assert trainers < sum(lines.values()) / 3, (trainers, sum(lines.values()))


def test_no_seed_arithmetic_in_the_package():
    # Every draw comes from a named stream of seeding.py (keyed by seed, stream, step, index):
    # `seed + step` collides across seeds (seed 0 at step 1 is seed 1 at step 0).
    def is_seed(node):
        name = node.id if isinstance(node, ast.Name) else node.attr if isinstance(node, ast.Attribute) else ""
        return name == "seed" or name.endswith("_seed")

    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.BinOp) and (is_seed(node.left) or is_seed(node.right)):
                found.append(f"{path.relative_to(PACKAGE)}:{node.lineno}: {ast.unparse(node)}")
    assert not found, found


def test_every_class_named_trainer_is_a_torchrl_trainer():
    import importlib
    import inspect

    from torchrl.trainers import Trainer

    named = []
    for module in sorted(_modules()):
        for name, obj in inspect.getmembers(importlib.import_module(module), inspect.isclass):
            if obj.__module__ == module and name.endswith("Trainer"):
                named.append(name)
                assert issubclass(obj, Trainer), f"{module}.{name} is not a torchrl.trainers.Trainer"
    assert {"ExplorationTrainer", "WarmupBoundaryTrainer"} <= set(named)


def test_the_config_factories_build_no_runtime():
    # configs/factories.py turns config sections into models and utilities; the agent, the
    # imagined env and the collectors a pipeline runs are assembled in pipelines/.
    tree = ast.parse((PACKAGE / "configs" / "factories.py").read_text())
    imported = [node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)]
    imported += [alias.name for node in ast.walk(tree) if isinstance(node, ast.Import) for alias in node.names]
    runtime = ("torchrl_bmbrl.agents", "torchrl_bmbrl.envs", "torchrl_bmbrl.collectors", "torchrl_bmbrl.trainers",
               "torchrl_bmbrl.pipelines", "torchrl.envs", "torchrl.collectors", "torchrl.objectives")
    assert [name for name in imported if name.startswith(runtime)] == []
    assert "fit_model" in {node.name for node in tree.body if isinstance(node, ast.FunctionDef)}
