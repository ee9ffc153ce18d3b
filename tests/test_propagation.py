"""The one propagation engine (torchrl_bmbrl.models.propagation): the imagined env's steps and the
planner's imagined trajectories against brute-force per-row rollouts that replay the same
generator draws, in every mode; bad names refused, naming the value and the expected ones; the
env's old ``sampling`` keyword still working."""

import pytest
import torch

from torchrl_bmbrl.configs.schema import PROPAGATIONS as SCHEMA_PROPAGATIONS
from torchrl_bmbrl.envs import BayesianModelEnv
from torchrl_bmbrl.models import DeepEnsemble
from torchrl_bmbrl.models.propagation import PROPAGATIONS, propagate
from torchrl_bmbrl.solvers import MPCPolicy, imagined_returns
from torchrl_bmbrl.trainers.in_model import PolicyConfig

N, D, A = 3, 2, 1  # members, state and action dims


def ensemble():
    # Unfitted (an identity normaliser), dtype float64 so that the per-row loop and the batched
    # forward agree to rounding; random members disagree, and their variances differ.
    torch.manual_seed(0)
    return DeepEnsemble(D, A, num_members=N, hidden_sizes=(8,), dtype=torch.float64)


def row_gaussians(model, s, a):
    """Row by row: the ``N`` means and variances ``[N, D]`` of one state and action."""
    pred = model.predict(s.view(1, D), a.view(1, A))
    return pred.loc[0], pred.var[0]


def row_moments_draw(loc, var, noise, covariance):
    """One row's draw from the moment-matched Gaussian, written out: the sample mean, the
    unbiased covariance of the means (the authors' ``var(dim=0)``) plus the mean variance (full:
    with the engine's jitter of 1e-8 times the mean variance on the diagonal)."""
    mu = sum(loc[i] for i in range(N)) / N
    epistemic = sum(torch.outer(loc[i] - mu, loc[i] - mu) for i in range(N)) / (N - 1)
    aleatoric = sum(var[i] for i in range(N)) / N
    if covariance == "diagonal":
        return mu + (epistemic.diagonal() + aleatoric).sqrt() * noise
    cov = epistemic + torch.diag(aleatoric)
    return mu + torch.linalg.cholesky(cov + 1e-8 * cov.diagonal().mean() * torch.eye(D, dtype=cov.dtype)) @ noise


MODES = [("ts1", "diagonal"), ("ts_inf", "diagonal"), ("mean", "diagonal"), ("moments", "diagonal"), ("moments", "full")]


@pytest.mark.parametrize(("propagation", "covariance"), MODES)
def test_the_env_steps_as_a_brute_force_rollout_with_the_same_draws(propagation, covariance):
    model, rows, steps = ensemble(), 5, 3
    starts = torch.randn(7, D, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    env = BayesianModelEnv(model, starts, batch_size=rows, propagation=propagation, moments_covariance=covariance, seed=2)
    g = torch.Generator()
    g.set_state(env._generator.get_state())  # replay the env's own stream
    torch.manual_seed(3)  # the rollout's random actions
    rollout = env.rollout(steps)

    # Reset: each actor's start state, then (TS∞) its member for the whole rollout.
    s = starts[torch.randint(len(starts), (rows,), generator=g)]
    held = torch.randint(N, (rows,), generator=g) if propagation == "ts_inf" else None
    for t in range(steps):
        a = rollout["action"][:, t]
        member = torch.randint(N, (rows,), generator=g) if propagation == "ts1" else held
        noise = None if propagation == "mean" else torch.randn(rows, D, generator=g, dtype=torch.float64)
        expected = torch.empty(rows, D, dtype=torch.float64)
        for r in range(rows):
            loc, var = row_gaussians(model, s[r], a[r])
            if propagation in ("ts1", "ts_inf"):  # the member's Gaussian, its noise drawn
                expected[r] = loc[member[r]] + var[member[r]].sqrt() * noise[r]
            elif propagation == "mean":
                expected[r] = loc.mean(0)
            else:
                expected[r] = row_moments_draw(loc, var, noise[r], covariance)
        torch.testing.assert_close(rollout["next", "observation"][:, t], expected)
        if held is not None:
            assert torch.equal(rollout["next", "member"][:, t], held)
        s = expected


@pytest.mark.parametrize("propagation", PROPAGATIONS)
@pytest.mark.parametrize("penalty", [0.0, 1.0], ids=["plain", "penalised"])  # TS∞: the own-member fast path, and not
def test_the_planners_trajectory_is_a_brute_force_rollout_with_the_same_draws(propagation, penalty):
    model, rows, horizon = ensemble(), 5, 3
    g = torch.Generator().manual_seed(4)
    obs = torch.randn(rows, D, dtype=torch.float64, generator=g)
    actions = torch.rand(rows, horizon, A, dtype=torch.float64, generator=g) * 2 - 1
    trajectory = []

    def reward(s, a, s2):
        trajectory.append(s2.clone())
        return torch.zeros(s.shape[0], dtype=s.dtype)

    imagined_returns(model, obs, actions, reward, propagation=propagation, penalty=penalty,
                     generator=torch.Generator().manual_seed(5))

    g = torch.Generator().manual_seed(5)
    held = None
    if propagation == "ts_inf":  # a balanced assignment: the members dealt in a random order
        order, held = torch.randperm(rows, generator=g), torch.empty(rows, dtype=torch.long)
        for position, r in enumerate(order.tolist()):
            held[r] = position % N
    s = obs
    for t in range(horizon):
        member = torch.randint(N, (rows,), generator=g) if propagation == "ts1" else held
        noise = torch.randn(rows, D, generator=g, dtype=torch.float64) if propagation == "moments" else None
        expected = torch.empty(rows, D, dtype=torch.float64)
        for r in range(rows):
            loc, var = row_gaussians(model, s[r], actions[r, t])
            if propagation in ("ts1", "ts_inf"):  # the member's mean: the planner draws no aleatoric noise
                expected[r] = loc[member[r]]
            elif propagation == "mean":
                expected[r] = loc.mean(0)
            else:
                expected[r] = row_moments_draw(loc, var, noise[r], "diagonal")
        torch.testing.assert_close(trajectory[t], expected)
        s = expected
    assert len(trajectory) == horizon


def test_the_engine_draws_one_member_gaussian_per_row_as_documented():
    # By hand, on two rows of two members: TS picks the member, then its noise or its mean.
    loc = torch.tensor([[[0.0, 1.0], [10.0, 11.0]], [[2.0, 3.0], [20.0, 21.0]]])
    var = torch.tensor([[[1.0, 4.0], [9.0, 16.0]], [[1.0, 1.0], [1.0, 1.0]]])
    member = torch.tensor([1, 0])
    torch.testing.assert_close(propagate("ts_inf", loc, var, member=member, member_noise=False),
                               torch.tensor([[10.0, 11.0], [2.0, 3.0]]))
    noise = torch.randn(2, 2, generator=torch.Generator().manual_seed(0))
    drawn = propagate("ts_inf", loc, var, member=member, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(drawn, torch.tensor([[10.0, 11.0], [2.0, 3.0]]) + torch.tensor([[3.0, 4.0], [1.0, 1.0]]) * noise)
    # TS1 draws its members first, then the noise: the same stream as picking by hand.
    g = torch.Generator().manual_seed(1)
    picked = torch.randint(2, (2,), generator=g)
    expected = loc[torch.arange(2), picked] + var[torch.arange(2), picked].sqrt() * torch.randn(2, 2, generator=g)
    torch.testing.assert_close(propagate("ts1", loc, var, generator=torch.Generator().manual_seed(1)), expected)


def test_one_tuple_of_modes_for_the_env_the_planner_and_the_config():
    assert SCHEMA_PROPAGATIONS is PROPAGATIONS == ("ts1", "ts_inf", "mean", "moments")


@pytest.mark.parametrize("make", [
    lambda m: propagate("ts2", torch.zeros(1, N, D), torch.ones(1, N, D)),
    lambda m: BayesianModelEnv(m, torch.zeros(2, D), propagation="ts2"),
    lambda m: imagined_returns(m, torch.zeros(1, D), torch.zeros(1, 2, A), lambda s, a, s2: s2[..., 0], propagation="ts2"),
    lambda m: MPCPolicy(m, lambda s, a, s2: s2[..., 0], propagation="ts2"),
], ids=["engine", "env", "imagined_returns", "MPCPolicy"])
def test_a_bad_mode_is_refused_naming_the_value_and_the_modes(make):
    with pytest.raises(ValueError, match=r"^propagation='ts2': expected one of \('ts1', 'ts_inf', 'mean', 'moments'\)\.$"):
        make(ensemble())


def test_bad_old_names_and_covariances_are_refused_under_their_own_names():
    model = ensemble()
    with pytest.warns(FutureWarning), pytest.raises(ValueError, match=r"^sampling='ts2': expected one of \('ts1'"):
        BayesianModelEnv(model, torch.zeros(2, D), sampling="ts2")
    with pytest.raises(ValueError, match=r"^sampling='ts2': expected one of \('ts1', 'ts_inf', 'mean', 'moments'\)"):
        PolicyConfig(sampling="ts2")
    with pytest.raises(ValueError, match=r"^moments_covariance='dense': expected one of \('diagonal', 'full'\)"):
        BayesianModelEnv(model, torch.zeros(2, D), propagation="moments", moments_covariance="dense")
    with pytest.raises(ValueError, match=r"^member=None: expected each row's held member with propagation='ts_inf'"):
        propagate("ts_inf", torch.zeros(1, N, D), torch.ones(1, N, D))


def test_the_envs_old_sampling_keyword_still_works_with_a_future_warning():
    model, starts = ensemble(), torch.randn(6, D, dtype=torch.float64)
    with pytest.warns(FutureWarning, match="propagation"):
        old = BayesianModelEnv(model, starts, batch_size=4, sampling="moments", seed=0)
    new = BayesianModelEnv(model, starts, batch_size=4, propagation="moments", seed=0)
    torch.manual_seed(0)
    a = old.rollout(3)
    torch.manual_seed(0)
    b = new.rollout(3)
    assert torch.equal(a["next", "observation"], b["next", "observation"])
    with pytest.warns(FutureWarning, match="propagation"):
        assert old.sampling == "moments" == new.propagation
    with pytest.warns(FutureWarning, match="PROPAGATIONS"):
        from torchrl_bmbrl.envs.bayesian_model_env import SAMPLINGS
    assert SAMPLINGS is PROPAGATIONS


def test_the_env_and_the_planner_share_the_engine(monkeypatch):
    # A new mode is written once: patch the engine and both the env and the planner follow it.
    import torchrl_bmbrl.envs.bayesian_model_env as env_module
    import torchrl_bmbrl.solvers.mpc as mpc_module

    calls = []

    def recording(propagation, loc=None, var=None, **kwargs):
        calls.append(kwargs["member_noise"] if "member_noise" in kwargs else True)
        return torch.full(loc.shape[:-2] + loc.shape[-1:], 7.0, dtype=loc.dtype)

    monkeypatch.setattr(env_module, "propagate", recording)
    monkeypatch.setattr(mpc_module, "propagate", recording)
    model = ensemble()
    env = BayesianModelEnv(model, torch.zeros(3, D, dtype=torch.float64), batch_size=2, propagation="ts1", seed=0)
    assert (env.rollout(2)["next", "observation"] == 7.0).all()
    states = []
    imagined_returns(model, torch.zeros(2, D), torch.zeros(2, 2, A), lambda s, a, s2: states.append(s2) or s2[..., 0],
                     propagation="ts1")
    assert all((s == 7.0).all() for s in states)
    assert calls == [True, True, False, False]  # the env draws the member's noise, the planner follows its mean
