"""The package's house rules, read from its source: layers, no import cycles, no global seeding, rooms by role."""

import ast
import pathlib

import pytest

from torchrl_bmbrl._layers import ALLOWED, LAYERS, layer_of, unit_of

PACKAGE = pathlib.Path(__file__).resolve().parents[1] / "torchrl_bmbrl"


def _modules() -> dict[str, pathlib.Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = ("torchrl_bmbrl", *path.relative_to(PACKAGE).with_suffix("").parts)
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def _statements(module: str, source: str, *, is_package: bool, known: set[str]) -> list[tuple[int, str]]:
    """``(line, module)`` of each package module that ``module``'s source imports anywhere (top
    level, functions, lazily): the deepest one each import names (``from pkg import mod`` names
    ``pkg.mod``; ``from mod import name`` names ``mod``)."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = module.split(".")[: len(module.split(".")) - node.level + (1 if is_package else 0)]
                base = ".".join([*anchor, *([base] if base else [])])
            names = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in known else base for alias in node.names]
        else:
            continue
        for name in names:
            parts = name.split(".")
            deepest = next((".".join(parts[:k]) for k in range(len(parts), 0, -1) if ".".join(parts[:k]) in known), None)
            if deepest is not None and deepest != module and (node.lineno, deepest) not in out:
                out.append((node.lineno, deepest))
    return out


def _imported(module: str, path: pathlib.Path, known: set[str]) -> set[str]:
    """The package modules ``module`` imports anywhere in its file (top level, functions, lazily)."""
    out = set()
    for _, name in _statements(module, path.read_text(), is_package=path.name == "__init__.py", known=known):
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


# --- the layers (torchrl_bmbrl/_layers.py) -------------------------------------------------------
def upward_imports(sources: dict[str, tuple[str, bool]], allowed=ALLOWED) -> list[str]:
    """Every import in ``sources`` (``{module: (source, is_package)}``) that runs against
    :data:`~torchrl_bmbrl._layers.LAYERS`, as ``"module:line imports target (unit, layer i ->
    unit, layer j)"``, less those in ``allowed``. Importing ``a.b.c`` also runs the
    ``__init__`` of ``a`` and ``a.b``: what those import counts as imported too."""
    known = set(sources)
    statements = {m: _statements(m, src, is_package=pkg, known=known) for m, (src, pkg) in sources.items()}
    found = []
    for module, imports in sorted(statements.items()):
        for line, target in imports:
            key = (module.removeprefix("torchrl_bmbrl."), target.removeprefix("torchrl_bmbrl."))
            if key in allowed:
                continue
            parts = target.split(".")
            packages = [".".join(parts[:k]) for k in range(1, len(parts))]
            runs = [(target, "")] + [(ran, f", whose {package}/__init__ imports {ran}")
                                     for package in packages for _, ran in statements.get(package, [])]
            for ran, via in runs:
                mine, theirs = unit_of(module), unit_of(ran)
                if ran == module or theirs is None or mine == theirs:
                    continue
                if layer_of(ran) >= layer_of(module):
                    found.append(f"{module}:{line} imports {target}{via} ({mine}, layer {layer_of(module)} -> "
                                 f"{theirs}, layer {layer_of(ran)})")
    return found


def _sources() -> dict[str, tuple[str, bool]]:
    return {m: (p.read_text(), p.name == "__init__.py") for m, p in _modules().items()}


def test_every_module_has_a_layer():
    assert [m for m in _modules() if m != "torchrl_bmbrl" and unit_of(m) is None] == []
    units = [unit for layer in LAYERS for unit in layer]
    assert len(units) == len(set(units)), units


def test_no_import_runs_from_a_lower_layer_to_a_higher_one_lazy_imports_included():
    found = upward_imports(_sources())
    assert found == [], "\n".join(["imports against torchrl_bmbrl/_layers.py (move them, or name them in ALLOWED):", *found])


def test_every_allowed_exception_is_still_an_import():
    # An entry whose import is gone is stale: the list shrinks as the debts are paid.
    sources = _sources()
    imports = {(m.removeprefix("torchrl_bmbrl."), t.removeprefix("torchrl_bmbrl."))
               for m, (src, pkg) in sources.items() for _, t in _statements(m, src, is_package=pkg, known=set(sources))}
    assert set(ALLOWED) - imports == set()
    # ...and each is one the checker would refuse without its entry.
    refused = upward_imports(sources, allowed={})
    for importer, imported in ALLOWED:
        assert any(f.startswith(f"torchrl_bmbrl.{importer}:") and f" imports torchrl_bmbrl.{imported}" in f for f in refused)


@pytest.mark.parametrize("planted, expected", [
    # A lazy import from models (layer 2) up to pipelines (layer 8).
    ("def f():\n    from torchrl_bmbrl.pipelines.commands import explore\n",
     "torchrl_bmbrl.models.planted:2 imports torchrl_bmbrl.pipelines.commands (models, layer 2 -> pipelines, layer 8)"),
    # `from pkg import mod` names the module; a sibling of the same layer is refused too.
    ("from torchrl_bmbrl.metrics import health\nfrom torchrl_bmbrl import storage\n",
     "torchrl_bmbrl.models.planted:1 imports torchrl_bmbrl.metrics.health (models, layer 2 -> metrics, layer 2)"),
    # Relative imports resolve from the module: `from ..solvers import mpc` is solvers.mpc.
    ("from ..solvers import mpc\n",
     "torchrl_bmbrl.models.planted:1 imports torchrl_bmbrl.solvers.mpc (models, layer 2 -> solvers, layer 7)"),
])
def test_the_layer_check_refuses_a_planted_upward_import(planted, expected):
    sources = _sources()
    assert upward_imports({**sources, "torchrl_bmbrl.models.planted": ("import torch\n", False)}) == []
    found = upward_imports({**sources, "torchrl_bmbrl.models.planted": (planted, False)})
    assert expected in found and all(f.startswith("torchrl_bmbrl.models.planted:") for f in found), found


def test_the_layer_check_counts_what_a_package_init_imports():
    # Importing configs.checks (layer 0) from objectives (layer 1) is fine while
    # configs/__init__.py imports nothing of configs; once it imports configs.schema, every
    # import of configs.checks runs it.
    sources = _sources()
    planted = {**sources, "torchrl_bmbrl.objectives.planted": ("from torchrl_bmbrl.configs.checks import bad\n", False)}
    assert upward_imports(planted) == []
    planted["torchrl_bmbrl.configs"] = ("from torchrl_bmbrl.configs import schema\n", True)
    found = upward_imports(planted)
    via = "imports torchrl_bmbrl.configs.checks, whose torchrl_bmbrl.configs/__init__ imports torchrl_bmbrl.configs.schema"
    assert f"torchrl_bmbrl.objectives.planted:1 {via} (objectives, layer 1 -> configs, layer 6)" in found
    assert f"torchrl_bmbrl.agents.sac:56 {via} (agents, layer 4 -> configs, layer 6)" in found


def test_the_concepts_page_draws_the_layers_as_they_are():
    import re

    page = (PACKAGE.parent / "docs" / "concepts.md").read_text()
    drawing = page[page.index("## The package's layers"):]
    rows = re.findall(r"^\s*(\d+)  (\S+(?: · \S+)*)", drawing[drawing.index("```text"):drawing.index("```\n", 10)], re.M)
    assert {int(i): tuple(units.split(" · ")) for i, units in rows} == dict(enumerate(LAYERS))
