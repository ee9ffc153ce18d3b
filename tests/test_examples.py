"""The custom trainer in examples/ is composed by hand from the library's hooks, and runs."""

import importlib.util
import pathlib

EXAMPLE = pathlib.Path(__file__).resolve().parent.parent / "examples" / "custom_trainer.py"


def test_custom_trainer_composed_from_hooks_runs_at_tiny_sizes():
    spec = importlib.util.spec_from_file_location("custom_trainer", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    result = module.main(["--tiny"])
    assert result["transitions"] == 90
    # The user's hook ran every 20 real steps; its coverage never shrinks as data grows.
    steps = [step for step, _ in result["coverage"]]
    assert steps == [20, 40, 60, 80]
    cells = [metrics["cells"] for _, metrics in result["coverage"]]
    assert cells == sorted(cells) and cells[0] > 0
    # The library's hooks planned an agent after the warm-up (refits at 50 and 70).
    assert result["agent"] is not None
