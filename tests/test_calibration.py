"""Calibration run: CSV/table/figure, per-transition errors and scores against brute force and
hand computations, per-model data, whole-test-set inference timing, stored parameters and
trapezoid areas against their closed forms, config errors before any training."""

from __future__ import annotations

import collections
import csv
import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from torchrl_bmbrl.configs.factories import make_model
from torchrl_bmbrl.experiments.calibration.command import main
from torchrl_bmbrl.experiments.calibration.measure import WARMUP_CALLS, ConfigError, collect_random_transitions, run_calibration
from torchrl_bmbrl.experiments.calibration.schema import CalibrationConfig, CalibrationModelConfig, CalibrationUtilityConfig, load_calibration_config
from torchrl_bmbrl.metrics import SparsificationCurves, ause
from torchrl_bmbrl.storage.buffers import load_buffer, new_buffer, save_buffer, transitions
from torchrl_bmbrl.utilities import functional as UF

OBS, ACT = 3, 2
N_TRAIN, N_TEST, N_BUFFER = 200, 60, 260

RECIPE = f"""
train_size: {N_TRAIN}
test_size: {N_TEST}
error_space: normalized
inference_repeats: 3
models:
  Ens:
    kind: ensemble
    num_samples: 3
    hidden_sizes: [8]
    epochs: 3
    batch_size: 64
    utilities: [{{name: jrd, decay: 0.1}}, {{name: predictive_std}}]
  Lap:
    kind: laplace
    num_samples: 4
    hidden_sizes: [8]
    subnet_size: 20
    epochs: 3
    batch_size: 64
    utilities: [{{name: entropy}}]
  Drop:
    kind: dropout
    num_samples: 4
    hidden_sizes: [8, 8]
    dropout_after: 1
    epochs: 3
    batch_size: 64
    utilities: [{{name: jrd}}, {{name: disagreement}}]
"""
EXPECTED_ROWS = [("Ens", "jrd"), ("Ens", "predictive_std"), ("Lap", "entropy"), ("Drop", "jrd"), ("Drop", "disagreement")]


def synthetic_transitions(n: int, seed: int = 0) -> TensorDict:
    """Linear dynamics whose noise grows with |s_0|, so errors vary across transitions."""
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, OBS, generator=g)
    act = torch.rand(n, ACT, generator=g) * 2 - 1
    a = torch.randn(OBS, OBS, generator=g) * 0.1
    b = torch.randn(ACT, OBS, generator=g) * 0.3
    noise = torch.randn(n, OBS, generator=g) * (0.01 + 0.2 * obs[:, :1].abs())
    return TensorDict(
        {"observation": obs, "action": act, ("next", "observation"): obs + obs @ a + act @ b + noise}, [n]
    )


def mlp_weights(sizes: list[int]) -> int:
    return sum((i + 1) * o for i, o in zip(sizes[:-1], sizes[1:]))


def save_run(run_dir, data: TensorDict):
    """A run dir that kept only its ``buffer/`` snapshot."""
    run_dir.mkdir(parents=True, exist_ok=True)
    buffer = new_buffer(data.shape[0])
    buffer.extend(data)
    save_buffer(buffer, run_dir / "buffer")
    return run_dir


def trapz(y, x):
    """NumPy's trapezoid rule (``np.trapz``, renamed ``np.trapezoid`` in NumPy 2)."""
    rule = getattr(np, "trapezoid", None) or getattr(np, "trapz")
    return float(rule(np.asarray(y, dtype=np.float64), np.asarray(x, dtype=np.float64)))


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    return save_run(tmp_path_factory.mktemp("run"), synthetic_transitions(N_BUFFER))


@pytest.fixture(scope="module")
def other_data_dir(tmp_path_factory):
    """A second run: other dynamics, and a longer buffer than the split needs."""
    return save_run(tmp_path_factory.mktemp("other_run"), synthetic_transitions(N_BUFFER + 40, seed=1))


@pytest.fixture(scope="module")
def recipe(tmp_path_factory):
    path = tmp_path_factory.mktemp("recipe") / "tiny.yaml"
    path.write_text(RECIPE)
    return path


@pytest.fixture(scope="module")
def result(recipe, data_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("out")
    cfg = load_calibration_config(recipe, [f"data={data_dir}", f"output_dir={out}"])
    return run_calibration(cfg)


@pytest.mark.slow  # a calibration of every model
def test_csv_has_one_row_per_model_and_utility_with_ause_in_range(result):
    with open(result.csv_path) as handle:
        rows = list(csv.DictReader(handle))
    assert [(r["model"], r["utility"]) for r in rows] == EXPECTED_ROWS
    for r in rows:
        errors = result.errors[r["model"]]
        unc = result.uncertainties[r["model"], r["utility"]]
        assert errors.shape == unc.shape == (N_TEST,)
        for variant in ("gustafsson", "authors"):
            value = float(r[f"ause_{variant}"])
            assert math.isfinite(value)
            # 0 is the oracle; removing the smallest errors first is the worst ranking.
            worst = ause(errors, -errors, variant=variant)
            assert -1e-12 <= value <= worst + 1e-12
            # The table's area is the curves' (trapezoid rule over the curve points).
            c = result.curves[r["model"], r["utility"]][variant]
            assert value == pytest.approx(c.ause, abs=1e-12)
            assert value == pytest.approx(ause(errors, unc, variant=variant), abs=1e-9)
        assert float(r["ause_authors"]) < 0.5
        assert float(r["train_time_s"]) > 0 and float(r["inference_time_s"]) > 0
        assert float(r["batch_inference_time_s"]) > 0
        assert int(r["inference_transitions"]) == N_TEST  # the whole test set
        assert int(r["inference_batch"]) == N_TEST  # fewer test points than the default 128
        assert (int(r["num_train"]), int(r["num_test"]), r["error_space"]) == (N_TRAIN, N_TEST, "normalized")
        assert float(r["mean_error"]) == pytest.approx(float(errors.mean()))
        assert r["data"].startswith(str(result.data_sources[r["model"]])) and "first 260 of 260" in r["data"]
    assert result.figure_path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for name in ("Ens", "Lap", "Drop", "AUSE gustafsson", "AUSE authors", "Stored (authors)", "Stored (ours)",
                 f"Inference (s/{N_TEST} test)"):
        assert name in result.table
    assert (result.output_dir / "table.txt").read_text().strip() == result.table.strip()


def test_rows_share_the_training_time_of_their_model(result):
    times = {}
    for row in result.rows:
        times.setdefault(row.model, set()).add(row.train_time_s)
    assert all(len(t) == 1 for t in times.values())


def test_errors_and_scores_match_brute_force_for_the_ensemble(result):
    # The ensemble is deterministic, so its scores can be recomputed from its members.
    model = result.models["Ens"]
    test = synthetic_transitions(N_BUFFER)[N_TRAIN:]
    with torch.no_grad():
        pred = model.predict(test["observation"], test["action"], normalized=True)
        target = model.normalize_delta(test["observation"], test["next", "observation"])
    mean = pred.loc.mean(-2)
    torch.testing.assert_close(result.errors["Ens"], (mean - target).abs().mean(-1))
    total_var = pred.loc.var(-2) + pred.var.mean(-2)  # the epistemic part over N − 1
    torch.testing.assert_close(result.uncertainties["Ens", "predictive_std"], total_var.sqrt().mean(-1))
    jrd = UF.jensen_renyi_divergence(pred.loc, pred.var, decay=0.1)
    torch.testing.assert_close(result.uncertainties["Ens", "jrd"], jrd)


def test_raw_error_space_is_the_mae_of_the_mean_next_state(recipe, data_dir, tmp_path):
    cfg = load_calibration_config(
        recipe, [f"data={data_dir}", f"output_dir={tmp_path}", "error_space=raw", "select=[Ens]"]
    )
    result = run_calibration(cfg)
    assert [(r.model, r.utility, r.error_space) for r in result.rows] == [
        ("Ens", "jrd", "raw"), ("Ens", "predictive_std", "raw")
    ]
    model = result.models["Ens"]
    test = synthetic_transitions(N_BUFFER)[N_TRAIN:]
    with torch.no_grad():
        pred = model.predict(test["observation"], test["action"])  # raw next state
        moments = model.predict_moments(test["observation"], test["action"])
    expected = (pred.loc.mean(-2) - test["next", "observation"]).abs().mean(-1)
    torch.testing.assert_close(result.errors["Ens"], expected)
    std = (torch.diagonal(moments.epistemic_cov, dim1=-2, dim2=-1) + moments.aleatoric_var).sqrt().mean(-1)
    torch.testing.assert_close(result.uncertainties["Ens", "predictive_std"], std)


def test_a_run_dir_with_a_transition_log_gives_the_same_result(recipe, result, tmp_path):
    from torchrl_bmbrl.storage.transition_log import TransitionLog

    data = synthetic_transitions(N_BUFFER)
    log = TransitionLog.create(tmp_path / "run", data[0], meta={"env": "synthetic"})
    for t in range(N_BUFFER):
        log.append(data[t])
    log.close()
    cfg = load_calibration_config(recipe, [f"data={tmp_path / 'run'}", f"output_dir={tmp_path / 'out'}", "select=[Ens]"])
    again = run_calibration(cfg)
    # Same transitions, same seed, a deterministic model: the same errors and scores.
    torch.testing.assert_close(again.errors["Ens"], result.errors["Ens"])
    torch.testing.assert_close(again.uncertainties["Ens", "jrd"], result.uncertainties["Ens", "jrd"])
    with pytest.raises(ConfigError, match="train_size=300"):
        load_calibration_config(recipe, [f"data={tmp_path / 'run'}", "train_size=300"])


def test_stored_parameters_match_the_closed_forms(result):
    stored = {row.model: row.stored_parameters for row in result.rows}
    authors = {row.model: row.stored_parameters_authors for row in result.rows}
    one_mlp = mlp_weights([OBS + ACT, 8, 2 * OBS])  # output: mean and log-variance
    assert stored["Ens"] == authors["Ens"] == 3 * one_mlp  # E · n_weights
    assert stored["Drop"] == authors["Drop"] == mlp_weights([OBS + ACT, 8, 8, 2 * OBS])  # one network
    s = 20
    assert stored["Lap"] == one_mlp + s + s * (s + 1) // 2  # weights + θ_MAP + Cholesky factor
    assert authors["Lap"] == one_mlp + s * s  # weights + the full S × S covariance
    assert stored["Lap"] == result.models["Lap"].num_stored_parameters()
    fresh = make_model(CalibrationModelConfig(kind="laplace", hidden_sizes=[8], subnet_size=s), OBS, ACT)
    assert fresh.num_stored_parameters() == stored["Lap"]
    with open(result.csv_path) as handle:
        rows = {r["model"]: r for r in csv.DictReader(handle)}
    assert (int(rows["Lap"]["stored_parameters_authors"]), int(rows["Lap"]["stored_parameters"])) == (
        one_mlp + s * s, one_mlp + s + s * (s + 1) // 2)


def test_trapezoid_ause_matches_numpy_on_a_hand_made_curve():
    n = 5
    fractions = torch.arange(n, dtype=torch.float64) / n
    model = torch.tensor([1.0, 0.9, 0.6, 0.45, 0.1], dtype=torch.float64)
    oracle = torch.tensor([1.0, 0.55, 0.3, 0.12, 0.02], dtype=torch.float64)
    authors = SparsificationCurves(fractions=fractions, model=model, oracle=oracle, variant="authors")
    expected = abs(trapz(oracle, fractions) - trapz(model, fractions))
    # By hand: dx · (Σ y − (y_0 + y_{n−1}) / 2) per curve, dx = 1/5.
    by_hand = abs(0.2 * (1.99 - 0.51) - 0.2 * (3.05 - 0.55))
    assert authors.ause == pytest.approx(expected, abs=1e-15) == pytest.approx(by_hand, abs=1e-15)
    assert authors.ause != pytest.approx(0.2 * (3.05 - 1.99))  # not the left Riemann sums
    gustafsson = SparsificationCurves(fractions=fractions, model=model, oracle=oracle, variant="gustafsson")
    assert gustafsson.ause == pytest.approx(trapz(model - oracle, fractions), abs=1e-15)


def test_each_model_uses_its_own_data(recipe, data_dir, other_data_dir, result, tmp_path):
    # No global data: Ens reads the other run, Drop the first; nothing is generated.
    cfg = load_calibration_config(recipe, [f"models.Ens.data={other_data_dir}", f"models.Drop.data={data_dir}",
                                           f"output_dir={tmp_path}", "select=[Ens,Drop]"])
    own = run_calibration(cfg)
    assert not (tmp_path / "buffer").exists()
    assert str(other_data_dir) in own.data_sources["Ens"] and "first 260 of 300" in own.data_sources["Ens"]
    assert own.data_sources["Drop"] == result.data_sources["Drop"]
    with open(own.csv_path) as handle:
        data = {r["model"]: r["data"] for r in csv.DictReader(handle)}
    assert data == own.data_sources
    assert f"data of Ens: {own.data_sources['Ens']}" in own.table
    # The deterministic ensemble: errors recomputed on the other run's test transitions, unlike
    # those of the shared run; Drop, on the shared run's data, repeats the shared result.
    model = own.models["Ens"]
    test = synthetic_transitions(N_BUFFER + 40, seed=1)[N_TRAIN:N_BUFFER]
    with torch.no_grad():
        pred = model.predict(test["observation"], test["action"], normalized=True)
        target = model.normalize_delta(test["observation"], test["next", "observation"])
    torch.testing.assert_close(own.errors["Ens"], (pred.loc.mean(-2) - target).abs().mean(-1))
    assert not torch.allclose(own.errors["Ens"], result.errors["Ens"])
    torch.testing.assert_close(own.errors["Drop"], result.errors["Drop"])
    # The global data is only the default: a model's own data wins over it.
    mixed = run_calibration(load_calibration_config(
        recipe, [f"data={data_dir}", f"models.Ens.data={other_data_dir}", f"output_dir={tmp_path / 'mixed'}",
                 "select=[Ens]", "models.Ens.utilities=[{name: predictive_std}]"]))
    torch.testing.assert_close(mixed.errors["Ens"], own.errors["Ens"])


def test_missing_or_short_model_data_names_its_key(recipe, data_dir, tmp_path):
    with pytest.raises(ConfigError, match=r"models\.Lap\.data="):
        load_calibration_config(recipe, [f"data={data_dir}", f"models.Lap.data={tmp_path / 'missing'}"])
    short = save_run(tmp_path / "short", synthetic_transitions(100))
    with pytest.raises(ConfigError, match=r"train_size=200 .*models\.Drop\.data="):
        load_calibration_config(recipe, [f"models.Drop.data={short}"])
    # A model that does not run is not read.
    cfg = load_calibration_config(recipe, [f"data={data_dir}", f"models.Lap.data={tmp_path / 'missing'}",
                                           "select=[Ens]"])
    assert cfg.models.Lap.data == str(tmp_path / "missing")


@pytest.mark.filterwarnings("ignore:uncertainties are constant")
def test_raw_error_is_a_hand_computed_mae(recipe, data_dir, tmp_path, monkeypatch):
    import torchrl_bmbrl.configs.factories as factories

    real_fit = factories.fit_model

    def fit_then_zero(model, data, cfg, **kwargs):
        out = real_fit(model, data, cfg, **kwargs)
        with torch.no_grad():
            for p in model.parameters():
                p.zero_()
        return out

    monkeypatch.setattr(factories, "fit_model", fit_then_zero)
    # An all-zero network predicts the normalised Δs 0, i.e. the training mean of Δs: raw
    # next state ŝ' = s + mean(Δs_train), for every member.
    cfg = load_calibration_config(recipe, [f"data={data_dir}", f"output_dir={tmp_path}", "error_space=raw",
                                           "select=[Ens]", "models.Ens.utilities=[{name: predictive_std}]"])
    result = run_calibration(cfg)
    data = synthetic_transitions(N_BUFFER).to(torch.float64)
    delta = data["next", "observation"] - data["observation"]
    mean_delta = delta[:N_TRAIN].mean(0)
    test = data[N_TRAIN:]
    expected = (test["observation"] + mean_delta - test["next", "observation"]).abs().mean(-1)
    torch.testing.assert_close(result.errors["Ens"].to(torch.float64), expected, atol=1e-5, rtol=1e-5)
    assert result.rows[0].mean_error == pytest.approx(float(expected.mean()), rel=1e-5)


def test_inference_time_covers_the_whole_test_set(recipe, data_dir, tmp_path, monkeypatch):
    import torchrl_bmbrl.configs.factories as builders

    calls = {"model": [], "utility": []}
    real_make_model, real_make_utility = builders.make_model, builders.make_utility_module

    def recorded(module, log):
        forward = module.forward

        def wrapper(td, *args, **kwargs):
            log.append(td.batch_size[0])
            return forward(td, *args, **kwargs)

        module.forward = wrapper
        return module

    monkeypatch.setattr(builders, "make_model", lambda *a, **k: recorded(real_make_model(*a, **k), calls["model"]))
    monkeypatch.setattr(builders, "make_utility_module",
                        lambda *a, **k: recorded(real_make_utility(*a, **k), calls["utility"]))
    repeats, batch = 3, 7
    cfg = load_calibration_config(recipe, [f"data={data_dir}", f"output_dir={tmp_path}", "select=[Ens]",
                                           "models.Ens.utilities=[{name: jrd, decay: 0.1}]",
                                           f"inference_repeats={repeats}", f"inference_batch={batch}"])
    (row,) = run_calibration(cfg).rows
    assert (row.inference_transitions, row.inference_batch) == (N_TEST, batch)
    timed = repeats + WARMUP_CALLS
    # One scoring pass, then every timed (and warm-up) call of the inference column predicts
    # and scores all test transitions; the per-batch figure, `batch` of them.
    expected = collections.Counter({N_TEST: 1 + timed, batch: timed})
    assert collections.Counter(calls["model"]) == expected
    assert collections.Counter(calls["utility"]) == expected


def test_collect_random_transitions_truncates_and_resets():
    td = collect_random_transitions("HalfCheetah-v5", 130, seed=3, episode_length=100)
    assert td["observation"].shape == (130, 17) and td["action"].shape == (130, 6)
    truncated = td["next", "truncated"].squeeze(-1)
    assert truncated.nonzero().flatten().tolist() == [99]
    continues = (td["observation"][1:] == td["next", "observation"][:-1]).all(-1)
    assert (~continues).nonzero().flatten().tolist() == [99]  # a reset only after the truncation
    assert bool((td["action"].abs() <= 1).all())
    again = collect_random_transitions("HalfCheetah-v5", 130, seed=3, episode_length=100)
    torch.testing.assert_close(again["action"], td["action"])


def test_generated_data_is_saved_and_reusable(recipe, tmp_path):
    overrides = [f"output_dir={tmp_path}", "train_size=80", "test_size=20", "select=[Ens]",
                 "models.Ens.utilities=[{name: predictive_std}]", "env=HalfCheetah-v5"]
    result = run_calibration(load_calibration_config(recipe, overrides))
    assert "random-action" in result.data_source
    saved = transitions(load_buffer(tmp_path / "buffer", 100))
    assert saved["observation"].shape == (100, 17)
    # Reusing the saved buffer reproduces the errors (the ensemble is deterministic).
    again = run_calibration(load_calibration_config(recipe, [*overrides, f"data={tmp_path / 'buffer'}",
                                                             f"output_dir={tmp_path / 'again'}"]))
    torch.testing.assert_close(again.errors["Ens"], result.errors["Ens"])


@pytest.mark.parametrize(
    "override, key",
    [
        ("models.Ens.epoch=3", "models.Ens.epoch"),
        ("colour=red", "colour"),
        ("test_size=1", "test_size"),
        ("train_size=1", "train_size"),
        ("train_size=250", "train_size"),  # 250 + 60 > 260 transitions in the buffer
        ("models.Ens.utilities.0.name=jrdx", "models.Ens.utilities.0.name"),
        ("models.Ens.utilities.0.name=prediction_error", "models.Ens.utilities.0.name"),
        ("models.Drop.utilities.1.name=jrd", "models.Drop.utilities.1.label"),
        ("models.Lap.kind=gp", "models.Lap.kind"),
        ("error_space=log", "error_space"),
        ("select=[Nope]", "select"),
        ("inference_batch=abc", "inference_batch"),
        ("num_threads=0", "num_threads"),
    ],
)
def test_config_errors_name_the_key(recipe, data_dir, override, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        load_calibration_config(recipe, [f"data={data_dir}", override])


def test_bad_data_path_is_a_config_error(recipe, tmp_path):
    with pytest.raises(ConfigError, match="data="):
        load_calibration_config(recipe, [f"data={tmp_path / 'missing'}"])


def test_run_fails_before_training(monkeypatch, data_dir, tmp_path):
    import torchrl_bmbrl.configs.factories as factories

    def no_fit(*args, **kwargs):
        raise AssertionError("training started")

    monkeypatch.setattr(factories, "fit_model", no_fit)
    small = CalibrationModelConfig(kind="laplace", hidden_sizes=[4], epochs=1,
                                   utilities=[CalibrationUtilityConfig(name="entropy")])
    too_short = CalibrationConfig(data=str(data_dir), train_size=250, test_size=60, models={"L": small},
                                  output_dir=str(tmp_path))
    with pytest.raises(ConfigError, match="train_size"):
        run_calibration(too_short)
    # The subnet is larger than the network: found when the models are built, before any fit.
    too_big = CalibrationConfig(data=str(data_dir), train_size=100, test_size=60, output_dir=str(tmp_path),
                                models={"L": CalibrationModelConfig(kind="laplace", hidden_sizes=[4], subnet_size=10_000)})
    with pytest.raises(ConfigError, match="models.L.*subnet_size"):
        run_calibration(too_big)
    # A missing per-model run dir, when the global data exists.
    missing = CalibrationConfig(data=str(data_dir), train_size=100, test_size=60, output_dir=str(tmp_path),
                                models={"L": small, "M": CalibrationModelConfig(data=str(tmp_path / "nope"))})
    with pytest.raises(ConfigError, match=r"models\.M\.data="):
        run_calibration(missing)


def test_main_prints_the_table_and_outputs(recipe, data_dir, tmp_path, capsys):
    threads = torch.get_num_threads()
    rc = main([str(recipe), f"data={data_dir}", f"output_dir={tmp_path}", "select=[Drop]", "num_threads=1"])
    out = capsys.readouterr().out
    assert rc == 0
    assert torch.get_num_threads() == threads  # restored after the run
    assert "Drop" in out and "disagreement" in out and "Ens" not in out
    assert str(tmp_path / "calibration.csv") in out and str(tmp_path / "sparsification.png") in out
    assert main([str(recipe), "test_size=1"]) == 2
    assert "test_size=1" in capsys.readouterr().err


def test_shipped_recipes_load():
    assert CalibrationConfig().error_space == "raw"
    paper = load_calibration_config("calibration_paper", ["device=cpu"])
    assert (paper.train_size, paper.test_size, paper.error_space) == (18_000, 2_000, "raw")
    kinds = {name: (m.kind, m.num_samples, list(m.hidden_sizes), [u.name for u in m.utilities])
             for name, m in paper.models.items()}
    assert kinds == {
        "MAX": ("ensemble", 32, [512] * 4, ["jrd", "predictive_std"]),
        "LapMCEnt": ("laplace", 32, [512] * 4, ["entropy", "predictive_std"]),
        "MCDropRenyi": ("dropout", 32, [512] * 4, ["jrd", "predictive_std"]),
    }
    assert paper.models.LapMCEnt.subnet_size == 1000
    assert all(m.epochs == 200 and m.data is None for m in paper.models.values())
    quick = load_calibration_config("calibration_quick")
    assert quick.device == "cpu" and quick.data is None and quick.error_space == "raw"
    assert quick.train_size + quick.test_size <= 5000
    for recipe in (paper, quick):
        # The method recipes' settings.
        assert [u.decay for m in recipe.models.values() for u in m.utilities if u.name == "jrd"] == [0.1, 0.1]
        assert recipe.models.LapMCEnt.noise_multiplier == 5.0
        assert recipe.models.MCDropRenyi.dropout_after is None  # after the third hidden layer
        assert make_model(recipe.models.MCDropRenyi, 17, 6).dropout_after == 3
    with pytest.raises(ConfigError, match="Unknown calibration recipe"):
        load_calibration_config("quickstart")


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_run_on_cuda(recipe, data_dir, tmp_path):
    cfg = load_calibration_config(recipe, [f"data={data_dir}", f"output_dir={tmp_path}", "device=cuda"])
    result = run_calibration(cfg)
    assert [(r.model, r.utility) for r in result.rows] == EXPECTED_ROWS
    assert all(m.device.type == "cuda" for m in result.models.values())
    assert all(math.isfinite(r.ause_gustafsson) and math.isfinite(r.ause_authors) for r in result.rows)
    assert all(r.inference_time_s > 0 for r in result.rows)
