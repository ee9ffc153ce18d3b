"""Health figures of a Bayesian model (posterior shrinkage, epistemic share, the utility's spread
against SAC's entropy bonus): hand computations on tiny models, and the exploration's CSV."""

from __future__ import annotations

import logging
import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded
from torchrl.envs.utils import ExplorationType, set_exploration_type

from tests.tiny import EXPLORATION
from torchrl_bmbrl.agents.sac import SACConfig, make_sac
from torchrl_bmbrl.configs.recipes import load_config
from torchrl_bmbrl.experiments.figures import format_health
from torchrl_bmbrl.metrics.health import HEALTH_FIELDS, epistemic_share, model_health, utility_health
from torchrl_bmbrl.models import DeepEnsemble, SubnetLaplace
from torchrl_bmbrl.storage.results import read_rows

F64 = torch.float64


def _data(n: int, obs_dim: int = 2, act_dim: int = 1, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, obs_dim, generator=g, dtype=F64)
    act = torch.randn(n, act_dim, generator=g, dtype=F64)
    delta = torch.tanh(obs + act) + 0.1 * torch.randn(n, obs_dim, generator=g, dtype=F64)
    return TensorDict({"observation": obs, "action": act, ("next", "observation"): obs + delta}, [n])


@pytest.mark.parametrize("prior, noise_multiplier", [(0.5, 1.0), (50.0, 5.0)])
def test_posterior_shrinkage_is_the_hand_computed_variance_ratio(prior, noise_multiplier):
    """``mean_k λ (H⁻¹)_kk`` with ``H = Σ JᵀJ / (mσ)² + λ I`` built from the public Jacobian."""
    data = _data(80)
    model = SubnetLaplace(2, 1, hidden_sizes=(8,), subnet_size=20, prior_precision=prior, dtype=F64,
                          noise_multiplier=noise_multiplier, generator=torch.Generator().manual_seed(0))
    model.fit(data, epochs=5, batch_size=16, seed=0)
    x, _ = model.normalized_batch(*model.training_tensors(data))
    jac = model.subnet_jacobian(x)  # [B, D, S]
    ggn = torch.einsum("bds,bdt->st", jac, jac)
    scale = model.fitted_noise_std.item() * noise_multiplier
    precision = ggn / scale**2 + prior * torch.eye(20, dtype=F64)
    expected = (prior * torch.linalg.inv(precision).diagonal()).mean().item()
    assert model.posterior_shrinkage() == pytest.approx(expected, rel=1e-6)
    assert 0 < expected < 1


def test_posterior_shrinkage_is_one_when_the_prior_dominates_and_nan_without_a_prior():
    data = _data(40)
    strong = SubnetLaplace(2, 1, hidden_sizes=(8,), subnet_size=20, prior_precision=1e9, dtype=F64)
    strong.fit(data, epochs=1, seed=0)
    assert strong.posterior_shrinkage() == pytest.approx(1.0, abs=1e-6)
    improper = SubnetLaplace(2, 1, hidden_sizes=(8,), subnet_size=5, prior_precision=0.0, dtype=F64)
    improper.fit(data, epochs=1, seed=0)
    assert math.isnan(improper.posterior_shrinkage())
    assert DeepEnsemble(2, 1, num_members=2, hidden_sizes=(4,)).posterior_shrinkage() is None


def test_epistemic_share_is_the_members_spread_over_the_whole_predictive():
    data = _data(60)
    model = DeepEnsemble(2, 1, num_members=4, hidden_sizes=(8,), dtype=F64)
    model.fit(data, epochs=3, batch_size=16, seed=0)
    pred = model.predict(data["observation"], data["action"], normalized=True)  # [B, 4, D]
    epistemic = pred.loc.var(-2).sum()  # unbiased over the members, summed over inputs and dims
    aleatoric = pred.var.mean(-2).sum()
    expected = (epistemic / (epistemic + aleatoric)).item()
    assert epistemic_share(model, data["observation"], data["action"]) == pytest.approx(expected, rel=1e-9)
    figures = model_health(model, data)
    assert figures["epistemic_share"] == pytest.approx(expected, rel=1e-9) and math.isnan(figures["posterior_shrinkage"])


def test_model_health_draws_its_subset_from_the_generator():
    data = _data(700)
    model = DeepEnsemble(2, 1, num_members=3, hidden_sizes=(8,), dtype=F64)
    model.fit(data, epochs=1, seed=0)
    index = torch.randperm(700, generator=torch.Generator().manual_seed(5))[:512]
    expected = epistemic_share(model, data["observation"][index], data["action"][index])
    got = model_health(model, data, generator=torch.Generator().manual_seed(5))["epistemic_share"]
    assert got == pytest.approx(expected, rel=1e-12)


def test_entropy_bonus_is_alpha_times_the_tanh_gaussians_entropy():
    """A policy with a state-dependent mean and one std for every state (≈ 1.2e-4, the middle of
    the authors' log-std range): its entropy is, to ~1e-8, the Gaussian's plus the log-Jacobian
    of the tanh at the mean (bounds ±1)."""
    agent = make_sac(3, Bounded(-1.0, 1.0, shape=(2,)), config=SACConfig(hidden_sizes=(8,), alpha=0.05))
    last = [m for m in agent.actor.modules() if isinstance(m, torch.nn.Linear)][-1]
    with torch.no_grad():
        # The log-std rows (the second half) constant; tinier stds than this are below what a
        # float32 atanh of the action resolves, and their log-density reads too low.
        last.weight[2:] = 0.0
        last.bias[2:] = 0.0
    obs = torch.randn(4000, 3, generator=torch.Generator().manual_seed(0))
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        td = agent.actor(TensorDict({"observation": obs}, [4000]))
    loc, scale = td["loc"].double(), td["scale"].double()
    assert torch.allclose(scale, scale[0, 0]) and loc.std(0).min() > 0.01
    entropy = (0.5 * math.log(2 * math.pi * math.e) + scale.log() + torch.log1p(-torch.tanh(loc).pow(2))).sum(-1)
    torch.manual_seed(1)
    bonus = agent.entropy_bonus(obs)
    # One action per state: the Monte Carlo error of the mean of −log π is ~0.016 nats here.
    assert bonus == pytest.approx(0.05 * entropy.mean().item(), abs=0.05 * 0.08)


def test_utility_health_by_hand():
    relabelled = TensorDict({("next", "reward"): torch.tensor([[0.0], [1.0], [2.0], [5.0]])}, [4])
    std = torch.tensor([0.0, 1.0, 2.0, 5.0], dtype=F64).std().item()
    figures = utility_health(relabelled, -0.25)
    assert figures == pytest.approx({"utility_std": std, "entropy_bonus": -0.25, "utility_to_entropy": std / 0.25})
    assert math.isnan(utility_health(relabelled, None)["utility_to_entropy"])


LAPLACE = ["exploration.model.kind=laplace", "exploration.model.subnet_size=30", "exploration.model.num_samples=4"]


def test_every_refit_writes_health_figures_and_a_prior_like_posterior_warns_once(tmp_path, caplog):
    from torchrl_bmbrl.pipelines.exploration import ExplorationRun

    cfg = load_config("LapMCEnt", [f"run_dir={tmp_path}", "progress=false", *EXPLORATION, *LAPLACE,
                                   "exploration.steps=40", "exploration.model.prior_precision=1e8"])
    with caplog.at_level(logging.WARNING, logger="torchrl_bmbrl.pipelines.exploration"):
        ExplorationRun(cfg).run()
    header = (tmp_path / "exploration_metrics.csv").read_text().splitlines()[0].split(",")
    assert header[:3] == ["step", "transitions", "cells"] and header[-5:] == list(HEALTH_FIELDS)
    rows = {int(r["step"]): r for r in read_rows(tmp_path / "exploration_metrics.csv")}
    assert sorted(rows) == [10, 20, 30, 40]  # snapshots every 10; refits at 20 and 30
    for step in (20, 30):
        row = rows[step]
        assert float(row["posterior_shrinkage"]) == pytest.approx(1.0, abs=1e-4)  # λ = 1e8: the prior
        assert 0 < float(row["epistemic_share"]) < 1
        assert float(row["utility_std"]) >= 0 and math.isfinite(float(row["entropy_bonus"]))
        assert float(row["utility_to_entropy"]) == pytest.approx(float(row["utility_std"]) / abs(float(row["entropy_bonus"])))
        assert row["cells"]  # the snapshot's coverage shares the row
    assert rows[10]["posterior_shrinkage"] == ""  # the warm-up: no model yet
    warnings = [r for r in caplog.records if "barely constrain" in r.getMessage()]
    assert len(warnings) == 1 and "exploration.model.prior_precision" in warnings[0].getMessage()
    table = format_health([cfg]).splitlines()
    assert table[0].startswith("model health at the last refit") and "posterior/prior var" in table[1]
    assert table[2].split()[:3] == ["LapMCEnt", "30", "1"]  # method, the last refit, the shrinkage
