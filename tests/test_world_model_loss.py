"""WorldModelLoss: the world models' training loss as a TorchRL LossModule, against hand-computed losses."""

import math

import pytest
import torch
from tensordict import TensorDict

from torchrl_bmbrl.models import DeepEnsemble, MCDropout, SubnetLaplace
from torchrl_bmbrl.objectives import WorldModelLoss
from torchrl_bmbrl.objectives.optim import make_adam

SMALL = dict(hidden_sizes=(8, 8))


def transitions(n=64, obs_dim=3, act_dim=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, obs_dim, generator=g) * 2 + 1
    act = torch.rand(n, act_dim, generator=g) * 2 - 1
    nxt = obs + 0.3 * torch.sin(obs) + act.sum(-1, keepdim=True) + 0.05 * torch.randn(n, obs_dim, generator=g)
    return TensorDict({"observation": obs, "action": act, ("next", "observation"): nxt}, [n])


def fitted_normalizer(model, data):
    """Fits only the model's normaliser, as a custom training loop does before its first step."""
    model.normalizer.fit(
        torch.cat([data["observation"], data["action"]], -1), data["next", "observation"] - data["observation"]
    )
    return model


def by_hand(model, data):
    """The normalised ``(x, t)`` of raw transitions, from the normaliser's statistics."""
    inputs = torch.cat([data["observation"], data["action"]], -1)
    delta = data["next", "observation"] - data["observation"]
    stats_in, stats_out = model.normalizer.inputs, model.normalizer.targets
    return (inputs - stats_in.mean) / stats_in.std, (delta - stats_out.mean) / stats_out.std


def closed_form_nll(mean, logvar, target):
    """``(μ − t)²/σ² + log σ²`` from the Gaussian log density: ``−2 log N(t; μ, σ²) − log 2π``."""
    log_density = torch.distributions.Normal(mean, (0.5 * logvar).exp()).log_prob(target)
    return -2 * log_density - math.log(2 * math.pi)


MODELS = {
    "ensemble": lambda: DeepEnsemble(3, 2, num_members=3, **SMALL),
    "dropout": lambda: MCDropout(3, 2, num_samples=4, **SMALL),
    "laplace": lambda: SubnetLaplace(3, 2, num_samples=4, subnet_size=20, **SMALL),
}


@pytest.mark.parametrize("kind", sorted(MODELS))
def test_nll_is_the_closed_form_gaussian_nll(kind):
    torch.manual_seed(0)
    data = transitions(n=12)
    model = fitted_normalizer(MODELS[kind](), data)
    model.eval()  # dropout off, so the network below is the one the loss sees
    loss = WorldModelLoss(model)(data)
    assert loss.batch_size == torch.Size([]) and list(loss.keys()) == ["loss_world_model"]
    x, t = by_hand(model, data)
    mean, logvar = model.net(x)
    expected = closed_form_nll(mean, logvar, t).mean()
    if kind == "ensemble":
        # Each member's mean loss, summed: every member gets its standalone gradient.
        expected = expected * model.num_members
    torch.testing.assert_close(loss["loss_world_model"], expected, rtol=1e-5, atol=1e-5)


def test_ensemble_reads_one_minibatch_per_member():
    torch.manual_seed(0)
    data = transitions(n=20)
    model = fitted_normalizer(DeepEnsemble(3, 2, num_members=2, **SMALL), data)
    batch = data[torch.tensor([[0, 1, 2, 3], [7, 8, 9, 10]])]  # [N, B]
    loss = WorldModelLoss(model)(batch)["loss_world_model"]
    x, t = by_hand(model, batch)
    mean, logvar = model.net(x)  # member e on its own rows x[e]
    expected = sum(closed_form_nll(mean[e], logvar[e], t[e]).mean() for e in range(2))
    torch.testing.assert_close(loss, expected, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("prior_precision", ["marglik", 2.0])
def test_map_is_the_summed_nll_plus_the_whole_gaussian_prior(prior_precision):
    torch.manual_seed(0)
    data = transitions(n=32)
    model = fitted_normalizer(
        SubnetLaplace(3, 2, num_samples=4, subnet_size=20, objective="map", prior_precision=prior_precision, **SMALL),
        data,
    )
    loss = WorldModelLoss(model)(data)["loss_world_model"]
    x, t = by_hand(model, data)
    mean, logvar = model.net(x)
    nll = ((mean - t) ** 2 / logvar.exp() + logvar).sum()
    # λ: the fixed prior precision, or the carried one (5 before any fit).
    lam = 5.0 if prior_precision == "marglik" else prior_precision
    params = list(model.net.parameters())
    prior = 0.5 * lam * sum((p**2).sum() for p in params) + 0.5 * sum(p.numel() for p in params) * math.log(2 * math.pi / lam)
    torch.testing.assert_close(loss, nll + prior, rtol=1e-5, atol=1e-5)
    # The model's own objective is the default; "nll" can still be asked for.
    nll_loss = WorldModelLoss(model, objective="nll")(data)["loss_world_model"]
    torch.testing.assert_close(nll_loss, closed_form_nll(mean, logvar, t).mean(), rtol=1e-5, atol=1e-5)


def test_train_noise_perturbs_the_normalised_inputs_and_targets():
    data = transitions(n=16)
    model = fitted_normalizer(SubnetLaplace(3, 2, num_samples=4, subnet_size=20, **SMALL), data)
    noise = (0.1, 0.2, 0.3)
    torch.manual_seed(3)
    loss = WorldModelLoss(model, train_noise=noise)(data)["loss_world_model"]
    x, t = by_hand(model, data)
    torch.manual_seed(3)
    x = x + torch.tensor([0.1] * 3 + [0.2] * 2) * torch.randn_like(x)
    t = t + 0.3 * torch.randn_like(t)
    mean, logvar = model.net(x)
    torch.testing.assert_close(loss, closed_form_nll(mean, logvar, t).mean(), rtol=1e-5, atol=1e-5)


def test_adam_on_the_loss_module_decreases_the_loss():
    torch.manual_seed(0)
    data = transitions(n=128)
    model = fitted_normalizer(DeepEnsemble(3, 2, num_members=3, **SMALL), data)
    loss_module = WorldModelLoss(model, train_noise=(0.002, 0.002, 0.0))
    optimizer = torch.optim.Adam(loss_module.parameters(), lr=1e-2)
    assert {id(p) for p in loss_module.parameters()} == {id(p) for p in model.parameters()}
    with torch.no_grad():
        before = WorldModelLoss(model)(data)["loss_world_model"].item()
    for _ in range(5):
        for batch in data.split(32):
            loss = loss_module(batch)
            optimizer.zero_grad()
            loss["loss_world_model"].backward()
            optimizer.step()
    with torch.no_grad():
        after = WorldModelLoss(model)(data)["loss_world_model"].item()
    assert after < 0.8 * before, (before, after)


def test_fit_is_a_loop_around_the_loss_module():
    """A hand-written loop with the loss module reproduces fit() exactly (same draws, same steps)."""
    data = transitions(n=40)
    torch.manual_seed(0)
    model = MCDropout(3, 2, num_samples=4, **SMALL)
    manual = MCDropout(3, 2, num_samples=4, **SMALL)
    manual.load_state_dict(model.state_dict())
    noise = (0.01, 0.02, 0.03)
    torch.manual_seed(1)
    losses = model.fit(data, epochs=2, batch_size=16, seed=7, train_noise=noise)

    torch.manual_seed(1)
    fitted_normalizer(manual, data)
    # The fit's one stream: minibatch order and training noise, then (seeded from it) the dropout masks.
    generator = torch.Generator().manual_seed(7)
    loss_module = WorldModelLoss(manual, train_noise=noise, generator=generator)
    # The library's own optimiser factory, as fit() uses: a plain torch.optim.Adam rounds
    # differently from the fused kernel on some CPUs (e.g. AMD EPYC without AVX-512).
    optimizer = make_adam(manual.parameters(), lr=1e-3)
    manual.sample_generator = torch.Generator().manual_seed(int(torch.randint(2**62, (), generator=generator)))
    expected = []
    for _ in range(2):
        epoch = []
        # 40 rows in minibatches of 16: the last partial one (8 rows) is dropped.
        for idx in torch.randperm(40, generator=generator).split(16)[:2]:
            loss = loss_module(data[idx])["loss_world_model"]
            optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_value_(manual.parameters(), 5.0)
            optimizer.step()
            epoch.append(loss.item())
        expected.append(sum(epoch) / len(epoch))
    assert losses == expected
    for (name, a), b in zip(model.state_dict().items(), manual.state_dict().values()):
        assert torch.equal(a, b), name


@pytest.mark.parametrize(
    "n, max_updates, epochs_run",
    # 40 rows in minibatches of 16: 2 updates per epoch (the partial batch is dropped).
    [(40, None, 5), (40, 9, 4), (40, 10, 5), (40, 3, 1), (40, 1, 1), (40, 100, 5), (160, 20, 2)],
)
def test_max_updates_caps_a_fit_at_whole_epochs(n, max_updates, epochs_run, monkeypatch):
    """The cap runs the whole epochs that fit in ``max_updates`` updates (at least one), and a
    capped fit is the uncapped fit of that many epochs, step for step."""
    data = transitions(n=n)
    torch.manual_seed(0)
    capped = DeepEnsemble(3, 2, num_members=2, **SMALL)
    reference = DeepEnsemble(3, 2, num_members=2, **SMALL)
    reference.load_state_dict(capped.state_dict())
    steps = []
    original = torch.optim.Adam.step
    monkeypatch.setattr(torch.optim.Adam, "step", lambda self, *a, **k: (steps.append(1), original(self, *a, **k))[1])
    losses = capped.fit(data, epochs=5, batch_size=16, seed=3, max_updates=max_updates)
    assert len(losses) == epochs_run
    assert len(steps) == epochs_run * (n // 16)
    assert max_updates is None or len(steps) <= max(max_updates, n // 16)
    assert reference.fit(data, epochs=epochs_run, batch_size=16, seed=3) == losses
    for (name, a), b in zip(capped.state_dict().items(), reference.state_dict().values()):
        assert torch.equal(a, b), name


@pytest.mark.parametrize(
    "n, min_updates, max_updates, epochs_run",
    # 40 rows in minibatches of 16: 2 updates per epoch; 5 epochs asked for.
    [(40, None, None, 5), (40, 10, None, 5), (40, 11, None, 6), (40, 30, None, 15), (40, 1, None, 5),
     (160, 101, None, 11), (40, 30, 20, 10)],
)
def test_min_updates_raises_a_fit_to_the_fewest_whole_epochs_that_hold_them(n, min_updates, max_updates, epochs_run):
    """The floor runs whole epochs until at least ``min_updates`` updates (never fewer than
    ``epochs``), ``max_updates`` still caps it, and the raised fit is the plain fit of that many
    epochs, step for step."""
    data = transitions(n=n)
    torch.manual_seed(0)
    raised = DeepEnsemble(3, 2, num_members=2, **SMALL)
    reference = DeepEnsemble(3, 2, num_members=2, **SMALL)
    reference.load_state_dict(raised.state_dict())
    losses = raised.fit(data, epochs=5, batch_size=16, seed=3, min_updates=min_updates, max_updates=max_updates)
    assert len(losses) == epochs_run
    assert reference.fit(data, epochs=epochs_run, batch_size=16, seed=3) == losses
    for (name, a), b in zip(raised.state_dict().items(), reference.state_dict().values()):
        assert torch.equal(a, b), name


def test_the_evaluation_model_is_fitted_with_evaluation_min_updates():
    """``evaluation.min_updates`` reaches the evaluation model's fit; the exploration's refits keep none."""
    from torchrl_bmbrl.configs.factories import fit_model, make_model
    from torchrl_bmbrl.configs.recipes import load_config
    from torchrl_bmbrl.pipelines.evaluation import evaluation_model_config

    cfg = load_config("quickstart", ["evaluation.epochs=2", "evaluation.min_updates=7", "evaluation.ensemble.batch_size=16",
                                     "evaluation.ensemble.hidden_sizes=[8]"])
    section = evaluation_model_config(cfg)
    model = make_model(section, 3, 2)
    assert len(fit_model(model, transitions(n=40), section, seed=0)) == 4  # 2 updates an epoch: 4 epochs hold 7
    assert cfg.exploration.model.min_updates is None


@pytest.mark.parametrize("bad", [0, -3, 2.5])
def test_min_updates_must_be_positive(bad):
    with pytest.raises(ValueError, match=rf"min_updates={bad!r}: expected a positive integer"):
        DeepEnsemble(3, 2, num_members=2, **SMALL).fit(transitions(n=8), epochs=1, min_updates=bad)


@pytest.mark.parametrize("bad", [0, -3, 2.5])
def test_max_updates_must_be_positive(bad):
    with pytest.raises(ValueError, match=rf"max_updates={bad!r}: expected a positive integer"):
        DeepEnsemble(3, 2, num_members=2, **SMALL).fit(transitions(n=8), epochs=1, max_updates=bad)


def test_keys_follow_the_model_and_set_keys():
    data = transitions(n=8)
    model = MCDropout(3, 2, num_samples=4, observation_key="s", action_key="a", next_observation_key="s2", **SMALL)
    loss_module = WorldModelLoss(model)
    assert loss_module.in_keys == ["s", "a", "s2"]
    assert loss_module.out_keys == ["loss_world_model"]
    renamed = TensorDict({"s": data["observation"], "a": data["action"], "s2": data["next", "observation"]}, [8])
    assert torch.isfinite(loss_module(renamed)["loss_world_model"])
    loss_module.set_keys(observation="obs", next_observation=("next", "obs"))
    assert loss_module.in_keys == ["obs", "a", ("next", "obs")]
    with pytest.raises(ValueError, match=r"lacks the keys \['obs', \('next', 'obs'\)\]"):
        loss_module(renamed)


@pytest.mark.parametrize(
    "build, options, match",
    [
        (MODELS["ensemble"], {"objective": "map"}, r"objective='map'.*DeepEnsemble supports"),
        (MODELS["dropout"], {"objective": "map"}, "objective='map'.*MCDropout"),
        (MODELS["laplace"], {"objective": "mle"}, r"objective='mle'.*supports \('nll', 'map'\)"),
        (MODELS["ensemble"], {"train_noise": (0.1, -1.0, 0.0)}, "train_noise"),
        (lambda: torch.nn.Linear(2, 2), {}, "world_model of type Linear"),
    ],
)
def test_bad_options_raise_at_construction_naming_the_value(build, options, match):
    with pytest.raises(ValueError, match=match):
        WorldModelLoss(build(), **options)


def test_wrong_feature_sizes_raise():
    loss_module = WorldModelLoss(MODELS["dropout"]())
    with pytest.raises(ValueError, match="action has 3 features"):
        loss_module(transitions(n=4, act_dim=3))


def test_the_objectives_are_written_once_and_every_checker_reads_them():
    from torchrl_bmbrl.configs import schema
    from torchrl_bmbrl.objectives import world_model

    assert schema.OBJECTIVES is world_model.OBJECTIVES is SubnetLaplace.objectives
    assert DeepEnsemble.objectives == ("nll",) and set(DeepEnsemble.objectives) <= set(world_model.OBJECTIVES)
    hint = r"'map' is the SubnetLaplace objective"
    with pytest.raises(ValueError, match=rf"objective='map': DeepEnsemble supports \('nll',\) \({hint}"):
        WorldModelLoss(DeepEnsemble(3, 2, num_members=2, hidden_sizes=(8,)), objective="map")
    with pytest.raises(ValueError, match=r"objective='mse': SubnetLaplace supports \('nll', 'map'\)\.$"):
        SubnetLaplace(3, 2, num_samples=2, hidden_sizes=(8,), subnet_size=4, objective="mse")
    with pytest.raises(ValueError, match="objective='mse': expected one of \\('nll', 'map'\\)"):
        schema.LaplaceConfig(objective="mse")
