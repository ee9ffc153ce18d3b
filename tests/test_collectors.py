"""The imagined-episode collector: the batches and the training of TorchRL's collector, from the same seeds."""

from __future__ import annotations

import logging

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import Bounded
from torchrl.envs import RewardScaling

from torchrl_bmbrl.agents.sac import SACConfig
from torchrl_bmbrl.collectors import ImaginedEpisodeCollector
from torchrl_bmbrl.configs.schema import PolicyConfig
from torchrl_bmbrl.models import DeepEnsemble, SubnetLaplace
from torchrl_bmbrl.trainers.in_model import make_agent, make_imagined_env
from torchrl_bmbrl.trainers.sac import make_sac_trainer, train_policy_in_env
from torchrl_bmbrl.utilities import make_utility

B, T = 4, 5


def _setup(kind: str, sampling: str, device: str = "cpu", penalty: float = 0.0):
    g = torch.Generator().manual_seed(0)
    obs, act = torch.randn(96, 3, generator=g), torch.rand(96, 2, generator=g) * 2 - 1
    data = TensorDict({"observation": obs, "action": act, ("next", "observation"): obs + 0.1 * act.sum(-1, keepdim=True)}, [96])
    torch.manual_seed(0)
    model = {
        "ensemble": lambda: DeepEnsemble(3, 2, num_members=4, hidden_sizes=(16,)),
        "laplace": lambda: SubnetLaplace(3, 2, num_samples=4, subnet_size=20, hidden_sizes=(16, 16)),
    }[kind]()
    model.fit(data, epochs=2, batch_size=32, seed=0)
    model.to(device)
    spec = Bounded(-torch.ones(2, device=device), torch.ones(2, device=device), shape=(2,), device=device)
    cfg = PolicyConfig(episodes=2, horizon=T, num_actors=B, warmup_episodes=1, reactive_updates=0, sampling=sampling,
                       sac=SACConfig(hidden_sizes=[16, 16], batch_size=16))
    agent = make_agent(model, spec, cfg, device=device)
    utility = make_utility("entropy", squash=True)

    def env():
        return make_imagined_env(model, obs.to(device), spec, cfg, utility=utility,
                                 observation_transform=agent.observation_transform, device=device, seed=4, penalty=penalty)

    return env, agent, cfg


@pytest.mark.parametrize("kind,sampling,penalty", [("ensemble", "ts1", 0.0), ("laplace", "moments", 0.0),
                                                   ("laplace", "mean", 0.0), ("ensemble", "ts1", 0.7)])
@pytest.mark.parametrize("deterministic", [True, False])
def test_episode_batches_equal_torchrl_collector_batches(kind, sampling, penalty, deterministic, device="cpu"):
    """One random and two policy episodes: every entry TorchRL's collector yields (but the
    root copies of the predictions) is there, equal from the same seeds; with the MOPO penalty
    too (a penalised task agent trains on the episode collector)."""
    env, agent, _ = _setup(kind, sampling, device, penalty)
    policy = agent.policy(deterministic=deterministic)
    torch.manual_seed(1)
    with torch.random.fork_rng():  # as make_sac_trainer builds it: its probe of the policy draws
        collector = Collector(env(), policy, frames_per_batch=B * T, total_frames=3 * B * T, init_random_frames=B * T,
                              track_traj_ids=False, trust_policy=True, auto_register_policy_transforms=False)
    reference = list(collector)
    torch.manual_seed(1)
    batches = list(ImaginedEpisodeCollector(env(), policy, total_frames=3 * B * T, init_random_frames=B * T))
    assert len(batches) == len(reference) == 3
    for ours, theirs in zip(batches, reference):
        assert ours.shape == theirs.shape == (B, T)
        keys = set(theirs.keys(True, True)) - {k for k in theirs.keys(True, True) if k[0] == "prediction"}
        # TorchRL's random policy leaves the actor's outputs (loc, scale) out of nothing: those are zeros.
        missing = keys - set(ours.keys(True, True))
        assert missing <= {"loc", "scale"} and (not missing or (theirs["scale"] == 0).all())
        for key in keys - missing:
            torch.testing.assert_close(ours[key], theirs[key], rtol=1e-5, atol=1e-6, msg=str(key))
        assert set(agent.transition_keys) <= set(ours.keys(True, True))


def test_training_with_either_collector_is_the_same_training(monkeypatch):
    """The whole exploration-agent schedule through ``train_policy_in_env``: the same returns,
    losses and weights; the same order of steps and updates."""
    env, _, cfg = _setup("laplace", "moments")
    runs = {}
    for collector in ("torchrl", "imagined"):
        torch.manual_seed(2)
        agent = make_agent(env().base_env.world_model, Bounded(-torch.ones(2), torch.ones(2), shape=(2,)), cfg)
        events = []
        step = type(env().base_env)._step
        monkeypatch.setattr(type(env().base_env), "_step", lambda self, td: (events.append("s"), step(self, td))[1])
        optimize = type(agent).optimize
        monkeypatch.setattr(type(agent), "optimize", lambda self, batch: (events.append("u"), optimize(self, batch))[1])
        stats = train_policy_in_env(env(), agent, episodes=2, steps_per_episode=T, warmup_episodes=1, collector=collector)
        monkeypatch.undo()
        runs[collector] = (stats, agent, "".join(events))
    (ref, ref_agent, ref_events), (ours, agent, events) = runs["torchrl"], runs["imagined"]
    assert events == ref_events == "s" * T + ("s" * T + "u" * T) * 2
    assert ours["env_steps"] == ref["env_steps"] == 3 * B * T
    assert ours["updates"] == ref["updates"] == 2 * T
    for name in ("episode_returns", "warmup_returns", "loss_actor", "loss_qvalue"):
        torch.testing.assert_close(torch.tensor(ours[name]), torch.tensor(ref[name]), rtol=1e-4, atol=1e-5, msg=name)
    for (name, p), q in zip(agent.loss.named_parameters(), ref_agent.loss.parameters()):
        torch.testing.assert_close(p, q, rtol=1e-4, atol=1e-5, msg=name)


def test_the_trainer_picks_the_episode_collector_only_where_it_applies(caplog):
    env, agent, _ = _setup("ensemble", "ts1")
    kwargs = dict(total_steps=2 * T, steps_per_episode=T)
    caplog.set_level(logging.DEBUG, logger="torchrl_bmbrl.trainers.sac")
    assert isinstance(make_sac_trainer(env(), agent, **kwargs).collector, ImaginedEpisodeCollector)
    assert "make_sac_trainer: ImaginedEpisodeCollector (collector='auto'" in caplog.messages[-1]
    assert isinstance(make_sac_trainer(env(), agent, collector="torchrl", **kwargs).collector, Collector)
    assert "TorchRL's Collector (collector='torchrl')" in caplog.messages[-1]
    assert isinstance(make_sac_trainer(env(), agent, update_schedule="step", **kwargs).collector, Collector)
    assert "does not apply: the schedule is per step" in caplog.messages[-1]
    other = env().append_transform(RewardScaling(0.0, 2.0))
    assert isinstance(make_sac_trainer(other, agent, **kwargs).collector, Collector)
    # A transform the episode collector does not know falls back, and the log says which.
    assert "does not apply: it has transforms ['RewardScaling']" in caplog.messages[-1]
    assert caplog.records[-1].levelno == logging.INFO
    make_sac_trainer(other, agent, **kwargs)  # the same choice again: logged once at INFO
    assert caplog.records[-1].levelno == logging.DEBUG
    with pytest.raises(ValueError, match="RewardScaling"):
        make_sac_trainer(other, agent, collector="imagined", **kwargs)
    with pytest.raises(ValueError, match="the schedule is per step"):
        make_sac_trainer(env(), agent, collector="imagined", update_schedule="step", **kwargs)
    with pytest.raises(ValueError, match="collector='fast'"):
        make_sac_trainer(env(), agent, collector="fast", **kwargs)
    with pytest.raises(ValueError, match="total_frames=7"):
        ImaginedEpisodeCollector(env(), agent.policy(), total_frames=7)
    with pytest.raises(ValueError, match="policy=None"):
        ImaginedEpisodeCollector(env(), None, total_frames=2 * B * T, init_random_frames=B * T)


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
@pytest.mark.parametrize("kind,sampling", [("ensemble", "ts1"), ("laplace", "moments")])
def test_episode_batches_equal_torchrl_collector_batches_on_cuda(kind, sampling):
    test_episode_batches_equal_torchrl_collector_batches(kind, sampling, 0.0, deterministic=False, device="cuda")
