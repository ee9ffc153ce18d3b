"""In-model policy training has one home (trainers/in_model.py), which the task solver and the
explorer build from plain arguments; the old import paths still lead there."""

import warnings

import pytest
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict
from torchrl.data import Bounded

from torchrl_bmbrl._layers import ALLOWED, layer_of
from torchrl_bmbrl.agents.sac import SACConfig
from torchrl_bmbrl.configs.recipes import load_config
from torchrl_bmbrl.envs.tasks import Task
from torchrl_bmbrl.models import DeepEnsemble
from torchrl_bmbrl.seeding import as_default_generator, generator_of
from torchrl_bmbrl.solvers import SACSolver
from torchrl_bmbrl.trainers import in_model
from torchrl_bmbrl.trainers.exploration import PlanningState, zero_timings
from torchrl_bmbrl.trainers.in_model import PolicyConfig, imagined_start_states, task_relabel, train_in_model

TASK = Task("toy-still", env_id="Pendulum-v1", reward_fn=lambda s, a, s2: -(s2**2).sum(-1))


def tiny_policy(**overrides) -> PolicyConfig:
    return PolicyConfig(**{"episodes": 1, "warmup_episodes": 1, "horizon": 3, "num_actors": 4, "reactive_updates": 2,
                           "sac": SACConfig(hidden_sizes=(8,), batch_size=8), **overrides})


def real_data(n=16, seed=0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    return TensorDict({"observation": torch.randn(n, 3, generator=g), "action": torch.rand(n, 1, generator=g) * 2 - 1,
                       ("next", "observation"): torch.randn(n, 3, generator=g)}, [n])


def test_no_module_below_pipelines_may_import_pipelines():
    # The solvers' lazy imports of pipelines.training are gone, and so are their exceptions.
    assert [key for key in ALLOWED if key[1].startswith("pipelines") and layer_of(key[0]) < layer_of("pipelines")] == []


def test_the_task_solver_trains_what_train_in_model_trains_from_plain_arguments():
    # SACSolver adds only the task's relabelled prefill, the start states and the seed's stream:
    # the same arguments by hand give the same agent, weight for weight.
    model, data, spec = DeepEnsemble(3, 1, num_members=2, hidden_sizes=(8,)), real_data(), Bounded(-1.0, 1.0, shape=(1,))
    policy = tiny_policy(reset_replay=False)
    solved = SACSolver(policy).train(model, TASK, start_state=data["observation"][0], data=data, action_spec=spec, seed=3)
    with as_default_generator(generator_of(3)):
        by_hand, stats = train_in_model(model, imagined_start_states(policy, data["observation"][0], data), spec, policy,
                                        reward_fn=TASK.reward, prefill=task_relabel(data, TASK.reward), seed=3)
    assert stats["updates"] == 2 + 3 and by_hand.num_updates == solved.num_updates == 5
    for (name, a), (_, b) in zip(solved.loss.named_parameters(), by_hand.loss.named_parameters()):
        assert torch.equal(a, b), name
    # The policy's replay kept the real prefill in front (evaluation: no reset), rewarded by the task.
    prefill = task_relabel(data, TASK.reward)
    torch.testing.assert_close(solved.replay_buffer.storage[:16]["next", "reward"], prefill["next", "reward"])


def test_a_recipe_section_and_a_dataclass_train_the_same_agent():
    # The explorer and the solvers hand a recipe's policy node; code hands the dataclass.
    node = load_config("quickstart", ["exploration.policy.episodes=1", "exploration.policy.horizon=3",
                                      "exploration.policy.num_actors=4", "exploration.policy.warmup_episodes=1",
                                      "exploration.policy.reactive_updates=0", "exploration.policy.sac.hidden_sizes=[8]",
                                      "exploration.policy.sac.batch_size=8"]).exploration.policy
    plain = OmegaConf.to_object(node)
    assert type(plain) is PolicyConfig
    model, spec = DeepEnsemble(3, 1, num_members=2, hidden_sizes=(8,)), Bounded(-1.0, 1.0, shape=(1,))
    agents = []
    for policy in (node, plain):
        with as_default_generator(generator_of(0)):
            agents.append(train_in_model(model, torch.zeros(1, 3), spec, policy, reward_fn=TASK.reward, seed=0)[0])
    for a, b in zip(agents[0].loss.parameters(), agents[1].loss.parameters()):
        assert torch.equal(a, b)


def test_the_old_import_paths_lead_to_the_one_home_with_a_future_warning():
    from torchrl_bmbrl import pipelines
    from torchrl_bmbrl.configs import schema
    from torchrl_bmbrl.pipelines import training

    assert schema.PolicyConfig is PolicyConfig
    for name in training.MOVED:
        with pytest.warns(FutureWarning, match=f"trainers.in_model.{name}"):
            assert getattr(training, name) is getattr(in_model, name)
    with pytest.warns(FutureWarning):
        assert pipelines.train_in_model is train_in_model
    with pytest.raises(AttributeError):
        training.not_a_name  # noqa: B018


def test_the_exploration_timings_start_from_one_fresh_constructor():
    a, b = PlanningState(), PlanningState()
    assert a.timings == zero_timings() == {"fit_s": 0.0, "plan_s": 0.0, "act_s": 0.0}
    a.timings["fit_s"] += 1.0
    assert b.timings["fit_s"] == 0.0 and zero_timings()["fit_s"] == 0.0


def test_the_renamed_default_generator_lender_and_its_deprecated_name_draw_alike():
    from torchrl_bmbrl import seeding

    with as_default_generator(generator_of(7)):
        new = torch.rand(3)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with seeding.drawing_from(generator_of(7)):
            old = torch.rand(3)
    assert torch.equal(new, old) and [w.category for w in caught] == [FutureWarning]
