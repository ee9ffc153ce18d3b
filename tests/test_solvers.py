"""Task solvers: planners on known optima, propagation against brute force, the uncertainty
penalty by hand, the fast path against TorchRL's planner, and every solver beating random
actions on a toy task."""

import corridor  # registers "toy-corridor"
import pytest
import torch
import yaml
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs
from torchrl.modules import CEMPlanner

from torchrl_bmbrl.agents.sac import SACConfig
from torchrl_bmbrl.configs.options import recipes_dir
from torchrl_bmbrl.configs.recipes import ConfigError, load_config
from torchrl_bmbrl.configs.schema import PolicyConfig
from torchrl_bmbrl.envs.bayesian_model_env import BayesianModelEnv
from torchrl_bmbrl.envs.real import make_env
from torchrl_bmbrl.envs.tasks import Task
from torchrl_bmbrl.models import DeepEnsemble
from torchrl_bmbrl.models.base import BayesianWorldModel
from torchrl_bmbrl.pipelines.evaluation import run_real_episode
from torchrl_bmbrl.seeding import evaluation_seeds
from torchrl_bmbrl.solvers import MPCPolicy, MPCSolver, SACSolver, imagined_returns, make_solver, torchrl_planner
from torchrl_bmbrl.solvers.mpc import assign_members
from torchrl_bmbrl.utilities import UncertaintyPenalty


class Clock(BayesianWorldModel):
    """``s = [x, t]``, ``Δs = [0.1·a + offset_i, 1]`` for member ``i``: a time-stamped integrator
    (the normaliser is the identity: never fitted)."""

    def __init__(self, offsets=(0.0, 0.0)):
        super().__init__(2, 1, num_samples=len(offsets))
        self.register_buffer("offsets", torch.tensor(offsets))
        self.dummy = torch.nn.Parameter(torch.zeros(()))

    def reset_parameters(self):
        pass

    def _sample_normalized(self, x):
        n = self.num_samples
        dx = (0.1 * x[..., 2:3]).unsqueeze(-2) + self.offsets.view(n, 1)
        mean = torch.cat([dx, torch.ones_like(dx)], -1)
        return mean, torch.full_like(mean, 1e-8)

    def training_output(self, x):
        raise NotImplementedError("a fixed test double")


def alternating(s, a, s2):
    """Rewards pushing up at even steps and down at odd ones: the optimum is ``a_t = (−1)^t``."""
    sign = torch.cos(torch.pi * torch.round(s[..., 1]))
    return (s2[..., 0] - s[..., 0]) * sign


@pytest.mark.parametrize("planner", ["cem", "mppi"])
def test_planners_find_the_known_optimal_sequence(planner):
    policy = MPCPolicy(Clock(), alternating, planner=planner, horizon=6, candidates=200, iterations=10, elites=20,
                       temperature=300.0, propagation="mean", generator=torch.Generator().manual_seed(0))
    plan = policy.plan(torch.zeros(1, 2))[0, :, 0]
    optimum = torch.tensor([1.0, -1.0, 1.0, -1.0, 1.0, -1.0])
    assert torch.equal(plan.sign(), optimum)
    assert (plan * optimum).min() > 0.5
    # Random sequences average zero; the plan earns close to the optimal 0.6.
    assert imagined_returns(Clock(), torch.zeros(1, 2), plan.view(1, 6, 1), alternating, propagation="mean") > 0.5


def brute_force(model, observation, actions, members):
    """Row by row, step by step: each row follows its member's mean."""
    out = []
    for r in range(observation.shape[0]):
        s, total = observation[r : r + 1], 0.0
        for t in range(actions.shape[1]):
            a = actions[r : r + 1, t]
            member = members[r] if members.ndim == 1 else members[t, r]
            s2 = model.predict(s, a).loc[:, member]
            total += float(alternating(s, a, s2))
            s = s2
        out.append(total)
    return torch.tensor(out)


@pytest.mark.parametrize("propagation", ["ts1", "ts_inf", "mean", "moments"])
def test_propagation_modes_against_a_brute_force_rollout(propagation):
    torch.manual_seed(0)
    model = DeepEnsemble(2, 1, num_members=3, hidden_sizes=(8,))  # random members: they disagree
    obs, actions = torch.randn(5, 2), torch.rand(5, 4, 1) * 2 - 1
    got = imagined_returns(model, obs, actions, alternating, propagation=propagation, generator=torch.Generator().manual_seed(3))
    g = torch.Generator().manual_seed(3)
    if propagation == "ts_inf":
        expected = brute_force(model, obs, actions, assign_members(5, 3, generator=g)[0])
    elif propagation == "ts1":
        expected = brute_force(model, obs, actions, torch.stack([torch.randint(3, (5,), generator=g) for _ in range(4)]))
    else:
        s, expected = obs, torch.zeros(5)
        for t in range(4):
            pred = model.predict(s, actions[:, t])
            s2 = pred.loc.mean(-2)
            if propagation == "moments":
                var = pred.loc.var(-2) + pred.var.mean(-2)
                s2 = s2 + var.sqrt() * torch.randn(s2.shape, generator=g)
            expected += alternating(s, actions[:, t], s2)
            s = s2
    torch.testing.assert_close(got, expected, atol=1e-5, rtol=1e-5)


def test_uncertainty_penalty_against_a_hand_computation():
    # Members' Δx differ by ±0.5 (std 0.5, Δt agrees): u = sqrt(mean_d var_d) = sqrt(0.25 / 2) per step.
    model, obs, actions = Clock((0.5, -0.5)), torch.zeros(1, 2), torch.ones(1, 3, 1)
    plain = imagined_returns(model, obs, actions, alternating, propagation="mean")
    penalised = imagined_returns(model, obs, actions, alternating, propagation="mean", penalty=2.0)
    torch.testing.assert_close(plain - penalised, torch.tensor([3 * 2.0 * (0.125**0.5)]))
    # The transform on an imagined step: reward − λ·u from the predicted normalised changes.
    td = TensorDict({"reward": torch.zeros(1, 1), ("prediction", "delta_loc"): torch.tensor([[[0.5, 1.0], [-0.5, 1.0]]])}, [1])
    torch.testing.assert_close(UncertaintyPenalty(2.0)._call(td)["reward"], torch.tensor([[-2.0 * 0.125**0.5]]))




def test_the_epistemic_penalty_is_one_std_over_members_for_the_transform_and_the_planner():
    # Brute force: the population std over the N members of each dim, RMS over dims.
    def brute(loc):  # [B, N, D] -> [B]
        out = []
        for row in loc:
            var = [sum((row[i, d] - row[:, d].mean()) ** 2 for i in range(row.shape[0])) / row.shape[0]
                   for d in range(row.shape[1])]
            out.append((sum(var) / len(var)) ** 0.5)
        return torch.stack(out)

    g = torch.Generator().manual_seed(0)
    delta = torch.randn(3, 5, 4, generator=g, dtype=torch.float64)
    # The transform, on an imagined step's normalised changes.
    td = TensorDict({"reward": torch.zeros(3, 1, dtype=torch.float64), ("prediction", "delta_loc"): delta}, [3])
    torch.testing.assert_close(UncertaintyPenalty(1.5)._call(td)["reward"].reshape(3), -1.5 * brute(delta))
    # The planner's, on raw next states in the units of the model's target scale.
    from torchrl_bmbrl.solvers.mpc import epistemic_std

    model, _ = fitted_pendulum_model()
    scale = model.normalizer.target_scale
    loc = model.predict(torch.randn(3, 3, generator=g), torch.rand(3, 1, generator=g) * 2 - 1).loc
    assert not torch.allclose(scale, torch.ones_like(scale))  # the units matter
    torch.testing.assert_close(epistemic_std(model, loc), brute((loc / scale).double()).float(), atol=1e-5, rtol=1e-5)
    # Closed-form moments: from the diagonal of the epistemic covariance, here the members'
    # unbiased covariance (from_samples), so N/(N-1) times the population variance.
    from torchrl_bmbrl.models.base import PredictiveMoments

    n = loc.shape[-2]
    moments = PredictiveMoments.from_samples(loc, torch.ones_like(loc))
    torch.testing.assert_close(epistemic_std(model, moments=moments), epistemic_std(model, loc) * (n / (n - 1)) ** 0.5,
                               atol=1e-5, rtol=1e-5)

def test_particle_spread_penalties_against_a_brute_force_rollout():
    # Clock's members drift apart by ±0.5 per step: after step t the two particles of a
    # candidate sit 2·0.5·t apart in x (std 0.5·t; t agrees), so u_t = sqrt((0.5 t)² / 2).
    model, obs, actions = Clock((0.5, -0.5)), torch.zeros(2, 2), torch.ones(2, 3, 1)
    model.independent_members = 2  # its members are fixed functions: TS∞ can hold them
    plain = imagined_returns(model, obs, actions, alternating, particles=2)
    penalised = imagined_returns(model, obs, actions, alternating, particles=2, penalty=2.0, uncertainty="particles")
    by_hand = sum(2.0 * ((0.5 * t) ** 2 / 2) ** 0.5 for t in (1, 2, 3))
    torch.testing.assert_close(plain - penalised, torch.full((2,), by_hand))
    # The reward's spread: the particles' Δx differ by ±0.5, so their rewards' std is 0.5 per step.
    reward_penalised = imagined_returns(model, obs, actions, alternating, particles=2, penalty=2.0, uncertainty="reward")
    torch.testing.assert_close(plain - reward_penalised, torch.full((2,), 3 * 2.0 * 0.5))
    # On a fitted ensemble: a brute-force rollout of every member, and after the first step the
    # spread equals the members' disagreement at the shared start (epistemic_std).
    from torchrl_bmbrl.solvers.mpc import epistemic_std

    model, _ = fitted_pendulum_model()
    start, acts = torch.randn(1, 3), torch.rand(1, 4, 1) * 2 - 1
    rows = acts.expand(4, 4, 1)  # one candidate, 4 particles: each member once
    got = imagined_returns(model, start.expand(4, 3), rows, upright, particles=4, penalty=0.7, uncertainty="particles")
    scale = model.normalizer.target_scale
    s, expected = start.expand(4, 3), torch.zeros(4)
    for t in range(4):
        s2 = torch.stack([model.predict(s[i : i + 1], rows[i : i + 1, t]).loc[0, i] for i in range(4)])
        if t == 0:
            torch.testing.assert_close((s2 / scale).var(0, unbiased=False).mean().sqrt().view(1),
                                       epistemic_std(model, model.predict(start, acts[:, 0]).loc), atol=1e-5, rtol=1e-5)
        expected += upright(s, rows[:, t], s2) - 0.7 * (s2 / scale).var(0, unbiased=False).mean().sqrt()
        s = s2
    torch.testing.assert_close(got, expected, atol=1e-5, rtol=1e-5)
    with pytest.raises(ValueError, match="uncertainty='particles' with propagation='mean'"):
        imagined_returns(model, start.expand(4, 3), rows, upright, propagation="mean", particles=4, penalty=1.0,
                         uncertainty="particles")

def fitted_pendulum_model():
    torch.manual_seed(0)
    real = make_env("Pendulum-v1", seed=0, max_episode_steps=20)
    data = real.rollout(200, break_when_any_done=False).reshape(-1)
    model = DeepEnsemble(3, 1, num_members=4, hidden_sizes=(16,))
    model.fit(data, epochs=2, seed=0)
    return model, data


def upright(s, a, s2):
    return s2[..., 0]  # cos θ


def test_fast_path_equals_torchrl_cem_planner():
    model, data = fitted_pendulum_model()
    obs = data["observation"][3]
    env = BayesianModelEnv(model, data["observation"], action_low=-2.0, action_high=2.0, batch_size=None,
                           sampling="mean", reward_fn=upright, keep_predictions=False)
    torch.manual_seed(7)
    theirs = CEMPlanner(env, 5, 3, 40, 6)(TensorDict({"observation": obs}))["action"]
    torch.manual_seed(7)
    ours = MPCPolicy(model, upright, action_low=-2.0, action_high=2.0, horizon=5, iterations=3, candidates=40, elites=6,
                     init_std=0.5, min_std=0.0, propagation="mean", warm_start=False)
    # TorchRL samples with unit std: 0.5 half-ranges of [-2, 2].
    torch.testing.assert_close(ours(TensorDict({"observation": obs}))["action"], theirs, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("planner", ["cem", "mppi"])
def test_torchrl_planners_drive_a_real_rollout_on_the_batch_free_env(planner):
    model, data = fitted_pendulum_model()
    env = BayesianModelEnv(model, data["observation"], action_low=-2.0, action_high=2.0, batch_size=None, sampling="ts_inf")
    check_env_specs(env)
    policy = torchrl_planner(model, upright, action_low=-2.0, action_high=2.0, planner=planner, horizon=4,
                             candidates=16, iterations=2, elites=4, temperature=1.0, seed=0)
    rollout = make_env("Pendulum-v1", seed=1, max_episode_steps=6).rollout(6, policy)
    assert rollout["action"].shape == (6, 1) and torch.isfinite(rollout["action"]).all()
    assert rollout["action"].abs().max() <= 2.0


def test_ts_inf_holds_each_actors_member_for_the_rollout():
    model, data = fitted_pendulum_model()
    env = BayesianModelEnv(model, data["observation"], batch_size=None, sampling="ts_inf", seed=0, action_low=-2.0, action_high=2.0)
    rollout = env.rollout(6, tensordict=env.reset(TensorDict(batch_size=[32])))
    members = rollout["next", "member"]
    assert members.shape == (32, 6) and (members == members[:, :1]).all() and members.unique().numel() > 1
    # Each actor's state follows its member's mean plus that member's noise: replay it.
    first = rollout[:, 0]
    pred = model.predict(first["observation"], first["action"])
    chosen = pred.loc[torch.arange(32), members[:, 0]]
    std = pred.var[torch.arange(32), members[:, 0]].sqrt()
    z = (first["next", "observation"] - chosen) / std
    assert z.abs().max() < 6


def test_evaluation_streams_never_collide():
    seeds = [evaluation_seeds(seed, step, task, episode)
             for seed in (0, 1, 2) for step in (1000, 2000) for task in ("halfcheetah-running", "halfcheetah-flipping")
             for episode in (0, 1, 2)]
    values = [s[k] for s in seeds for k in ("env", "solver")]
    assert len(set(values)) == len(values)


def corridor_task():
    return Task("toy-corridor-right", env_id="toy-corridor", reward_fn=lambda s, a, s2: s2[..., 0], episode_length=15)


@pytest.mark.parametrize("kind", ["sac", "sac_pessimistic", "mpc", "mpc_torchrl", "mpc_sac_value"])
def test_every_solver_beats_random_actions_on_a_toy_task(kind):
    torch.manual_seed(0)
    task = corridor_task()
    real = make_env("toy-corridor", seed=0, max_episode_steps=40)
    data = real.rollout(400, break_when_any_done=False).reshape(-1)
    model = DeepEnsemble(1, 1, num_members=4, hidden_sizes=(32, 32))
    model.fit(data, epochs=30, seed=0)
    policy_cfg = PolicyConfig(episodes=6, horizon=15, num_actors=16, warmup_episodes=1, reactive_updates=20,
                              sac=SACConfig(hidden_sizes=[32, 32], batch_size=256))
    solver = {
        "sac": lambda: SACSolver(policy_cfg),
        "sac_pessimistic": lambda: SACSolver(policy_cfg, penalty=1.0),
        "mpc": lambda: MPCSolver(horizon=8, candidates=64, iterations=3, elites=8),
        "mpc_torchrl": lambda: MPCSolver(backend="torchrl", horizon=8, candidates=64, iterations=3, elites=8),
        # A short horizon and the in-model SAC's critic beyond it, its actor's rollouts among the candidates.
        "mpc_sac_value": lambda: MPCSolver(terminal_value="sac_in_model", policy=policy_cfg, horizon=3, candidates=64,
                                           iterations=3, elites=8, prior_candidates=8, discount=0.99),
    }[kind]()
    env = make_env("toy-corridor", seed=7, max_episode_steps=task.episode_length)
    reset = env.reset()
    policy = solver.solve(model, task, start_state=reset["observation"], data=data, action_spec=env.action_spec, seed=0)
    if kind == "mpc_sac_value":
        assert policy.value_fn is not None and policy.actor is not None and solver.last_stats is not None
    score = run_real_episode(env, policy, task, device="cpu", tensordict=reset)
    # Random actions stay near x = 5 (≈ 75 over 15 steps); pushing right all along earns ≈ 105.
    assert score > corridor.random_return(task) + 10


def test_bad_solver_settings_are_named_at_load():
    with pytest.raises(ConfigError, match=r"evaluation\.solver\.elites=500: expected between 2 and candidates=300"):
        load_config("LapMCEnt", ["evaluation.solver.kind=mpc", "evaluation.solver.elites=500"])
    with pytest.raises(ConfigError, match=r"evaluation\.solver\.propagation='ts2'"):
        load_config("LapMCEnt", ["evaluation.solver.kind=mpc", "evaluation.solver.propagation=ts2"])
    with pytest.raises(ConfigError, match=r"evaluation\.solver\.kind='plan'"):
        load_config("LapMCEnt", ["evaluation.solver.kind=plan"])
    with pytest.raises(ConfigError, match=r"evaluation\.solver\.penalty=-1.0"):
        load_config("LapMCEnt", ["evaluation.solver.penalty=-1"])
    with pytest.raises(ConfigError, match=r"evaluation\.solver\.uncertainty='particles'.*particles=1"):
        load_config("LapMCEnt", ["evaluation.solver.kind=mpc", "evaluation.solver.penalty=1",
                                 "evaluation.solver.uncertainty=particles"])
    with pytest.raises(ValueError, match=r"particles=8 with backend='torchrl'"):
        MPCSolver(backend="torchrl", particles=8)
    with pytest.raises(ConfigError, match=r"evaluation\.solver\.noise_beta=2.0 with backend='torchrl'"):
        load_config("LapMCEnt", ["evaluation.solver.kind=mpc", "evaluation.solver.backend=torchrl",
                                 "evaluation.solver.noise_beta=2"])
    with pytest.raises(ConfigError, match=r"exploration\.mpc\.uncertainty='particles': expected 'members'"):
        load_config("LapMCEnt", ["exploration.planner=mpc", "exploration.model.kind=ensemble", "exploration.mpc.particles=8",
                                 "exploration.mpc.penalty=1", "exploration.mpc.uncertainty=particles"])
    with pytest.raises(ConfigError, match=r"evaluation\.solver\.uncertainty='spread'"):
        load_config("LapMCEnt", ["evaluation.solver.kind=mpc", "evaluation.solver.uncertainty=spread"])
    cfg = load_config("LapMCEnt", ["evaluation.solver.kind=mpc", "evaluation.solver.horizon=12"])
    assert "horizon" in cfg.evaluation.solver and make_solver(cfg.evaluation.solver, cfg.evaluation.policy).options["horizon"] == 12
    assert "horizon" not in load_config("LapMCEnt").evaluation.solver  # narrowed to the sac fields


def test_ts_inf_is_refused_for_models_that_cannot_hold_their_samples():
    from torchrl_bmbrl.models import MCDropout

    model = MCDropout(2, 1, num_samples=3, hidden_sizes=(8,))
    with pytest.raises(ValueError, match="MCDropout draws its 3 samples anew"):
        MPCPolicy(model, alternating, propagation="ts_inf")
    with pytest.raises(ValueError, match="MCDropout draws its 3 samples anew"):
        BayesianModelEnv(model, torch.zeros(4, 2), sampling="ts_inf")


def test_ensemble_members_on_their_own_inputs_equal_the_full_prediction():
    torch.manual_seed(0)
    model = DeepEnsemble(3, 2, num_members=4, hidden_sizes=(8,))
    obs, act = torch.randn(4, 5, 3), torch.randn(4, 5, 2)
    fast, full = model.predict_members(obs, act), BayesianWorldModel.predict_members(model, obs, act)
    torch.testing.assert_close(fast.loc, full.loc)
    torch.testing.assert_close(fast.var, full.var)


@pytest.mark.slow  # renders the episodes
def test_evaluation_video_records_each_real_episode_as_a_gif(tmp_path):
    from PIL import Image

    from torchrl_bmbrl.envs.tasks import get_task
    from torchrl_bmbrl.pipelines.evaluation import EvaluationRun, make_episode_env, record_clip
    from torchrl_bmbrl.storage.loggers import make_logger

    cfg = load_config("quickstart", [f"run_dir={tmp_path}", "evaluation.video=true", "evaluation.solver.kind=mpc",
                                     "evaluation.solver.candidates=8", "evaluation.solver.elites=2",
                                     "evaluation.solver.iterations=1", "evaluation.solver.horizon=2"])
    trainer = EvaluationRun(cfg)
    trainer.metrics = make_logger(cfg, tmp_path, "evaluate")
    task = get_task("halfcheetah-running")
    data = make_env(task.env_id, seed=0).rollout(40, break_when_any_done=False).reshape(-1)
    model = DeepEnsemble(19, 6, num_members=2, hidden_sizes=(8,))
    model.fit(data, epochs=1, seed=0)
    score = trainer.score_episode(model, data, step=40, task=task, episode=0)
    clip = Image.open(tmp_path / "videos" / "halfcheetah-running_step40_episode0.gif")
    # The reset and 100 real steps, every second frame.
    assert clip.n_frames == 50 and clip.size == (200, 200)
    assert isinstance(score, float)
    # An env that cannot render is evaluated without a clip.
    toy = Task("toy-corridor-clip", env_id="toy-corridor", reward_fn=lambda s, a, s2: s2[..., 0], episode_length=5)
    assert record_clip(make_episode_env(toy, seed=0, observation_noise=0.0, video=True), None, "toy") is None


def test_the_clip_recorder_keeps_the_frames_of_torchrls_pixel_recorder_rendering_only_those():
    """``record_clip`` renders every second frame itself; TorchRL's ``from_pixels`` env renders
    every frame and ``VideoRecorder(skip=2)`` keeps every second: the same clip, the same episode."""
    from torchrl.record import VideoRecorder

    from torchrl_bmbrl.envs.tasks import get_task
    from torchrl_bmbrl.pipelines.evaluation import make_episode_env, record_clip, rendering

    task = get_task("halfcheetah-running")
    reference = make_env(task.env_id, seed=3, max_episode_steps=100, from_pixels=True, pixels_only=False, **rendering(task.env_id))
    pixels = VideoRecorder(None, "pixels", in_keys=["pixels"], skip=2)
    reference.append_transform(pixels)
    env = make_episode_env(task, seed=3, observation_noise=0.0, video=True)
    clip = record_clip(env, None, "clip")
    calls = []
    render = clip.render
    clip.render = lambda: calls.append(1) or render()
    actions = torch.rand(7, 6, generator=torch.Generator().manual_seed(0)) * 2 - 1
    for e in (reference, env):
        td = e.reset()
        for a in actions:
            td["action"] = a
            td = e.step(td)["next"]
    assert len(clip.obs) == len(pixels.obs) == 4 and len(calls) == 4  # the reset and 7 steps: frames 2, 4, 6, 8
    for a, b in zip(clip.obs, pixels.obs):
        assert a.shape == (3, 200, 200) and torch.equal(a, b)
    assert "pixels" not in env.observation_spec.keys()
    clip.dump()
    assert clip.calls == 0 and clip.obs == []


@pytest.mark.slow  # every model kind
def test_ts_inf_on_a_model_that_cannot_hold_its_samples_is_refused_at_load():
    with pytest.raises(ConfigError, match=r"evaluation\.solver\.propagation='ts_inf'.*exploration\.model \(dropout\)"):
        load_config("MCDropEnt", ["evaluation.solver.kind=mpc"])
    with pytest.raises(ConfigError, match=r"evaluation\.solver\.propagation='ts_inf'.*predictive='linearized'"):
        load_config("LapLinEnt", ["evaluation.solver.kind=mpc"])
    with pytest.raises(ConfigError, match=r"exploration\.mpc\.propagation='ts_inf'.*\(dropout\)"):
        load_config("MCDropEnt", ["exploration.planner=mpc"])
    # The ensemble evaluation model, Laplace MC and other propagations are accepted.
    load_config("MCDropEnt", ["evaluation.solver.kind=mpc", "evaluation.model=ensemble"])
    load_config("LapLinEnt", ["evaluation.solver.kind=mpc", "evaluation.solver.propagation=moments"])
    load_config("LapMCEnt", ["evaluation.solver.kind=mpc", "exploration.planner=mpc"])
    # The load-time rule agrees with what each built model says of itself.
    from torchrl_bmbrl.configs.factories import make_model
    from torchrl_bmbrl.configs.schema import holds_draws

    tiny = ["exploration.model.hidden_sizes=[8]", "exploration.model.subnet_size=10", "exploration.model.dropout_after=1"]
    for recipe in ("MAX", "MCDropEnt", "LapLinEnt", "LapMCEnt"):
        section = load_config(recipe, tiny).exploration.model
        assert holds_draws(section) == make_model(section, 3, 2).can_hold_draws() == (recipe in ("MAX", "LapMCEnt"))


def recipe_solver(path: str) -> dict:
    """The ``evaluation.solver`` options a recipe file writes (its ``kind`` aside), read from the file."""
    written = dict(yaml.safe_load((recipes_dir() / path).read_text())["evaluation"]["solver"])
    assert written.pop("kind") == "mpc"
    return written


@pytest.mark.parametrize("env", ["halfcheetah", "panda"])
@pytest.mark.slow  # every preset resolved
def test_the_cpu_presets_and_the_quickstart_plan_with_mpc_and_the_paper_keeps_the_authors_sac(env):
    for scale in ("cpu", "cpu20k"):
        cfg = load_config("LapMCEnt", [f"env={env}", f"scale={scale}"])
        solver = make_solver(cfg.evaluation.solver, cfg.evaluation.policy)
        assert isinstance(solver, MPCSolver) and cfg.evaluation.model == "ensemble" and cfg.evaluation.min_updates == 4680
        written = recipe_solver(f"scale/{scale}.yaml")
        assert {k: solver.options[k] for k in written} == written and solver.options["propagation"] == "ts_inf"
    # The HalfCheetah quickstart plans too, at a quarter of the model evaluations; the Panda's keeps its SAC.
    quickstart = load_config("quickstart", [f"env={env}"])
    if env == "halfcheetah":
        solver = make_solver(quickstart.evaluation.solver, quickstart.evaluation.policy)
        assert isinstance(solver, MPCSolver) and quickstart.evaluation.model == "ensemble"
        written = recipe_solver("method/quickstart.yaml")
        assert {k: solver.options[k] for k in written} == written and solver.options["propagation"] == "ts_inf"
        assert written["candidates"] < recipe_solver("scale/cpu.yaml")["candidates"]
        assert solver.options["particles"] <= quickstart.evaluation.ensemble.num_samples
    for recipe, overrides in (("LapMCEnt", []), ("LapMCEnt", ["scale=paper"]), *((("quickstart", []),) if env == "panda" else ())):
        cfg = load_config(recipe, [f"env={env}", *overrides])
        assert cfg.evaluation.solver.kind == "sac" and cfg.evaluation.model == "method"
        assert cfg.evaluation.min_updates is None  # the authors' fit: `epochs` only
