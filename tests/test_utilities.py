"""Exploration utilities: closed forms and brute-force references, modules, the transform."""

import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import EnvBase, TransformedEnv
from torchrl.envs.utils import check_env_specs

from torchrl_bmbrl.utilities import (
    DELTA_EPISTEMIC_COV_KEY,
    DELTA_LOC_KEY,
    DELTA_TARGET_KEY,
    DELTA_VAR_KEY,
    Disagreement,
    GaussianEntropy,
    JensenRenyiDivergence,
    MutualInformation,
    PredictionError,
    UtilityReward,
    disagreement,
    gaussian_entropy,
    jensen_renyi_divergence,
    make_utility,
    mutual_information,
    prediction_error,
    squash,
    utility_names,
)

DTYPE = torch.float64


def _random_predictions(*shape, seed=0, dtype=DTYPE, shared_var=False):
    gen = torch.Generator().manual_seed(seed)
    loc = torch.randn(*shape, generator=gen, dtype=dtype)
    var_shape = (*shape[:-2], 1, shape[-1]) if shared_var else shape
    var = torch.exp(torch.empty(var_shape, dtype=dtype).uniform_(-3, 1, generator=gen))
    return loc, var.expand(shape).clone()


# ---------------------------------------------------------------- Jensen-Rényi divergence


def _jrd_double_loop(loc, var):
    """MAX's definition term by term, in Python floats (one input)."""
    n, d = loc.shape
    total = 0.0
    for i in range(n):
        for j in range(n):
            log_density = 0.0  # log N(μ_i; μ_j, Σ_i + Σ_j), diagonal
            for k in range(d):
                s = float(var[i, k] + var[j, k])
                sq = float(loc[i, k] - loc[j, k]) ** 2
                log_density += -0.5 * (math.log(2 * math.pi * s) + sq / s)
            total += math.exp(log_density)
    mixture_entropy = -math.log(total / n**2)
    member_entropy = sum(
        0.5 * d * math.log(4 * math.pi) + 0.5 * sum(math.log(float(v)) for v in var[i])
        for i in range(n)
    ) / n
    return mixture_entropy - member_entropy


@pytest.mark.parametrize("decay", [None, 0.1])
def test_jrd_matches_double_loop(decay):
    loc, var = _random_predictions(3, 2, 5, 4, seed=1)
    got = jensen_renyi_divergence(loc, var, decay=decay)
    assert got.shape == (3, 2)
    if decay is not None:
        var = math.exp(-1.0) - decay * (math.exp(-1.0) - var)
    expected = torch.tensor(
        [[_jrd_double_loop(loc[a, b], var[a, b]) for b in range(2)] for a in range(3)],
        dtype=DTYPE,
    )
    torch.testing.assert_close(got, expected, atol=1e-6, rtol=0)


def test_jrd_float32_matches_float64():
    loc, var = _random_predictions(16, 8, 5, seed=2)
    got = jensen_renyi_divergence(loc.float(), var.float())
    assert got.dtype == torch.float32
    torch.testing.assert_close(got.double(), jensen_renyi_divergence(loc, var), atol=1e-4, rtol=0)


@pytest.mark.parametrize(
    "mu, var", [((0.0, 1.0), (0.5, 2.0)), ((-1.0, 2.5), (0.3, 0.3)), ((0.0, 0.0), (0.2, 3.0))]
)
def test_jrd_matches_numeric_integration_1d(mu, var):
    x = torch.linspace(-30.0, 30.0, 600_001, dtype=DTYPE)

    def density(m, v):
        return torch.exp(-0.5 * (x - m) ** 2 / v) / math.sqrt(2 * math.pi * v)

    p1, p2 = density(mu[0], var[0]), density(mu[1], var[1])
    mixture = 0.5 * (p1 + p2)
    h_mix = -math.log(torch.trapezoid(mixture**2, x))
    h_members = -0.5 * (math.log(torch.trapezoid(p1**2, x)) + math.log(torch.trapezoid(p2**2, x)))
    loc = torch.tensor(mu, dtype=DTYPE).view(2, 1)
    got = jensen_renyi_divergence(loc, torch.tensor(var, dtype=DTYPE).view(2, 1))
    assert abs(float(got) - (h_mix - h_members)) < 1e-6


def test_jrd_zero_for_identical_members():
    loc, var = _random_predictions(10, 1, 6, seed=3)
    loc, var = loc.expand(10, 7, 6), var.expand(10, 7, 6)
    torch.testing.assert_close(jensen_renyi_divergence(loc, var), torch.zeros(10, dtype=DTYPE))
    torch.testing.assert_close(
        jensen_renyi_divergence(loc.float(), var.float()), torch.zeros(10), atol=1e-5, rtol=0
    )


def test_jrd_non_negative_with_shared_covariance():
    # With one covariance for all members, ∫p_i p_j <= ∫p_i², so H₂(mix) >= H₂(N_i).
    loc, var = _random_predictions(200, 8, 4, seed=4, shared_var=True)
    assert (jensen_renyi_divergence(loc, var) >= -1e-12).all()
    loc, var = _random_predictions(200, 8, 4, seed=5)  # heterogeneous, shrunk to one value
    assert (jensen_renyi_divergence(loc, var, decay=0.0) >= -1e-12).all()


def test_jrd_grows_with_separation():
    var = torch.ones(2, 1, dtype=DTYPE)
    values = [
        float(jensen_renyi_divergence(torch.tensor([[0.0], [gap]], dtype=DTYPE), var))
        for gap in (0.0, 0.5, 1.0, 2.0, 4.0)
    ]
    assert all(b > a for a, b in zip(values, values[1:]))


def test_jrd_can_be_negative_for_unequal_variances():
    # Two members at the same mean, variances a << b (1-D):
    # ∫p² = ¼ [(4πa)^-½ + (4πb)^-½ + 2 (2π(a+b))^-½],
    # JRD = −log ∫p² − ½ [½ log 4πa + ½ log 4πb] < 0 for small a.
    a, b = 1e-3, 1.0
    integral = 0.25 * ((4 * math.pi * a) ** -0.5 + (4 * math.pi * b) ** -0.5
                       + 2 * (2 * math.pi * (a + b)) ** -0.5)
    expected = -math.log(integral) - 0.25 * (math.log(4 * math.pi * a) + math.log(4 * math.pi * b))
    var = torch.tensor([[a], [b]], dtype=DTYPE)
    got = jensen_renyi_divergence(torch.zeros(2, 1, dtype=DTYPE), var)
    assert expected < 0
    assert abs(float(got) - expected) < 1e-10


def test_jrd_decay_is_max_shrinkage():
    loc, var = _random_predictions(5, 4, 3, seed=6)
    shrunk = math.exp(-2.0) - 0.3 * (math.exp(-2.0) - var)
    torch.testing.assert_close(
        jensen_renyi_divergence(loc, var, decay=0.3, max_logvar=-2.0),
        jensen_renyi_divergence(loc, shrunk),
    )


def test_jrd_far_apart_members_do_not_underflow():
    # Pair densities exp(-1e6) underflow; log-sum-exp keeps the diagonal terms.
    loc = torch.tensor([[0.0], [2000.0]], dtype=DTYPE)
    got = jensen_renyi_divergence(loc, torch.ones(2, 1, dtype=DTYPE))
    assert abs(float(got) - math.log(2)) < 1e-12  # the maximum for N = 2: log N


# ---------------------------------------------------------------- Gaussian entropy


def _spd(dim, *, seed, batch=()):
    gen = torch.Generator().manual_seed(seed)
    a = torch.randn(*batch, dim, dim, generator=gen, dtype=DTYPE)
    return a @ a.transpose(-1, -2) + 0.1 * torch.eye(dim, dtype=DTYPE)


def test_entropy_from_covariance_closed_form():
    cov = _spd(5, seed=7, batch=(3,))
    got = gaussian_entropy(cov=cov, covariance="full", jitter=0.0)
    _, logdet = np.linalg.slogdet(2 * np.pi * np.e * cov.numpy())
    np.testing.assert_allclose(got.numpy(), 0.5 * logdet, atol=1e-10)
    reference = torch.distributions.MultivariateNormal(torch.zeros(5, dtype=DTYPE), cov).entropy()
    torch.testing.assert_close(got, reference)
    torch.testing.assert_close(
        gaussian_entropy(cov=cov, covariance="full", jitter=0.0, form="logdet"),
        torch.from_numpy(np.linalg.slogdet(cov.numpy())[1]),
    )
    diag = cov.diagonal(0, -2, -1)
    torch.testing.assert_close(
        gaussian_entropy(cov=cov, covariance="diagonal", jitter=0.0),
        0.5 * (5 * math.log(2 * math.pi * math.e) + diag.log().sum(-1)),
    )


@pytest.mark.parametrize("covariance", ["diagonal", "full"])
@pytest.mark.parametrize("include_aleatoric", [False, True])
def test_sample_entropy_matches_numpy(covariance, include_aleatoric):
    loc, var = _random_predictions(4, 12, 3, seed=8)
    got = gaussian_entropy(
        loc, var if include_aleatoric else None, covariance=covariance,
        include_aleatoric=include_aleatoric, jitter=0.0, form="logdet",
    )
    expected = []
    for b in range(4):
        cov = np.cov(loc[b].numpy().T)  # unbiased, 1/(N − 1): the authors' var(dim=0)
        if include_aleatoric:
            cov = cov + np.diag(var[b].numpy().mean(0))
        if covariance == "diagonal":
            expected.append(np.log(np.diag(cov)).sum())
        else:
            expected.append(np.linalg.slogdet(cov)[1])
    np.testing.assert_allclose(got.numpy(), expected, atol=1e-10)
    entropy = gaussian_entropy(
        loc, var if include_aleatoric else None, covariance=covariance,
        include_aleatoric=include_aleatoric, jitter=0.0,
    )
    torch.testing.assert_close(entropy, 0.5 * (3 * math.log(2 * math.pi * math.e) + got))
    # unbiased=False: the exact moments of the equal-weight mixture, (1/N) Σ μμᵀ − μ_M μ_Mᵀ.
    biased = gaussian_entropy(
        loc, var if include_aleatoric else None, covariance=covariance,
        include_aleatoric=include_aleatoric, jitter=0.0, form="logdet", unbiased=False,
    )
    expected = []
    for b in range(4):
        cov = np.cov(loc[b].numpy().T, bias=True)
        if include_aleatoric:
            cov = cov + np.diag(var[b].numpy().mean(0))
        expected.append(np.log(np.diag(cov)).sum() if covariance == "diagonal" else np.linalg.slogdet(cov)[1])
    np.testing.assert_allclose(biased.numpy(), expected, atol=1e-10)


def test_full_equals_diagonal_for_uncorrelated_deviations():
    # Members μ_M ± a_d e_d: every cross term of the sample covariance vanishes exactly.
    dim = 4
    a = torch.tensor([0.5, 1.0, 2.0, 0.1], dtype=DTYPE)
    eye = torch.eye(dim, dtype=DTYPE)
    loc = torch.cat([a * eye, -a * eye]) + torch.tensor([1.0, -2.0, 0.0, 3.0], dtype=DTYPE)
    full = gaussian_entropy(loc, covariance="full")
    diag = gaussian_entropy(loc, covariance="diagonal")
    torch.testing.assert_close(full, diag, atol=1e-12, rtol=0)
    # Var_i μ_{i,d} = 2 a_d² / (2D − 1) here (2 of the 2D members sit at ±a_d; unbiased).
    expected = 0.5 * (dim * math.log(2 * math.pi * math.e) + torch.log(2 * a**2 / (2 * dim - 1) + 1e-6).sum())
    assert abs(float(full) - float(expected)) < 1e-10


def test_entropy_of_correlated_members_is_below_diagonal():
    # Hadamard: the diagonal bound log|Σ| <= Σ_d log Σ_dd, strict for correlated members.
    gen = torch.Generator().manual_seed(9)
    z = torch.randn(64, 1, dtype=DTYPE, generator=gen)
    loc = torch.cat([z, 2 * z + 0.1 * torch.randn(64, 1, dtype=DTYPE, generator=gen)], -1)
    assert float(gaussian_entropy(loc, covariance="full")) < float(
        gaussian_entropy(loc, covariance="diagonal")
    ) - 1.0


def test_full_entropy_with_fewer_members_than_features_warns_and_uses_jitter():
    loc, _ = _random_predictions(3, 4, 6, seed=10)  # N = 4 <= D = 6: rank <= 3
    with pytest.warns(UserWarning, match="singular"):
        got = gaussian_entropy(loc, covariance="full", jitter=1e-6, form="logdet")
    assert torch.isfinite(got).all()
    # 3 = D − N + 1 eigenvalues equal the jitter; the others are the spread within the span.
    expected = []
    for b in range(3):
        eig = np.linalg.eigvalsh(np.cov(loc[b].numpy().T)) + 1e-6
        expected.append(np.log(eig).sum())
    np.testing.assert_allclose(got.numpy(), expected, rtol=1e-6)
    assert (got < 3 * math.log(1e-6) + 10).all()


def test_full_log_det_falls_back_to_clamped_eigenvalues():
    # Rounding can leave a computed covariance slightly indefinite; Cholesky then fails and
    # the eigenvalues are clamped at the jitter, i.e. log|Σ| -> Σ_k log(max(λ_k, 0) + jitter).
    gen = torch.Generator().manual_seed(0)
    q, _ = torch.linalg.qr(torch.randn(3, 3, dtype=DTYPE, generator=gen))
    eigvals = torch.tensor([1.0, 2.0, -1e-5], dtype=DTYPE)
    cov = q @ torch.diag(eigvals) @ q.T
    assert torch.linalg.cholesky_ex(cov + 1e-6 * torch.eye(3, dtype=DTYPE)).info != 0
    got = gaussian_entropy(cov=cov.expand(2, 3, 3), covariance="full", form="logdet")
    expected = math.log(1 + 1e-6) + math.log(2 + 1e-6) + math.log(1e-6)
    torch.testing.assert_close(got, torch.full((2,), expected, dtype=DTYPE))


def test_entropy_identical_members_is_finite():
    loc = torch.ones(2, 5, 3)
    got = gaussian_entropy(loc, covariance="full", form="logdet")
    expected = torch.full((2,), 3 * math.log(1e-6))
    torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-4)
    torch.testing.assert_close(gaussian_entropy(loc, form="logdet"), expected, rtol=1e-5, atol=1e-4)


def test_entropy_from_covariance_with_aleatoric_var():
    cov = _spd(3, seed=11, batch=(2,))
    aleatoric = torch.tensor([[0.1, 0.2, 0.3], [1.0, 1.0, 1.0]], dtype=DTYPE)
    expected = gaussian_entropy(cov=cov + torch.diag_embed(aleatoric), covariance="full")
    for var in (aleatoric, aleatoric.unsqueeze(-2).expand(2, 5, 3)):
        got = gaussian_entropy(cov=cov, var=var, covariance="full", include_aleatoric=True)
        torch.testing.assert_close(got, expected)


def test_entropy_float32_full_is_close_to_float64():
    loc, _ = _random_predictions(8, 32, 17, seed=12)
    got = gaussian_entropy(loc.float(), covariance="full")
    assert got.dtype == torch.float32
    reference = gaussian_entropy(loc, covariance="full")
    torch.testing.assert_close(got.double(), reference, atol=1e-3, rtol=0)


# ---------------------------------------------------------------- disagreement, prediction error


def test_disagreement_and_prediction_error_brute_force():
    loc, _ = _random_predictions(3, 6, 4, seed=13)
    target = torch.randn(3, 4, dtype=DTYPE, generator=torch.Generator().manual_seed(14))
    got_dis, got_err = disagreement(loc), prediction_error(loc, target)
    for b in range(3):
        members = loc[b].numpy()
        assert abs(float(got_dis[b]) - np.var(members, axis=0).mean()) < 1e-12
        assert abs(float(got_err[b]) - ((members.mean(0) - target[b].numpy()) ** 2).sum()) < 1e-12
    # One member is enough for the prediction error (a deterministic model).
    torch.testing.assert_close(
        prediction_error(loc[:, :1], target), ((loc[:, 0] - target) ** 2).sum(-1)
    )


def test_squash_range_and_midpoint():
    u = torch.tensor([-1e6, -500.0, -1.0, 0.0, 1.0, 500.0, 1e6])
    out = squash(u)
    assert ((out >= 0) & (out <= 3.5)).all()
    assert float(out[3]) == pytest.approx(1.75)
    assert (out[1:] >= out[:-1]).all() and (out[2:-1] > out[1:-2]).all()
    assert float(squash(torch.tensor(2.0), scale=1.0, temperature=2.0)) == pytest.approx(
        1 / (1 + math.exp(-1))
    )


# ---------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "call",
    [
        lambda loc, var: jensen_renyi_divergence(loc[:, :1], var[:, :1]),
        lambda loc, var: gaussian_entropy(loc[:, :1]),
        lambda loc, var: disagreement(loc[:, :1]),
    ],
)
def test_fewer_than_two_members_raises(call):
    loc, var = _random_predictions(2, 3, 2)
    with pytest.raises(ValueError, match="N=1"):
        call(loc, var)


def test_shape_mismatch_raises():
    loc, var = _random_predictions(2, 3, 2)
    with pytest.raises(ValueError, match="var has shape"):
        jensen_renyi_divergence(loc, var[..., :1])
    with pytest.raises(ValueError, match="target has shape"):
        prediction_error(loc, torch.zeros(2, 3))
    with pytest.raises(ValueError, match=r"\[\*batch, N, D\]"):
        disagreement(torch.zeros(5))
    with pytest.raises(ValueError, match="cov must have shape"):
        gaussian_entropy(cov=torch.zeros(2, 3, 4))
    with pytest.raises(ValueError, match="var has shape"):
        gaussian_entropy(cov=_spd(2, seed=0), var=torch.ones(3), include_aleatoric=True)


def test_non_finite_and_negative_input_raises():
    loc, var = _random_predictions(2, 3, 2)
    bad = loc.clone()
    bad[0, 1, 1] = float("nan")
    for call in (
        lambda: jensen_renyi_divergence(bad, var),
        lambda: gaussian_entropy(bad),
        lambda: disagreement(bad),
        lambda: prediction_error(bad, loc[:, 0]),
    ):
        with pytest.raises(ValueError, match="loc contains 1 non-finite"):
            call()
    bad_var = var.clone()
    bad_var[1, 0, 0] = float("inf")
    with pytest.raises(ValueError, match="var contains 1 non-finite"):
        jensen_renyi_divergence(loc, bad_var)
    with pytest.raises(ValueError, match="target contains"):
        prediction_error(loc, torch.full((2, 2), float("inf"), dtype=DTYPE))
    with pytest.raises(ValueError, match="var must be > 0"):
        jensen_renyi_divergence(loc, -var)
    with pytest.raises(ValueError, match="decay="):
        jensen_renyi_divergence(loc, var, decay=1.5)


def test_entropy_option_errors():
    loc, var = _random_predictions(2, 3, 2)
    with pytest.raises(ValueError, match="exactly one of loc"):
        gaussian_entropy()
    with pytest.raises(ValueError, match="exactly one of loc"):
        gaussian_entropy(loc, cov=_spd(2, seed=0))
    with pytest.raises(ValueError, match="include_aleatoric=False"):
        gaussian_entropy(loc, var)
    with pytest.raises(ValueError, match="needs var"):
        gaussian_entropy(loc, include_aleatoric=True)
    with pytest.raises(ValueError, match="covariance='banded'"):
        gaussian_entropy(loc, covariance="banded")
    with pytest.raises(ValueError, match="jitter=-1"):
        gaussian_entropy(loc, jitter=-1)
    with pytest.raises(ValueError, match="var must be >= 0"):
        gaussian_entropy(loc, -var, include_aleatoric=True)


def test_squash_and_registry_errors():
    with pytest.raises(ValueError, match="temperature=0"):
        squash(torch.zeros(1), temperature=0)
    with pytest.raises(ValueError, match="scale=-1"):
        make_utility("jrd", squash=True, squash_scale=-1)
    with pytest.raises(ValueError, match="'renyi'.*'jrd'"):
        make_utility("renyi")


# ---------------------------------------------------------------- modules


def _prediction_td(batch=(5,), num_members=6, dim=3, seed=15):
    loc, var = _random_predictions(*batch, num_members, dim, seed=seed)
    gen = torch.Generator().manual_seed(seed + 1)
    return TensorDict(
        {
            DELTA_LOC_KEY: loc,
            DELTA_VAR_KEY: var,
            DELTA_EPISTEMIC_COV_KEY: _spd(dim, seed=seed, batch=batch),
            DELTA_TARGET_KEY: torch.randn(*batch, dim, dtype=DTYPE, generator=gen),
        },
        batch_size=batch,
    )


@pytest.mark.parametrize(
    "name, kwargs, reference",
    [
        ("jrd", {}, lambda td: jensen_renyi_divergence(td[DELTA_LOC_KEY], td[DELTA_VAR_KEY])),
        ("jrd", {"decay": 0.1}, lambda td: jensen_renyi_divergence(
            td[DELTA_LOC_KEY], td[DELTA_VAR_KEY], decay=0.1)),
        ("entropy", {}, lambda td: gaussian_entropy(td[DELTA_LOC_KEY])),
        ("entropy", {"covariance": "full", "include_aleatoric": True}, lambda td: gaussian_entropy(
            td[DELTA_LOC_KEY], td[DELTA_VAR_KEY], covariance="full", include_aleatoric=True)),
        ("entropy", {"source": "covariance", "covariance": "full"}, lambda td: gaussian_entropy(
            cov=td[DELTA_EPISTEMIC_COV_KEY], covariance="full")),
        ("disagreement", {}, lambda td: disagreement(td[DELTA_LOC_KEY])),
        ("prediction_error", {}, lambda td: prediction_error(
            td[DELTA_LOC_KEY], td[DELTA_TARGET_KEY])),
    ],
)
@pytest.mark.parametrize("batch", [(5,), (2, 3)])
def test_modules_match_functions(name, kwargs, reference, batch):
    td = _prediction_td(batch=batch)
    module = make_utility(name, squash=False, **kwargs)
    out = module(td.clone())["utility"]
    assert out.shape == (*batch, 1)
    torch.testing.assert_close(out.squeeze(-1), reference(td))
    squashed = make_utility(name, squash=True, **kwargs)(td.clone())["utility"]
    torch.testing.assert_close(squashed, squash(out))


def test_module_classes_keys_and_errors():
    assert set(utility_names()) == {"jrd", "entropy", "mutual_information", "disagreement", "prediction_error"}
    assert isinstance(make_utility("jrd"), JensenRenyiDivergence)
    assert isinstance(make_utility("mutual_information"), MutualInformation)
    assert isinstance(make_utility("entropy"), GaussianEntropy)
    assert isinstance(make_utility("disagreement"), Disagreement)
    assert PredictionError().in_keys == [DELTA_LOC_KEY, DELTA_TARGET_KEY]
    assert GaussianEntropy(source="covariance").in_keys == [DELTA_EPISTEMIC_COV_KEY]
    module = Disagreement(loc_key="means", out_key=("next", "u"), squash=False)
    td = TensorDict({"means": torch.tensor([[1.0], [3.0]])}, batch_size=[])
    assert module(td)["next", "u"].tolist() == [1.0]
    with pytest.raises(KeyError, match="means"):
        module(TensorDict({}, batch_size=[]))
    with pytest.raises(ValueError, match="source='moments'"):
        GaussianEntropy(source="moments")


# ---------------------------------------------------------------- transform


class _PredictionEnv(EnvBase):
    """A deterministic toy env whose observations carry model-style predictions."""

    def __init__(self, *, batch_size=(), num_members=4, dim=3):
        super().__init__(batch_size=torch.Size(batch_size))
        shape = self.batch_size
        self.num_members, self.dim = num_members, dim
        self.observation_spec = Composite(
            observation=Unbounded((*shape, dim)),
            prediction=Composite(
                delta_loc=Unbounded((*shape, num_members, dim)),
                delta_var=Unbounded((*shape, num_members, dim)),
                delta_target=Unbounded((*shape, dim)),
                shape=shape,
            ),
            shape=shape,
        )
        self.action_spec = Bounded(-1.0, 1.0, (*shape, dim))
        self.reward_spec = Unbounded((*shape, 1))

    def _output(self, observation):
        spread = torch.linspace(-1.0, 1.0, self.num_members).unsqueeze(-1)
        loc = observation.unsqueeze(-2) * (1 + spread)  # members disagree more far from 0
        var = (0.05 + 0.1 * spread.square()).expand(loc.shape).clone()
        done = torch.zeros((*self.batch_size, 1), dtype=torch.bool)
        return TensorDict(
            {
                "observation": observation,
                "prediction": {
                    "delta_loc": loc,
                    "delta_var": var,
                    "delta_target": observation.sin(),
                },
                "reward": torch.zeros((*self.batch_size, 1)),
                "done": done,
                "terminated": done.clone(),
            },
            batch_size=self.batch_size,
        )

    def _reset(self, tensordict=None, **kwargs):
        out = self._output(torch.full((*self.batch_size, self.dim), 0.5))
        del out["reward"]
        return out

    def _step(self, tensordict):
        return self._output(tensordict["observation"] + tensordict["action"])

    def _set_seed(self, seed):
        return None


@pytest.mark.parametrize("batch_size", [(), (4,)])
@pytest.mark.parametrize("name", ["jrd", "entropy", "disagreement", "prediction_error"])
def test_utility_reward_in_rollout(batch_size, name):
    torch.manual_seed(0)
    module = make_utility(name)
    env = TransformedEnv(_PredictionEnv(batch_size=batch_size), UtilityReward(module))
    check_env_specs(env)
    assert env.full_reward_spec["reward"].shape == (*batch_size, 1)
    assert isinstance(env.full_reward_spec["reward"], Unbounded)
    rollout = env.rollout(5)
    reward = rollout["next", "reward"]
    assert reward.shape == (*batch_size, 5, 1)
    expected = module(rollout["next"].select(*module.in_keys))["utility"]
    torch.testing.assert_close(reward, expected)
    assert (reward != 0).any()
    assert "utility" not in rollout["next"].keys()


def test_utility_reward_new_key_and_relabel():
    module = make_utility("disagreement", squash=True)
    env = TransformedEnv(
        _PredictionEnv(batch_size=(2,)), UtilityReward(module, out_key="utility_reward")
    )
    check_env_specs(env)
    assert set(env.full_reward_spec.keys()) == {"reward", "utility_reward"}
    rollout = env.rollout(3)
    assert (rollout["next", "reward"] == 0).all()
    # Relabelling a buffer batch whose predictions sit at the root.
    batch = rollout["next"].select(DELTA_LOC_KEY).clone()
    relabel = UtilityReward(module, out_key=("next", "reward"))
    out = relabel(batch)
    torch.testing.assert_close(out["next", "reward"], rollout["next", "utility_reward"])
    with pytest.raises(KeyError, match="delta_loc"):
        relabel(TensorDict({}, batch_size=[2]))
    with pytest.raises(ValueError, match="exactly one entry"):
        UtilityReward(TensorDictModule(lambda x: (x, x), in_keys=["x"], out_keys=["a", "b"]))


def test_utility_reward_passes_a_diverged_prediction_on_as_nan_not_an_error():
    # In imagination a non-finite prediction becomes a non-finite utility that DropNonFinite
    # drops with its transition; called directly, the utility still names the bad input.
    module = make_utility("entropy", squash=True)
    rollout = TransformedEnv(_PredictionEnv(batch_size=(3,)), UtilityReward(module)).rollout(2)
    batch = rollout["next"].select(DELTA_LOC_KEY).clone()
    batch[DELTA_LOC_KEY][1, 0, 0, 0] = float("nan")  # actor 1, step 0, sample 0, feature 0
    out = UtilityReward(module, out_key="u")(batch.clone())["u"]
    assert torch.isnan(out[1, 0]).all() and torch.isfinite(out).sum() == out.numel() - 1
    with pytest.raises(ValueError, match="loc contains 1 non-finite"):
        module(batch.clone())


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_utilities_on_cuda():
    td = _prediction_td(batch=(4,)).to("cuda")
    for name in utility_names():
        out = make_utility(name)(td.clone())["utility"]
        assert out.device.type == "cuda"
        torch.testing.assert_close(out.cpu(), make_utility(name)(td.cpu().clone())["utility"])


# --- mutual information (BALD) -------------------------------------------------------------------
def test_mutual_information_is_half_log_one_plus_epistemic_over_noise_with_equal_variances():
    loc, _ = _random_predictions(5, 4, 3, seed=3)
    noise = torch.tensor([0.5, 2.0, 0.1], dtype=DTYPE)
    var = noise.expand_as(loc)
    epistemic = loc.var(-2)  # unbiased over the 4 members
    expected = 0.5 * torch.log1p(epistemic / noise).sum(-1)
    torch.testing.assert_close(mutual_information(loc, var), expected)
    assert (mutual_information(loc, var) > 0).all()
    same = loc[:, :1].expand_as(loc)
    torch.testing.assert_close(mutual_information(same, var), torch.zeros(5, dtype=DTYPE))


def test_mutual_information_with_unequal_variances_by_hand():
    loc = torch.tensor([[0.0, 1.0], [2.0, -1.0], [1.0, 0.0]], dtype=DTYPE)  # N = 3, D = 2
    var = torch.tensor([[0.5, 1.0], [1.5, 2.0], [1.0, 3.0]], dtype=DTYPE)
    epistemic = ((loc - loc.mean(0)) ** 2).sum(0) / 2
    predictive = 0.5 * torch.log(epistemic + var.mean(0)).sum()
    conditional = 0.5 * torch.log(var).sum(-1).mean()
    assert mutual_information(loc, var).item() == pytest.approx((predictive - conditional).item(), rel=1e-12)
    biased = ((loc - loc.mean(0)) ** 2).sum(0) / 3
    expected = 0.5 * torch.log(biased + var.mean(0)).sum() - conditional
    assert mutual_information(loc, var, unbiased=False).item() == pytest.approx(expected.item(), rel=1e-12)


def test_mutual_information_full_covariance_against_logdet():
    loc, var = _random_predictions(6, 8, 3, seed=4)
    dev = loc - loc.mean(-2, keepdim=True)
    cov = dev.mT @ dev / 7
    total = torch.logdet(cov + torch.diag_embed(var.mean(-2)))
    expected = 0.5 * (total - var.log().sum(-1).mean(-1))
    torch.testing.assert_close(mutual_information(loc, var, covariance="full"), expected)
    # The closed-form covariance route gives the same from the same matrix.
    torch.testing.assert_close(mutual_information(var=var, cov=cov, covariance="full"), expected)
    # Members that differ along one axis only: diagonal and full agree.
    along = torch.zeros_like(loc)
    along[..., 0] = loc[..., 0]
    torch.testing.assert_close(mutual_information(along, var, covariance="full"), mutual_information(along, var))


def test_mutual_information_refuses_bad_inputs():
    loc, var = _random_predictions(2, 3, 2)
    with pytest.raises(ValueError, match="var=None"):
        mutual_information(loc)
    with pytest.raises(ValueError, match="var must be > 0"):
        mutual_information(loc, torch.zeros_like(var))
    with pytest.raises(ValueError, match="exactly one of loc"):
        mutual_information(loc, var, cov=torch.eye(2).expand(2, 2, 2))
    with pytest.raises(ValueError, match="covariance='dense'"):
        MutualInformation(covariance="dense")


def test_mutual_information_module_reads_the_linearised_covariance():
    from torchrl_bmbrl.configs.factories import make_model, make_utility_module
    from torchrl_bmbrl.configs.recipes import load_config

    cfg = load_config("LapMCEnt", ["exploration.utility.name=mutual_information", "exploration.model.predictive=linearized",
                                   "exploration.model.hidden_sizes=[8]", "exploration.model.subnet_size=10"])
    model = make_model(cfg.exploration.model, 2, 1)
    data = TensorDict({"observation": torch.randn(40, 2), "action": torch.randn(40, 1),
                       ("next", "observation"): torch.randn(40, 2)}, [40])
    model.fit(data, epochs=1, seed=0)
    utility = make_utility_module(cfg.exploration.utility, model)
    assert utility.in_keys == [DELTA_EPISTEMIC_COV_KEY, DELTA_VAR_KEY] and utility.squash
    td = model(data[:5].select("observation", "action"))
    raw = mutual_information(var=td[DELTA_VAR_KEY], cov=td[DELTA_EPISTEMIC_COV_KEY])
    torch.testing.assert_close(utility(td)["utility"].squeeze(-1), squash(raw, scale=3.5, temperature=100.0))


def test_a_misspelt_utility_is_named_at_load():
    from torchrl_bmbrl.configs.recipes import ConfigError, load_config

    with pytest.raises(ConfigError, match="mutual_info.*mutual_information"):
        load_config("LapMCEnt", ["exploration.utility.name=mutual_info"])


def test_a_utility_modules_repr_shows_its_options_and_its_squash():
    assert "squash(scale=3.5, temperature=100.0)" in repr(make_utility("jrd"))
    assert "decay=0.1" in repr(make_utility("jrd", decay=0.1))
    text = repr(make_utility("entropy", squash=False, covariance="full"))
    assert "squash=False" in text and "covariance='full'" in text and "source='samples'" in text
    assert repr(MutualInformation(squash_temperature=10.0)).endswith("unbiased=True, squash(scale=3.5, temperature=10.0))")
