"""The hand-written loop in examples/ runs on the library pieces alone."""

import importlib.util
import math
import pathlib

EXAMPLE = pathlib.Path(__file__).resolve().parent.parent / "examples" / "custom_loop.py"


def test_custom_loop_runs_at_tiny_sizes():
    spec = importlib.util.spec_from_file_location("custom_loop", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    result = module.main(["--tiny"])
    assert result["transitions"] == 50 + 2 * 20  # warm-up + rounds × real steps
    assert math.isfinite(result["model_loss"])
