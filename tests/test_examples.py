"""The custom trainer in examples/ is composed by hand from the library's hooks, and runs."""

import importlib.util
import pathlib

import pytest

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
    assert result["policy"] is not None


EXAMPLES = sorted(EXAMPLE.parent.glob("*.py"))


def test_every_example_is_a_titled_gallery_script():
    # sphinx-gallery needs a docstring opening with an underlined title; the docs build runs them all.
    import ast

    assert len(EXAMPLES) >= 4
    for path in EXAMPLES:
        doc = ast.get_docstring(ast.parse(path.read_text()), clean=False)
        assert doc, path
        lines = doc.strip().splitlines()
        assert len(lines) >= 2 and set(lines[1]) == {"="} and len(lines[1]) >= len(lines[0]), path


def test_panda_scene_example_renders(monkeypatch):
    import runpy

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    monkeypatch.setattr(plt, "show", lambda: None)
    runpy.run_path(str(EXAMPLE.parent / "plot_panda_scene.py"), run_name="__main__")
    image = plt.gcf().axes[0].get_images()[0].get_array()
    assert image.shape == (240, 320, 3) and image.std() > 0
    plt.close("all")


@pytest.mark.slow  # a whole example; the docs build runs it too
def test_the_library_first_example_runs_from_data_to_an_exploring_loop(monkeypatch):
    """docs/library.md's code (the gallery's ``plot_library_first.py``) on an env the library
    does not ship: the model is more uncertain off the data, MPC beats random actions, and the
    hooks collect the exploration's 300 real steps."""
    import runpy

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from torchrl_bmbrl.envs import get_task

    monkeypatch.setattr(plt, "show", lambda: None)
    out = runpy.run_path(str(EXAMPLE.parent / "plot_library_first.py"), run_name="__main__")
    plt.close("all")
    assert out["epistemic"](out["off_data"]).mean() > 3 * out["epistemic"](out["on_data"]).mean()
    assert out["score"]["MPC in the model"] > out["score"]["random actions"]
    assert len(out["explored"]) == 300 and len(out["shares"]) == 4  # refits at 100, 150, 200, 250
    assert get_task("pendulum-upright").env_id == "Pendulum-v1"
