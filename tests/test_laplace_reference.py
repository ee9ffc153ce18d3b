"""``SubnetLaplace`` against an independent implementation: laplace-torch's subnetwork Laplace.

Both libraries get the same MAP network (the mean path of the model's ``GaussianMLP``, copied
into a plain ``nn.Sequential``), the same normalised data and the same subnet
(``LargestMagnitudeSubnetMask``). Everything deterministic must agree to float64 rounding: the
subnet, the GGN, the evidence, the authors' Adam loop on ``(log λ, log σ)``, the posterior
covariance and the linearised predictive (``pred_type="glm"``). The sampled predictive
(``"nn"``) agrees exactly when both are handed the same posterior draws, and within Monte
Carlo error when each draws its own (the two factor ``H⁻¹`` differently).

laplace-torch is a test-only reference, installed without its torchvision requirement (see
``tests/requirements-laplace-reference.txt`` and the README); the module is skipped without it.
"""

from __future__ import annotations

import math
import warnings

import pytest
import torch
from tensordict import TensorDict
from torch import nn

laplace = pytest.importorskip("laplace")
from laplace.utils import LargestMagnitudeSubnetMask  # noqa: E402
from torch.utils.data import DataLoader, TensorDataset  # noqa: E402

from torchrl_bmbrl.models import SubnetLaplace  # noqa: E402
from torchrl_bmbrl.models.laplace import laplace_log_marginal_likelihood  # noqa: E402
from torchrl_bmbrl.models.laplace.predictive import mc_forward  # noqa: E402

F64 = torch.float64
# Float64 on both sides: what is left is summation order.
EXACT = {"rtol": 1e-9, "atol": 1e-12}

#: (observation dim, action dim, hidden sizes, subnet size): a 1-D regression and a few dims.
CASES = [(1, 1, (16, 16), 40), (3, 2, (16, 16), 80)]


def _data(n: int, obs_dim: int, act_dim: int, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, obs_dim, generator=g, dtype=F64)
    act = torch.randn(n, act_dim, generator=g, dtype=F64)
    delta = 0.5 * torch.sin(obs.sum(-1, keepdim=True) + act.sum(-1, keepdim=True)) + 0.05 * torch.randn(n, obs_dim, generator=g, dtype=F64)
    return TensorDict({"observation": obs, "action": act, ("next", "observation"): obs + delta}, [n])


def _mean_network(model: SubnetLaplace) -> nn.Sequential:
    """The model's mean path as a plain MLP: the hidden layers and the output layer's mean rows,
    in the order of the model's flat subnet vector (weights, then biases, layer by layer)."""
    d = model.observation_dim
    modules = []
    for i, layer in enumerate(model.net.layers):
        last = i == len(model.net.layers) - 1
        copy = nn.Linear(layer.in_features, d if last else layer.out_features, dtype=F64)
        with torch.no_grad():
            copy.weight.copy_(layer.weight[:d] if last else layer.weight)
            copy.bias.copy_(layer.bias[:d] if last else layer.bias)
        modules += [copy] if last else [copy, nn.SiLU()]
    return nn.Sequential(*modules)


def _authors_marglik(la, steps: int = 50, lr: float = 0.1) -> None:
    """The authors' loop on laplace-torch: Adam on ``(log λ, log σ)`` from ``(1, 1)``."""
    log_prior = torch.ones(1, dtype=F64, requires_grad=True)
    log_sigma = torch.ones(1, dtype=F64, requires_grad=True)
    optimizer = torch.optim.Adam([log_prior, log_sigma], lr=lr)
    for _ in range(steps):
        optimizer.zero_grad()
        (-la.log_marginal_likelihood(log_prior.exp(), log_sigma.exp())).backward()
        optimizer.step()


@pytest.fixture(scope="module", params=CASES, ids=lambda c: f"{c[0]}+{c[1]}d")
def pair(request):
    """``(model, la, data, x, t)``: a fitted ``SubnetLaplace`` (evidence-fitted λ and σ, no
    noise multiplier) and laplace-torch fitted on the same MAP network, data and subnet."""
    obs_dim, act_dim, hidden, subnet = request.param
    data = _data(240, obs_dim, act_dim)
    model = SubnetLaplace(obs_dim, act_dim, hidden_sizes=hidden, subnet_size=subnet, num_samples=8,
                          dtype=F64, generator=torch.Generator().manual_seed(0))
    model.fit(data, epochs=40, batch_size=32, lr=3e-3, seed=0)
    x, t = model.normalized_batch(*model.training_tensors(data))
    net = _mean_network(model)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # laplace-torch's own deprecation notices
        indices = LargestMagnitudeSubnetMask(net, n_params_subnet=subnet).select()
        la = laplace.Laplace(net, "regression", subset_of_weights="subnetwork", hessian_structure="full",
                             subnetwork_indices=indices.long())
        la.fit(DataLoader(TensorDataset(x, t), batch_size=64))
    return model, la, data, x, t


def test_the_subnet_is_laplace_torchs_largest_magnitude_mask(pair):
    model, la, *_ = pair
    assert torch.equal(la.backend.subnetwork_indices.sort().values, model.subnet_index)


def test_ggn_and_evidence_match(pair):
    model, la, _, x, t = pair
    curv = model._curvature(x, t)
    torch.testing.assert_close(la.H, curv.ggn, **EXACT)
    # laplace-torch's loss is half the sum of squared residuals.
    assert la.loss.item() == pytest.approx(0.5 * curv.sum_sq_residuals.item(), rel=1e-12)
    theta = model.posterior_mean
    for prior, sigma in ((0.7, 0.3), (20.0, 1.5)):
        ours = laplace_log_marginal_likelihood(
            torch.linalg.eigvalsh(curv.ggn), prior_precision=prior, subnet_sq_norm=theta.pow(2).sum(),
            noise_std=sigma, sum_sq_residuals=curv.sum_sq_residuals, num_observations=curv.num_observations,
        )
        theirs = la.log_marginal_likelihood(torch.tensor(prior, dtype=F64), torch.tensor(sigma, dtype=F64))
        assert ours.item() == pytest.approx(theirs.item(), rel=1e-10)


def test_fitted_hyperparameters_and_posterior_match(pair):
    """The authors' Adam loop on laplace-torch's evidence lands where the model's fit did, and
    both then hold the same posterior covariance."""
    model, la, *_ = pair
    _authors_marglik(la)
    assert la.prior_precision.item() == pytest.approx(model.fitted_prior_precision.item(), rel=1e-8)
    assert la.sigma_noise.item() == pytest.approx(model.fitted_noise_std.item(), rel=1e-8)
    torch.testing.assert_close(la.posterior_covariance, model.posterior_covariance(), **EXACT)


def test_noise_multiplier_is_laplace_torchs_scaled_sigma(pair):
    """The authors' ``noise_multiplier=5``: laplace-torch with ``sigma_noise = 5σ``."""
    model, la, data, x, t = pair
    wide = SubnetLaplace(model.observation_dim, model.action_dim, hidden_sizes=(16, 16), subnet_size=model.subnet_size,
                         dtype=F64, noise_multiplier=5.0)
    wide.load_state_dict(model.state_dict())
    wide.fit_posterior(data)
    la.prior_precision = torch.tensor(wide.fitted_prior_precision.item(), dtype=F64)
    la.sigma_noise = torch.tensor(5.0 * wide.fitted_noise_std.item(), dtype=F64)
    torch.testing.assert_close(la.posterior_covariance, wide.posterior_covariance(), **EXACT)


def test_linearized_predictive_matches_glm(pair):
    model, la, data, x, _ = pair
    la.prior_precision = torch.tensor(model.fitted_prior_precision.item(), dtype=F64)
    la.sigma_noise = torch.tensor(model.fitted_noise_std.item(), dtype=F64)
    model.predictive = "linearized"
    try:
        moments = model.predict_moments(data["observation"][:16], data["action"][:16], normalized=True)
    finally:
        model.predictive = "mc"
    f_mu, f_var = la(x[:16], pred_type="glm")
    torch.testing.assert_close(f_mu, moments.loc, **EXACT)
    torch.testing.assert_close(f_var, moments.epistemic_cov, **EXACT)


def test_mc_predictive_matches_nn_on_shared_draws(pair):
    """laplace-torch's own posterior draws, pushed through the model's vectorised MC pass,
    give laplace-torch's sampled predictions, sample by sample."""
    model, la, _, x, _ = pair
    la.prior_precision = torch.tensor(model.fitted_prior_precision.item(), dtype=F64)
    la.sigma_noise = torch.tensor(model.fitted_noise_std.item(), dtype=F64)
    draws = la.sample(64, generator=torch.Generator().manual_seed(3))
    theirs = la.predictive_samples(x[:16], pred_type="nn", n_samples=64, generator=torch.Generator().manual_seed(3))
    offsets = (draws[:, model.subnet_index] - model.posterior_mean).T  # [S, n]
    offsets = torch.cat([offsets.new_zeros(offsets.shape[0], 1), offsets], 1)  # the MAP column first
    for path in ("dense", "sparse"):
        ours, _ = mc_forward(model.net, model._layout(), x[:16], offsets, path=path)
        torch.testing.assert_close(ours.transpose(0, 1), theirs, **EXACT)


def test_mc_predictive_matches_nn_in_distribution(pair):
    """Each library's own draws: the epistemic variance of the sampled predictive agrees within
    Monte Carlo error (20 000 draws each: a few percent; the bound allows 12 %)."""
    model, la, data, x, _ = pair
    la.prior_precision = torch.tensor(model.fitted_prior_precision.item(), dtype=F64)
    la.sigma_noise = torch.tensor(model.fitted_noise_std.item(), dtype=F64)
    n = 20_000
    model.num_samples, model.sample_generator = n, torch.Generator().manual_seed(1)
    try:
        ours = model.predict(data["observation"][:8], data["action"][:8], normalized=True).loc
    finally:
        model.num_samples, model.sample_generator = 8, None
    mean, var = la(x[:8], pred_type="nn", link_approx="mc", n_samples=n, generator=torch.Generator().manual_seed(2))
    scale = var.mean(0)  # compare on the scale of each output's typical variance
    assert ((ours.var(-2) - var).abs() / (var + 0.05 * scale)).max() < 0.12
    assert ((ours.mean(-2) - mean).abs() / var.sqrt()).max() < 5 * math.sqrt(2 / n)
