"""``bmbrl sweep`` on a local Ray (2 CPUs): a 2 x 2 grid, skipping, a SIGKILLed task's retry."""

import csv
import importlib.util
import json
import os
import pathlib
import signal
import sys
import threading
import time

import pytest
import torch
from tiny import EVALUATION, EXPLORATION

from torchrl_bmbrl.cli import main
from torchrl_bmbrl.experiments.sweep.scheduler import read_state, run_sweep
from torchrl_bmbrl.experiments.sweep.schema import ATTEMPTS, cell_name, parse_seeds
from torchrl_bmbrl.storage.transition_log import TransitionLog

ROOT = pathlib.Path(__file__).resolve().parents[1]
# One worker runs this module under pytest-xdist (CI's slow call, `--dist loadgroup`): one local
# Ray at a time on the machine, and the module's Ray session is started once.
pytestmark = pytest.mark.xdist_group("ray")

# A cell in a few seconds on HalfCheetah (the Ray workers import only the package, so no test env).
TINY = [*EXPLORATION, *EVALUATION]


@pytest.fixture(scope="module")
def local_ray():
    ray = pytest.importorskip("ray")
    # One Ray session for the module: starting one costs ~10 s. Its logs go to /tmp/ray, not the repo.
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


def test_seeds_and_cell_names():
    assert parse_seeds("0-4") == [0, 1, 2, 3, 4] and parse_seeds("0,2-3,2") == [0, 2, 3]
    with pytest.raises(ValueError, match="'x'"):
        parse_seeds("0,x")
    assert cell_name("MAX", ["env=panda"]) == "Panda_MAX" and cell_name("MAX", ["scale=cpu"]) == "MAX"


def test_bad_recipe_fails_before_any_task_naming_it(tmp_path, capsys, monkeypatch):
    ray = pytest.importorskip("ray")

    def no_ray(*args, **kwargs):
        raise AssertionError("Ray was started for a sweep with a bad recipe")

    monkeypatch.setattr(ray, "init", no_ray)
    monkeypatch.setattr(ray, "remote", no_ray)
    out = tmp_path / "sweep"
    assert main(["sweep", "quickstart", "LapMCEnd", "--seeds", "0-1", "--sweep-dir", str(out), *TINY]) == 2
    assert "LapMCEnd" in capsys.readouterr().err
    assert main(["sweep", "Random", "--seeds", "0", "--sweep-dir", str(out), "exploration.stepz=3"]) == 2
    assert "exploration.stepz" in capsys.readouterr().err
    assert main(["sweep", "Random", "--sweep-dir", str(out), "seed=3"]) == 2  # the seeds are --seeds
    assert not out.exists()


def test_without_ray_the_advice_is_to_install_it(capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    assert main(["sweep", "Random", "--seeds", "0"]) == 2
    assert "pip install -e .[ray]" in capsys.readouterr().err


@pytest.mark.slow  # a local Ray cluster and real runs: .ci/run's second call
def test_grid_completes_then_rerun_skips_and_completes_only_what_is_missing(local_ray, tmp_path, capsys):
    sweep_dir = tmp_path / "sweep"
    result = run_sweep(["quickstart", "Random"], seeds="0-1", overrides=TINY, sweep_dir=sweep_dir, progress=False, poll_s=0.2)
    state = read_state(sweep_dir / "sweep.csv")
    assert sorted(state) == ["Random/seed0", "Random/seed1", "quickstart/seed0", "quickstart/seed1"]
    assert {r["status"] for r in state.values()} == {"done"} and {r["attempts"] for r in state.values()} == {"1"}
    assert all(float(r["wall_s"]) > 0 for r in state.values())
    with open(sweep_dir / "summary.csv", newline="") as f:
        summary = list(csv.DictReader(f))
    assert [(r["cell"], r["method"], r["task"], r["step"], r["seeds"]) for r in summary] == [
        ("Random", "Random", "halfcheetah-running", "30", "2"), ("quickstart", "LapMCEnt", "halfcheetah-running", "30", "2")]
    assert result.figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # Each run's torch used the task's one CPU, and the run dirs are the study layout.
    assert all(json.loads(line)["pid"] for line in (sweep_dir / "quickstart" / "seed0" / ATTEMPTS).read_text().splitlines())
    assert "1 torch threads" in (sweep_dir / "logs" / "quickstart_seed0.log").read_text()
    spec = importlib.util.spec_from_file_location("study_report", ROOT / "studies" / "report.py")
    report = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(report)
    assert len(report.runs(sweep_dir)) == 4

    files = sorted(sweep_dir.glob("*/seed*/*.csv")) + sorted(sweep_dir.glob("*/seed*/transitions.bin"))
    before = {f: (f.stat().st_mtime_ns, f.read_bytes()) for f in files}
    assert main(["sweep", "quickstart", "Random", "--seeds", "0-1", "--sweep-dir", str(sweep_dir), "--no-progress", *TINY]) == 0
    out = capsys.readouterr().out
    assert "cells: skipped 4" in out and "quickstart" in out and "halfcheetah-running" in out
    assert {r["status"] for r in read_state(sweep_dir / "sweep.csv").values()} == {"skipped"}
    assert {f: (f.stat().st_mtime_ns, f.read_bytes()) for f in files} == before  # nothing ran

    # A lost evaluation: only that cell runs, on its complete log (no new real step); a sweep of
    # Random alone into the same dir keeps quickstart's rows in sweep.csv and summary.csv.
    (sweep_dir / "Random" / "seed1" / "evaluation.csv").unlink()
    log_bytes = (sweep_dir / "Random" / "seed1" / "transitions.bin").read_bytes()
    run_sweep(["Random"], seeds=[0, 1], overrides=TINY, sweep_dir=sweep_dir, progress=False, poll_s=0.2)
    with open(sweep_dir / "summary.csv", newline="") as f:
        assert sorted((r["cell"], r["seeds"]) for r in csv.DictReader(f)) == [("Random", "2"), ("quickstart", "2")]
    state = read_state(sweep_dir / "sweep.csv")
    assert {k: r["status"] for k, r in state.items()} == {
        "quickstart/seed0": "skipped", "Random/seed0": "skipped", "quickstart/seed1": "skipped", "Random/seed1": "done"}
    assert (sweep_dir / "Random" / "seed1" / "transitions.bin").read_bytes() == log_bytes
    assert len(list(csv.DictReader(open(sweep_dir / "Random" / "seed1" / "evaluation.csv")))) == 1

    # Other exploration settings on a complete run dir: not skipped as done, but a failed cell
    # (not retried: it would fail the same way) whose error names the run's config.yaml.
    assert main(["sweep", "Random", "--seeds", "0", "--sweep-dir", str(sweep_dir), "--no-progress", *TINY,
                 "exploration.episode_length=20"]) == 1
    assert "FAILED Random/seed0" in capsys.readouterr().out
    row = read_state(sweep_dir / "sweep.csv")["Random/seed0"]
    assert (row["status"], row["attempts"]) == ("failed", "1") and "config.yaml holds a different run" in row["error"]


@pytest.mark.slow  # a local Ray cluster and real runs: .ci/run's second call
def test_sigkilled_task_is_retried_and_its_log_holds_every_transition_once(local_ray, tmp_path):
    steps, sweep_dir = 150, tmp_path / "sweep"
    run_dir = sweep_dir / "quickstart" / "seed0"
    overrides = [*TINY, f"exploration.steps={steps}", f"evaluation.steps=[{steps}]"]
    killed = {}

    def kill_mid_run():
        # The task writes its worker's pid first; kill once the log has real steps past warm-up.
        deadline = time.time() + 120
        while time.time() < deadline:
            try:
                pid = json.loads((run_dir / ATTEMPTS).read_text().splitlines()[0])["pid"]
                count = len(TransitionLog.open(run_dir, repair=False))
            except (FileNotFoundError, IndexError, ValueError):
                count = 0
            if count >= 40:
                os.kill(pid, signal.SIGKILL)
                killed.update(pid=pid, count=count)
                return
            time.sleep(0.05)

    killer = threading.Thread(target=kill_mid_run)
    killer.start()
    run_sweep(["quickstart"], seeds=[0], overrides=overrides, sweep_dir=sweep_dir, progress=False, poll_s=0.2)
    killer.join()
    assert killed and killed["count"] < steps, f"the task was not killed mid-run: {killed}"
    row = read_state(sweep_dir / "sweep.csv")["quickstart/seed0"]
    assert (row["status"], row["attempts"]) == ("done", "2"), row
    pids = [json.loads(line)["pid"] for line in (run_dir / ATTEMPTS).read_text().splitlines()]
    assert pids[0] == killed["pid"] and pids[1] != killed["pid"]
    data = TransitionLog.open(run_dir).read()
    assert torch.equal(data["step"], torch.arange(steps))  # every transition exactly once, none lost
    assert "resum" in (sweep_dir / "logs" / "quickstart_seed0.log").read_text().lower()
    with open(run_dir / "evaluation.csv", newline="") as f:
        assert [(r["step"], r["task"], r["episode"]) for r in csv.DictReader(f)] == [(str(steps), "halfcheetah-running", "0")]


@pytest.mark.slow
def test_hydra_multirun_on_the_ray_launcher(tmp_path):
    # `pip install -e .[hydra-ray]`; not in the test extra (it pulls ray[default] and boto3).
    pytest.importorskip("hydra_plugins.hydra_ray_launcher")
    import subprocess

    out = subprocess.run(
        [sys.executable, str(ROOT / "recipes" / "explore.py"), "-m", "hydra/launcher=ray", "+hydra.launcher.ray.init.num_cpus=2",
         "+hydra.launcher.ray.remote.num_cpus=1", "method=Random", "seed=0,1", f"run_dir={tmp_path}/runs/seed" + "${seed}",
         f"hydra.sweep.dir={tmp_path}/multirun", *TINY],
        cwd=tmp_path, capture_output=True, text=True, timeout=600,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    for seed in (0, 1):
        assert len(TransitionLog.open(tmp_path / "runs" / f"seed{seed}")) == 30
