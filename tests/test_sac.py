"""SAC builder and the in-env trainer, on a batched toy env with a closed-form optimum.

``ToyTargetEnv`` (tests/toy_envs.py): ``[64]`` parallel bandits, state ``s ~ U[-1, 1]``,
``reward = −(a − s/2)²`` (optimum ``a* = s/2``, reward 0), ``alt_reward = −(a + s/2)²``.
An untrained tanh policy acts near 0 (squared error to the optimum ≈ E[s²/4] = 1/12); a random
one earns ≈ −0.417 per step.
"""

from __future__ import annotations

import copy
import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Unbounded
from torchrl.envs.utils import check_env_specs
from torchrl.record.loggers import CSVLogger
from toy_envs import ToyTargetEnv, policy_error

from torchrl_bmbrl.agents.sac import SACAgent, SACConfig, make_sac
from torchrl_bmbrl.trainers.sac import make_sac_trainer, train_policy_in_env

GAIN = 0.5
SMALL = dict(hidden_sizes=(32, 32), batch_size=256)
#: TorchRL's own SAC v2, one override away from the authors' defaults (docs/sac.md).
TORCHRL_V2 = dict(version=2, activation="relu", init="torchrl", log_std="softplus", grad_clip=None, action_penalty=0.0)


def _agent(env, precision="fp32", **overrides):
    torch.manual_seed(0)
    return make_sac(1, env.action_spec, config=SACConfig(**{**SMALL, **overrides}), precision=precision)


def test_toy_env_specs():
    env = ToyTargetEnv(seed=0)
    check_env_specs(env)
    assert env.batch_size == (64,)


# bf16 in the slow call (the slowest of the three on a CPU).
@pytest.mark.parametrize("variant, precision", [("authors", "fp32"), ("torchrl_v2", "fp32"),
                                                pytest.param("authors", "bf16", marks=pytest.mark.slow)])
def test_sac_reaches_known_optimum_in_batched_env(variant, precision):
    env = ToyTargetEnv(batch_size=(64,), gain=GAIN, seed=0)
    agent = _agent(env, precision=precision, **(TORCHRL_V2 if variant == "torchrl_v2" else {}))
    assert (agent.loss.value_network_params is not None) == (variant == "authors")
    deterministic = agent.policy(deterministic=True)
    before = policy_error(deterministic, gain=GAIN)
    stats = train_policy_in_env(env, agent, episodes=10, steps_per_episode=30, warmup_episodes=1)
    after = policy_error(deterministic, gain=GAIN)

    assert before == pytest.approx(1 / 12, abs=0.02)
    assert after < 0.005 and after < 0.05 * before
    # Deployed (deterministic) return per step vs the random warm-up's, and the optimum 0.
    with torch.no_grad():
        rollout = env.rollout(20, deterministic)
    per_step = rollout["next", "reward"].mean().item()
    random_per_step = stats["warmup_returns"][0] / 30
    assert random_per_step == pytest.approx(-(1 / 3 + GAIN**2 / 3), abs=0.05)
    assert per_step > -0.01
    # Bookkeeping: as many updates as policy steps, B transitions per step.
    assert stats["updates"] == 10 * 30 == agent.num_updates
    assert stats["env_steps"] == 11 * 30 * 64 == stats["replay_size"]
    assert len(stats["episode_returns"]) == len(stats["loss_qvalue"]) == 10
    assert stats["episode_returns"][-1] > stats["episode_returns"][0]
    assert all(a == pytest.approx(0.02) for a in stats["alpha"])


def test_sac_v1_trains_its_value_network():
    # The authors' SAC (a fork of MAX) is the original version with a state-value network.
    env = ToyTargetEnv(batch_size=(64,), gain=GAIN, seed=0)
    agent = _agent(env, version=1)
    trained = {id(p) for g in agent.optimizer.param_groups for p in g["params"]}
    assert agent.loss.value_network_params is not None
    assert all(id(p) in trained for p in agent.loss.value_network_params.values(True, True))
    value_before = [p.clone() for p in agent.loss.value_network_params.values(True, True)]
    deterministic = agent.policy(deterministic=True)
    before = policy_error(deterministic, gain=GAIN)
    train_policy_in_env(env, agent, episodes=10, steps_per_episode=30, warmup_episodes=1)
    after = policy_error(deterministic, gain=GAIN)
    assert after < 0.01 and after < 0.1 * before
    assert "loss_value" in agent.update(env.rollout(2).reshape(-1))
    value_after = list(agent.loss.value_network_params.values(True, True))
    assert any(not torch.equal(a, b) for a, b in zip(value_before, value_after))
    with pytest.raises(ValueError, match="version=3: expected one of"):
        SACConfig(version=3)
    with pytest.raises(ValueError, match="precision='fp16'"):
        make_sac(1, env.action_spec, config=SACConfig(**SMALL), precision="fp16")


def test_set_keys_trains_on_another_reward_key():
    env = ToyTargetEnv(gain=GAIN, seed=1)
    agent = _agent(env)
    train_policy_in_env(
        env, agent, episodes=10, steps_per_episode=30, warmup_episodes=1, reward_key="alt_reward"
    )
    assert agent.reward_key == "alt_reward"
    assert agent.loss.value_estimator.tensor_keys.reward == "alt_reward"
    deterministic = agent.policy(deterministic=True)
    assert policy_error(deterministic, gain=GAIN, sign=-1.0) < 0.005
    assert policy_error(deterministic, gain=GAIN, sign=+1.0) > 0.2


def test_prefill_and_reactive_updates_learn_without_imagination():
    env = ToyTargetEnv(gain=GAIN, seed=2)
    torch.manual_seed(2)
    data = env.rollout(20)  # random actions: [64, 20] transitions
    data["next", "utility"] = data["next", "alt_reward"] * 2.0  # a relabelled reward
    agent = _agent(env)
    stats = train_policy_in_env(
        env,
        agent,
        episodes=0,
        steps_per_episode=1,
        warmup_episodes=0,
        reward_key="utility",
        prefill=data,
        reactive_updates=300,
    )
    assert stats["updates"] == 300 and stats["env_steps"] == 0
    assert stats["replay_size"] == 64 * 20
    assert set(stats["reactive_losses"]) >= {"loss_actor", "loss_qvalue"}
    # Trained only on the relabelled prefill: it follows the utility's optimum a = −s/2.
    assert policy_error(agent.policy(deterministic=True), gain=GAIN, sign=-1.0) < 0.01


def test_prefill_then_imagination_keeps_only_sac_entries():
    env = ToyTargetEnv(batch_size=(8,), seed=3)
    data = env.rollout(5)
    agent = _agent(env, batch_size=16)
    stats = train_policy_in_env(
        env, agent, episodes=2, steps_per_episode=3, warmup_episodes=1, updates_per_step=2,
        prefill=data, reactive_updates=4,
    )
    assert stats["updates"] == 4 + 2 * 3 * 2
    assert stats["replay_size"] == 8 * 5 + 3 * 3 * 8
    stored = agent.replay_buffer.sample().exclude("index")
    assert set(stored.keys(True, True)) == set(agent.transition_keys)  # no loc/scale/alt_reward


def test_policy_modes_and_action_bounds():
    spec = Bounded(torch.tensor([0.0, -3.0]), torch.tensor([1.0, 5.0]), shape=(2,))
    torch.manual_seed(0)
    agent = make_sac(4, spec, config=SACConfig(hidden_sizes=(8,)))
    td = TensorDict({"observation": torch.randn(1000, 4)}, [1000])
    deterministic = agent.policy(deterministic=True)
    first, second = deterministic(td.clone()), deterministic(td.clone())
    torch.testing.assert_close(first["action"], second["action"], rtol=0, atol=0)
    # Deterministic = the tanh of the mean, mapped affinely onto [low, high].
    low, high = spec.space.low, spec.space.high
    expected = low + (high - low) * (torch.tanh(first["loc"]) + 1) / 2
    torch.testing.assert_close(first["action"], expected, rtol=1e-5, atol=1e-5)
    sampled = agent.policy(deterministic=False)(td.clone())["action"]
    assert not torch.equal(sampled, first["action"])
    assert (sampled >= low).all() and (sampled <= high).all()


def test_auto_tuned_alpha_moves_fixed_alpha_does_not():
    env = ToyTargetEnv(batch_size=(16,), seed=4)
    batch = env.rollout(8).reshape(-1)
    fixed = _agent(env, batch_size=128)
    tuned = _agent(env, batch_size=128, fixed_alpha=False, alpha=1.0)
    for _ in range(20):
        fixed_losses, tuned_losses = fixed.update(batch), tuned.update(batch)
    assert fixed_losses["alpha"] == pytest.approx(0.02)
    def trains_alpha(agent):
        return any(p is agent.loss.log_alpha for g in agent.optimizer.param_groups for p in g["params"])

    assert trains_alpha(tuned) and not trains_alpha(fixed)
    assert not math.isclose(tuned_losses["alpha"], 1.0, rel_tol=1e-3)


def test_state_dict_round_trip():
    env = ToyTargetEnv(batch_size=(16,), seed=5)
    batch = env.rollout(4).reshape(-1)
    agent = _agent(env, batch_size=64)
    for _ in range(3):
        agent.update(batch)
    torch.manual_seed(123)
    clone = make_sac(1, env.action_spec, config=SACConfig(**SMALL))
    clone.load_state_dict(agent.state_dict())
    td = TensorDict({"observation": torch.linspace(-1, 1, 11).unsqueeze(-1)}, [11])
    torch.testing.assert_close(
        clone.policy(deterministic=True)(td.clone())["action"],
        agent.policy(deterministic=True)(td.clone())["action"],
    )
    assert clone.num_updates == 3


@pytest.mark.slow  # two trainings
def test_a_trainer_checkpoint_carries_the_optimiser_state():
    # The trainer's state (TorchRL's checkpoint content) holds the agent's Adam moments: loading
    # it into a fresh agent's trainer makes the next update the same.
    env = ToyTargetEnv(batch_size=(8,), seed=7)
    agent = _agent(env, batch_size=16)
    trainer = make_sac_trainer(env, agent, total_steps=6, steps_per_episode=3)
    saved = []
    # A checkpoint as TorchRL's save_trainer takes it, mid-run (the collector is shut down after).
    trainer.register_op("post_optim", lambda: saved.append(copy.deepcopy(trainer.state_dict())))
    trainer.train()
    state = saved[-1]["optimization_stepper"]
    moments = [s["exp_avg"] for s in state["optimizer"]["state"].values()]
    assert moments and any(m.abs().sum() > 0 for m in moments)
    fresh = _agent(env, batch_size=16)
    restored = make_sac_trainer(env, fresh, total_steps=6, steps_per_episode=3)
    restored.load_state_dict(saved[-1])
    assert fresh.num_updates == agent.num_updates > 0
    batch = env.rollout(2).reshape(-1)
    torch.manual_seed(5)
    expected = agent.update(batch.clone())
    torch.manual_seed(5)
    assert fresh.update(batch.clone()) == pytest.approx(expected)


def test_logger_receives_episode_scalars(tmp_path):
    env = ToyTargetEnv(batch_size=(8,), seed=6)
    agent = _agent(env, batch_size=16)
    csv = CSVLogger("sac", log_dir=str(tmp_path))
    train_policy_in_env(env, agent, episodes=2, steps_per_episode=2, warmup_episodes=0, logger=csv)
    logged = {path.stem for path in tmp_path.rglob("*.csv")}
    assert {"episode_return", "loss_qvalue", "loss_actor"} <= logged


def test_bad_inputs_fail_before_any_step():
    env = ToyTargetEnv(batch_size=(4,), seed=7)
    agent = _agent(env, batch_size=8)
    with pytest.raises(ValueError, match="^alpha="):
        SACConfig(alpha=0.0)
    with pytest.raises(ValueError, match="^activation="):
        SACConfig(activation="swish!")
    with pytest.raises(ValueError, match="Bounded"):
        make_sac(3, Unbounded(shape=(2,)))
    with pytest.raises(ValueError, match="reward_key='utility'"):
        train_policy_in_env(env, agent, episodes=1, steps_per_episode=1, reward_key="utility")
    with pytest.raises(ValueError, match="steps_per_episode=0"):
        train_policy_in_env(env, agent, episodes=1, steps_per_episode=0)
    with pytest.raises(ValueError, match="reactive_updates=5"):
        train_policy_in_env(env, agent, episodes=0, steps_per_episode=1, reactive_updates=5)
    with pytest.raises(ValueError, match="prefill lacks"):
        train_policy_in_env(
            env, agent, episodes=0, steps_per_episode=1, reward_key="alt_reward",
            prefill=env.rollout(2).exclude(("next", "alt_reward")),
        )
    assert len(agent.replay_buffer) == 0 and agent.num_updates == 0


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_sac_trains_on_cuda():
    env = ToyTargetEnv(batch_size=(128,), gain=GAIN, seed=0, device="cuda")
    torch.manual_seed(0)
    agent = make_sac(1, env.action_spec, config=SACConfig(**SMALL), device="cuda")
    stats = train_policy_in_env(env, agent, episodes=10, steps_per_episode=30, warmup_episodes=1)
    assert agent.replay_buffer.sample()["observation"].device.type == "cuda"
    assert stats["updates"] == 300
    error = policy_error(agent.policy(deterministic=True), gain=GAIN, device="cuda")
    assert error < 0.005


# The authors' SAC (MAX's sac.py): networks, loss, clipping, schedule, replay -----------------
def _batch(n=64, obs=3, act=2, reward_scale=1.0, obs_scale=1.0, seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorDict({
        "observation": obs_scale * torch.randn(n, obs, generator=g), "action": torch.rand(n, act, generator=g) * 2 - 1,
        ("next", "observation"): obs_scale * torch.randn(n, obs, generator=g),
        ("next", "reward"): reward_scale * torch.randn(n, 1, generator=g),
        ("next", "done"): torch.zeros(n, 1, dtype=torch.bool), ("next", "terminated"): torch.zeros(n, 1, dtype=torch.bool),
    }, [n])


def _linear_layers(params):
    return {k: v for k, v in params.flatten_keys().items() if k.endswith("weight")}


def test_authors_networks_are_leaky_relu_orthogonal_with_zero_biases():
    torch.manual_seed(0)
    agent = make_sac(3, Bounded(-1.0, 1.0, shape=(2,)), config=SACConfig(hidden_sizes=(16, 16)))
    assert agent.config.version == 1 and agent.config.activation == "leaky_relu"
    assert any(isinstance(m, torch.nn.LeakyReLU) for m in agent.actor.modules())
    loss = agent.loss
    for params in (loss.actor_network_params, loss.qvalue_network_params, loss.value_network_params):
        flat = params.flatten_keys()
        assert all(v.abs().max() == 0 for k, v in flat.items() if k.endswith("bias"))
        for name, weight in _linear_layers(params).items():
            for w in weight.reshape(-1, *weight.shape[-2:]):  # each Q copy on its own
                small = min(w.shape)
                gram = w @ w.T if w.shape[0] == small else w.T @ w
                torch.testing.assert_close(gram, torch.eye(small), atol=1e-5, rtol=0, msg=name)
    # The two Q networks are independent draws, not copies.
    first = next(iter(_linear_layers(loss.qvalue_network_params).values()))
    assert not torch.allclose(first[0], first[1])
    # The value network's Polyak target starts at the value network itself.
    for a, b in zip(loss.value_network_params.values(True, True), loss.target_value_network_params.values(True, True)):
        assert torch.equal(a, b)


def test_a_fresh_actor_has_log_std_minus_9_at_a_zero_input_and_torchrl_softplus_is_one_override_away():
    spec = Bounded(-1.0, 1.0, shape=(2,))
    zero = TensorDict({"observation": torch.zeros(5, 3)}, [5])
    authors = make_sac(3, spec, config=SACConfig(hidden_sizes=(16,)))
    out = authors.actor(zero.clone())
    torch.testing.assert_close(out["scale"].log(), torch.full((5, 2), -9.0))
    # The squash stays inside [-20, 2] for any pre-activation.
    from torchrl_bmbrl.agents.sac import TanhRangeNormalParams

    _, scale = TanhRangeNormalParams()(torch.tensor([[0.0, -1e4], [0.0, 1e4]]))
    torch.testing.assert_close(scale.log().squeeze(-1), torch.tensor([-20.0, 2.0]))
    torchrl = make_sac(3, spec, config=SACConfig(hidden_sizes=(16,), log_std="softplus", init="torchrl"))
    assert torchrl.actor(zero.clone())["scale"].log().abs().max() < 1.0  # TorchRL's std starts near 1


def test_actor_loss_adds_the_authors_regulariser():
    spec = Bounded(-1.0, 1.0, shape=(2,))
    torch.manual_seed(0)
    agent = make_sac(3, spec, config=SACConfig(hidden_sizes=(16,), action_penalty=0.001))
    batch = _batch()
    # Give the actor a non-trivial mean and std, so both terms count.
    with torch.no_grad():
        for p in agent.loss.actor_network_params.values(True, True):
            p.add_(0.3 * torch.randn_like(p))
    torch.manual_seed(7)
    penalised = agent.loss.actor_loss(batch.clone())[0]
    params = agent.actor(batch.select("observation").clone())
    loc, scale = params["loc"], params["scale"]
    agent.loss.action_penalty = 0.0
    torch.manual_seed(7)
    plain = agent.loss.actor_loss(batch.clone())[0]
    expected = 0.001 * (torch.tanh(loc).pow(2).mean() + scale.log().pow(2).mean())
    assert expected > 1e-4
    torch.testing.assert_close(penalised - plain, expected, rtol=1e-4, atol=1e-7)


@pytest.mark.parametrize("grad_clip", [5.0, None])
def test_gradients_are_clipped_by_value_at_5(monkeypatch, grad_clip):
    torch.manual_seed(0)
    agent = make_sac(3, Bounded(-1.0, 1.0, shape=(2,)), config=SACConfig(hidden_sizes=(16,), batch_size=64, grad_clip=grad_clip))
    seen = {}
    networks = {"actor": agent.loss.actor_network_params, "qvalue": agent.loss.qvalue_network_params,
                "value": agent.loss.value_network_params}
    original = agent.optimizer.step

    def recording(*args, **kwargs):
        for name, params in networks.items():
            seen[name] = max(p.grad.abs().max() for p in params.values(True, True)).item()
        return original(*args, **kwargs)

    monkeypatch.setattr(agent.optimizer, "step", recording)
    # Huge rewards and states: every network's gradients far above 5.
    agent.update(_batch(reward_scale=1e4, obs_scale=1e3))
    assert set(seen) == {"actor", "qvalue", "value"}
    if grad_clip is None:
        assert min(seen.values()) > 5
    else:
        assert seen == pytest.approx({"actor": 5.0, "qvalue": 5.0, "value": 5.0})


def _schedule(monkeypatch, env, agent, **kwargs):
    """The order of env steps ("s") and SAC updates ("u") of one training run."""
    events = []
    step = type(env)._step
    monkeypatch.setattr(type(env), "_step", lambda self, td: (events.append("s"), step(self, td))[1])
    optimize = SACAgent.optimize
    monkeypatch.setattr(SACAgent, "optimize", lambda self, batch: (events.append("u"), optimize(self, batch))[1])
    train_policy_in_env(env, agent, **kwargs)
    return "".join(events)


def test_episode_schedule_freezes_the_policy_for_a_whole_episode_then_updates(monkeypatch):
    env = ToyTargetEnv(batch_size=(4,), seed=8)
    agent = _agent(env, batch_size=16)
    events = _schedule(monkeypatch, env, agent, episodes=2, steps_per_episode=3, warmup_episodes=2, updates_per_step=2)
    # Two random episodes without updates, then each policy episode's 3 steps and 2 x 3 updates.
    assert events == "sss" "sss" + ("sss" + "uuuuuu") * 2


def test_step_schedule_updates_after_every_step(monkeypatch):
    env = ToyTargetEnv(batch_size=(4,), seed=8)
    agent = _agent(env, batch_size=16)
    events = _schedule(monkeypatch, env, agent, episodes=2, steps_per_episode=3, warmup_episodes=1, updates_per_step=2,
                       update_schedule="step")
    assert events == "sss" + "suu" * 6


def test_transitions_with_nan_or_inf_never_reach_the_replay(monkeypatch, caplog):
    env = ToyTargetEnv(batch_size=(8,), seed=9)
    step = ToyTargetEnv._step

    def poisoned(self, td):
        out = step(self, td)
        out["reward"][0] = float("nan")  # actor 0's reward
        out["observation"][1, 0] = float("inf")  # actor 1's next state
        return out

    monkeypatch.setattr(ToyTargetEnv, "_step", poisoned)
    agent = _agent(env, batch_size=16)
    with caplog.at_level("WARNING"):
        stats = train_policy_in_env(env, agent, episodes=2, steps_per_episode=3, warmup_episodes=1)
    assert stats["env_steps"] == 3 * 3 * 8
    assert stats["dropped_nonfinite"] == 3 * 3 * 2
    assert stats["replay_size"] == len(agent.replay_buffer) == 3 * 3 * 6
    stored = agent.replay_buffer.storage[: len(agent.replay_buffer)]
    assert all(torch.isfinite(v.float()).all() for v in stored.values(True, True))
    assert all(math.isfinite(x) for x in stats["loss_qvalue"])
    assert "dropped 18 of 72" in caplog.text


def test_v1_value_target_reads_the_live_q_networks_and_only_the_value_network_has_a_polyak_copy():
    torch.manual_seed(0)
    agent = make_sac(3, Bounded(-1.0, 1.0, shape=(2,)), config=SACConfig(hidden_sizes=(16,), batch_size=64, tau=0.5))
    loss = agent.loss
    assert loss.delay_qvalue is False and loss.delay_value is True
    value_before = [p.clone() for p in loss.target_value_network_params.values(True, True)]
    for _ in range(3):
        agent.update(_batch())
    # The "target" Q parameters the value loss reads are the live ones (the authors keep no Q targets)...
    for live, target in zip(loss.qvalue_network_params.values(True, True), loss.target_qvalue_network_params.values(True, True)):
        assert torch.equal(live, target)
    # ... while the value network's target trails it by Polyak averaging.
    live_v = list(loss.value_network_params.values(True, True))
    target_v = list(loss.target_value_network_params.values(True, True))
    assert any(not torch.equal(a, b) for a, b in zip(live_v, target_v))
    assert any(not torch.equal(a, b) for a, b in zip(value_before, target_v))


def test_bad_schedule_and_sac_options_are_named_before_any_step():
    env = ToyTargetEnv(batch_size=(4,), seed=7)
    agent = _agent(env, batch_size=8)
    with pytest.raises(ValueError, match="update_schedule='batch'"):
        train_policy_in_env(env, agent, episodes=1, steps_per_episode=2, update_schedule="batch")
    for field, value in (("init", "xavier"), ("log_std", "exp"), ("grad_clip", 0.0), ("action_penalty", -1.0)):
        with pytest.raises(ValueError, match=f"^{field}="):
            SACConfig(**{field: value})
    assert len(agent.replay_buffer) == 0 and agent.num_updates == 0
    from torchrl_bmbrl.configs.recipes import ConfigError, load_config

    for key, value in (("update_schedule", "batch"), ("sac.init", "xavier"), ("sac.grad_clip", "0")):
        with pytest.raises(ConfigError, match=f"exploration.policy.{key}"):
            load_config("quickstart", [f"exploration.policy.{key}={value}"])


@pytest.mark.parametrize("options, low", [
    ({}, -1.0),  # the authors' SAC: log-std range, regulariser, fixed α
    ({"log_std": "softplus", "action_penalty": 0.0, "loss_function": "smooth_l1"}, -1.0),
    ({"fixed_alpha": False, "alpha": 0.5, "activation": "elu"}, -2.0),  # tuned α, affine bounds
])
def test_fused_v1_loss_matches_torchrl_sacloss(options, low):
    # The fast path is the same math as TorchRL's SACLoss v1 from the same draws: same losses,
    # same gradients of every network (one update: Adam's first steps amplify float noise).
    spec = Bounded(low * torch.ones(2), torch.ones(2), shape=(2,))
    batch = _batch(n=64)
    batch["next", "terminated"][::5] = True
    results = []
    for fused in (False, True):
        torch.manual_seed(0)
        agent = make_sac(3, spec, config=SACConfig(hidden_sizes=(16, 16), batch_size=64, fused=fused, **options))
        assert (agent.fused_loss is not None) == fused
        torch.manual_seed(1)
        losses = agent._losses(batch.clone())
        total = losses["loss_actor"] + losses["loss_qvalue"] + losses["loss_value"] + losses["loss_alpha"]
        total.backward()
        grads = {name: p.grad.clone() for name, p in agent.loss.named_parameters() if p.grad is not None}
        results.append(({k: v.detach() for k, v in losses.items()}, grads))
    (plain, plain_grads), (fused, fused_grads) = results
    assert set(plain.keys()) == set(fused.keys())
    for key in plain.keys():
        torch.testing.assert_close(fused[key].reshape(()), plain[key].reshape(()), rtol=1e-5, atol=1e-6)
    assert set(plain_grads) == set(fused_grads) and len(plain_grads) >= 18
    for name, grad in plain_grads.items():
        # With the authors' σ ≈ e⁻⁹ the Normal's log-density term ``(pre − loc)² / 2σ²`` has a zero
        # gradient that autograd forms as a difference of O(1/σ) terms: either path carries
        # rounding noise of ~1e-3 of the actor gradient's scale, in whatever order it sums them.
        noisy = name.startswith("actor") and options.get("log_std", "tanh_range") == "tanh_range"
        scale = grad.abs().max().item()
        torch.testing.assert_close(fused_grads[name], grad, rtol=1e-4, atol=(2e-3 if noisy else 1e-5) * scale + 1e-8)
    # And the update's bookkeeping around it: a whole update() agrees on its reported losses.
    agents = []
    for fused in (False, True):
        torch.manual_seed(0)
        agents.append(make_sac(3, spec, config=SACConfig(hidden_sizes=(16, 16), batch_size=64, fused=fused, **options)))
    torch.manual_seed(2)
    first = agents[0].update(batch.clone())
    torch.manual_seed(2)
    second = agents[1].update(batch.clone())
    assert first == pytest.approx(second, rel=1e-5, abs=1e-6)


def test_fused_loss_rejects_what_it_does_not_reproduce():
    spec = Bounded(-torch.ones(2), torch.ones(2), shape=(2,))
    v2 = make_sac(3, spec, config=SACConfig(hidden_sizes=(8,), version=2))
    assert v2.fused_loss is None  # v2 always runs TorchRL's SACLoss
    from torchrl_bmbrl.objectives.fused_sac import FusedSACv1Loss

    with pytest.raises(ValueError, match="SAC v1"):
        FusedSACv1Loss(v2.loss)
    agent = make_sac(3, spec, config=SACConfig(hidden_sizes=(8,)))
    with pytest.raises(ValueError, match="batch of 63 transitions, expected an even number"):
        agent.update(_batch(n=63))
    with pytest.raises(ValueError, match=r"fused='yes': expected true or false"):
        SACConfig(fused="yes")


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_fused_v1_loss_matches_torchrl_sacloss_on_cuda():
    spec = Bounded(-torch.ones(2, device="cuda"), torch.ones(2, device="cuda"), shape=(2,), device="cuda")
    batch = _batch(n=64).to("cuda")
    out = []
    for fused in (False, True):
        torch.manual_seed(0)
        agent = make_sac(3, spec, config=SACConfig(hidden_sizes=(16, 16), batch_size=64, fused=fused, log_std="softplus"),
                         device="cuda")
        torch.manual_seed(1)
        out.append(agent.update(batch.clone()))
    assert out[0] == pytest.approx(out[1], rel=1e-4, abs=1e-5)
