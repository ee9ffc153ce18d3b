"""World models: DeepEnsemble, MCDropout and the shared base API (SubnetLaplace: test_laplace.py)."""

import math
import warnings

import pytest
import torch
from tensordict import TensorDict
from torch import nn
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from torchrl_bmbrl.models import DeepEnsemble, MCDropout, Normalizer, SubnetLaplace

SMALL = dict(hidden_sizes=(16, 16))


def transitions(n=64, obs_dim=3, act_dim=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, obs_dim, generator=g)
    act = torch.randn(n, act_dim, generator=g)
    nxt = obs + 0.1 * torch.randn(n, obs_dim, generator=g) + act.sum(-1, keepdim=True)
    return TensorDict({"observation": obs, "action": act, ("next", "observation"): nxt}, [n])


def make(kind, **kw):
    if kind == "ensemble":
        return DeepEnsemble(3, 2, num_members=4, **SMALL, **kw)
    return MCDropout(3, 2, num_samples=6, **SMALL, **kw)


def test_normalizer_running_update_matches_batch_statistics():
    x, t = torch.randn(300, 4) * 3 + 2, torch.randn(300, 2) * 0.5 - 1
    full, running = Normalizer(4, 2), Normalizer(4, 2)
    full.fit(x, t)
    for chunk in range(0, 300, 70):
        running.update(x[chunk : chunk + 70], t[chunk : chunk + 70])
    torch.testing.assert_close(running.inputs.mean, x.mean(0))
    torch.testing.assert_close(running.inputs.std, x.std(0))
    torch.testing.assert_close(running.targets.std, full.targets.std)
    const = Normalizer(1, 1)
    const.fit(torch.ones(10, 1), torch.zeros(10, 1))
    assert const.inputs.std.item() == 1.0  # a constant feature is left unscaled, not divided by 0
    for n in (0, 1):  # no spread to scale by: ones, without branching on the count
        few = Normalizer(2, 1)
        few.fit(torch.randn(n, 2) * 7, torch.randn(n, 1))
        assert torch.equal(few.inputs.std, torch.ones(2)) and torch.equal(few.targets.std, torch.ones(1))


def test_ensemble_equals_each_member_run_alone():
    torch.manual_seed(0)
    model = make("ensemble")
    model.fit(transitions(), epochs=2, batch_size=16, seed=0)
    obs, act = torch.randn(7, 3), torch.randn(7, 2)
    pred = model.predict(obs, act)
    x = model.normalizer.normalize_input(torch.cat([obs, act], -1))
    for e in range(model.num_members):
        net = nn.Sequential(
            *[
                m
                for i, layer in enumerate(model.net.layers)
                for m in ([nn.Linear(layer.in_features, layer.out_features)] + ([nn.SiLU()] if i < 2 else []))
            ]
        )
        linears = [m for m in net if isinstance(m, nn.Linear)]
        with torch.no_grad():
            for lin, layer in zip(linears, model.net.layers):
                lin.weight.copy_(layer.weight[e].T)
                lin.bias.copy_(layer.bias[e, 0])
            out = net(x)
        mean, raw = out.split(3, -1)
        logvar = -5 + 4 * torch.sigmoid(raw)
        scale = model.normalizer.target_scale
        expected_loc = obs + mean * scale + model.normalizer.targets.mean
        torch.testing.assert_close(pred.loc[:, e], expected_loc, rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(pred.var[:, e], logvar.exp() * scale**2, rtol=1e-5, atol=1e-6)


def _rows_seen(monkeypatch, model_cls, model, data, **fit):
    """The data rows of every minibatch of a fit, ``[N, B]`` (ensemble) or ``[B]``, per step."""
    seen = []
    original = model_cls.training_output

    def recording(self, x):
        seen.append(x[..., 0].detach().clone())
        return original(self, x)

    monkeypatch.setattr(model_cls, "training_output", recording)
    model.fit(data, **fit)
    key = model.normalizer.normalize_input(torch.cat([data["observation"], data["action"]], -1))[:, 0]
    return [torch.searchsorted(key.sort().values, batch.contiguous()).clone() for batch in seen], key.sort().indices


def test_ensemble_members_draw_their_own_permutation_every_epoch_and_drop_the_partial_batch(monkeypatch):
    model = make("ensemble")
    data = transitions(n=50)
    data["observation"][:, 0] = torch.arange(50.0)  # a key to recover each row
    batches, order = _rows_seen(monkeypatch, DeepEnsemble, model, data, epochs=2, batch_size=16, seed=3)
    # 50 rows in batches of 16: three full batches per epoch, the last 2 rows dropped.
    assert len(batches) == 2 * 3 and all(b.shape == (4, 16) for b in batches)
    epochs = [torch.cat(batches[3 * e : 3 * e + 3], -1) for e in range(2)]  # [N, 48] per epoch
    for epoch in epochs:
        for member in epoch:
            assert len(set(member.tolist())) == 48  # without replacement: a permutation's prefix
        assert len({tuple(m.tolist()) for m in epoch}) == 4  # every member its own order
    # A new permutation per member every epoch.
    assert all(not torch.equal(epochs[0][k], epochs[1][k]) for k in range(4))
    # Members start from different initialisations and see different batches: they disagree.
    pred = model.predict(torch.randn(5, 3), torch.randn(5, 2))
    assert (pred.loc.std(-2) > 1e-4).all()


def test_single_network_models_drop_the_last_partial_batch_unless_it_is_the_only_one(monkeypatch):
    model = make("dropout")
    data = transitions(n=40)
    data["observation"][:, 0] = torch.arange(40.0)
    batches, _ = _rows_seen(monkeypatch, MCDropout, model, data, epochs=2, batch_size=16, seed=0)
    assert [b.shape[-1] for b in batches] == [16] * 4
    small, _ = _rows_seen(monkeypatch, MCDropout, make("dropout"), transitions(n=10), epochs=1, batch_size=16, seed=0)
    assert [b.shape[-1] for b in small] == [10]


@pytest.mark.parametrize("kind, activation", [("ensemble", "silu"), ("dropout", "relu"), ("laplace", "silu"), ("laplace", "relu")])
def test_world_model_init_is_the_authors(kind, activation):
    torch.manual_seed(0)
    hidden = (256, 256)
    if kind == "ensemble":
        model = DeepEnsemble(17, 6, num_members=16, hidden_sizes=hidden, activation=activation)
    elif kind == "dropout":
        model = MCDropout(17, 6, num_samples=4, hidden_sizes=hidden, activation=activation)
    else:
        model = SubnetLaplace(17, 6, num_samples=4, hidden_sizes=hidden, activation=activation)
    layers = model.net.layers
    for index, layer in enumerate(layers):
        weight = layer.weight if kind == "ensemble" else layer.weight.T.unsqueeze(0)  # [E, in, out]
        fan_in, fan_out = weight.shape[-2:]
        assert layer.bias.abs().max() == 0
        if index == len(layers) - 1:
            # Xavier-normal with the fan-out of one head (mean or log-variance: 17 each).
            expected = math.sqrt(2 / (fan_in + 17))
            assert fan_out == 34 and weight.abs().max() > 3 * expected  # normal, not uniform
        elif activation == "silu":
            expected = math.sqrt(2 / (fan_in + fan_out))  # Xavier-uniform: std = bound / √3
            assert weight.abs().max() <= math.sqrt(3) * expected + 1e-6
        else:
            expected = math.sqrt(2 / fan_in)  # Kaiming-normal, fan-in, gain √2
        assert weight.std().item() == pytest.approx(expected, rel=0.05)
    torch_init = DeepEnsemble(17, 6, num_members=2, hidden_sizes=(8,), init="torch")
    assert torch_init.net.layers[0].bias.abs().max() > 0  # nn.Linear's default keeps random biases


def test_dropout_samples_differ_and_eval_turns_dropout_off():
    torch.manual_seed(0)
    model = make("dropout")
    model.fit(transitions(), epochs=1, batch_size=16, seed=0)
    obs, act = torch.randn(5, 3), torch.randn(5, 2)
    pred = model.predict(obs, act)
    assert pred.loc.shape == (5, 6, 3)
    assert (pred.loc.std(-2) > 0).all()
    model.eval()
    pred = model.predict(obs, act)
    torch.testing.assert_close(pred.loc, pred.loc[:, :1].expand_as(pred.loc))
    model.train()
    # The batched pass draws one mask per sample: equal to running the layers one sample at a time.
    torch.manual_seed(1)
    batched = model.predict(obs, act).loc
    torch.manual_seed(1)
    x = model.normalizer.normalize_input(torch.cat([obs, act], -1))
    h = model.net.hidden(x, stop=2).unsqueeze(-2).expand(5, 6, 16)
    mask_applied = model.dropout(h)
    mean, _ = model.net.head(model.net.hidden(mask_applied, start=2))
    expected = obs.unsqueeze(-2) + model.normalizer.denormalize_target(mean)
    torch.testing.assert_close(batched, expected)


@pytest.mark.parametrize("kind", ["ensemble", "dropout"])
def test_save_load_reproduces_predictions_exactly(kind):
    torch.manual_seed(0)
    model = make(kind)
    model.fit(transitions(), epochs=2, batch_size=16, seed=0)
    clone = make(kind)
    clone.load_state_dict(model.state_dict())
    obs, act = torch.randn(5, 3), torch.randn(5, 2)
    torch.manual_seed(7)
    a = model.predict(obs, act)
    torch.manual_seed(7)
    b = clone.predict(obs, act)
    assert torch.equal(a.loc, b.loc) and torch.equal(a.var, b.var)


@pytest.mark.parametrize("kind", ["ensemble", "dropout"])
def test_moments_match_samples_and_forward_writes_keys(kind):
    torch.manual_seed(0)
    model = make(kind)
    data = transitions()
    model.fit(data, epochs=1, batch_size=16, seed=0)
    obs, act = data["observation"][:4], data["action"][:4]
    torch.manual_seed(3)
    pred = model.predict(obs, act, normalized=True)
    torch.manual_seed(3)
    mom = model.predict_moments(obs, act, normalized=True)
    torch.testing.assert_close(mom.loc, pred.loc.mean(-2))
    dev = pred.loc - pred.loc.mean(-2, keepdim=True)
    # Unbiased over the N samples (the authors' var(dim=0)).
    torch.testing.assert_close(mom.epistemic_cov, torch.einsum("bnd,bne->bde", dev, dev) / (dev.shape[-2] - 1))
    torch.testing.assert_close(mom.aleatoric_var, pred.var.mean(-2))
    # Raw moments are the normalised ones mapped back: mean shifted, covariance scaled.
    torch.manual_seed(3)
    raw = model.predict_moments(obs, act)
    s = model.normalizer.target_scale
    torch.testing.assert_close(raw.epistemic_cov, mom.epistemic_cov * s[:, None] * s)
    td = model(data[:4].clone())
    n = model.num_samples
    for key in ("loc", "var", "delta_loc", "delta_var"):
        assert td["prediction", key].shape == (4, n, 3)
    torch.testing.assert_close(
        td["prediction", "delta_target"],
        model.normalizer.normalize_target(data["next", "observation"][:4] - obs),
    )


def test_fit_from_replay_buffer_and_reinitialize():
    data = transitions(n=40)
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(100))
    rb.extend(data)
    model = make("ensemble")
    losses = model.fit(rb, epochs=3, batch_size=16, seed=0)
    assert len(losses) == 3 and all(math.isfinite(v) for v in losses)
    # Warm start keeps learning: the loss keeps going down from where it was.
    more = model.fit(rb, epochs=3, batch_size=16, seed=1)
    assert more[0] < losses[0]
    # Re-initialising from a seed gives the same fresh weights every time.
    a = make("ensemble")
    a.fit(rb, epochs=0, reinitialize=True, seed=5)
    b = make("ensemble")
    b.fit(rb, epochs=0, reinitialize=True, seed=5)
    assert torch.equal(a.net.layers[0].weight, b.net.layers[0].weight)
    assert not torch.equal(a.net.layers[0].weight, model.net.layers[0].weight)


def test_float64_model():
    model = DeepEnsemble(3, 2, num_members=3, dtype=torch.float64, **SMALL)
    model.fit(transitions(), epochs=1, batch_size=32)
    pred = model.predict(torch.randn(2, 3), torch.randn(2, 2))  # float32 inputs are cast
    assert pred.loc.dtype == torch.float64


@pytest.mark.parametrize(
    "build, match",
    [
        (lambda: DeepEnsemble(3, 2, num_members=1), "N=1"),
        (lambda: MCDropout(3, 2, num_samples=0), "N=0"),
        (lambda: MCDropout(3, 2, dropout=1.5), "dropout=1.5"),
        (lambda: MCDropout(3, 2, hidden_sizes=(8, 8), dropout_after=3), "dropout_after=3"),
        (lambda: DeepEnsemble(3, 2, hidden_sizes=()), "hidden_sizes"),
        (lambda: DeepEnsemble(0, 2), "observation_dim=0"),
        (lambda: DeepEnsemble(3, 2, activation="sinus"), "sinus"),
    ],
)
def test_bad_construction_raises(build, match):
    with pytest.raises(ValueError, match=match):
        build()


def test_bad_data_raises():
    model = make("ensemble")
    data = transitions()
    with pytest.raises(ValueError, match="observation has 4 features"):
        model.fit(transitions(obs_dim=4), epochs=1)
    bad = data.clone()
    bad["action"][5, 1] = float("nan")
    with pytest.raises(ValueError, match="non-finite action.*transition 5"):
        model.fit(bad, epochs=1)
    bad = data.clone()
    bad["next", "observation"][2, 0] = float("inf")
    with pytest.raises(ValueError, match="non-finite next observation"):
        model.fit(bad, epochs=1)
    with pytest.raises(ValueError, match="empty"):
        model.fit(data[:0], epochs=1)
    with pytest.raises(ValueError, match="empty"):
        model.fit(TensorDictReplayBuffer(storage=LazyTensorStorage(10)), epochs=1)
    with pytest.raises(ValueError, match="lacks the keys"):
        model.fit(data.exclude("action"), epochs=1)
    with pytest.raises(ValueError, match="epochs=-1"):
        model.fit(data, epochs=-1)
    with pytest.raises(ValueError, match="action has 3 features"):
        model.predict(torch.randn(2, 3), torch.randn(2, 3))
    with pytest.raises(ValueError, match="batch shape"):
        model.predict(torch.randn(2, 3), torch.randn(3, 2))


def gap_data(n=400, seed=0):
    """1-D regression ``Δs = cos(s)`` with data on [-4, -2] ∪ [2, 4]: a wide gap in the middle."""
    g = torch.Generator().manual_seed(seed)
    s = (torch.rand(n, 1, generator=g) * 2 + 2) * torch.where(torch.rand(n, 1, generator=g) < 0.5, -1.0, 1.0)
    delta = torch.cos(s) + 0.05 * torch.randn(n, 1, generator=g)
    return TensorDict({"observation": s, "action": torch.zeros(n, 1), ("next", "observation"): s + delta}, [n])


def epistemic_variance(model, s):
    torch.manual_seed(0)
    with torch.no_grad():
        mom = model.predict_moments(s, torch.zeros_like(s), normalized=True)
    return mom.epistemic_cov[..., 0, 0]


@pytest.mark.parametrize(
    "build, outside_factor",
    [
        (lambda: DeepEnsemble(1, 1, num_members=8, hidden_sizes=(64, 64)), 3),
        # With the authors' init (zero biases, Xavier-uniform) MC-dropout's variance still grows
        # outside the data, less steeply on this toy (measured 1.8x and 1.9x at seeds 0, 1);
        # with nn.Linear's default init it grew > 3x.
        (lambda: MCDropout(1, 1, num_samples=64, hidden_sizes=(64, 64)), 1.5),
        (lambda: MCDropout(1, 1, num_samples=64, hidden_sizes=(64, 64), init="torch"), 3),
    ],
    ids=["ensemble", "dropout", "dropout-torch-init"],
)
# Seed 1 in the slow call: the default suite keeps one seed per model.
@pytest.mark.parametrize("seed", [0, pytest.param(1, marks=pytest.mark.slow)])
def test_epistemic_variance_grows_in_the_gap_and_outside_the_data(build, outside_factor, seed):
    torch.manual_seed(seed)
    model = build()
    model.fit(gap_data(seed=seed), epochs=200, batch_size=64, lr=3e-3, seed=seed)
    pts = torch.linspace(2.1, 3.9, 5)[:, None]
    on_data = epistemic_variance(model, torch.cat([pts, -pts])).mean()
    in_gap = epistemic_variance(model, torch.tensor([[-0.2], [0.0], [0.2]])).mean()
    outside = epistemic_variance(model, torch.tensor([[-8.0], [-6.4], [6.4], [8.0]])).mean()
    assert in_gap > 3 * on_data, (in_gap, on_data)
    assert outside > outside_factor * on_data, (outside, on_data)


def test_normalizer_std_follows_updates_resets_and_loads():
    from torchrl_bmbrl.models.normalizer import Normalizer

    def brute(x):
        return x.std(0, unbiased=True)

    g = torch.Generator().manual_seed(0)
    a, b = torch.randn(50, 3, generator=g) * 4, torch.randn(30, 3, generator=g) + 2
    norm = Normalizer(3, 1)
    norm.update(a, a[:, :1])
    first = norm.inputs.std
    assert norm.inputs.std is first  # cached while the statistics stand still
    torch.testing.assert_close(first, brute(a))
    norm.update(b, b[:, :1])
    torch.testing.assert_close(norm.inputs.std, brute(torch.cat([a, b])))
    norm.fit(b, b[:, :1])
    torch.testing.assert_close(norm.inputs.std, brute(b))
    other = Normalizer(3, 1)
    other.fit(a, a[:, :1])
    norm.load_state_dict(other.state_dict())
    torch.testing.assert_close(norm.inputs.std, brute(a))


def test_deep_ensemble_takes_the_config_keys_num_samples_with_a_warning_naming_num_members():
    with pytest.warns(FutureWarning, match="pass num_members=5"):
        model = DeepEnsemble(3, 1, num_samples=5, hidden_sizes=(4,))
    assert model.num_members == model.num_samples == 5
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert DeepEnsemble(3, 1, num_members=2, hidden_sizes=(4,)).num_members == 2


def test_subnet_laplace_takes_the_config_keys_and_warns_on_the_tuple_spellings():
    import dataclasses

    from torchrl_bmbrl.configs.schema import LaplaceConfig

    small = dict(hidden_sizes=(4,), subnet_size=5)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model = SubnetLaplace(3, 1, marglik_prior_init=2.0, marglik_noise_init=3.0, prior_precision_init=4.0,
                              noise_std_init=0.5, **small)
    assert model.marglik_init == (2.0, 3.0) and model.hyperparameters == (4.0, 0.5)
    with pytest.warns(FutureWarning, match="pass marglik_prior_init= and marglik_noise_init="):
        old = SubnetLaplace(3, 1, marglik_init=(2.0, 3.0), **small)
    with pytest.warns(FutureWarning, match="pass prior_precision_init= and noise_std_init="):
        old_carried = SubnetLaplace(3, 1, hyperparameters_init=(4.0, 0.5), **small)
    assert old.marglik_init == (2.0, 3.0) and old_carried.hyperparameters == (4.0, 0.5)
    with pytest.raises(ValueError, match="noise_std_init=0.0: expected a finite float > 0"):
        SubnetLaplace(3, 1, noise_std_init=0.0, **small)
    # Every key of the laplace config section is a keyword of the constructor or of fit().
    import inspect

    keywords = set(inspect.signature(SubnetLaplace).parameters) | set(inspect.signature(SubnetLaplace.fit).parameters)
    section = {f.name for f in dataclasses.fields(LaplaceConfig)} - {"_target_", "kind", "init"}
    assert section - keywords == set()


def test_a_models_repr_shows_the_options_that_decide_what_it_predicts():
    laplace = SubnetLaplace(3, 1, hidden_sizes=(4,), subnet_size=5, predictive="linearized", noise_multiplier=5.0)
    shown = repr(laplace).splitlines()[1]
    assert "subnet_size=5" in shown and "predictive='linearized'" in shown and "noise_multiplier=5.0" in shown
    laplace.predictive = "mc"
    assert "predictive='mc'" in repr(laplace)  # what it is now, not what it was built with
    assert repr(DeepEnsemble(3, 1, num_members=2, hidden_sizes=(4,))).splitlines()[1].strip() == "num_members=2,"
    assert "in_keys=['observation', 'action']" in repr(laplace)  # TensorDictModuleBase's entries stay


def test_the_planner_and_the_imagined_env_show_their_settings():
    from torchrl_bmbrl.envs import BayesianModelEnv
    from torchrl_bmbrl.solvers import MPCPolicy

    model = DeepEnsemble(3, 1, num_members=2, hidden_sizes=(4,))
    policy = MPCPolicy(model, lambda s, a, s2: s2.sum(-1), horizon=5, candidates=8, elites=2, iterations=1, particles=2)
    assert "horizon=5, candidates=8, iterations=1, elites=2, propagation='ts_inf', particles=2" in repr(policy).splitlines()[1]
    env = BayesianModelEnv(model, torch.zeros(4, 3), batch_size=4, propagation="mean")
    assert repr(env).splitlines()[1].strip() == "propagation='mean', batch_size=(4,), keep_predictions=True, precision='fp32'"
    assert "batch_size=None" in repr(BayesianModelEnv(model, torch.zeros(4, 3), batch_size=None))
