"""The console script: errors exit 2 with the key named; recipes and plot work."""

import csv

import pytest
import torch

from torchrl_bmbrl.cli import main


def test_bad_override_exits_2_naming_the_key(capsys):
    assert main(["explore", "quickstart", "exploration.model.num_samples=1"]) == 2
    assert "exploration.model.num_samples=1" in capsys.readouterr().err
    assert main(["run", "quickstart", "exploration.stepz=3"]) == 2
    assert "exploration.stepz" in capsys.readouterr().err
    assert main(["evaluate", "LapMCEnd"]) == 2


def test_a_misspelt_key_names_the_recipe_typed_and_the_closest_valid_keys(capsys):
    assert main(["config", "quickstart", "exploration.stepz=3"]) == 2
    err = capsys.readouterr().err
    assert "Recipe 'quickstart', key 'exploration.stepz'" in err
    listed = err.split("(closest first): ")[1].strip().split(", ")
    assert listed[0] == "steps" and len(listed) == 10 and "warmup_steps" in listed
    assert main(["config", "LapMCEnt", "exploration.model.subnet_sise=3"]) == 2
    assert "(closest first): subnet_size, " in capsys.readouterr().err


@pytest.mark.parametrize("argv, hint", [(["--seed", "1"], "write seed=1"), (["--exploration.steps=50"], "write exploration.steps=50")])
def test_dashed_overrides_get_the_key_value_spelling(capsys, argv, hint):
    with pytest.raises(SystemExit) as exit_:
        main(["run", "quickstart", *argv])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert "unrecognized arguments" in err and "overrides are key=value" in err and hint in err



@pytest.mark.skipif(torch.cuda.is_available(), reason="a machine with CUDA runs device=cuda")
def test_cuda_without_cuda_exits_2_naming_the_key_before_any_work(tmp_path, capsys):
    run_dir = tmp_path / "run"
    for command in ("explore", "run"):
        assert main([command, "quickstart", "device=cuda", f"run_dir={run_dir}"]) == 2
        err = capsys.readouterr().err
        assert "device='cuda': expected 'cpu' on this machine" in err and "Traceback" not in err
    assert main(["calibrate", "calibration_quick", "device=cuda", f"output_dir={tmp_path / 'cal'}"]) == 2
    assert "device='cuda'" in capsys.readouterr().err
    assert not run_dir.exists()  # refused before the run dir was made
    # The config still composes: a sweep's head builds its GPU runs' configs without a GPU.
    from torchrl_bmbrl.configs.recipes import load_config

    assert load_config("quickstart", ["device=cuda"]).device == "cuda"


def test_recipes_and_plot(tmp_path, capsys):
    assert main(["recipes"]) == 0
    listed = capsys.readouterr().out
    assert "quickstart" in listed and "calibration_quick" in listed
    for seed in (0, 1):
        run = tmp_path / f"seed{seed}"
        run.mkdir()
        with open(run / "evaluation.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["step", "method", "task", "episode", "return"])
            for step in (100, 200):
                w.writerow([step, "Random", "halfcheetah-running", 0, step / 100 + seed])
    out = tmp_path / "fig.png"
    assert main(["plot", str(tmp_path), "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plot_without_rows_is_a_clear_error(tmp_path, capsys):
    assert main(["plot", str(tmp_path)]) == 2
    assert "No evaluation rows" in capsys.readouterr().err


def test_every_subpackage_is_listed_for_installation():
    """pyproject.toml lists the packages explicitly: one left out would be missing from a
    non-editable install (``pip install .``), though every test of an editable one passes."""
    import pathlib

    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib

    root = pathlib.Path(__file__).resolve().parents[1]
    listed = set(tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {
        ".".join(init.parent.relative_to(root).parts)
        for init in (root / "torchrl_bmbrl").rglob("__init__.py")
        if "__pycache__" not in init.parts
    }
    assert found <= listed, sorted(found - listed)


def test_an_env_without_tasks_refuses_the_inherited_ones_at_load_and_explores_with_none(tmp_path, capsys):
    # MountainCarContinuous has no registered task (Pendulum gets one from the gallery's test).
    run_dir = tmp_path / "run"
    for command in ("config", "run"):
        assert main([command, "quickstart", "env=MountainCarContinuous-v0", f"run_dir={run_dir}"]) == 2
        err = capsys.readouterr().err
        assert "evaluation.tasks='halfcheetah-running'" in err and "which has none registered" in err
        assert "evaluation.tasks=[]" in err and "Traceback" not in err
    assert not run_dir.exists()  # refused before a step
    assert main(["run", "Random", "env=MountainCarContinuous-v0", "evaluation.tasks=[]", "scale=cpu", "exploration.steps=12",
                 "exploration.warmup_steps=12", "evaluation.steps=[12]", f"run_dir={run_dir}", "progress=false"]) == 0
    out = capsys.readouterr().out
    assert "evaluation.tasks=[]: explored only." in out and "returns.png" not in out
    assert (run_dir / "transitions.bin").exists() and not (run_dir / "evaluation.csv").exists()
