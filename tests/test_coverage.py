"""Exploration-quality metrics (coverage grid, behaviours), the cpu scale and LapLinEnt."""

import math

import pytest
import torch
from tensordict import TensorDict

import torchrl_bmbrl.envs.halfcheetah_v5 as halfcheetah_v5
from torchrl_bmbrl.configs.factories import make_model, make_utility_module
from torchrl_bmbrl.configs.recipes import ConfigError, load_config
from torchrl_bmbrl.metrics.coverage import GridAxis, StateGrid, coverage, exploration_metrics
from torchrl_bmbrl.models.laplace import SubnetLaplace
from torchrl_bmbrl.utilities import functional as UF


def test_grid_counts_cells_of_hand_made_trajectories():
    grid = StateGrid([GridAxis("a", 0, 0.0, 4.0, 4), GridAxis("b", 2, -1.0, 1.0, 2)])
    assert grid.num_cells == 8
    # A line along a at b < 0 crosses the 4 a-cells once each; repeats add nothing.
    line = torch.tensor([[0.5, 9.0, -0.5], [1.5, 9.0, -0.5], [2.5, 9.0, -0.5], [3.5, 9.0, -0.5], [3.6, 0.0, -0.9]])
    assert coverage(grid, line) == {"cells": 4}
    # Out-of-range values fall into the edge cells: (a=-10 -> 0, b=5 -> 1), (a=99 -> 3, b=-5 -> 0).
    edges = torch.tensor([[-10.0, 0.0, 5.0], [99.0, 0.0, -5.0]])
    assert grid.cells(edges).tolist() == [0 * 2 + 1, 3 * 2 + 0]
    both = torch.cat([line, edges])
    assert coverage(grid, both, reference=grid.occupied(line)) == {"cells": 5, "beyond": 1}
    # The middle feature is not on the grid: moving along it changes nothing.
    moved = line.clone()
    moved[:, 1] = torch.linspace(-100, 100, 5)
    assert torch.equal(grid.occupied(moved), grid.occupied(line))
    with pytest.raises(ValueError, match="bins=0"):
        GridAxis("c", 0, 0.0, 1.0, 0)


def test_wrapped_angle_axis_and_halfcheetah_upside_down_steps():
    grid = StateGrid([GridAxis("angle", 0, -math.pi, math.pi, 4, wrap=True)])
    # One full turn forward visits every quarter; 2π later is the same cell again.
    turn = torch.linspace(0, 2 * math.pi, 9)[:-1].unsqueeze(-1)
    assert coverage(grid, turn)["cells"] == 4
    assert torch.equal(grid.cells(turn), grid.cells(turn + 2 * math.pi))
    obs = torch.zeros(6, 17)
    nxt = torch.zeros(6, 17)
    nxt[:, 1] = torch.tensor([0.0, 1.0, 2.0, 3.0, 2 * math.pi, 2 * math.pi + 3.0])  # body angle
    nxt[:, 8] = torch.tensor([0.0, 0.5, 1.5, 2.5, 3.5, 13.9])  # x velocity, 1 m/s cells
    td = TensorDict({"observation": obs, ("next", "observation"): nxt}, [6])
    out = exploration_metrics(halfcheetah_v5.ENV_ID, td)
    # Upside down: wrapped |angle| > π/2, i.e. 2.0, 3.0 and 2π + 3.0.
    assert out["upside_down_steps"] == 3
    assert out["transitions"] == 6
    assert out["cells"] == 6  # six different velocity cells


def test_exploration_log_writes_coverage_per_save(tmp_path):
    from torchrl_bmbrl.pipelines.exploration import ExplorationRun
    from torchrl_bmbrl.storage.buffers import load_buffer, transitions

    cfg = load_config("Random", [f"run_dir={tmp_path}", "progress=false", "logger=none", "exploration.steps=40", "exploration.warmup_steps=10",
                                 "exploration.save_every=20", "evaluation.steps=[40]"])
    ExplorationRun(cfg).run()
    rows = (tmp_path / "exploration_metrics.csv").read_text().splitlines()
    assert rows[0].split(",")[:3] == ["step", "transitions", "cells"]
    assert [r.split(",")[0] for r in rows[1:]] == ["20", "40"]
    data = transitions(load_buffer(tmp_path))
    expected = exploration_metrics(cfg.env, data)
    assert rows[2].split(",")[2] == str(expected["cells"])


@pytest.mark.slow  # explores every method
def test_cpu_scale_resizes_every_method_alike_and_keeps_its_settings():
    sizes = set()
    for method in ("LapMCEnt", "LapMCRenyi", "MCDropEnt", "MCDropRenyi", "MAX", "EnsEnt", "PERX", "LapLinEnt"):
        cfg = load_config(method, ["scale=cpu"])
        ex = cfg.exploration
        sizes.add((cfg.scale, ex.steps, ex.model.num_samples, tuple(ex.model.hidden_sizes), ex.policy.episodes,
                   ex.policy.horizon, ex.policy.num_actors, tuple(cfg.evaluation.steps)))
        assert cfg.exploration.utility == load_config(method).exploration.utility  # the method's own
        assert cfg.exploration.policy.sampling == load_config(method).exploration.policy.sampling
    assert sizes == {("cpu", 2000, 8, (128, 128), 6, 40, 32, (1000, 2000))}
    # An explicit override still wins over the scale.
    assert load_config("MAX", ["scale=cpu", "exploration.steps=3000"]).exploration.steps == 3000
    with pytest.raises(ConfigError, match="scale='gpu'"):
        load_config("MAX", ["scale=gpu"])


def test_laplinent_utility_is_the_closed_form_entropy_of_the_linearised_covariance():
    cfg = load_config("LapLinEnt", ["scale=cpu", "exploration.model.hidden_sizes=[16,16]", "exploration.model.subnet_size=40"])
    model = make_model(cfg.exploration.model, 3, 2)
    assert isinstance(model, SubnetLaplace) and model.predictive == "linearized"
    g = torch.Generator().manual_seed(0)
    obs, act = torch.randn(200, 3, generator=g), torch.rand(200, 2, generator=g) * 2 - 1
    data = TensorDict({"observation": obs, "action": act, ("next", "observation"): obs + 0.1 * torch.sin(obs)}, [200])
    model.fit(data, epochs=3, batch_size=64, seed=0)
    utility = make_utility_module(cfg.exploration.utility, model)
    assert utility.source == "covariance" and utility.covariance == "full" and utility.squash
    td = utility(model(TensorDict({"observation": obs[:5], "action": act[:5]}, [5])))
    # Closed form: ½ log|2πe (J H⁻¹ Jᵀ + jitter I)| in normalised Δs space, then the squash.
    x = model.normalizer.normalize_input(torch.cat([obs[:5], act[:5]], -1))
    jac = model.subnet_jacobian(x).double()
    cov = jac @ model.posterior_covariance() @ jac.transpose(-1, -2)
    cov = cov + utility.jitter * torch.eye(3, dtype=cov.dtype)
    entropy = 0.5 * torch.logdet(2 * math.pi * math.e * cov)
    expected = UF.squash(entropy, scale=utility.squash_scale, temperature=utility.squash_temperature)
    torch.testing.assert_close(td["utility"].squeeze(-1).double(), expected, rtol=1e-4, atol=1e-6)


@pytest.mark.slow  # two methods explored and scored
def test_quickstart_runs_active_and_random_side_by_side_at_a_tiny_size(tmp_path, capsys):
    from torchrl_bmbrl.cli import main

    model = ["hidden_sizes=[16,16]", "num_samples=4", "epochs=3", "batch_size=64", "subnet_size=20"]
    policy = ["episodes=1", "horizon=4", "num_actors=6", "warmup_episodes=1", "reactive_updates=3",
              "sac.hidden_sizes=[16]", "sac.batch_size=16"]
    overrides = [
        f"run_dir={tmp_path}/LapMCEnt/seed0", "progress=false", "logger=none", "exploration.steps=30",
        "exploration.warmup_steps=20", "exploration.replan_every=10", "exploration.save_every=10",
        "evaluation.steps=[30]", "evaluation.episodes=1", "evaluation.epochs=3", "evaluation.min_updates=null",
        *(f"evaluation.solver.{o}" for o in ("candidates=8", "elites=2", "horizon=3", "iterations=1", "particles=2")),
        *(f"exploration.model.{o}" for o in model), *(f"evaluation.ensemble.{o}" for o in model),
        *(f"exploration.policy.{o}" for o in policy), *(f"evaluation.policy.{o}" for o in policy),
    ]
    assert main(["run", "quickstart", *overrides]) == 0
    out = capsys.readouterr().out
    for method, health in (("LapMCEnt", 1), ("Random", 0)):
        # Coverage, 2 tasks and, for the model-based run, its health figures at the last refit.
        assert sum(line.startswith(method) for line in out.splitlines()) == 1 + 2 + health
        assert (tmp_path / method / "seed0" / "evaluation.csv").exists()
    assert "beyond others" in out and "upside_down_steps" in out and "model health at the last refit" in out
    assert (tmp_path / "LapMCEnt" / "seed0" / "returns.png").read_bytes()[:4] == b"\x89PNG"
    random = transitions_of(tmp_path / "Random" / "seed0")
    assert len(random) == 30 and random["action"].std() > 0.3


def transitions_of(run_dir):
    from torchrl_bmbrl.storage.buffers import load_buffer, transitions

    return transitions(load_buffer(run_dir))


def test_a_bad_comparison_entry_fails_at_start_up_naming_it():
    with pytest.raises(ConfigError, match=r"compare\.Random: exploration\.mode='walk'"):
        load_config("quickstart", ["compare.Random.exploration.mode=walk"])
    # PERX's prediction error needs the true next state: an active PERX is inconsistent.
    with pytest.raises(ConfigError, match=r"compare\.PERX: exploration\.mode='active'"):
        load_config("quickstart", ["compare={PERX: {exploration: {utility: {name: prediction_error}}}}"])
