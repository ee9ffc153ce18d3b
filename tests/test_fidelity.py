"""The authors' algorithm (docs/fidelity.md): one test per behaviour of issue 9."""

import math

import pytest
import torch
import yaml
from tensordict import TensorDict

from torchrl_bmbrl.agents.sac import SACAgent
from torchrl_bmbrl.cli import main as cli
from torchrl_bmbrl.configs.factories import make_utility_module
from torchrl_bmbrl.configs.recipes import comparison_configs, load_config
from torchrl_bmbrl.configs.schema import MODEL_CONFIGS
from torchrl_bmbrl.envs.bayesian_model_env import BayesianModelEnv
from torchrl_bmbrl.envs.tasks import get_task
from torchrl_bmbrl.models import DeepEnsemble, MCDropout
from torchrl_bmbrl.models.base import BayesianWorldModel
from torchrl_bmbrl.models.laplace import SubnetLaplace
from torchrl_bmbrl.objectives import WorldModelLoss
from torchrl_bmbrl.pipelines import evaluation as evaluation_module
from torchrl_bmbrl.pipelines.evaluation import EvaluationRun, evaluation_model_config
from torchrl_bmbrl.pipelines.exploration import ExplorationRun
from torchrl_bmbrl.solvers import sac as sac_solver_module
from torchrl_bmbrl.solvers.exploration import ExplorationSolver
from torchrl_bmbrl.storage.buffers import load_buffer, transitions
from torchrl_bmbrl.storage.results import HYPERPARAMETERS_CSV, format_table, read_rows, summarize
from torchrl_bmbrl.trainers.in_model import make_agent, relabel

TINY_MODEL = ["hidden_sizes=[16,16]", "num_samples=4", "epochs=3", "batch_size=64", "subnet_size=20"]
TINY_POLICY = ["episodes=2", "horizon=4", "num_actors=6", "warmup_episodes=1", "reactive_updates=3",
               "sac.hidden_sizes=[16]", "sac.batch_size=16"]


def tiny(tmp_path, *extra, kind="ensemble", steps=40, episode_length=25):
    return load_config("quickstart", [
        f"run_dir={tmp_path}", "progress=false", "logger=none", f"exploration.steps={steps}",
        "exploration.warmup_steps=20", "exploration.replan_every=10", "exploration.save_every=10",
        f"exploration.episode_length={episode_length}", f"exploration.model.kind={kind}",
        f"evaluation.steps=[{steps}]", "evaluation.episodes=2", "evaluation.epochs=3",
        "evaluation.tasks=[halfcheetah-running]",
        # The authors' evaluation, which these tests pin: each method's own model, the in-model SAC.
        "evaluation.model=method", "evaluation.solver.kind=sac", "evaluation.solver.penalty=0.0",
        "evaluation.min_updates=null",
        *(f"exploration.model.{o}" for o in TINY_MODEL), *(f"evaluation.ensemble.{o}" for o in TINY_MODEL),
        *(f"exploration.policy.{o}" for o in TINY_POLICY), *(f"evaluation.policy.{o}" for o in TINY_POLICY),
        *extra,
    ])


@pytest.fixture
def imagined_resets(monkeypatch):
    """Records the observations every imagined reset hands to the actors."""
    record = []
    original = BayesianModelEnv._reset

    def recording(self, tensordict=None, **kwargs):
        out = original(self, tensordict, **kwargs)
        record.append(out["observation"].clone())
        return out

    monkeypatch.setattr(BayesianModelEnv, "_reset", recording)
    return record


@pytest.fixture
def plans(monkeypatch, imagined_resets):
    """Records, per fresh exploration agent: the step, the real state it plans for, the imagined
    start states of its training and the agent."""
    record = []
    original = ExplorationSolver.train

    def recording(self, model, task, *, start_state, data, **kwargs):
        before = len(imagined_resets)
        agent = original(self, model, task, start_state=start_state, data=data, **kwargs)
        utility_of_real = relabel(model, task.utility, data)["next", "reward"]
        record.append({"step": task.step, "observation": start_state.clone(), "resets": imagined_resets[before:],
                       "agent": agent, "utility": utility_of_real})
        return agent

    monkeypatch.setattr(ExplorationSolver, "train", recording)
    return record


# 1. Start states -------------------------------------------------------------------------
def test_every_imagined_actor_starts_from_the_current_real_state(tmp_path, plans):
    ExplorationRun(tiny(tmp_path, steps=40)).run()
    real = transitions(load_buffer(tmp_path))
    assert plans, "no re-plan happened"
    for plan in plans:
        # The state the fresh policy acts in first is the real observation logged at that step.
        torch.testing.assert_close(plan["observation"], real["observation"][plan["step"]], rtol=0, atol=0)
        # 1 random + 2 policy episodes, each reset at its start (and auto-reset at its horizon).
        assert len(plan["resets"]) >= 3
        for states in plan["resets"]:
            assert states.shape == (6, real["observation"].shape[-1])
            assert torch.equal(states, plan["observation"].expand_as(states))


def test_buffer_start_states_draw_from_the_real_buffer(tmp_path, plans):
    ExplorationRun(tiny(tmp_path, "exploration.policy.start_states=buffer", steps=30)).run()
    real = transitions(load_buffer(tmp_path))
    for plan in plans:
        pool = real["observation"][: plan["step"]]
        for states in plan["resets"]:
            assert (torch.cdist(states, pool).min(-1).values < 1e-6).all()
            assert not torch.equal(states, plan["observation"].expand_as(states))


def test_evaluation_actors_start_from_the_real_episode_reset_state(tmp_path, monkeypatch, imagined_resets):
    cfg = tiny(tmp_path, steps=30)
    ExplorationRun(cfg).run()
    imagined_resets.clear()
    episodes = []
    original = evaluation_module.run_real_episode

    def recording(env, policy, task, *, device, tensordict=None):
        episodes.append({"reset": tensordict["observation"].clone(), "imagined": list(imagined_resets)})
        imagined_resets.clear()
        return original(env, policy, task, device=device, tensordict=tensordict)

    monkeypatch.setattr(evaluation_module, "run_real_episode", recording)
    EvaluationRun(cfg).run()
    assert len(episodes) == 2
    assert not torch.equal(episodes[0]["reset"], episodes[1]["reset"])
    for episode in episodes:
        assert len(episode["imagined"]) >= 3
        for states in episode["imagined"]:
            assert torch.equal(states, episode["reset"].expand_as(states))


# 2. Fresh agents ---------------------------------------------------------------------------
def test_a_fresh_agent_after_every_refit_and_every_real_episode_end(tmp_path, plans, monkeypatch):
    refits = []
    original = ExplorationSolver.fit

    def recording(self, model, data, *, seed, step):
        refits.append(step)
        assert len(data) == step  # on all real data
        return original(self, model, data, seed=seed, step=step)

    monkeypatch.setattr(ExplorationSolver, "fit", recording)
    # Warm-up 20, refits every 10; real episodes of 15 steps end after steps 15, 30 and 45.
    ExplorationRun(tiny(tmp_path, steps=50, episode_length=15)).run()
    assert refits == [20, 30, 40]
    # Episode ends at 30 coincides with a refit: one fresh agent there.
    assert [p["step"] for p in plans] == [20, 30, 40, 45]
    assert len({id(p["agent"]) for p in plans}) == len(plans)


# 3. Active mode order, reactive mode --------------------------------------------------------
@pytest.fixture
def updates(monkeypatch):
    """Records the replay of every SAC update: its size and its rewards."""
    record = []
    original = SACAgent.optimize

    def recording(self, batch):
        storage = self.replay_buffer.storage
        n = len(self.replay_buffer)
        record.append({"agent": id(self), "size": n, "reward": storage[:n]["next", self.reward_key].clone()})
        return original(self, batch)

    monkeypatch.setattr(SACAgent, "optimize", recording)
    return record


def test_active_agent_trains_on_relabelled_real_data_then_only_on_imagined_data(tmp_path, updates, plans):
    cfg = tiny(tmp_path, steps=21)
    ExplorationRun(cfg).run()
    assert [p["step"] for p in plans] == [20]
    reactive, imagined = updates[:3], updates[3:]
    # Reactive updates: the replay holds exactly the 20 real transitions relabelled by the utility.
    assert all(u["size"] == 20 for u in reactive)
    torch.testing.assert_close(reactive[0]["reward"], plans[0]["utility"])
    assert plans[0]["utility"].std() > 0
    # Then the replay is emptied. The policy is frozen for a whole imagined episode and the
    # updates follow it (the authors' SAC.episode): the first imagined update sees the random
    # warm-up episode and the first policy episode (4 steps x 6 actors each), nothing real.
    assert imagined[0]["size"] == (4 + 4) * 6
    assert [u["size"] for u in imagined] == [(4 + 4) * 6] * 4 + [(4 + 8) * 6] * 4
    assert len(imagined) == 2 * 4


def test_keep_replay_option_keeps_the_real_data(tmp_path, updates):
    ExplorationRun(tiny(tmp_path, "exploration.policy.reset_replay=false", steps=21)).run()
    assert updates[3]["size"] == 20 + (4 + 4) * 6


def test_reactive_mode_builds_a_new_agent_per_replan_with_only_reactive_updates(tmp_path, updates, plans):
    cfg = tiny(tmp_path, "exploration.mode=reactive", "exploration.utility.name=prediction_error", steps=45)
    ExplorationRun(cfg).run()
    steps = [p["step"] for p in plans]
    assert steps == [20, 25, 30, 40]  # refits at 20, 30, 40; an episode ends after step 25
    assert len({id(p["agent"]) for p in plans}) == len(plans)
    assert all(p["resets"] == [] for p in plans)  # never imagines
    per_agent = {}
    for u in updates:
        per_agent.setdefault(u["agent"], []).append(u["size"])
    # 3 reactive updates each, on all the real transitions of that step.
    assert sorted(per_agent.values()) == sorted([[s] * 3 for s in steps])


# 4. Evaluation per real episode ---------------------------------------------------------------
def test_evaluation_agent_prefills_task_rewards_and_keeps_its_replay(tmp_path, updates, monkeypatch):
    cfg = tiny(tmp_path, steps=30)
    ExplorationRun(cfg).run()
    updates.clear()
    agents = []
    # The evaluation's default solver (`sac`) trains each task agent with train_in_model.
    original = sac_solver_module.train_in_model

    def recording(*args, **kwargs):
        agent, stats = original(*args, **kwargs)
        agents.append(agent)
        return agent, stats

    monkeypatch.setattr(sac_solver_module, "train_in_model", recording)
    EvaluationRun(cfg).run()
    real = transitions(load_buffer(tmp_path))[:30]
    task = get_task("halfcheetah-running")
    expected = task.reward(real["observation"], real["action"], real["next", "observation"]).unsqueeze(-1)
    assert len(agents) == 2 and agents[0] is not agents[1]
    for agent in agents:
        first = [u for u in updates if u["agent"] == id(agent)]
        assert len(first) == 3 + 2 * 4
        assert all(u["size"] == 30 for u in first[:3])
        torch.testing.assert_close(first[0]["reward"], expected.to(first[0]["reward"].dtype))
        # Kept: the real transitions stay in front of the imagined ones, none overwritten.
        assert first[3]["size"] == 30 + (4 + 4) * 6
        assert len(agent.replay_buffer) == 30 + 3 * 4 * 6
        torch.testing.assert_close(agent.replay_buffer.storage[:30]["next", "reward"], first[0]["reward"])


# 5. Per-method settings, resolved through `bmbrl config` --------------------------------------
def resolved(capsys, recipe, *overrides):
    assert cli(["config", recipe, *overrides]) == 0
    return yaml.safe_load(capsys.readouterr().out)


EXPECTED = {
    "LapMCEnt": {"model": {"kind": "laplace", "activation": "silu", "objective": "nll", "noise_multiplier": 5.0},
                 "utility": {"name": "entropy"}, "sampling": "moments"},
    "LapLinEnt": {"model": {"kind": "laplace", "predictive": "linearized", "noise_multiplier": 5.0},
                  "utility": {"name": "entropy", "covariance": "full"}, "sampling": "moments"},
    "LapMCRenyi": {"model": {"kind": "laplace", "activation": "relu", "objective": "map", "noise_multiplier": 5.0},
                   "utility": {"name": "jrd", "decay": 0.1}, "sampling": "ts1"},
    "MCDropEnt": {"model": {"kind": "dropout", "dropout_after": 3, "dropout": 0.25}, "utility": {"name": "entropy"},
                  "sampling": "moments"},
    "MCDropRenyi": {"model": {"kind": "dropout", "dropout_after": 3}, "utility": {"name": "jrd", "decay": 0.1},
                    "sampling": "ts1"},
    "MAX": {"model": {"kind": "ensemble"}, "utility": {"name": "jrd", "decay": 0.1}, "sampling": "ts1"},
    "EnsEnt": {"model": {"kind": "ensemble"}, "utility": {"name": "entropy"}, "sampling": "moments"},
    "PERX": {"model": {"kind": "ensemble"}, "utility": {"name": "prediction_error", "error_space": "state"},
             "sampling": "ts1", "alpha": 0.02, "mode": "reactive"},
}


@pytest.mark.parametrize("recipe", sorted(EXPECTED))
@pytest.mark.slow  # every recipe resolved and built at the paper scale
def test_each_recipe_resolves_to_the_authors_settings(capsys, recipe):
    for prefix in ("", "Panda_"):
        cfg = resolved(capsys, recipe, *(["env=panda"] if prefix else []))
        ex, ev, want = cfg["exploration"], cfg["evaluation"], EXPECTED[recipe]
        for key, value in want["model"].items():
            assert ex["model"][key] == value, (prefix + recipe, key)
        for key, value in want["utility"].items():
            assert ex["utility"][key] == value, (prefix + recipe, key)
        assert ex["policy"]["sampling"] == want["sampling"]
        # The task policies imagine as the exploration did (get_model(method=eval_method)).
        assert ev["policy"]["sampling"] == want["sampling"]
        assert ex["policy"]["moments_covariance"] == "diagonal"
        assert ex["policy"]["sac"]["alpha"] == want.get("alpha", 0.02)
        assert ex["mode"] == want.get("mode", "active")
        for section in (ex, ev):
            assert section["policy"]["start_states"] == "current"
            assert section["policy"]["reactive_updates"] == 100
            assert section["policy"]["update_schedule"] == "episode"
            assert section["policy"]["horizon"] == (50 if section is ex else 100)
            sac = section["policy"]["sac"]
            assert sac["replay_capacity"] == 10_000_000
            assert (sac["version"], sac["activation"], sac["init"], sac["log_std"]) == (1, "leaky_relu", "orthogonal", "tanh_range")
            assert (sac["grad_clip"], sac["action_penalty"], sac["lr"], sac["batch_size"]) == (5.0, 0.001, 1e-3, 4096)
            assert (sac["tau"], sac["gamma"], sac["fixed_alpha"], section["policy"]["num_actors"]) == (0.005, 0.99, True, 128)
        assert ev["policy"]["sac"]["alpha"] == 0.4
        assert ex["policy"]["reset_replay"] is True and ev["policy"]["reset_replay"] is False
        assert ex["policy"]["warmup_episodes"] + ex["policy"]["episodes"] == 50
        assert (ev["policy"]["warmup_episodes"], ev["policy"]["episodes"]) == (3, 247)  # 250 in all
        if ex["model"]["kind"] == "laplace":
            assert ex["model"]["marglik_prior_init"] == pytest.approx(math.e) and ex["model"]["marglik_noise_init"] == pytest.approx(math.e)
            assert ex["model"]["marglik_carry_over"] is False
            assert (ex["model"]["prior_precision_init"], ex["model"]["noise_std_init"]) == (5.0, 1.0)
            assert ex["model"]["carry_hyperparameters"] is True and ex["model"]["variance_offset"] is True
        else:  # a section lists its own kind's fields only
            assert not {"marglik_prior_init", "subnet_size", "predictive"} & set(ex["model"]), prefix + recipe
        assert ("dropout" in ex["model"]) == (ex["model"]["kind"] == "dropout")
        assert set(ev["ensemble"]) == set(MODEL_CONFIGS["ensemble"].__dataclass_fields__)
        assert ex["model"]["init"] == "authors"
        assert (ex["warmup_steps"], ex["replan_every"], ex["model"]["epochs"], ev["epochs"]) == (256, 25, 50, 200)
        # The evaluation model is trained without input noise (the Panda's 0.002 is exploration's).
        assert ev["train_noise"] == {"state": 0.0, "action": 0.0, "target": 0.0}
        assert evaluation_model_config(load_config(recipe, ["env=panda"] if prefix else [])).train_noise.state == 0.0
        assert ex["policy"]["normalize_observations"] and ev["policy"]["normalize_observations"]
        assert ev["model"] == "method" and ev["epochs"] == 200
        if prefix:
            # 9. The authors' Panda noise and score.
            assert ex["observation_noise"] == 2e-6 and ev["observation_noise"] == 0.0
            action = 0.0 if recipe in ("LapMCEnt", "LapLinEnt") else 0.002  # the entropy Laplace models
            assert ex["model"]["train_noise"] == {"state": 0.002, "action": action, "target": 0.002}
            assert ev["score"] == "sum_of_best"
        else:
            assert ex["observation_noise"] == 0.02 and ev["observation_noise"] == 0.02
            assert ex["model"]["train_noise"] == {"state": 0.0, "action": 0.0, "target": 0.0}


def test_random_is_evaluated_with_maxs_ensemble(capsys):
    cfg = load_config("Random")
    assert cfg.evaluation.model == "ensemble"
    model = evaluation_model_config(cfg)
    assert (model.kind, model.num_samples, list(model.hidden_sizes), model.epochs) == ("ensemble", 32, [512] * 4, 200)
    assert resolved(capsys, "Random", "evaluation.model=method")["evaluation"]["model"] == "method"
    # A method without a model falls back to the ensemble even with "method".
    assert evaluation_model_config(load_config("Random", ["evaluation.model=method"])).kind == "ensemble"


# 7. Evaluation model ---------------------------------------------------------------------------
def test_evaluation_model_is_the_methods_own_unless_asked_for_the_ensemble(tmp_path, monkeypatch):
    own = evaluation_model_config(load_config("LapMCRenyi"))
    assert (own.kind, own.activation, own.objective, own.noise_multiplier, own.epochs) == ("laplace", "relu", "map", 5.0, 200)
    assert evaluation_model_config(load_config("MCDropEnt", ["evaluation.model=ensemble"])).kind == "ensemble"
    built = []
    original = evaluation_module.make_model

    def recording(cfg, *args, **kwargs):
        built.append((cfg.kind, cfg.epochs))
        return original(cfg, *args, **kwargs)

    monkeypatch.setattr(evaluation_module, "make_model", recording)
    cfg = tiny(tmp_path, "evaluation.episodes=1", kind="dropout", steps=21)
    ExplorationRun(cfg).run()
    EvaluationRun(cfg).run()
    assert built == [("dropout", 3)]


# 5. Model settings -----------------------------------------------------------------------------
def test_dropout_sits_after_the_third_hidden_layer():
    model = MCDropout(3, 2, num_samples=4, hidden_sizes=(8, 8, 8, 8))
    assert model.dropout_after == 3
    seen = []
    model.dropout.register_forward_hook(lambda mod, inp, out: seen.append(inp[0]))
    x = torch.randn(5, 5)
    model._sample_normalized(x)
    # The masked tensor is the output of hidden layer 3, evaluated once for all samples.
    torch.testing.assert_close(seen[0], model.net.hidden(x, stop=3).unsqueeze(-2).expand(5, 4, 8))
    assert MCDropout(3, 2, num_samples=4, hidden_sizes=(8, 8)).dropout_after == 2


def small_data(n=96, seed=0):
    g = torch.Generator().manual_seed(seed)
    obs, act = torch.randn(n, 3, generator=g), torch.rand(n, 2, generator=g) * 2 - 1
    nxt = obs + 0.1 * torch.sin(obs) + 0.05 * act.sum(-1, keepdim=True)
    return TensorDict({"observation": obs, "action": act, ("next", "observation"): nxt}, [n])


def test_marglik_starts_at_e_every_fit_and_its_values_feed_the_next_fits_prior_and_variance_offset():
    data = small_data()
    model = SubnetLaplace(3, 2, num_samples=4, hidden_sizes=(16, 16), subnet_size=30, marglik_steps=0, noise_multiplier=5.0)
    assert model.hyperparameters == (5.0, 1.0)  # what the authors' constructor gets
    assert model.net.logvar_offset.item() == 0.0  # log 1²
    model.fit(data, epochs=1, batch_size=32, seed=0)
    # No marglik steps: the fit returns its start, log λ = log σ = 1 (laplace-torch's idiom).
    assert (model.fitted_prior_precision.item(), model.fitted_noise_std.item()) == pytest.approx((math.e, math.e))
    # Carried on: the fitted λ and the posterior's noise, 5 σ.
    assert model.hyperparameters == pytest.approx((math.e, 5 * math.e))
    assert model.net.logvar_offset.item() == pytest.approx(2 * math.log(5 * math.e))
    model.marglik_steps = 50
    model.fit(data, epochs=1, batch_size=32, seed=1, reinitialize=True)
    learned = (model.fitted_prior_precision.item(), model.fitted_noise_std.item())
    assert abs(learned[0] - math.e) > 1e-3 and abs(learned[1] - math.e) > 1e-3
    # One Adam step behind the optimiser: the values of the 50th evaluation, i.e. after 49 steps.
    history = model.fit_diagnostics["log_marginal_likelihood"]
    assert len(history) == 50
    model.marglik_steps = 0
    model.fit(data, epochs=1, batch_size=32, seed=2, reinitialize=True)  # fresh weights: back at (e, e)
    assert (model.fitted_prior_precision.item(), model.fitted_noise_std.item()) == pytest.approx((math.e, math.e))
    # With carry-over (an option), a fit starts where the last one ended instead.
    other = SubnetLaplace(3, 2, num_samples=4, hidden_sizes=(16, 16), subnet_size=30, marglik_carry_over=True)
    other.fit(data, epochs=1, batch_size=32, seed=0)
    learned = (other.fitted_prior_precision.item(), other.fitted_noise_std.item())
    other.marglik_steps = 0
    other.fit(data, epochs=1, batch_size=32, seed=1)
    assert (other.fitted_prior_precision.item(), other.fitted_noise_std.item()) == pytest.approx(learned, rel=1e-12)


def test_marglik_keeps_the_values_of_its_last_evaluation():
    from torchrl_bmbrl.models.laplace.hyperparameters import fit_marglik, laplace_log_marginal_likelihood

    data = small_data()
    model = SubnetLaplace(3, 2, num_samples=4, hidden_sizes=(16, 16), subnet_size=30, marglik_steps=0)
    model.fit(data, epochs=2, batch_size=32, seed=0)
    x, t = model.normalized_batch(*model.training_tensors(data))
    curv = model._curvature(x, t)
    eig = torch.linalg.eigvalsh(curv.ggn)
    sq_norm = model._current_subnet().pow(2).sum()
    kept = fit_marglik(eig, curv, sq_norm, prior=None, fitted_noise=True, start=(math.e, math.e), steps=5, lr=0.1)
    # By hand, the laplace-torch loop: evaluate at (λ_k, σ_k), step; the last evaluation is k = 4.
    log_prior, log_sigma = (torch.ones((), dtype=torch.float64, requires_grad=True) for _ in range(2))
    optimizer = torch.optim.Adam([log_prior, log_sigma], lr=0.1)
    for _ in range(5):
        last = (log_prior.exp().item(), log_sigma.exp().item())
        optimizer.zero_grad()
        value = laplace_log_marginal_likelihood(
            eig, prior_precision=log_prior.exp(), subnet_sq_norm=sq_norm, noise_std=log_sigma.exp(),
            sum_sq_residuals=curv.sum_sq_residuals, num_observations=curv.num_observations,
        )
        (-value).backward()
        optimizer.step()
    assert kept[:2] == pytest.approx(last, rel=1e-9)
    assert kept[:2] != pytest.approx((log_prior.exp().item(), log_sigma.exp().item()), rel=1e-9)


def test_the_variance_head_predicts_with_the_log_noise_offset_inside_its_bound():
    data = small_data()
    model = SubnetLaplace(3, 2, num_samples=4, hidden_sizes=(16,), subnet_size=20, noise_multiplier=5.0)
    model.fit(data, epochs=2, batch_size=32, seed=0)
    sigma = model.hyperparameters[1]
    x = model.normalizer.normalize_input(torch.cat([data["observation"][:5], data["action"][:5]], -1))
    raw = model.net.layers[-1](model.net.hidden(x))[..., 3:]
    expected = torch.exp(-5.0 + 4.0 * torch.sigmoid(raw + math.log(sigma**2)))
    var = model.predict(data["observation"][:5], data["action"][:5], normalized=True).var
    torch.testing.assert_close(var, expected.unsqueeze(-2).expand_as(var), rtol=1e-5, atol=1e-7)
    # Without the offset (an option) the head is the plain soft bound.
    plain = SubnetLaplace(3, 2, num_samples=4, hidden_sizes=(16,), subnet_size=20, variance_offset=False)
    plain.set_hyperparameters(prior_precision=1.0, noise_std=3.0)
    assert plain.net.logvar_offset.item() == 0.0


@pytest.mark.slow  # a run and its evaluation
def test_the_evaluation_model_starts_from_the_explorations_last_carried_hyperparameters(tmp_path, monkeypatch):
    cfg = tiny(tmp_path, kind="laplace", steps=40)
    ExplorationRun(cfg).run()
    rows = {int(r["step"]): r for r in read_rows(tmp_path / HYPERPARAMETERS_CSV)}
    assert sorted(rows) == [20, 30]  # one per refit before the last step (the last one at 40 is not run)
    seen = []
    original = evaluation_module.fit_model

    def recording(model, data, model_cfg, **kwargs):
        seen.append(model.hyperparameters)
        return original(model, data, model_cfg, **kwargs)

    monkeypatch.setattr(evaluation_module, "fit_model", recording)
    EvaluationRun(cfg).run()  # evaluation at step 40: the values of the refit at 30
    assert seen == [pytest.approx((float(rows[30]["prior_precision"]), float(rows[30]["noise_std"])))]
    assert seen[0] != pytest.approx((5.0, 1.0))


def test_map_objective_is_the_authors_summed_nll_plus_the_whole_prior_on_every_minibatch():
    model = SubnetLaplace(3, 2, num_samples=4, hidden_sizes=(8,), subnet_size=10, objective="map", activation="relu")
    loss = WorldModelLoss(model, objective="map")
    x, t = torch.randn(32, 5), torch.randn(32, 3)
    mean, logvar = model.net(x)
    var = logvar.exp()
    nll = ((mean - t) ** 2 / var + torch.log(var)).sum()  # their loss: summed, no ½, no log 2π

    def prior(lam):  # -Σ log N(θ; 0, 1/λ) over every parameter, weights and biases of all heads
        normal = torch.distributions.Normal(0.0, (1.0 / lam) ** 0.5)
        return -sum(normal.log_prob(p).sum() for p in model.net.parameters())

    torch.testing.assert_close(loss.normalized_loss(x, t), nll + prior(5.0))
    # The same whole prior on a minibatch of any size (no B/n share).
    torch.testing.assert_close(loss.normalized_loss(x[:4], t[:4]), ((mean[:4] - t[:4]) ** 2 / var[:4] + torch.log(var[:4])).sum() + prior(5.0))
    model.set_hyperparameters(prior_precision=2.0, noise_std=1.0)  # the carried prior precision
    torch.testing.assert_close(loss.normalized_loss(x, t), nll + prior(2.0))


def test_training_noise_perturbs_each_minibatch_with_the_given_stds(monkeypatch):
    model = DeepEnsemble(3, 2, num_members=2, hidden_sizes=(8,))
    seen = []
    original = WorldModelLoss.objective_loss

    def recording(self, x, t):
        seen.append((x.detach().clone(), t.detach().clone()))
        return original(self, x, t)

    monkeypatch.setattr(WorldModelLoss, "objective_loss", recording)
    data = small_data(n=4000)
    model.fit(data, epochs=1, batch_size=4000, seed=0)
    clean_x, clean_t = seen[-1]
    torch.manual_seed(0)
    model.fit(data, epochs=1, batch_size=4000, seed=0, train_noise=(0.002, 0.01, 0.05))
    x, t = seen[-1]
    dx, dt = x - clean_x, t - clean_t
    assert dx[..., :3].std().item() == pytest.approx(0.002, rel=0.05)
    assert dx[..., 3:].std().item() == pytest.approx(0.01, rel=0.05)
    assert dt.std().item() == pytest.approx(0.05, rel=0.05)
    with pytest.raises(ValueError, match="train_noise"):
        model.fit(data, epochs=1, train_noise=(0.1, -1.0, 0.0))


def test_perx_error_is_the_state_normalised_next_state_error_summed(tmp_path):
    model = DeepEnsemble(3, 2, num_members=4, hidden_sizes=(8,))
    data = small_data()
    model.fit(data, epochs=2, batch_size=32, seed=0)
    cfg = load_config("PERX")
    utility = make_utility_module(cfg.exploration.utility, model)
    td = utility(model(data[:10].clone()))
    pred = model.predict(data["observation"][:10], data["action"][:10])
    d = 3
    mean, std = model.normalizer.inputs.mean[:d], model.normalizer.inputs.std[:d]
    expected = ((pred.loc.mean(-2) - data["next", "observation"][:10]) / std).square().sum(-1)
    torch.testing.assert_close(td["utility"].squeeze(-1), expected, rtol=1e-5, atol=1e-6)
    assert not torch.allclose(mean, torch.zeros(3))  # the comparison is not trivially centred


# 6. Normalised policy input ----------------------------------------------------------------------
def test_a_state_far_from_the_data_reaches_the_actor_near_its_normalised_value():
    model = DeepEnsemble(3, 2, num_members=2, hidden_sizes=(8,))
    data = small_data()
    data["observation"] = data["observation"] * 2 + 10
    data["next", "observation"] = data["next", "observation"] * 2 + 10
    model.fit(data, epochs=1, batch_size=32, seed=0)
    cfg = load_config("quickstart").exploration.policy
    from torchrl.data import Bounded

    agent = make_agent(model, Bounded(-1.0, 1.0, shape=(2,)), cfg)
    seen = []
    first_layer = next(m for m in agent.actor.modules() if isinstance(m, torch.nn.Linear))
    first_layer.register_forward_pre_hook(lambda mod, inp: seen.append(inp[0].clone()))
    far = torch.tensor([[1000.0, -1000.0, 10.0]])
    out = agent.policy(deterministic=True)(TensorDict({"observation": far}, [1]))
    mean, std = model.normalizer.inputs.mean[:3], model.normalizer.inputs.std[:3]
    torch.testing.assert_close(seen[0], (far - mean) / std)
    assert out["action"].abs().max() <= 1
    assert abs(seen[0][0, 2].item()) < 3  # 10 is the data mean: near zero once normalised


# Imagined step sampling ---------------------------------------------------------------------------
class FixedGaussians(BayesianWorldModel):
    """``N`` members with fixed, well-separated Gaussians over Δs (the normaliser is the identity)."""

    def __init__(self, obs_dim=2, num_samples=3):
        super().__init__(obs_dim, 1, num_samples=num_samples)
        self.locs = torch.tensor([-100.0, 0.0, 100.0])[:num_samples]
        self.stds = torch.tensor([0.5, 1.0, 2.0])[:num_samples]
        self.dummy = torch.nn.Parameter(torch.zeros(()))

    def reset_parameters(self):
        pass

    def _sample_normalized(self, x):
        shape = (x.shape[0], self.num_samples, self.observation_dim)
        loc = self.locs.view(1, -1, 1).expand(shape)
        return loc, (self.stds.view(1, -1, 1) ** 2).expand(shape)

    def training_output(self, x):
        raise NotImplementedError("a fixed test double: never trained")


def test_ts1_step_samples_the_chosen_members_gaussian():
    model = FixedGaussians()
    env = BayesianModelEnv(model, torch.zeros(1, 2), batch_size=30000, propagation="ts1", seed=0)
    nxt = env.rand_step(env.reset())["next", "observation"]
    member = (nxt[:, 0] / 100).round().long() + 1
    assert torch.equal(member, (nxt[:, 1] / 100).round().long() + 1)  # one member for all dims
    for k in range(3):
        picked = nxt[member == k]
        assert len(picked) / 30000 == pytest.approx(1 / 3, abs=0.02)
        assert picked.mean().item() == pytest.approx(model.locs[k].item(), abs=0.05)
        assert picked.std().item() == pytest.approx(model.stds[k].item(), rel=0.03)


def test_moments_step_samples_the_moment_matched_gaussian():
    model = FixedGaussians()
    env = BayesianModelEnv(model, torch.zeros(1, 2), batch_size=30000, propagation="moments", seed=0)
    nxt = env.rand_step(env.reset())["next", "observation"]
    # Moments of the members: mean 0, variance = Var(locs) over N − 1 (the authors' var(dim=0))
    # + mean(stds²).
    expected_var = model.locs.var() + (model.stds**2).mean()
    assert nxt.mean().abs().item() < 2.0
    assert nxt.var(0).numpy() == pytest.approx([expected_var.item()] * 2, rel=0.03)
    # One Gaussian, not the mixture: a third of the samples fall between the members' modes.
    between = ((nxt.abs() > 30) & (nxt.abs() < 70)).float().mean()
    assert 0.25 < between < 0.4
    # The members move both dims together: diagonal (authors') ignores that, "full" keeps it.
    assert abs(torch.corrcoef(nxt.T)[0, 1].item()) < 0.03
    full = BayesianModelEnv(model, torch.zeros(1, 2), batch_size=30000, propagation="moments", moments_covariance="full", seed=0)
    nxt = full.rand_step(full.reset())["next", "observation"]
    assert torch.corrcoef(nxt.T)[0, 1].item() > 0.99
    assert nxt.var(0).numpy() == pytest.approx([expected_var.item()] * 2, rel=0.03)


def test_summary_has_the_authors_sum_of_best_beside_the_mean():
    rows = [{"step": 10, "method": "M", "task": "panda-push-button", "episode": k, "return": r}
            for k, r in enumerate((100.0, 40.0, 10.0))]
    (summary,) = summarize(rows)
    assert summary["mean"] == pytest.approx(50.0) and summary["sum_of_best"] == pytest.approx(150.0)
    assert "150.00" in format_table([summary], score="sum_of_best")
    assert "150.00" not in format_table([summary])


def test_config_command_prints_the_resolved_config(capsys):
    cfg = resolved(capsys, "LapMCEnt", "seed=3", "exploration.steps=600", "evaluation.steps=[600]")
    assert cfg["seed"] == 3 and cfg["run_dir"] == "runs/LapMCEnt/seed3"
    assert cfg["exploration"]["steps"] == 600
    assert cli(["config", "LapMCEnt", "exploration.stepz=3"]) == 2
    assert "exploration.stepz" in capsys.readouterr().err
    assert not math.isnan(cfg["exploration"]["model"]["noise_multiplier"])


# Fidelity II: evaluation imagines like exploration; the refit schedule ---------------------------
def test_an_entropy_methods_task_policies_imagine_with_the_moment_matched_predictive(tmp_path, monkeypatch):
    cfg = tiny(tmp_path, "evaluation.episodes=1", kind="laplace", steps=21)
    ExplorationRun(cfg).run()
    built = []
    original = BayesianModelEnv.__init__

    def recording(self, *args, **kwargs):
        built.append(kwargs["propagation"])
        original(self, *args, **kwargs)

    monkeypatch.setattr(BayesianModelEnv, "__init__", recording)
    EvaluationRun(cfg).run()
    assert built == ["moments"]
    # Random is evaluated with MAX's model, which imagines with TS1 (the quickstart's comparison).
    (random,) = comparison_configs(load_config("quickstart"))
    assert (random.evaluation.model, random.evaluation.policy.sampling) == ("ensemble", "ts1")
    assert load_config("MAX").evaluation.policy.sampling == "ts1"


def test_refits_at_the_warmup_end_then_at_every_multiple_of_replan_every(tmp_path, monkeypatch):
    refits = []

    class Recording(ExplorationSolver):  # a study's way in: a solver that watches its refits
        def fit(self, model, data, *, seed, step):
            refits.append(step)
            return super().fit(model, data, seed=seed, step=step)

    cfg = tiny(tmp_path, "exploration.warmup_steps=25", steps=45, episode_length=100)
    # The authors' 256 / 25 gives 256, 275, 300: here warm-up 25, every 10 gives 25, 30, 40.
    ExplorationRun(cfg, solver=Recording.from_config(cfg.exploration)).run()
    assert refits == [25, 30, 40]


# Options beyond the authors' (issue 20's stall study) ----------------------------------------------
def test_mean_sampling_steps_to_the_predictive_mean_without_noise():
    model = FixedGaussians()
    env = BayesianModelEnv(model, torch.zeros(1, 2), batch_size=64, propagation="mean", seed=0)
    nxt = env.rand_step(env.reset())["next", "observation"]
    torch.testing.assert_close(nxt, model.locs.mean().expand_as(nxt))
    with pytest.raises(ValueError, match="propagation='median'"):
        BayesianModelEnv(model, torch.zeros(1, 2), propagation="median")


def test_squash_settings_and_the_stochastic_deployment_reach_the_library():
    # TorchRL's softplus log-std (std ≈ 1 when fresh): the authors' −9 would make a fresh
    # policy's samples differ by ~1e-4 only.
    cfg = load_config("quickstart", ["exploration.utility.squash_temperature=10", "exploration.utility.squash_scale=2",
                                     "exploration.deploy=stochastic", "exploration.policy.sac.log_std=softplus"])
    utility = make_utility_module(cfg.exploration.utility, DeepEnsemble(3, 2, num_members=2, hidden_sizes=(8,)))
    assert (utility.squash, utility.squash_scale, utility.squash_temperature) == (True, 2.0, 10.0)
    from torchrl.data import Bounded

    from torchrl_bmbrl.trainers.hooks import ExplorationPolicy

    model = DeepEnsemble(3, 2, num_members=2, hidden_sizes=(8,))
    model.fit(small_data(), epochs=1, batch_size=32, seed=0)
    agent = make_agent(model, Bounded(-1.0, 1.0, shape=(2,)), cfg.exploration.policy)
    td = TensorDict({"observation": torch.zeros(200, 3)}, [200])
    for deterministic in (True, False):
        policy = ExplorationPolicy("cpu")
        policy.set(agent.policy(deterministic=deterministic))
        actions = policy(td.clone())["action"]
        spread = actions.std(0).max().item()  # the same state: one action, or samples of the policy
        assert spread < 1e-6 if deterministic else spread > 0.05, (deterministic, spread)
    # exploration.deploy reaches the solver that hands the exploring policy over.
    from torchrl_bmbrl.solvers.exploration import ExplorationSolver

    assert ExplorationSolver.from_config(cfg.exploration).deterministic is False
    assert ExplorationSolver.from_config(load_config("LapMCEnt").exploration).deterministic is True
    with pytest.raises(Exception, match="exploration.deploy"):
        load_config("quickstart", ["exploration.deploy=greedy"])
