"""Tests of the subnetwork Laplace world model against brute-force references."""

import io
import logging
import math
import re

import pytest
import torch
from tensordict import TensorDict
from torch.func import functional_call

from torchrl_bmbrl.models.laplace import SubnetLaplace, laplace_log_marginal_likelihood

F64 = torch.float64


def _data(n, obs_dim=2, act_dim=1, *, seed=0, dtype=torch.float32):
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, obs_dim, generator=g, dtype=dtype)
    act = torch.randn(n, act_dim, generator=g, dtype=dtype)
    delta = torch.sin(obs.sum(-1, keepdim=True) + act) + 0.1 * torch.randn(n, obs_dim, generator=g, dtype=dtype)
    return TensorDict({"observation": obs, "action": act, ("next", "observation"): obs + delta}, [n])


def _model(**kwargs):
    torch.manual_seed(kwargs.pop("seed", 0))
    options = dict(num_samples=4, hidden_sizes=(6, 5), subnet_size=30, dtype=F64)
    options.update(kwargs)
    return SubnetLaplace(options.pop("obs_dim", 2), options.pop("act_dim", 1), **options)


def _brute_force_jacobian(model, x):
    """∂μ/∂θ over all parameters by autograd, sliced to the model's subnet: ``[B, D, S]``."""
    params = dict(model.net.named_parameters())
    names = list(params)

    def mean(*values):
        return functional_call(model.net, dict(zip(names, values)), (x,))[0]

    full = torch.autograd.functional.jacobian(mean, tuple(p.detach() for p in params.values()))
    by_name = {f"net.{n}": j.reshape(*j.shape[:2], -1) for n, j in zip(names, full)}
    return torch.cat([by_name[name][..., idx] for name, idx in model.subnet_coordinates()], -1)


def _normal_log_prob(value, loc, scale):
    scale = torch.as_tensor(scale, dtype=F64)
    return -0.5 * ((value - loc) / scale) ** 2 - 0.5 * math.log(2 * math.pi) - torch.log(scale)


def _normalized_inputs(model, data):
    return model.normalizer.normalize_input(torch.cat([data["observation"], data["action"]], -1).to(F64))


def _normalized_targets(model, data):
    return model.normalize_delta(data["observation"], data["next", "observation"])


# --- Jacobian and curvature ------------------------------------------------------------------
@pytest.mark.parametrize("activation", ["silu", "tanh", "relu", "elu", "gelu"])
@pytest.mark.parametrize("selection", ["magnitude", "layer_normalized_magnitude"])
def test_subnet_jacobian_matches_autograd(activation, selection):
    model = _model(activation=activation, subnet_selection=selection, prior_precision=1.0)
    data = _data(40, dtype=F64)
    model.fit(data, epochs=3, batch_size=16, seed=0)
    x = _normalized_inputs(model, data)[:9]
    jac = model.subnet_jacobian(x)
    assert jac.shape == (9, 2, 30)
    torch.testing.assert_close(jac, _brute_force_jacobian(model, x), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("include_biases", [True, False])
def test_jacobian_of_the_whole_mean_network(include_biases):
    # Every mean-path parameter in the subnet: weights and biases of every layer, the output
    # layer's mean rows only.
    model = _model(subnet_size=1, include_biases=include_biases)
    size = model.num_mean_path_parameters
    assert size == (3 + include_biases) * 6 + (6 + include_biases) * 5 + (5 + include_biases) * 2
    model = _model(subnet_size=size, include_biases=include_biases, prior_precision=1.0)
    data = _data(30, dtype=F64)
    model.fit(data, epochs=2, batch_size=16, seed=0)
    names = [name for name, _ in model.subnet_coordinates()]
    kinds = ("weight", "bias") if include_biases else ("weight",)
    expected = [f"net.layers.{l}.{k}" for l in range(3) for k in kinds]
    assert names == expected
    x = _normalized_inputs(model, data)[:5]
    torch.testing.assert_close(model.subnet_jacobian(x), _brute_force_jacobian(model, x), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("noise", ["fitted", "predicted"])
def test_ggn_equals_dense_reference(noise):
    model = _model(noise=noise, prior_precision=2.5, noise_multiplier=1.7, chunk_size=7, subnet_size=40)
    data = _data(40, dtype=F64)
    model.fit(data, epochs=3, batch_size=16, seed=0)
    x, t = _normalized_inputs(model, data), _normalized_targets(model, data)
    jac = _brute_force_jacobian(model, x)  # [n, D, S]
    if noise == "fitted":
        sigma = model.fitted_noise_std.item()
        assert math.isfinite(sigma) and sigma > 0
        precision = torch.full(t.shape, 1.0 / sigma**2, dtype=F64)
    else:
        assert math.isnan(model.fitted_noise_std.item())
        precision = torch.exp(-model.net(x)[1]).detach()
    precision = precision / 1.7**2
    dense = torch.einsum("nds,nd,ndr->sr", jac, precision, jac) + 2.5 * torch.eye(40, dtype=F64)
    torch.testing.assert_close(model.posterior_precision(), dense, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(model.posterior_covariance(), torch.linalg.inv(dense), rtol=1e-7, atol=1e-9)
    assert model.fitted_prior_precision.item() == 2.5


# --- marginal likelihood -----------------------------------------------------------------------
def test_log_marginal_likelihood_matches_dense_formula():
    g = torch.Generator().manual_seed(1)
    jac = torch.randn(30, 6, generator=g, dtype=F64)
    residual = torch.randn(30, generator=g, dtype=F64)
    theta = torch.randn(6, generator=g, dtype=F64)
    prior, sigma = 0.7, 1.3
    ggn = jac.T @ jac
    got = laplace_log_marginal_likelihood(
        torch.linalg.eigvalsh(ggn), prior_precision=prior, subnet_sq_norm=theta.pow(2).sum(), noise_std=sigma,
        sum_sq_residuals=residual.pow(2).sum(), num_observations=30,
    )
    log_lik = _normal_log_prob(residual, 0.0, sigma).sum()
    log_prior = _normal_log_prob(theta, 0.0, prior**-0.5).sum()
    hessian = ggn / sigma**2 + prior * torch.eye(6, dtype=F64)
    expected = log_lik + log_prior + 3 * math.log(2 * math.pi) - 0.5 * torch.logdet(hessian)
    torch.testing.assert_close(got, expected, rtol=1e-12, atol=1e-10)
    got = laplace_log_marginal_likelihood(
        torch.linalg.eigvalsh(ggn / sigma**2),
        prior_precision=prior,
        subnet_sq_norm=theta.pow(2).sum(),
        log_likelihood=log_lik,
    )
    torch.testing.assert_close(got, expected, rtol=1e-12, atol=1e-10)


@pytest.mark.parametrize("noise", ["fitted", "predicted"])
def test_marglik_fit_increases_the_evidence(noise):
    model = _model(noise=noise, prior_precision="marglik")
    data = _data(60, dtype=F64)
    model.fit(data, epochs=5, batch_size=16, seed=0)
    history = model.fit_diagnostics["log_marginal_likelihood"]
    assert len(history) == model.marglik_steps  # log Z at each evaluated point
    assert history[-1] > history[0]
    # The reported final value is the evidence at the stored (λ, σ), recomputed densely.
    x, t = _normalized_inputs(model, data), _normalized_targets(model, data)
    jac = _brute_force_jacobian(model, x).reshape(-1, 30)
    mean, logvar = (v.detach().reshape(-1) for v in model.net(x))
    prior = model.fitted_prior_precision.item()
    theta = model.posterior_mean
    if noise == "fitted":
        sigma = model.fitted_noise_std.item()
        log_lik = _normal_log_prob(t.reshape(-1), mean, sigma).sum()
        ggn = jac.T @ jac / sigma**2
    else:
        log_lik = _normal_log_prob(t.reshape(-1), mean, (0.5 * logvar).exp()).sum()
        ggn = jac.T @ (jac * torch.exp(-logvar).unsqueeze(-1))
    hessian = ggn + prior * torch.eye(30, dtype=F64)
    log_prior = _normal_log_prob(theta, 0.0, prior**-0.5).sum()
    expected = log_lik + log_prior + 15 * math.log(2 * math.pi) - 0.5 * torch.logdet(hessian)
    assert history[-1] == pytest.approx(expected.item(), rel=1e-9)


def test_validation_holds_its_share_out_of_the_map_training():
    seen = []

    class Recording(SubnetLaplace):
        def training_output(self, x):
            seen.append(x.detach())
            return super().training_output(x)

    torch.manual_seed(0)
    model = Recording(2, 1, hidden_sizes=(6, 5), subnet_size=30, prior_precision="validation", dtype=F64)
    data = _data(50, dtype=F64)
    model.fit(data, epochs=2, batch_size=9, seed=0)  # 45 training rows: 5 full minibatches
    x = _normalized_inputs(model, data)
    held_out = model.fit_diagnostics["held_out"]
    assert held_out.numel() == 5
    rows = torch.cat(seen)
    matches = (rows.unsqueeze(1) == x.unsqueeze(0)).all(-1)  # [seen, n]
    assert matches.any(1).all()
    assert not matches[:, held_out].any()
    assert matches.any(0).sum() == 45


def test_validation_prior_is_the_argmin_of_the_held_out_nll():
    grid = (0.01, 1.0, 100.0)
    model = _model(noise="predicted", prior_precision="validation", prior_precision_grid=grid, chunk_size=16)
    data = _data(50, dtype=F64)
    model.fit(data, epochs=5, batch_size=16, seed=0)
    model.fit_posterior(data, seed=3)
    nll = model.fit_diagnostics["validation_nll"]
    assert set(nll) == set(grid)
    assert model.fitted_prior_precision.item() == min(nll, key=nll.get)
    # Dense reference for every grid value, with the same split.
    order = torch.randperm(50, generator=torch.Generator().manual_seed(3))
    val, train = order[:5], order[5:]
    x, t = _normalized_inputs(model, data), _normalized_targets(model, data)
    jac = _brute_force_jacobian(model, x)
    mean, logvar = (v.detach() for v in model.net(x))
    ggn = torch.einsum("nds,nd,ndr->sr", jac[train], torch.exp(-logvar[train]), jac[train])
    for prior in grid:
        cov = jac[val] @ torch.linalg.inv(ggn + prior * torch.eye(30, dtype=F64)) @ jac[val].mT
        dist = torch.distributions.MultivariateNormal(mean[val], cov + torch.diag_embed(logvar[val].exp()))
        assert nll[prior] == pytest.approx(-dist.log_prob(t[val]).mean().item(), rel=1e-9)


# --- predictive ----------------------------------------------------------------------------------
def _relative_cov_error(model, obs, act, num_samples, seed):
    model.predictive = "linearized"
    linear = model.predict_moments(obs, act, normalized=True)
    model.predictive = "mc"
    model.num_samples = num_samples
    torch.manual_seed(seed)
    mc = model.predict_moments(obs, act, normalized=True)
    err = torch.linalg.matrix_norm(mc.epistemic_cov - linear.epistemic_cov)
    return (err / torch.linalg.matrix_norm(linear.epistemic_cov)).mean().item(), mc, linear


def test_mc_covariance_converges_to_linearized():
    # A strong prior keeps the posterior tight, where the network is close to its linearisation.
    model = _model(subnet_size=12, prior_precision=1e5, hidden_sizes=(8, 8))
    data = _data(60, dtype=F64)
    model.fit(data, epochs=5, batch_size=16, seed=0)
    obs, act = data["observation"][:6], data["action"][:6]
    coarse = [_relative_cov_error(model, obs, act, 50, seed)[0] for seed in range(3)]
    fine, mc, linear = _relative_cov_error(model, obs, act, 20000, 0)
    assert fine < 0.05
    assert fine < min(coarse)
    # The MC mean stays at the MAP mean, well within the predictive spread.
    spread = linear.epistemic_cov.diagonal(dim1=-2, dim2=-1).sqrt().max().item()
    torch.testing.assert_close(mc.loc, linear.loc, atol=0.05 * spread, rtol=0)
    torch.testing.assert_close(mc.aleatoric_var, linear.aleatoric_var, rtol=1e-12, atol=0)


def test_linearized_samples_have_the_linearized_covariance():
    model = _model(prior_precision=1.0, predictive="linearized", num_samples=20000)
    data = _data(40, dtype=F64)
    model.fit(data, epochs=3, batch_size=16, seed=0)
    obs, act = data["observation"][:4], data["action"][:4]
    moments = model.predict_moments(obs, act, normalized=True)
    torch.manual_seed(0)
    samples = model.predict(obs, act, normalized=True)
    dev = samples.loc - samples.loc.mean(-2, keepdim=True)
    cov = dev.mT @ dev / dev.shape[-2]
    err = torch.linalg.matrix_norm(cov - moments.epistemic_cov) / torch.linalg.matrix_norm(moments.epistemic_cov)
    assert err.max() < 0.05
    torch.testing.assert_close(samples.var[:, 0], moments.aleatoric_var)
    assert torch.equal(samples.var[:, 0], samples.var[:, -1])


def test_mc_samples_carry_the_map_variance_and_differ():
    model = _model(prior_precision=1.0, num_samples=5)
    data = _data(40, dtype=F64)
    model.fit(data, epochs=3, batch_size=16, seed=0)
    x = _normalized_inputs(model, data)[:3]
    pred = model.predict(data["observation"][:3], data["action"][:3], normalized=True)
    mean, logvar = model.net(x)
    torch.testing.assert_close(pred.var, logvar.exp().unsqueeze(1).expand(3, 5, 2).detach())
    assert (pred.loc[:, 0] != pred.loc[:, 1]).all()
    again = model.predict(data["observation"][:3], data["action"][:3], normalized=True)
    assert not torch.equal(pred.loc, again.loc)


@pytest.mark.parametrize("path", ["sparse", "dense"])
def test_mc_forward_equals_setting_the_sampled_weights(monkeypatch, path):
    """Each MC sample equals a plain forward pass with the sampled subnet written into the
    weights, on either path of ``mc_forward`` (per-sample weights, or sparse corrections)."""
    from torchrl_bmbrl.models.laplace import predictive

    monkeypatch.setattr(predictive, "DENSE_MC_LIMIT", 1 << 30 if path == "dense" else 0)
    model = _model(prior_precision=1.0, num_samples=3, subnet_selection="layer_normalized_magnitude")
    data = _data(40, dtype=F64)
    model.fit(data, epochs=3, batch_size=16, seed=0)
    x = _normalized_inputs(model, data)[:4]
    torch.manual_seed(5)
    offsets = model._posterior_offsets(3)
    torch.manual_seed(5)
    mean, var = model._sample_normalized(x)
    again = model._posterior_offsets(3)  # the cached θ_MAP − θ: the same centre, fresh draws
    assert not torch.equal(again, offsets)
    for n in range(3):
        params = {name: p.detach().clone() for name, p in model.named_parameters()}
        start = 0
        for name, idx in model.subnet_coordinates():
            flat = params[name].view(-1)
            flat[idx] += offsets[start : start + idx.numel(), n]
            start += idx.numel()
        net_params = {k[len("net.") :]: v for k, v in params.items()}
        sample_mean, _ = functional_call(model.net, net_params, (x,))
        torch.testing.assert_close(mean[:, n], sample_mean, rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(var[:, 0], model.net(x)[1].exp().detach())


def test_cached_mean_offset_follows_the_network_and_the_posterior():
    model = _model(prior_precision=1.0, num_samples=3)
    data = _data(40, dtype=F64)
    model.fit(data, epochs=2, batch_size=16, seed=0)
    first = model._mean_offset()
    assert model._mean_offset() is first  # cached between imagined steps
    torch.testing.assert_close(first, model.posterior_mean.double() - model._current_subnet())
    with torch.no_grad():  # an in-place change of the weights, as an optimiser step makes
        for p in model.net.parameters():
            p.add_(0.25)
    moved = model._mean_offset()
    torch.testing.assert_close(moved, model.posterior_mean.double() - model._current_subnet())
    assert not torch.allclose(moved, first)
    model.fit(data, epochs=1, batch_size=16, seed=1)  # a refit: a new posterior
    torch.testing.assert_close(model._mean_offset(), model.posterior_mean.double() - model._current_subnet())


def test_forward_writes_the_linearized_covariance():
    model = _model(prior_precision=1.0)
    data = _data(40, dtype=F64)
    model.fit(data, epochs=2, batch_size=16, seed=0)
    key = ("prediction", "delta_epistemic_cov")
    assert key not in model.out_keys
    model.predictive = "linearized"
    assert key in model.out_keys
    obs, act = data["observation"][:6].reshape(2, 3, 2), data["action"][:6].reshape(2, 3, 1)
    td = TensorDict({"observation": obs, "action": act}, [2, 3])
    model(td)
    assert td["prediction", "delta_loc"].shape == (2, 3, 4, 2)
    expected = model.predict_moments(td["observation"], td["action"], normalized=True).epistemic_cov
    torch.testing.assert_close(td[key], expected)
    model.predictive = "mc"
    assert key not in model.out_keys


def test_predictions_under_inference_mode():
    model = _model(prior_precision=1.0, predictive="linearized", dtype=torch.float32)
    data = _data(40)
    model.fit(data, epochs=2, batch_size=16, seed=0)
    with torch.inference_mode():
        moments = model.predict_moments(data["observation"][:3], data["action"][:3])
    assert torch.isfinite(moments.epistemic_cov).all()


# --- state ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("prior", ["marglik", "validation"])
def test_state_dict_round_trip_reproduces_predictions(prior):
    model = _model(prior_precision=prior, num_samples=6)
    data = _data(50, dtype=F64)
    model.fit(data, epochs=3, batch_size=16, seed=0)
    buffer = io.BytesIO()
    torch.save(model.state_dict(), buffer)
    buffer.seek(0)
    fresh = _model(prior_precision=prior, num_samples=6, seed=123)
    assert not fresh.posterior_fitted
    fresh.load_state_dict(torch.load(buffer))
    assert fresh.posterior_fitted
    obs, act = data["observation"][:5], data["action"][:5]
    mc = {}
    for name, m in (("saved", model), ("loaded", fresh)):
        torch.manual_seed(7)
        mc[name] = m.predict(obs, act)
    assert torch.equal(mc["saved"].loc, mc["loaded"].loc) and torch.equal(mc["saved"].var, mc["loaded"].var)
    model.predictive = fresh.predictive = "linearized"
    a, b = model.predict_moments(obs, act), fresh.predict_moments(obs, act)
    assert torch.equal(a.loc, b.loc) and torch.equal(a.epistemic_cov, b.epistemic_cov)
    assert fresh.fitted_prior_precision.item() == model.fitted_prior_precision.item()
    s = 30
    assert fresh.num_stored_parameters() == sum(p.numel() for p in fresh.parameters()) + s + s * (s + 1) // 2
    # Loading an unfitted state forgets the posterior.
    fresh.load_state_dict(_model().state_dict())
    assert not fresh.posterior_fitted


def test_reinitialize_forgets_and_refits_the_posterior():
    model = _model(prior_precision=1.0)
    data = _data(40, dtype=F64)
    model.fit(data, epochs=2, batch_size=16, seed=0)
    model.reset_parameters()
    assert not model.posterior_fitted
    with pytest.raises(RuntimeError, match="no posterior"):
        model.predict(data["observation"][:2], data["action"][:2])
    model.fit(data, epochs=1, batch_size=16, reinitialize=True, seed=1)
    assert model.posterior_fitted


# --- subnet choice and errors ----------------------------------------------------------------------
def test_subnet_larger_than_the_mean_network_is_rejected():
    with pytest.raises(ValueError, match=r"subnet_size=1000 exceeds the 58 parameters"):
        SubnetLaplace(2, 1, hidden_sizes=(6, 5), subnet_size=1000, include_biases=False)


@pytest.mark.parametrize(
    "option, message",
    [
        ({"predictive": "exact"}, "predictive='exact'"),
        ({"subnet_selection": "random"}, "subnet_selection='random'"),
        ({"noise": "learned"}, "noise='learned'"),
        ({"prior_precision": -1.0}, "prior_precision=-1.0"),
        ({"prior_precision": "cv"}, "prior_precision='cv'"),
        ({"subnet_size": 0}, "subnet_size=0"),
        ({"num_samples": 1}, "N=1"),
        ({"noise_multiplier": 0.0}, "noise_multiplier=0.0"),
        ({"prior_precision_grid": ()}, "prior_precision_grid=()"),
    ],
)
def test_bad_options_raise(option, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        _model(**option)


def test_predicting_before_the_posterior_raises():
    model = _model()
    with pytest.raises(RuntimeError, match="fit"):
        model.predict(torch.randn(2, 2), torch.randn(2, 1))


def _layers_used(model):
    counts = {}
    for name, idx in model.subnet_coordinates():
        layer = name.split(".")[2]
        counts[layer] = counts.get(layer, 0) + idx.numel()
    return counts


def test_layer_normalized_selection_spreads_over_layers():
    # Fan-in 2 makes the first layer's initial weights ~4x larger than the others' under
    # nn.Linear's init (the authors' Xavier init already spreads them: 22 / 10 / 8 of 40).
    data = _data(20, obs_dim=1, act_dim=1)
    counts = {}
    for selection in ("magnitude", "layer_normalized_magnitude"):
        model = _model(
            obs_dim=1, act_dim=1, hidden_sizes=(32, 32), subnet_size=40, subnet_selection=selection, prior_precision=1.0,
            init="torch",
        )
        model.fit(data, epochs=0)
        counts[selection] = _layers_used(model)
    assert counts["magnitude"] == {"0": 40}
    assert len(counts["layer_normalized_magnitude"]) >= 2
    assert max(counts["layer_normalized_magnitude"].values()) < 40


def _kill_unit(model):
    """Unit 0 of the first hidden layer: large incoming weights (so they are selected), no outgoing."""
    with torch.no_grad():
        model.net.layers[0].weight[0] = 10.0
        model.net.layers[1].weight[:, 0] = 0.0


def test_singular_precision_gets_jitter(caplog):
    model = _model(prior_precision=0.0, subnet_size=10, include_biases=False)
    data = _data(30, dtype=F64)
    _kill_unit(model)
    with caplog.at_level(logging.WARNING, logger="torchrl_bmbrl.models.laplace"):
        model.fit(data, epochs=0)
    assert model.fit_diagnostics["jitter"] > 0
    assert "not positive definite" in caplog.text
    assert torch.isfinite(model.posterior_scale_tril).all()
    assert torch.isfinite(model.predict(data["observation"][:3], data["action"][:3]).loc).all()


def test_singular_precision_without_jitter_raises():
    model = _model(prior_precision=0.0, subnet_size=10, include_biases=False, jitter=0.0)
    _kill_unit(model)
    with pytest.raises(RuntimeError, match="positive prior_precision"):
        model.fit(_data(30, dtype=F64), epochs=0)
    assert not model.posterior_fitted  # no half-written posterior left behind


# --- the toy regression with a gap ---------------------------------------------------------------
# The linearised predictive with the marginal-likelihood prior; the MC one with a fixed,
# stronger prior: on 160 points the evidence picks λ ≈ 0.2, which leaves weakly identified
# weights at a prior std ≈ 2, far outside the linear regime, and their samples then swamp the
# variance on the data too (the MC/linearised gap of the small-data regime, see docs/laplace.md).
@pytest.mark.parametrize("predictive, prior", [("linearized", "marglik"), ("mc", 300.0)])
def test_epistemic_variance_grows_off_the_data(predictive, prior):
    g = torch.Generator().manual_seed(0)
    x = torch.cat([torch.rand(80, 1, generator=g) * 1.3 - 2.0, torch.rand(80, 1, generator=g) * 1.3 + 0.7])
    y = torch.sin(2 * x) + 0.05 * torch.randn(x.shape, generator=g)
    data = TensorDict({"observation": x, "action": torch.zeros_like(x), ("next", "observation"): x + y}, [160])
    # The init is seed-sensitive. Since the networks draw their initial weights once (no
    # nn.Linear draw before the authors' init), init seeds 0-5 all fit the curve (final loss
    # -2.5 to -3.1); the MC gap / on-data ratio is 2.2-5.9 across them (seed 1: 3.8), the
    # linearised one 36-123.
    torch.manual_seed(1)
    model = SubnetLaplace(
        1, 1, hidden_sizes=(32, 32), subnet_size=200, num_samples=256, predictive=predictive, prior_precision=prior
    )
    losses = model.fit(data, epochs=150, batch_size=32, lr=1e-2, seed=0)
    assert losses[-1] < -2.0  # the MAP fits the curve

    def epistemic(points):
        points = points.reshape(-1, 1)
        torch.manual_seed(1)
        return model.predict_moments(points, torch.zeros_like(points)).epistemic_cov[:, 0, 0].mean()

    on_data = epistemic(x)
    gap = epistemic(torch.linspace(-0.3, 0.3, 20))
    outside = epistemic(torch.cat([torch.linspace(-3.5, -2.7, 10), torch.linspace(2.7, 3.5, 10)]))
    # Measured at seed 1: gap / on-data 123 (linearised), 3.8 (MC); outside / on-data 6046 and 46.
    assert gap > 2.5 * on_data, (gap, on_data)
    assert outside > 3 * on_data, (outside, on_data)


@pytest.mark.parametrize("path", ["sparse", "dense"])
def test_a_draw_pool_gives_each_forward_fresh_posterior_samples(monkeypatch, path):
    """Forwards inside ``drawing_from(pool)``: each takes its own draw; a draw is the network
    with a posterior sample written into the subnet (brute force); the pool's draws have the
    posterior's covariance ``H⁻¹``; a refill after the pool ran out rewrites only the subnet;
    a change of the network is followed at the next forward."""
    from torchrl_bmbrl.models.laplace import predictive

    monkeypatch.setattr(predictive, "DENSE_MC_LIMIT", 1 << 30 if path == "dense" else 0)
    model = _model(prior_precision=1.0, num_samples=3, subnet_size=8)
    data = _data(40, dtype=F64)
    model.fit(data, epochs=3, batch_size=16, seed=0)
    x = _normalized_inputs(model, data)[:4]
    pool = model.draw_pool(5, generator=torch.Generator().manual_seed(0))
    layout = model._layout()

    def offsets_of(draw):
        """The draw's subnet offsets ``[S, N + 1]`` (read back from its weights on the dense path)."""
        if not isinstance(draw, list):
            return draw
        rows = []
        for layer, ls, sample in zip(model.net.layers, layout.layers, draw):
            if sample is None:
                continue
            weight, bias = sample
            flat = ls.weight_rows * weight.shape[-1] + ls.weight_cols
            # Every entry off the subnet is the network's own.
            off = torch.ones_like(weight[0], dtype=torch.bool).view(-1)
            off[flat] = False
            assert torch.equal(weight.reshape(weight.shape[0], -1)[:, off], layer.weight.detach().reshape(1, -1)[:, off].expand(weight.shape[0], -1))
            rows.append((ls.weight_slice, (weight.reshape(weight.shape[0], -1)[:, flat] - layer.weight.detach().reshape(-1)[flat]).T))
            rows.append((ls.bias_slice, (bias[:, ls.bias_rows] - layer.bias.detach()[ls.bias_rows]).T))
        out = torch.zeros(model.subnet_index.numel(), rows[0][1].shape[1], dtype=F64)
        for where, value in rows:
            out[where] = value
        return out

    seen = []
    for _ in range(12):  # more than two refills
        pool_before = pool._next
        with model.drawing_from(pool):
            mean, var = model._sample_normalized(x)
        draw = pool._draws[pool_before if pool._next > pool_before else 0]
        offsets = offsets_of(draw).clone()
        assert torch.equal(offsets[:, 0], torch.zeros_like(offsets[:, 0]))  # the MAP column
        reference, _ = predictive.mc_forward(model.net, layout, x, offsets, path="sparse")
        torch.testing.assert_close(mean, reference, rtol=1e-10, atol=1e-12)
        torch.testing.assert_close(var[:, 0], model.net(x)[1].exp().detach())
        seen.append(offsets[:, 1:])
    assert len({tuple(s[:, 0].tolist()) for s in seen}) == 12  # fresh samples at every forward

    # The pool's draws have covariance H⁻¹ (8 subnet weights, 6000 draws).
    big = model.draw_pool(500, generator=torch.Generator().manual_seed(1))
    samples = torch.cat([offsets_of(big.take())[:, 1:] for _ in range(2000)], 1)
    empirical = torch.cov(samples)
    expected = model.posterior_covariance()
    scale = expected.diagonal().sqrt()
    torch.testing.assert_close(empirical / scale / scale.unsqueeze(-1), expected / scale / scale.unsqueeze(-1), atol=0.06, rtol=0)

    # A changed network: the next forward samples around the new weights.
    with torch.no_grad():
        model.net.layers[0].weight.add_(0.5)
    with model.drawing_from(pool):
        mean, _ = model._sample_normalized(x)
    offsets = offsets_of(pool._draws[pool._next - 1])
    reference, _ = predictive.mc_forward(model.net, layout, x, offsets, path="sparse")
    torch.testing.assert_close(mean, reference, rtol=1e-10, atol=1e-12)
    with pytest.raises(ValueError, match="size=0"):
        model.draw_pool(0)


def test_posterior_caches_follow_the_tensor_objects_not_their_addresses():
    # The posterior's caches (covariance factor, mean offset, subnet layout, the draw pool's
    # state) were keyed by data_ptr() and version: a new posterior allocated where the freed one
    # lived, at the same version, read as unchanged, and which runs hit that depended on the
    # allocator's history (the quickstart diverged from run to run with progress bars on). A
    # stamp holds the tensors and compares them by identity.
    from torchrl_bmbrl.models.laplace.model import TensorStamp

    a = torch.randn(4, 4)
    same_address = a.view(4, 4)  # another tensor at a's address and version
    assert (a.data_ptr(), a._version) == (same_address.data_ptr(), same_address._version)
    assert TensorStamp([a]) == TensorStamp([a]) and TensorStamp([a]) != TensorStamp([same_address])
    stamp = TensorStamp([a], "fp32")
    a.add_(1.0)  # an in-place change bumps the version
    assert stamp != TensorStamp([a], "fp32") and TensorStamp([a], "fp32") != TensorStamp([a], "bf16")

    model = SubnetLaplace(2, 1, hidden_sizes=(6,), subnet_size=10, prior_precision=1.0, dtype=F64)
    model.fit(_data(40, dtype=F64), epochs=2, batch_size=8, seed=0)
    factor = model._covariance_factor()
    # The same values at the same address in a new tensor object: the cache is rebuilt from it.
    model.posterior_scale_tril = model.posterior_scale_tril.view(model.posterior_scale_tril.shape)
    assert model._covariance_factor() is not factor
    torch.testing.assert_close(model._covariance_factor(), factor)


# --- the saliency subnet: Optimal Brain Damage's θ² · diag(GGN) ---------------------------------------
@pytest.mark.parametrize("include_biases, hidden", [(True, (6, 5)), (False, (7,)), (True, (4, 3, 5))])
def test_mean_path_ggn_diagonal_matches_autograd(include_biases, hidden):
    from torchrl_bmbrl.models.laplace.jacobian import mean_path_ggn_diagonal
    from torchrl_bmbrl.models.laplace.selection import mean_path_blocks

    model = _model(hidden_sizes=hidden, include_biases=include_biases, subnet_size=3)
    data = _data(37, dtype=F64)
    model.fit(data, epochs=2, batch_size=16, seed=0)
    x = _normalized_inputs(model, data)
    params = dict(model.net.named_parameters())
    names = list(params)

    def mean(*values):
        return functional_call(model.net, dict(zip(names, values)), (x,))[0]

    full = torch.autograd.functional.jacobian(mean, tuple(p.detach() for p in params.values()))
    diag = {n: j.pow(2).sum((0, 1)) for n, j in zip(names, full)}  # Σ_b Σ_d (∂μ_d/∂θ)², per parameter
    d = model.observation_dim
    expected = []
    for l, kind, values in mean_path_blocks(model.net.layers, d, include_biases=include_biases):
        expected.append(diag[f"layers.{l}.{kind}"][: values.shape[0]].reshape(-1))
    got = mean_path_ggn_diagonal(model.net, x, include_biases=include_biases, chunk_size=10)
    torch.testing.assert_close(got, torch.cat(expected), rtol=1e-10, atol=1e-12)


def test_saliency_subnet_leaves_out_weights_without_curvature():
    """A huge weight out of a dead input feature has no curvature: magnitude picks it first,
    saliency never; on a live network saliency picks the top θ² · diag(Σ JᵀJ)."""
    from torchrl_bmbrl.models.laplace.jacobian import mean_path_ggn_diagonal

    data = _data(50, dtype=F64)
    data["action"] = torch.zeros_like(data["action"])  # the action input carries nothing
    picks = {}
    for selection in ("magnitude", "saliency"):
        model = _model(subnet_selection=selection, subnet_size=5, prior_precision=1.0)
        model.fit(data, epochs=2, batch_size=16, seed=0)
        with torch.no_grad():
            model.net.layers[0].weight[:, 2] = 50.0  # from the (normalised, constant) action input
        model.fit_posterior(data)
        picks[selection] = {(name, int(i)) for name, idx in model.subnet_coordinates() for i in idx}
        if selection == "saliency":
            x = _normalized_inputs(model, data)
            curvature = mean_path_ggn_diagonal(model.net, x, include_biases=True)
            flat = torch.cat([v.detach().reshape(-1) for _, _, v in model._blocks()]).double()
            scores = flat.pow(2) * curvature
            assert torch.equal(model.subnet_index, torch.topk(scores, 5).indices.sort().values)
    dead = {("net.layers.0.weight", row * 3 + 2) for row in range(6)}  # column 2 of the 6 × 3 first layer
    assert picks["magnitude"] <= dead  # all five from the dead column
    assert not picks["saliency"] & dead


def test_saliency_needs_the_curvature():
    from torchrl_bmbrl.models.laplace.selection import select_subnet

    model = _model(subnet_selection="saliency")
    with pytest.raises(ValueError, match="saliency.*GGN diagonal"):
        select_subnet(model._blocks(), 3, "saliency")
    with pytest.raises(ValueError, match="subnet_selection='salience'"):
        _model(subnet_selection="salience")
