"""Sparsification curves and AUSE: hand-computed values, expectations, invariants, errors."""

import math
import warnings

import numpy as np
import pytest
import torch

from torchrl_bmbrl.metrics import SparsificationCurves, ause, sparsification_curves

VARIANTS = ["gustafsson", "authors"]

# The 5-point example of the hand computations below.
ERRORS_5 = [0.1, 0.4, 0.2, 0.5, 0.3]
UNCERTAINTIES_5 = [0.3, 0.1, 0.2, 0.5, 0.4]  # removal order by uncertainty: 3, 4, 0, 2, 1
E5 = torch.tensor(ERRORS_5, dtype=torch.float64)
U5 = torch.tensor(UNCERTAINTIES_5, dtype=torch.float64)
F64 = torch.float64


def _random_data(n, seed):
    gen = torch.Generator().manual_seed(seed)
    errors = torch.rand(n, generator=gen, dtype=torch.float64) ** 2
    uncertainties = errors + 0.3 * torch.randn(n, generator=gen, dtype=torch.float64)
    return errors, uncertainties


def _brute_force_gustafsson(errors, uncertainties, num_fractions=100, *, keep_floor=False):
    """Gustafsson et al.'s definition, point set by point set, in numpy.

    ``keep_floor`` keeps ⌊(1 − f)·n⌋ points, as their code does, instead of removing ⌊f·n⌋.
    """
    errors, uncertainties = np.asarray(errors, float), np.asarray(uncertainties, float)
    n = len(errors)
    by_uncertainty = np.argsort(-uncertainties, kind="stable")
    by_error = np.argsort(-errors, kind="stable")
    rmse = lambda e: np.sqrt(np.mean(e**2))  # noqa: E731
    model, oracle = [], []
    for k in range(num_fractions):
        removed = n - (n * (num_fractions - k)) // num_fractions if keep_floor else (
            k * n // num_fractions
        )
        model.append(rmse(errors[by_uncertainty[removed:]]) / rmse(errors))
        oracle.append(rmse(errors[by_error[removed:]]) / rmse(errors))
    fractions = np.arange(num_fractions) / num_fractions
    return np.trapezoid(np.array(model) - np.array(oracle), fractions)


def test_five_point_example_authors():
    # Σ e = 1.5, so w = [1, 4, 2, 5, 3] / 15.
    # Model (remove by uncertainty: points 3, 4, 0, 2, 1, i.e. w = 5, 3, 1, 2, 4 fifteenths):
    #   S_k = 15, 10, 7, 6, 4 (/15)  ->  trapezoid area = (42 − (15 + 4)/2)/15 / 5 = 32.5/75.
    # Oracle (remove by error: w = 5, 4, 3, 2, 1):
    #   S_k = 15, 10, 6, 3, 1 (/15)  ->  trapezoid area = (35 − (15 + 1)/2)/15 / 5 = 27/75.
    # AUSE = |27/75 − 32.5/75| = 11/150, as np.trapz computes it.
    curves = sparsification_curves(
        E5, U5, variant="authors"
    )
    torch.testing.assert_close(curves.fractions, torch.tensor([0, 0.2, 0.4, 0.6, 0.8], dtype=F64))
    torch.testing.assert_close(curves.model, torch.tensor([15, 10, 7, 6, 4], dtype=F64) / 15)
    torch.testing.assert_close(curves.oracle, torch.tensor([15, 10, 6, 3, 1], dtype=F64) / 15)
    assert ause(E5, U5, variant="authors") == pytest.approx(11 / 150, abs=1e-12)
    dx = 1 / 5
    expected = abs(np.trapezoid(curves.oracle.numpy(), dx=dx) - np.trapezoid(curves.model.numpy(), dx=dx))
    assert ause(E5, U5, variant="authors") == pytest.approx(expected, abs=1e-12)


def test_five_point_example_gustafsson_five_fractions():
    # K = 5 fractions (0, .2, .4, .6, .8) remove k = 0..4 points. e² = [.01, .16, .04, .25, .09],
    # full MSE = .55 / 5 = .11.
    # Model kept MSE: all .11; w/o pt 3: .30/4 = .075; w/o 3,4: .21/3 = .07; w/o 3,4,0: .20/2 = .10;
    #   w/o 3,4,0,2: .16  ->  normalised sqrt(1), sqrt(15/22), sqrt(7/11), sqrt(10/11), sqrt(16/11).
    # Oracle kept MSE: .11; .075; .14/3; .05/2; .01
    #   ->  sqrt(1), sqrt(15/22), sqrt(14/33), sqrt(5/22), sqrt(1/11).
    # Trapezoid, df = .2: .2 · (d0/2 + d1 + d2 + d3 + d4/2) with d0 = d1 = 0.
    model = [1, math.sqrt(15 / 22), math.sqrt(7 / 11), math.sqrt(10 / 11), math.sqrt(16 / 11)]
    oracle = [1, math.sqrt(15 / 22), math.sqrt(14 / 33), math.sqrt(5 / 22), math.sqrt(1 / 11)]
    d = [m - o for m, o in zip(model, oracle)]
    expected = 0.2 * (d[2] + d[3] + d[4] / 2)  # ≈ 0.215077
    curves = sparsification_curves(
        np.array(ERRORS_5), np.array(UNCERTAINTIES_5), num_fractions=5
    )
    np.testing.assert_allclose(curves.model.numpy(), model, atol=1e-12)
    np.testing.assert_allclose(curves.oracle.numpy(), oracle, atol=1e-12)
    assert curves.ause == pytest.approx(expected, abs=1e-12)
    assert expected == pytest.approx(0.215077, abs=1e-6)


def test_five_point_example_gustafsson_default_fractions():
    # K = 100: f_k = k/100 removes ⌊5k/100⌋ = k // 20 points, so the difference d(f) is a step
    # function: 0 on k < 40, then d2, d3, d4 (above) on blocks of 20. The trapezoid over the
    # 100 grid points is 0.01 · (Σ_k d_k − (d_0 + d_99)/2)
    #                  = 0.01 · (20 (d2 + d3 + d4) − d4 / 2).
    d2 = math.sqrt(7 / 11) - math.sqrt(14 / 33)
    d3 = math.sqrt(10 / 11) - math.sqrt(5 / 22)
    d4 = math.sqrt(16 / 11) - math.sqrt(1 / 11)
    expected = 0.01 * (20 * (d2 + d3 + d4) - d4 / 2)
    assert ause(E5, U5) == pytest.approx(
        expected, abs=1e-12
    )


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_gustafsson_matches_brute_force(seed):
    errors, uncertainties = _random_data(137, seed)
    assert ause(errors, uncertainties) == pytest.approx(
        _brute_force_gustafsson(errors.numpy(), uncertainties.numpy()), abs=1e-12
    )


def test_gustafsson_matches_their_rounding_when_n_is_a_multiple_of_k():
    # Their code keeps int((1 − f)·n) points; with n a multiple of K both roundings agree.
    errors, uncertainties = _random_data(300, 3)
    expected = _brute_force_gustafsson(errors.numpy(), uncertainties.numpy(), keep_floor=True)
    assert ause(errors, uncertainties) == pytest.approx(expected, abs=1e-12)
    errors, uncertainties = _random_data(137, 3)  # otherwise they differ slightly
    expected = _brute_force_gustafsson(errors.numpy(), uncertainties.numpy(), keep_floor=True)
    assert ause(errors, uncertainties) != pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize("variant", VARIANTS)
def test_zero_for_a_perfect_ranking(variant):
    errors, _ = _random_data(300, 3)
    errors[::7] = errors[0]  # ties in the error, ranked alike by a monotone uncertainty
    for uncertainties in (errors, 2 * errors + 1, torch.exp(errors)):
        curves = sparsification_curves(errors, uncertainties, variant=variant)
        torch.testing.assert_close(curves.model, curves.oracle, rtol=0, atol=0)
        assert curves.ause == 0.0


def test_random_ranking_authors_expectation():
    # Removing k random points keeps on average (n − k)/n of the total error, so
    # E[model area] = (1/n) (Σ_{k=0}^{n−1} (n − k)/n − (1 + 1/n)/2) (trapezoid rule), and since
    # the oracle curve is never above the model's, E[AUSE] = E[model area] − area(oracle).
    n, trials = 60, 3000
    errors, _ = _random_data(n, 4)
    gen = torch.Generator().manual_seed(5)
    values, model_curves = [], []
    for _ in range(trials):
        curves = sparsification_curves(
            errors, torch.rand(n, generator=gen, dtype=torch.float64), variant="authors"
        )
        values.append(curves.ause)
        model_curves.append(curves.model)
    oracle_area = float(np.trapezoid(curves.oracle.numpy(), dx=1 / n))
    expected = (n + 1) / (2 * n) - (1 + 1 / n) / (2 * n) - oracle_area
    values = np.array(values)
    standard_error = values.std() / math.sqrt(trials)
    assert abs(values.mean() - expected) < 4 * standard_error
    mean_curve = torch.stack(model_curves).mean(0)
    torch.testing.assert_close(
        mean_curve, (n - torch.arange(n, dtype=torch.float64)) / n, atol=0.02, rtol=0
    )


def test_random_ranking_gustafsson_expectation():
    # A random kept subset has E[mean e²] = mean e², so E[model_k²] = 1 at every fraction;
    # by Jensen E[model_k] <= 1, so E[AUSE] <= ∫ (1 − oracle) df.
    n, trials = 80, 2000
    errors, _ = _random_data(n, 6)
    gen = torch.Generator().manual_seed(7)
    values, squared = [], []
    for _ in range(trials):
        curves = sparsification_curves(errors, torch.rand(n, generator=gen, dtype=torch.float64))
        values.append(curves.ause)
        squared.append(curves.model.square())
    squared = torch.stack(squared)
    standard_error = squared.std(0) / math.sqrt(trials)
    assert ((squared.mean(0) - 1).abs() <= 4 * standard_error + 1e-12).all()
    bound = float(torch.trapezoid(1 - curves.oracle, curves.fractions))
    assert np.mean(values) < bound
    assert np.mean(values) > 0.8 * bound  # the Jensen gap is small except at the last steps


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("seed", [8, 9])
def test_curve_invariants(variant, seed):
    errors, uncertainties = _random_data(257, seed)
    curves = sparsification_curves(errors, uncertainties, variant=variant)
    assert isinstance(curves, SparsificationCurves) and curves.variant == variant
    assert curves.model[0] == pytest.approx(1.0) and curves.oracle[0] == pytest.approx(1.0)
    assert (curves.oracle[1:] <= curves.oracle[:-1] + 1e-12).all()  # monotone non-increasing
    if variant == "authors":  # errors >= 0, so removing points never adds error share
        assert (curves.model[1:] <= curves.model[:-1] + 1e-12).all()
        assert curves.fractions.numel() == 257
    else:
        assert curves.fractions.numel() == 100
        assert curves.fractions[-1] == pytest.approx(0.99)
    assert (curves.model >= curves.oracle - 1e-12).all()  # the oracle is the best ranking
    assert curves.ause > 0


def test_gustafsson_model_curve_need_not_be_monotone():
    # In the 5-point example the normalised RMSE rises after step 2 (sqrt(7/11) < sqrt(10/11)).
    curves = sparsification_curves(
        E5, U5, num_fractions=5
    )
    assert curves.model[3] > curves.model[2]


@pytest.mark.parametrize("variant", VARIANTS)
def test_invariances_and_input_types(variant):
    errors, uncertainties = _random_data(50, 10)
    reference = ause(errors, uncertainties, variant=variant)
    # Ranking only: any increasing map of the uncertainty; the curves are normalised.
    assert ause(3 * errors, torch.exp(uncertainties), variant=variant) == pytest.approx(
        reference, abs=1e-12
    )
    assert ause(errors.numpy(), uncertainties.numpy(), variant=variant) == reference
    assert ause(errors.float(), uncertainties.float(), variant=variant) == pytest.approx(
        reference, abs=1e-6
    )


@pytest.mark.parametrize("variant", VARIANTS)
def test_ties_are_broken_by_input_order(variant):
    errors = torch.tensor([0.1, 0.9, 0.5, 0.3])
    tied = torch.tensor([1.0, 1.0, 0.0, 0.0])  # removes 0, 1 (tie: first listed first), 2, 3
    positional = torch.tensor([4.0, 3.0, 2.0, 1.0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        got = sparsification_curves(errors, tied, variant=variant, num_fractions=None)
    expected = sparsification_curves(errors, positional, variant=variant)
    torch.testing.assert_close(got.model, expected.model)
    # Swapping the tied points changes which is removed first, hence the curve.
    swapped = sparsification_curves(errors[[1, 0, 2, 3]], tied, variant=variant)
    assert not torch.equal(swapped.model, got.model)


def test_many_ties_follow_a_stable_sort():
    errors, _ = _random_data(500, 11)
    gen = torch.Generator().manual_seed(12)
    tied = torch.randint(0, 4, (500,), generator=gen).double()  # 4 values, ~125 ties each
    order = np.argsort(-tied.numpy(), kind="stable")
    weights = (errors / errors.sum()).numpy()[order]
    expected = np.cumsum(weights[::-1])[::-1]  # weight left after removing the first k
    curves = sparsification_curves(errors, tied, variant="authors")
    np.testing.assert_allclose(curves.model.numpy(), expected, atol=1e-12)


@pytest.mark.parametrize("variant", VARIANTS)
def test_constant_uncertainty_warns_and_removes_in_input_order(variant):
    errors = torch.tensor([0.2, 0.8, 0.4, 0.6])
    with pytest.warns(UserWarning, match="constant"):
        curves = sparsification_curves(errors, torch.full((4,), 0.5), variant=variant)
    in_order = sparsification_curves(errors, torch.tensor([4.0, 3.0, 2.0, 1.0]), variant=variant)
    torch.testing.assert_close(curves.model, in_order.model)
    if variant == "authors":  # S_k = suffix sums of w = [.1, .4, .2, .3] in input order
        expected = torch.tensor([1.0, 0.9, 0.5, 0.3], dtype=F64)
        torch.testing.assert_close(curves.model, expected)


def test_bad_inputs_raise():
    good = torch.tensor([0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match="same length, got 3 and 2"):
        ause(good, good[:2])
    with pytest.raises(ValueError, match="errors contains 1 non-finite"):
        ause(torch.tensor([0.1, float("nan"), 0.3]), good)
    with pytest.raises(ValueError, match="uncertainties contains 1 non-finite"):
        ause(good, torch.tensor([0.1, float("inf"), 0.3]))
    with pytest.raises(ValueError, match="at least 2 points, got n=1"):
        ause(good[:1], good[:1])
    with pytest.raises(ValueError, match="at least 2 points, got n=0"):
        ause(good[:0], good[:0])
    with pytest.raises(ValueError, match=r"1-D.*\(3, 1\)"):
        ause(good[:, None], good[:, None])
    with pytest.raises(ValueError, match="errors must be >= 0"):
        ause(-good, good)
    with pytest.raises(ValueError, match="all zero"):
        ause(torch.zeros(3), good)
    with pytest.raises(ValueError, match="variant='gustaffson'"):
        ause(good, good, variant="gustaffson")
    with pytest.raises(ValueError, match="num_fractions=10 was given"):
        ause(good, good, variant="authors", num_fractions=10)
    with pytest.raises(ValueError, match="num_fractions=1"):
        ause(good, good, num_fractions=1)
    with pytest.raises(TypeError, match="list"):
        ause([0.1, 0.2], [0.1, 0.2])


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
@pytest.mark.parametrize("variant", VARIANTS)
def test_metrics_on_cuda(variant):
    errors, uncertainties = _random_data(500, 13)
    curves = sparsification_curves(errors.cuda(), uncertainties.cuda(), variant=variant)
    assert curves.model.device.type == "cuda"
    assert curves.ause == pytest.approx(ause(errors, uncertainties, variant=variant), abs=1e-12)
