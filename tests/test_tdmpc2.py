"""TorchRL's TdMpc2Planner over a Bayesian model: its scores against the library's loop, its choices."""

import pytest
import torch
from tensordict import TensorDict
from test_terminal_value import Chain, step_cost, true_value
from torchrl.modules.models.tdmpc2 import symlog_two_hot_decode

from torchrl_bmbrl.models import DeepEnsemble
from torchrl_bmbrl.solvers import imagined_returns
from torchrl_bmbrl.solvers.tdmpc2 import tdmpc2_planner, two_hot_logits


def test_two_hot_logits_decode_to_the_value_across_magnitudes():
    values = torch.tensor([-5000.0, -12.3, -1e-3, 0.0, 0.37, 7.0, 250.0, 1e5])
    decoded = symlog_two_hot_decode(two_hot_logits(values), -20.0, 20.0, 101).squeeze(-1)
    torch.testing.assert_close(decoded, values, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("bounds", [(-1.0, 1.0), (-2.0, 0.5)])
def test_the_planners_candidate_scores_are_the_librarys_imagined_returns(bounds):
    # The same action sequences scored by TorchRL's planner (through the adapters) and by the
    # library's imagined_returns with the predictive mean, a discount and a terminal value.
    torch.manual_seed(0)
    model = DeepEnsemble(3, 2, num_members=3, hidden_sizes=(16,))
    reward = lambda s, a, s2: s2[:, 0] - 0.1 * a.square().sum(-1)  # noqa: E731
    value = lambda s: s.sum(-1)  # noqa: E731
    low, high = bounds
    policy = tdmpc2_planner(model, reward, value_fn=value, action_low=low, action_high=high, horizon=4, discount=0.9,
                            prior_candidates=0, candidates=8, elites=2)
    states, unit = torch.randn(8, 3), torch.rand(4, 8, 2) * 2 - 1  # the planner's [H, R, A] in [-1, 1]
    with torch.no_grad():
        scores = policy.planner._estimate_value(states, unit).squeeze(-1)
        real = low + (unit + 1) * (high - low) / 2
        expected = imagined_returns(model, states, real.transpose(0, 1).contiguous(), reward, propagation="mean",
                                    discount=0.9, value_fn=value)
    torch.testing.assert_close(scores, expected, rtol=1e-5, atol=1e-4)


def test_the_value_at_the_horizon_turns_the_first_action_around():
    # The chain of test_terminal_value: inside the horizon a step right costs 0.1; the real
    # reward comes past it, which only the value sees.
    model = Chain((0.05, -0.05))
    options = dict(horizon=3, candidates=64, elites=8, iterations=4, prior_candidates=0, discount=1.0)
    plain = tdmpc2_planner(model, step_cost, generator=torch.Generator().manual_seed(0), **options)
    valued = tdmpc2_planner(model, step_cost, value_fn=true_value, generator=torch.Generator().manual_seed(0), **options)
    start = TensorDict({"observation": torch.zeros(1)}, [])
    assert float(valued(start.clone())["action"]) > 0.5
    assert float(plain(start.clone())["action"]) < -0.5


def test_the_draws_come_from_the_generator_and_the_prior_needs_an_actor():
    model = DeepEnsemble(2, 1, num_members=2, hidden_sizes=(8,))
    reward = lambda s, a, s2: -s2.square().sum(-1)  # noqa: E731
    actor = lambda s: torch.full((s.shape[0], 1), 0.3)  # noqa: E731
    td = TensorDict({"observation": torch.ones(2)}, [])
    actions = []
    for seed in (0, 0, 1):
        policy = tdmpc2_planner(model, reward, actor=actor, candidates=32, elites=4, prior_candidates=4,
                                generator=torch.Generator().manual_seed(seed))
        torch.manual_seed(seed + 10)  # the global generator must not matter
        actions.append(torch.stack([policy(td.clone())["action"] for _ in range(2)]))
    assert torch.equal(actions[0], actions[1]) and not torch.equal(actions[0], actions[2])
    with pytest.raises(ValueError, match="prior_candidates=4: expected an actor"):
        tdmpc2_planner(model, reward, prior_candidates=4)


def test_the_mpc_solver_plans_with_the_tdmpc2_backend_and_refuses_what_it_has_not():
    from torchrl.data import Bounded

    from torchrl_bmbrl.configs.recipes import load_config
    from torchrl_bmbrl.envs.tasks import Task
    from torchrl_bmbrl.solvers import MPCSolver, make_solver
    from torchrl_bmbrl.solvers.tdmpc2 import TdMpc2Policy

    task = Task("toy-right", env_id="toy", reward_fn=lambda s, a, s2: s2[..., 0])
    model = Chain((0.0, 0.0))
    solver = MPCSolver(backend="tdmpc2", planner="mppi", propagation="mean", temperature=0.5, horizon=3, candidates=32,
                       elites=4, iterations=3, init_std=1.0)
    policy = solver.solve(model, task, action_spec=Bounded(-1.0, 1.0, shape=(1,)), seed=0)
    assert isinstance(policy, TdMpc2Policy)
    assert float(policy(TensorDict({"observation": torch.zeros(1)}, []))["action"]) > 0.5  # right pays
    assert policy.planner.max_std == 1.0 and policy.planner.num_samples == 32
    tdmpc2 = ["evaluation.solver.kind=mpc", "evaluation.solver.backend=tdmpc2", "evaluation.solver.planner=mppi",
              "evaluation.solver.particles=1", "evaluation.solver.penalty=0.0", "evaluation.solver.uncertainty=members"]
    cfg = load_config("quickstart", [*tdmpc2, "evaluation.solver.propagation=mean"])
    assert isinstance(make_solver(cfg.evaluation.solver, cfg.evaluation.policy), MPCSolver)
    with pytest.raises(Exception, match="propagation='ts_inf' with backend='tdmpc2': expected 'mean'"):
        load_config("quickstart", [*tdmpc2, "evaluation.solver.propagation=ts_inf"])
    with pytest.raises(Exception, match="backend='tdmpc4': expected one of"):
        load_config("quickstart", ["evaluation.solver.kind=mpc", "evaluation.solver.backend=tdmpc4"])
