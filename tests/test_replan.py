"""Re-planning as a Trainer hook: the state it plans from, its order, its errors, old checkpoints."""

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.collectors import Collector
from torchrl.trainers import Trainer

from torchrl_bmbrl.envs import make_env
from torchrl_bmbrl.trainers.exploration import ExplorationTrainer, PlanningState
from torchrl_bmbrl.trainers.hooks import ExplorationPolicy, RandomActions, RefitWorldModel, Replan, next_observation


def _trainer(frames, policy, episode_steps=4):
    env = make_env("Pendulum-v1", seed=0, max_episode_steps=episode_steps)
    collector = Collector(env, policy, frames_per_batch=1, total_frames=frames, use_buffers=False,
                          auto_register_policy_transforms=False, trust_policy=True)
    return Trainer(collector=collector, total_frames=frames, frame_skip=1, optim_steps_per_batch=0, loss_module=None,
                   progress_bar=False)


def _constant(value):
    return TensorDictModule(lambda obs: torch.full((*obs.shape[:-1], 1), float(value)), ["observation"], ["action"])


def test_next_observation_is_the_state_the_policy_acts_on_next_resets_included():
    # Pins the reading of TorchRL's collector carrier: after every step, the observation the next
    # policy call gets, which after an episode's end is the new episode's reset state.
    seen = []

    def act(td):
        seen.append(td["observation"].clone())
        return td.set("action", torch.zeros(1))

    trainer = _trainer(10, act, episode_steps=4)
    seen.clear()  # the collector's probe of a plain function's outputs, at construction
    announced, ends = [], []
    trainer.register_op("batch_process", lambda batch: ends.append(bool(batch["next", "done"].any())) or batch)
    trainer.register_op("post_steps", lambda: announced.append(next_observation(trainer).clone()))
    trainer.train()
    assert len(seen) == 10 and len(announced) == 10
    for before_step, state in zip(announced[:-1], seen[1:]):
        assert torch.equal(before_step, state)
    assert ends[3] and ends[7]  # the episodes of 4 steps ended, and the policy went on from resets
    assert not torch.equal(announced[3], announced[2]) and not torch.equal(announced[7], announced[6])


def test_replan_plans_after_each_refit_and_episode_end_from_the_state_it_acts_in():
    plans, acted = [], []
    policy = ExplorationPolicy("cpu", warmup_steps=3, random_actions=RandomActions(-2 * torch.ones(1), 2 * torch.ones(1), seed=0))

    def plan(observation, fallback):
        plans.append((observation.clone(), fallback))
        return _constant(len(plans) / 10)

    trainer = _trainer(12, policy, episode_steps=5)
    trainer.register_op("batch_process", lambda batch: acted.append(batch.squeeze(0).clone()) or batch)
    refit = RefitWorldModel(lambda step: None, PlanningState(), warmup_steps=3, every=4)
    refit.register(trainer)
    Replan(plan, policy, refit).register(trainer)
    trainer.train()
    # Refits at 3, 4, 8; real episodes of 5 steps end after steps 5 and 10.
    planned_at = [3, 4, 5, 8, 10]
    assert len(plans) == len(planned_at)
    for (observation, _), step in zip(plans, planned_at):
        assert torch.equal(observation, acted[step]["observation"])  # the real state it acts in first
    assert plans[0][1] is None and plans[1][1] is not None  # the previous policy is the fallback
    # Each policy acts until the next plan: its constant action, step by step.
    expected = {step: (i + 1) / 10 for i, start in enumerate(planned_at) for step in range(start, 12)
                if i + 1 == len(planned_at) or step < planned_at[i + 1]}
    for step, value in expected.items():
        assert acted[step]["action"].item() == pytest.approx(value)


def test_replan_registered_before_its_refit_hook_is_refused():
    policy = ExplorationPolicy("cpu")
    trainer = _trainer(2, policy)
    refit = RefitWorldModel(lambda step: None, PlanningState(), warmup_steps=1, every=1)
    with pytest.raises(RuntimeError, match="RefitWorldModel hook is not registered on this trainer"):
        Replan(lambda observation, fallback: None, policy, refit).register(trainer)


def test_the_policy_refuses_to_act_past_the_warmup_without_a_plan():
    policy = ExplorationPolicy("cpu", warmup_steps=1, random_actions=RandomActions(-torch.ones(1), torch.ones(1), seed=0))
    td = TensorDict({"observation": torch.zeros(3)}, [])
    assert policy(td.clone())["action"].shape == (1,)  # the warm-up's random action
    with pytest.raises(RuntimeError, match="step 1: the exploration policy has nothing to act with"):
        policy(td.clone())


def test_a_sampled_policy_draws_each_step_from_the_act_stream():
    from torchrl.data import Bounded

    from torchrl_bmbrl.agents.sac import SACConfig, make_sac

    agent = make_sac(3, Bounded(-1.0, 1.0, shape=(2,)), config=SACConfig(hidden_sizes=(8,)))
    td = TensorDict({"observation": torch.zeros(3)}, [])
    runs = []
    for start in (0, 0, 1):
        policy = ExplorationPolicy("cpu", seed=7, start_step=start)
        policy.set(agent.policy(deterministic=False))
        torch.manual_seed(start)  # the global generator must not matter
        runs.append(torch.stack([policy(td.clone())["action"] for _ in range(3)]))
    assert torch.equal(runs[0], runs[1])
    assert torch.equal(runs[0][1:], runs[2][:2])  # a resumed policy draws what the first drew from its step


def test_checkpoints_of_the_older_hook_layout_load_and_unknown_state_is_refused():
    recorder = type("Recorder", (), {"check": lambda self, t, s: None, "record": lambda self, t: None,
                                     "save": lambda self, s, timings: None})()
    trainer = ExplorationTrainer(make_env("Pendulum-v1", seed=0), None, solver=None, recorder=recorder, start_step=0,
                                 total_steps=2, warmup_steps=2, replan_every=2, save_every=2, seed=0)
    state = trainer.checkpoint_state()
    # Run dirs written before re-planning became one hook hold the two stateless hooks it replaced.
    trainer.load_checkpoint_state({**state, "renew_agent": {}, "RelabelWithUtility": {}})
    with pytest.raises(KeyError, match="mystery"):
        trainer.load_checkpoint_state({**state, "mystery": {"weights": torch.zeros(1)}})
