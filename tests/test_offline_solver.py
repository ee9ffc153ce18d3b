"""The offline solver (``evaluation.solver.kind: offline``): IQL on the task-relabelled real data,
no model. It beats random actions on a toy task, trains once per (step, task) in an evaluation
that fits no model and resumes exactly, and its config is checked at load without touching the
shipped recipes."""

import dataclasses

import corridor  # registers "toy-corridor"
import pytest
import torch
import yaml
from tensordict import TensorDict
from torchrl.data import Bounded

from torchrl_bmbrl.configs.options import list_recipes
from torchrl_bmbrl.configs.recipes import ConfigError, load_config, to_yaml
from torchrl_bmbrl.configs.schema import MPCSolverConfig, OfflineSolverConfig, SACSolverConfig
from torchrl_bmbrl.envs.real import make_env
from torchrl_bmbrl.envs.tasks import Task
from torchrl_bmbrl.pipelines import evaluation
from torchrl_bmbrl.pipelines.evaluation import EvaluationRun, run_real_episode
from torchrl_bmbrl.pipelines.exploration import ExplorationRun
from torchrl_bmbrl.solvers import OfflineSolver, make_solver

SMALL = dict(updates=300, batch_size=128, hidden_sizes=(32, 32), lr=1e-3)


def corridor_task():
    return Task("toy-corridor-right", env_id="toy-corridor", reward_fn=lambda s, a, s2: s2[..., 0], episode_length=15)


def corridor_data(steps=400, seed=0):
    """Random actions in the corridor: 10 truncated episodes of 40 steps around x = 5."""
    real = make_env("toy-corridor", seed=seed, max_episode_steps=40)
    generator = torch.Generator().manual_seed(seed)
    actions = torch.rand(steps, 1, generator=generator) * 2 - 1
    td, rows = real.reset(), []
    for action in actions:
        td["action"] = action
        td = real.step(td)
        rows.append(td.select("observation", "action", ("next", "observation"), ("next", "done")).clone())
        td = real.reset() if td["next", "done"].any() else td["next"].exclude("reward")
    return torch.stack(rows)


def test_the_offline_solver_beats_random_actions_on_a_toy_task():
    task, data = corridor_task(), corridor_data()
    env = make_env("toy-corridor", seed=7, max_episode_steps=task.episode_length)
    reset = env.reset()
    # AWR's policy is the data's actions weighted by exp(beta x advantage), so it pushes as hard
    # as beta makes the advantage count: here the action's share of the reward's spread (which
    # the solver divides the rewards by) is small, and IQL's MuJoCo beta of 3 pushes at ~0.45.
    solver = OfflineSolver(**SMALL, beta=10.0)
    # No model: None is as good as any.
    policy = solver.solve(None, task, start_state=reset["observation"], data=data, action_spec=env.action_spec, seed=0)
    assert solver.last_stats["updates"] == 300 and solver.last_stats["transitions"] == 400
    # The data's actions are uniform in [-1, 1]; the task pays for moving right: IQL's policy pushes right.
    actions = policy(TensorDict({"observation": torch.linspace(4.5, 5.5, 11).unsqueeze(-1)}, [11]))["action"]
    assert (actions > 0.5).all(), actions.squeeze(-1)
    score = run_real_episode(env, policy, task, device="cpu", tensordict=reset)
    # Random actions stay near x = 5 (≈ 75 over 15 steps); pushing right all along earns ≈ 105.
    assert score > corridor.random_return(task) + 10


def test_one_policy_per_data_task_and_seed_and_the_same_one_from_the_same_seed():
    task, data, spec = corridor_task(), corridor_data(steps=64), Bounded(-1.0, 1.0, shape=(1,))
    solver = OfflineSolver(updates=20, batch_size=16, hidden_sizes=(8,))
    first = solver.solve(None, task, data=data, action_spec=spec, seed=3)
    assert solver.solve(None, task, data=data, action_spec=spec, seed=3) is first
    other_seed = solver.solve(None, task, data=data, action_spec=spec, seed=4)
    assert other_seed is not first
    # A new data object (the next evaluation step) clears the cache; the same seed retrains the same policy.
    again = solver.solve(None, task, data=data.clone(), action_spec=spec, seed=3)
    assert again is not first
    states = TensorDict({"observation": torch.linspace(0, 10, 7).unsqueeze(-1)}, [7])
    torch.testing.assert_close(again(states.clone())["action"], first(states.clone())["action"], rtol=0, atol=0)
    # Its draws (initial weights, minibatches) come from the seed alone: torch's global stream is left alone.
    before = torch.random.get_rng_state()
    OfflineSolver(updates=2, batch_size=16, hidden_sizes=(8,)).solve(None, task, data=data, action_spec=spec, seed=3)
    assert torch.equal(torch.random.get_rng_state(), before)


def test_the_evaluation_fits_no_model_trains_once_per_task_and_resumes_exactly(tmp_path, monkeypatch):
    cfg = load_config("quickstart", [
        "env=toy-corridor", "evaluation.tasks=[toy-corridor-right]", "exploration.mode=random", "exploration.steps=120",
        "exploration.warmup_steps=40", "exploration.episode_length=40", "evaluation.steps=[120]", "evaluation.episodes=3",
        f"run_dir={tmp_path}", "progress=false", "logger=none", "evaluation.solver.kind=offline",
        "evaluation.solver.updates=30", "evaluation.solver.batch_size=32", "evaluation.solver.hidden_sizes=[16]",
    ])
    ExplorationRun(cfg).run()

    def no_fit(*args, **kwargs):
        raise AssertionError("the offline solver needs no evaluation model")

    trained = []
    train = OfflineSolver.fit

    def counting_train(self, task, **kwargs):
        trained.append(kwargs["seed"])
        return train(self, task, **kwargs)

    monkeypatch.setattr(evaluation, "fit_evaluation_model", no_fit)
    monkeypatch.setattr(OfflineSolver, "fit", counting_train)
    rows = EvaluationRun(cfg).run()
    assert len(rows) == 3 and len(trained) == 1
    assert not list(tmp_path.glob("evaluation_model_*.pt"))
    # Resumed after episode 0: the remaining episodes get the policy the uninterrupted run trained.
    lines = (tmp_path / "evaluation.csv").read_text().splitlines()
    (tmp_path / "evaluation.csv").write_text("\n".join(lines[:2]) + "\n")
    EvaluationRun(cfg).run()
    assert trained == [trained[0]] * 2
    assert (tmp_path / "evaluation.csv").read_text().splitlines() == lines


@pytest.mark.parametrize("override, message", [
    ("updates=-1", r"evaluation\.solver\.updates=-1: expected a positive integer"),
    ("batch_size=0", r"evaluation\.solver\.batch_size=0"),
    ("lr=0", r"evaluation\.solver\.lr=0\.0: expected a positive learning rate"),
    ("hidden_sizes=[]", r"evaluation\.solver\.hidden_sizes=\[\]"),
    ("expectile=0.3", r"evaluation\.solver\.expectile=0\.3: expected in \[0\.5, 1\)"),
    ("beta=-1", r"evaluation\.solver\.beta=-1\.0"),
    ("gamma=1", r"evaluation\.solver\.gamma=1\.0: expected in \[0, 1\)"),
    ("tau=0", r"evaluation\.solver\.tau=0\.0"),
])
def test_a_bad_offline_solver_setting_is_named_at_load(override, message):
    with pytest.raises(ConfigError, match=message):
        load_config("quickstart", ["evaluation.solver.kind=offline", f"evaluation.solver.{override}"])


def test_the_solver_and_its_config_check_the_same_way():
    with pytest.raises(ValueError, match=r"expectile=1\.0: expected in \[0\.5, 1\)"):
        OfflineSolver(expectile=1.0)
    cfg = load_config("quickstart", ["evaluation.solver.kind=offline", "evaluation.solver.updates=500",
                                     "evaluation.solver.hidden_sizes=[64,64]"])
    solver = make_solver(cfg.evaluation.solver, cfg.evaluation.policy)
    assert isinstance(solver, OfflineSolver) and not solver.uses_model and solver.shares_across_episodes
    assert solver.options == {**{f.name: f.default for f in dataclasses.fields(OfflineSolverConfig)
                                 if f.name not in ("kind", "hidden_sizes")}, "updates": 500, "hidden_sizes": [64, 64]}


@pytest.mark.slow  # every recipe at every scale
def test_the_shipped_recipes_resolve_as_before():
    """Every shipped recipe's solver sections list their own kind's fields only: the offline
    kind's fields appear in none of them (``bmbrl config`` is unchanged)."""
    own = {"sac": SACSolverConfig, "mpc": MPCSolverConfig}
    offline_only = {f.name for f in dataclasses.fields(OfflineSolverConfig)} - {
        f.name for cls in own.values() for f in dataclasses.fields(cls)}
    assert offline_only == {"updates", "batch_size", "lr", "hidden_sizes", "expectile", "beta", "gamma", "tau"}
    # Every recipe as shipped, and the sizes that switch the solver (cpu: mpc; paper: sac).
    cases = [(recipe, []) for recipe in list_recipes()]
    # (All 72 of recipe x {none, cpu, cpu20k, paper, panda, halfcheetah_v5} were compared with
    # the resolved configs before the offline kind existed, once, and found equal.)
    cases += [("LapMCEnt", ["scale=cpu"]), ("SAC", ["scale=paper"])]
    for recipe, overrides in cases:
        data = yaml.safe_load(to_yaml(load_config(recipe, overrides)))
        for section in (data["evaluation"]["solver"], data["exploration"]["mpc"]):
            assert set(section) == {f.name for f in dataclasses.fields(own[section["kind"]])}, (recipe, overrides)
