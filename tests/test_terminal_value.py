"""The MPC planner's value at the horizon and policy prior (issue 44, item 1): a toy whose value
is known, the prior's candidates counted in the population, the discount against brute force,
the plain planner unchanged, and the config options named at load."""

import pytest
import torch
import yaml
from tensordict import TensorDict

import torchrl_bmbrl.solvers.mpc as mpc
from torchrl_bmbrl.configs.recipes import ConfigError, load_config, to_yaml
from torchrl_bmbrl.models import DeepEnsemble
from torchrl_bmbrl.models.base import BayesianWorldModel
from torchrl_bmbrl.solvers import MPCPolicy, MPCSolver, imagined_returns, make_solver


class Chain(BayesianWorldModel):
    """``x' = x + a + offset_i`` for member ``i`` (a 1-D chain; the normaliser is the identity)."""

    def __init__(self, offsets=(0.0, 0.0)):
        super().__init__(1, 1, num_samples=len(offsets))
        self.register_buffer("offsets", torch.tensor(offsets))
        self.dummy = torch.nn.Parameter(torch.zeros(()))
        self.independent_members = len(offsets)  # fixed functions: TS∞ holds them

    def reset_parameters(self):
        pass

    def _sample_normalized(self, x):
        mean = x[..., 1:2].unsqueeze(-2) + self.offsets.view(-1, 1)
        return mean, torch.full_like(mean, 1e-8)

    def training_output(self, x):
        raise NotImplementedError("a fixed test double")


# The episode: T = H + K steps of x' = x + a, a in [-1, 1]. Each step pays 0.1 for a step left
# (a distractor inside the horizon); the real reward, x_T, comes at the end, K steps past the
# horizon. The optimal value with k steps left is V_k(x) = x + 0.9 k (push right all along),
# so pushing right (a = +1) is optimal at every step, and a plan that sees only its H steps
# pushes left.
def step_cost(s, a, s2):
    return -0.1 * (s2[..., 0] - s[..., 0])


def true_value(s, k=10):
    return s[..., 0] + 0.9 * k


def brute_force_return(first_action, horizon=3, k=10):
    """The episode's return from x = 0 with ``first_action``, then the best continuation (+1)."""
    x, total = 0.0, 0.0
    for a in [first_action] + [1.0] * (horizon + k - 1):
        total += -0.1 * a
        x += a
    return total + x


@pytest.mark.parametrize(("propagation", "particles"), [("mean", 1), ("ts_inf", 2)])
def test_the_true_terminal_value_finds_the_optimal_first_action_and_the_horizon_alone_does_not(propagation, particles):
    # Members disagree (±0.05 per step): V is averaged over each candidate's particles.
    model = Chain((0.05, -0.05))
    options = dict(horizon=3, candidates=64, iterations=4, elites=8, propagation=propagation, particles=particles)
    plain = MPCPolicy(model, step_cost, generator=torch.Generator().manual_seed(0), **options)
    valued = MPCPolicy(model, step_cost, value_fn=true_value, generator=torch.Generator().manual_seed(0), **options)
    start = torch.zeros(1, 1)
    first_plain, first_valued = float(plain.plan(start)[0, 0, 0]), float(valued.plan(start)[0, 0, 0])
    assert first_valued > 0.5 and first_plain < -0.5
    # The episode itself agrees: +1 first is worth more than -1 first.
    assert brute_force_return(1.0) > brute_force_return(-1.0)
    assert brute_force_return(first_valued) > brute_force_return(first_plain)


def test_a_discount_weighs_each_step_and_the_value_against_a_brute_force_sum():
    # Each step's penalised reward is the difference of the undiscounted returns of successive
    # prefixes of the horizon; the discounted return is their γ^t-weighted sum plus γ^H V(s_H).
    model = Chain((0.5, -0.5))
    obs, actions = torch.zeros(4, 1), torch.rand(4, 5, 1, generator=torch.Generator().manual_seed(1)) * 2 - 1
    options = dict(particles=2, penalty=0.7, uncertainty="particles")
    prefix = [torch.zeros(4)] + [imagined_returns(model, obs, actions[:, :k], step_cost, **options) for k in range(1, 6)]
    steps = [prefix[t + 1] - prefix[t] for t in range(5)]
    gamma = 0.9
    states = obs[:, 0] + actions[:, :, 0].sum(1) + torch.tensor([0.5, -0.5, 0.5, -0.5]) * 5  # members alternate
    expected = sum(gamma**t * steps[t] for t in range(5)) + gamma**5 * 2.0 * states
    got = imagined_returns(model, obs, actions, step_cost, discount=gamma, value_fn=lambda s: 2.0 * s[:, 0], **options)
    torch.testing.assert_close(got, expected, atol=1e-5, rtol=1e-5)
    with pytest.raises(ValueError, match=r"discount=1.5: expected a discount factor in \(0, 1\]"):
        imagined_returns(model, obs, actions, step_cost, discount=1.5)


def closed_loop(actor, horizon, x=0.0):
    out = []
    for _ in range(horizon):
        a = float(actor(torch.tensor([[x]]))[0, 0])
        out.append(a)
        x += a
    return torch.tensor(out)


def test_the_policy_prior_candidates_are_in_the_population_at_every_iteration(monkeypatch):
    scored = []
    score = mpc.imagined_returns

    def recording(model, observation, actions, *args, **kwargs):
        if kwargs.get("actor") is None:
            scored.append(actions.clone())
        return score(model, observation, actions, *args, **kwargs)

    monkeypatch.setattr(mpc, "imagined_returns", recording)

    def actor(s):  # closed loop: its trajectory depends on the imagined states
        return 0.3 - 0.2 * s

    model, horizon, candidates, prior, particles = Chain(), 4, 40, 6, 2
    policy = MPCPolicy(model, step_cost, actor=actor, prior_candidates=prior, horizon=horizon, candidates=candidates,
                       iterations=3, elites=5, propagation="mean", particles=particles,
                       generator=torch.Generator().manual_seed(0))
    policy.plan(torch.zeros(1, 1))
    trajectory = closed_loop(actor, horizon)
    assert len(scored) == 3
    for rows in scored:
        population = rows.view(candidates, particles, horizon)[:, 0]  # a candidate's particles share its actions
        is_prior = torch.isclose(population, trajectory, atol=1e-6).all(-1)
        assert int(is_prior.sum()) == prior and is_prior[-prior:].all()
    # Without the prior, none of the population is the actor's.
    scored.clear()
    MPCPolicy(model, step_cost, horizon=horizon, candidates=candidates, iterations=3, elites=5, propagation="mean",
              particles=particles, generator=torch.Generator().manual_seed(0)).plan(torch.zeros(1, 1))
    assert all(not torch.isclose(r.view(candidates, particles, horizon)[:, 0], trajectory, atol=1e-6).all(-1).any()
               for r in scored)


@pytest.mark.parametrize(("push", "in_elites"), [(1.0, 6), (-1.0, 0)])
def test_the_elites_count_the_prior_candidates_that_made_them(push, in_elites):
    # Under the true value, pushing right is the optimum (all 6 prior candidates are elites),
    # pushing left the worst plan there is (none is).
    policy = MPCPolicy(Chain(), step_cost, value_fn=true_value, actor=lambda s: torch.full_like(s, push),
                       prior_candidates=6, horizon=3, candidates=64, iterations=2, elites=8, propagation="mean",
                       generator=torch.Generator().manual_seed(0))
    policy.plan(torch.zeros(1, 1))
    assert policy.last_prior_elites.tolist() == [in_elites]
    with pytest.raises(ValueError, match="prior_candidates=6 without an actor"):
        MPCPolicy(Chain(), step_cost, prior_candidates=6, candidates=64, elites=8)


def test_without_a_value_the_plan_is_the_plain_planners_bit_for_bit():
    # The presets' planner (TS∞ particles, their spread as the penalty) on random members: the
    # default path, the options at their defaults spelled out, and a zero value (which adds
    # exactly 0.0) give the same plan and leave the generator in the same state.
    torch.manual_seed(0)
    model = DeepEnsemble(3, 2, num_members=4, hidden_sizes=(16,))
    obs = torch.randn(2, 3)
    options = dict(horizon=6, candidates=48, iterations=3, elites=6, particles=4, penalty=1.0, uncertainty="particles")
    plans, states = [], []
    for extra in ({}, {"discount": 1.0, "value_fn": None, "actor": None, "prior_candidates": 0},
                  {"value_fn": lambda s: torch.zeros(s.shape[0])}):
        generator = torch.Generator().manual_seed(5)
        plans.append(MPCPolicy(model, lambda s, a, s2: s2[..., 0], generator=generator, **options, **extra).plan(obs))
        states.append(generator.get_state())
    assert torch.equal(plans[0], plans[1]) and torch.equal(plans[0], plans[2])
    assert torch.equal(states[0], states[1]) and torch.equal(states[0], states[2])
    # The solver of the presets' config builds the plain planner: no value, no prior, no discount.
    cfg = load_config("LapMCEnt", ["scale=cpu"])
    solver = make_solver(cfg.evaluation.solver, cfg.evaluation.policy)
    assert solver.terminal_value == "none" and solver.value_solver is None
    assert (solver.options["discount"], solver.options["prior_candidates"]) == (1.0, 0)


def test_bad_terminal_value_settings_are_named_at_load():
    with pytest.raises(ConfigError, match=r"evaluation\.solver\.terminal_value='critic': expected one of "
                                          r"\('none', 'sac_in_model', 'offline'\)"):
        load_config("quickstart", ["evaluation.solver.terminal_value=critic"])
    with pytest.raises(ConfigError, match=r"evaluation\.solver\.prior_candidates=24: expected 0 with terminal_value='none'"):
        load_config("quickstart", ["evaluation.solver.prior_candidates=24"])
    with pytest.raises(ConfigError, match=r"evaluation\.solver\.prior_candidates=200: expected an integer in \[0, 199\]"):
        load_config("quickstart", ["evaluation.solver.terminal_value=sac_in_model", "evaluation.solver.prior_candidates=200"])
    with pytest.raises(ConfigError, match=r"evaluation\.solver\.discount=1.5: expected a discount factor in \(0, 1\]"):
        load_config("quickstart", ["evaluation.solver.discount=1.5"])
    with pytest.raises(ConfigError, match=r"evaluation\.solver\.terminal_value='sac_in_model' with backend='torchrl'"):
        load_config("quickstart", ["evaluation.solver.backend=torchrl", "evaluation.solver.particles=1",
                                   "evaluation.solver.penalty=0", "evaluation.solver.uncertainty=members",
                                   "evaluation.solver.terminal_value=sac_in_model"])
    with pytest.raises(ConfigError, match=r"exploration\.mpc\.terminal_value='sac_in_model': expected 'none' for the exploring"):
        load_config("LapMCEnt", ["exploration.mpc.terminal_value=sac_in_model"])
    # An option the exploring planner would ignore is refused, not dropped (issue 45, item 4).
    with pytest.raises(ConfigError, match=r"exploration\.mpc\.backend='torchrl': expected 'fast' for the exploring planner"):
        load_config("LapMCEnt", ["exploration.planner=mpc", "exploration.mpc.backend=torchrl", "exploration.mpc.particles=1"])
    with pytest.raises(ValueError, match=r"terminal_value='sac': expected one of \('none', 'sac_in_model', 'offline'\)"):
        MPCSolver(terminal_value="sac")
    with pytest.raises(ValueError, match=r"terminal_value='sac_in_model': expected the in-model agent's policy section"):
        MPCSolver(terminal_value="sac_in_model")
    cfg = load_config("quickstart", ["evaluation.solver.terminal_value=sac_in_model", "evaluation.solver.prior_candidates=10",
                                     "evaluation.solver.discount=0.99"])
    solver = make_solver(cfg.evaluation.solver, cfg.evaluation.policy)
    assert solver.terminal_value == "sac_in_model" and solver.value_solver.policy == cfg.evaluation.policy
    assert (solver.options["prior_candidates"], solver.options["discount"]) == (10, 0.99)


def test_the_new_fields_leave_every_other_value_as_it_was():
    """A recipe resolves to the values it had before the three fields existed, plus those
    fields at their defaults."""
    for recipe, overrides in (("quickstart", []), ("LapMCEnt", ["scale=cpu"]), ("SAC", ["scale=paper"])):
        data = yaml.safe_load(to_yaml(load_config(recipe, overrides)))
        for section in (data["evaluation"]["solver"], data["exploration"]["mpc"]):
            if section["kind"] == "mpc":
                assert (section["terminal_value"], section["discount"], section["prior_candidates"]) == ("none", 1.0, 0)


@pytest.mark.parametrize("device", ["cpu", pytest.param("cuda", marks=pytest.mark.skipif(not torch.cuda.is_available(),
                                                                                         reason="needs CUDA"))])
def test_a_sac_agents_critic_and_actor_plan_where_the_model_is(device):
    from torchrl.data import Bounded

    from torchrl_bmbrl.agents.sac import SACConfig, make_sac
    from torchrl_bmbrl.solvers import sac_actor, sac_value

    torch.manual_seed(0)
    model = DeepEnsemble(3, 1, num_members=2, hidden_sizes=(8,), device=device)
    agent = make_sac(3, Bounded(-1.0, 1.0, shape=(1,)), config=SACConfig(hidden_sizes=(8,)), device=device)
    generator = torch.Generator(device=device).manual_seed(0)
    value = sac_value(agent)
    states = torch.randn(5, 3, device=device)
    # The minimum of the two critics at the deterministic action.
    td = agent.policy(deterministic=True)(TensorDict({"observation": states}, [5]))
    qs = []
    for i in range(2):
        with agent.loss.qvalue_network_params[i].to_module(agent.loss.qvalue_network):
            qs.append(agent.loss.qvalue_network(td.clone())["state_action_value"].squeeze(-1))
    assert not torch.equal(qs[0], qs[1])
    torch.testing.assert_close(value(states), torch.minimum(*qs))
    policy = MPCPolicy(model, lambda s, a, s2: s2[..., 0], value_fn=value, actor=sac_actor(agent, generator=generator),
                       prior_candidates=4, horizon=3, candidates=16, iterations=2, elites=4, particles=2, generator=generator)
    plan = policy.plan(torch.zeros(1, 3, device=device))
    assert plan.shape == (1, 3, 1) and plan.device.type == device and torch.isfinite(plan).all()
    assert policy.last_prior_elites.device.type == device and 0 <= int(policy.last_prior_elites) <= 4


# A chain where every step pays the position reached, x', minus 1.5 × the push: one step ahead
# a push left pays most (x − 0.5 a), but a step right raises every later reward by one, so under
# any policy V(x) has slope 1 / (1 − γ) in x on the data's range, and pushing right is optimal.
def position_reward(s, a, s2):
    return s2[..., 0] - 1.5 * a[..., 0]


def chain_data(n=2000, seed=0):
    g = torch.Generator().manual_seed(seed)
    x, a = torch.rand(n, 1, generator=g) * 10 - 5, torch.rand(n, 1, generator=g) * 2 - 1
    return TensorDict({"observation": x, "action": a, ("next", "observation"): x + a}, [n])


def test_the_offline_value_learns_the_chains_slope_and_turns_the_one_step_plan_around():
    from torchrl.data import Bounded

    from torchrl_bmbrl.envs.tasks import Task
    from torchrl_bmbrl.solvers.offline import iql_value

    task, spec, data = Task("chain-right", env_id="none", reward_fn=position_reward), Bounded(-1.0, 1.0, shape=(1,)), chain_data()
    options = dict(updates=1000, batch_size=128, hidden_sizes=(32, 32), gamma=0.5, lr=1e-3)
    plan = dict(horizon=1, candidates=64, iterations=3, elites=8, propagation="mean")
    start = TensorDict({"observation": torch.zeros(1)}, [])
    plain = MPCSolver(**plan).solve(Chain(), task, action_spec=spec, seed=0)
    solver = MPCSolver(terminal_value="offline", value_options=options, discount=0.5, **plan)
    valued = solver.solve(Chain(), task, action_spec=spec, seed=0, data=data)
    # The plan's value is the IQL agent that OfflineSolver.fit trains (fitted once, cached).
    value = iql_value(solver.value_solver.agent(task, data=data, action_spec=spec, seed=0))
    x = torch.linspace(-3, 3, 7).unsqueeze(-1)
    slope = float((value(x[-1:]) - value(x[:1])) / 6.0)
    # The closed form, 1 / (1 − 0.5) = 2 in the task reward's unit (the network learnt the
    # standardised reward's); 1000 updates leave it a little short (1.6 at 800).
    assert 1.4 < slope < 2.6, slope
    # Right is the plan's optimum once 0.5 · slope (γ V's gain per unit push) passes the 0.5 it costs.
    assert float(plain(start.clone())["action"]) < -0.5 and float(valued(start.clone())["action"]) > 0.5
    # One IQL agent serves every episode of a (data, task): the evaluation hands them one seed.
    solver = MPCSolver(terminal_value="offline", value_options={**options, "updates": 3}, discount=0.5, **plan)
    fits = []
    fit = solver.value_solver.fit
    solver.value_solver.fit = lambda *args, **kwargs: fits.append(kwargs["seed"]) or fit(*args, **kwargs)
    for _ in range(2):
        solver.solve(Chain(), task, action_spec=spec, seed=3, data=data)
    assert fits == [3] and solver.shares_across_episodes and not MPCSolver(**plan).shares_across_episodes
    with pytest.raises(ValueError, match=r"terminal_value='offline'\)\.solve needs data"):
        MPCSolver(terminal_value="offline", **plan).solve(Chain(), task, action_spec=spec, seed=0)
    with pytest.raises(ValueError, match=r"value_options=\{'updates': 5\}: expected None unless terminal_value='offline'"):
        MPCSolver(value_options={"updates": 5})
