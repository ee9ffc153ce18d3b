"""The returns figure: lines over evaluation steps, bars when a run was scored at one step."""

import matplotlib

matplotlib.use("Agg")
from matplotlib.axes import Axes  # noqa: E402

from torchrl_bmbrl.experiments.figures import plot_returns  # noqa: E402


def _rows(steps):
    return [{"step": s, "method": m, "task": "halfcheetah-running", "episode": k, "return": r + s / 1000, "seed": "0"}
            for s in steps for m, r in (("LapMCEnt", 1.0), ("Random", -2.0)) for k in range(2)]


def _calls(monkeypatch, name):
    calls = []
    original = getattr(Axes, name)
    monkeypatch.setattr(Axes, name, lambda self, *a, **k: (calls.append(a), original(self, *a, **k))[1])
    return calls


def test_one_evaluation_step_is_a_bar_per_method(monkeypatch, tmp_path):
    bars = _calls(monkeypatch, "bar")
    out = plot_returns(_rows([1000]), tmp_path / "returns.png")
    assert out.exists() and out.stat().st_size > 0
    assert [(x, round(float(h), 3)) for x, h in bars] == [(0, 1.0 + 1.0), (1, -2.0 + 1.0)]


def test_several_evaluation_steps_are_lines(monkeypatch, tmp_path):
    bars, lines = _calls(monkeypatch, "bar"), _calls(monkeypatch, "plot")
    plot_returns(_rows([1000, 2000]), tmp_path / "returns.png")
    assert bars == [] and [list(a[0]) for a in lines] == [[1000, 2000], [1000, 2000]]


def test_coverage_figure_has_a_panel_per_explored_run(monkeypatch, tmp_path):
    from tiny import EXPLORATION

    from torchrl_bmbrl.configs.recipes import comparison_configs, load_config
    from torchrl_bmbrl.experiments.figures import plot_coverage
    from torchrl_bmbrl.pipelines.exploration import ExplorationRun

    cfg = load_config("quickstart", [f"run_dir={tmp_path}/LapMCEnt/seed0", "progress=false", *EXPLORATION])
    configs = [cfg, *comparison_configs(cfg)]
    for c in configs:
        ExplorationRun(c).run()
    scatters = _calls(monkeypatch, "scatter")
    out = plot_coverage(configs, tmp_path / "coverage.png")
    assert out.exists() and out.stat().st_size > 0
    # Body angle (s[1]) against x-velocity (s[8]) of each run's 30 next states.
    assert [(len(x), len(y)) for x, y in scatters] == [(30, 30), (30, 30)]
    assert plot_coverage([load_config("quickstart", [f"run_dir={tmp_path}/none"])], tmp_path / "c.png") is None
