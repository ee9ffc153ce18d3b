"""The imagined env: specs for every model type, dynamics, start states, rewards, seeding."""

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.envs import StepCounter, TransformedEnv
from torchrl.envs.utils import check_env_specs

from torchrl_bmbrl.envs.bayesian_model_env import BayesianModelEnv
from torchrl_bmbrl.models import DeepEnsemble, MCDropout
from torchrl_bmbrl.models.base import BayesianWorldModel
from torchrl_bmbrl.models.laplace import SubnetLaplace
from torchrl_bmbrl.utilities import UtilityReward, make_utility


class KnownDynamics(BayesianWorldModel):
    """``s' = s + 0.1·a`` predicted by ``N`` identical, nearly noiseless members."""

    def __init__(self, obs_dim, num_samples=4, noise_var=1e-10):
        super().__init__(obs_dim, obs_dim, num_samples=num_samples)
        self.noise_var = noise_var
        self.dummy = torch.nn.Parameter(torch.zeros(()))

    def reset_parameters(self):
        pass

    def _sample_normalized(self, x):
        # The normaliser is the identity (never fitted): x = [s, a], Δs = 0.1·a.
        d = self.observation_dim
        mean = (0.1 * x[..., d:]).unsqueeze(-2).expand(*x.shape[:-1], self.num_samples, d)
        return mean, torch.full_like(mean, self.noise_var)

    def training_output(self, x):
        raise NotImplementedError("a fixed test double: never trained")


def fitted(kind, obs_dim=3, act_dim=2):
    g = torch.Generator().manual_seed(0)
    n = 128
    obs, act = torch.randn(n, obs_dim, generator=g), torch.rand(n, act_dim, generator=g) * 2 - 1
    data = TensorDict({"observation": obs, "action": act, ("next", "observation"): obs + 0.1 * act.sum(-1, keepdim=True)}, [n])
    small = dict(hidden_sizes=(16, 16))
    model = {
        "ensemble": lambda: DeepEnsemble(obs_dim, act_dim, num_members=4, **small),
        "dropout": lambda: MCDropout(obs_dim, act_dim, num_samples=4, **small),
        "laplace-mc": lambda: SubnetLaplace(obs_dim, act_dim, num_samples=4, subnet_size=20, **small),
        "laplace-linearized": lambda: SubnetLaplace(obs_dim, act_dim, num_samples=4, subnet_size=20, predictive="linearized", **small),
    }[kind]()
    model.fit(data, epochs=2, batch_size=32, seed=0)
    return model, obs


@pytest.mark.parametrize("sampling", ["ts1", "moments"])
@pytest.mark.parametrize("kind", ["ensemble", "dropout", "laplace-mc", "laplace-linearized"])
def test_specs_pass_for_every_model_type(kind, sampling):
    model, obs = fitted(kind)
    env = BayesianModelEnv(model, obs, batch_size=6, propagation=sampling, seed=0)
    check_env_specs(env)
    rollout = env.rollout(4)
    assert rollout["next", "observation"].shape == (6, 4, 3)
    assert rollout["next", "prediction", "delta_loc"].shape == (6, 4, 4, 3)
    if kind == "laplace-linearized":
        assert rollout["next", "prediction", "delta_epistemic_cov"].shape == (6, 4, 3, 3)
    # The utilities read what the env exposes, and the transformed env still passes.
    utility = "entropy" if kind != "laplace-linearized" else "jrd"
    env = TransformedEnv(env, UtilityReward(make_utility(utility)))
    check_env_specs(env)
    assert env.rollout(3)["next", "reward"].abs().sum() > 0


@pytest.mark.parametrize("sampling", ["ts1", "moments"])
def test_known_dynamics_model_reproduces_true_rollouts(sampling):
    pool = torch.randn(10, 3)
    env = TransformedEnv(BayesianModelEnv(KnownDynamics(3), pool, batch_size=5, propagation=sampling, seed=1), StepCounter(4))
    actions = torch.rand(5, 8, 3) * 2 - 1

    step = iter(range(8))
    policy = TensorDictModule(lambda obs: actions[:, next(step)], in_keys=["observation"], out_keys=["action"])
    rollout = env.rollout(8, policy, break_when_any_done=False)
    obs, nxt, act = rollout["observation"], rollout["next", "observation"], rollout["action"]
    torch.testing.assert_close(nxt, obs + 0.1 * act, atol=1e-4, rtol=0)
    # Every episode starts from a state of the pool, and the horizon resets it (step 4).
    for t in (0, 4):
        assert (torch.cdist(obs[:, t], pool).min(-1).values < 1e-6).all()
    torch.testing.assert_close(obs[:, 1:4], nxt[:, 0:3])


def test_task_reward_is_the_reward_of_the_sampled_transition():
    def reward_fn(s, a, s_next):
        return s_next[..., 0] - 0.5 * (a**2).sum(-1)

    env = BayesianModelEnv(KnownDynamics(2, noise_var=1e-2), torch.randn(10, 2), batch_size=7, reward_fn=reward_fn, seed=0)
    rollout = env.rollout(5)
    expected = reward_fn(rollout["observation"], rollout["action"], rollout["next", "observation"])
    torch.testing.assert_close(rollout["next", "reward"].squeeze(-1), expected)


def test_ts1_samples_one_member_per_actor():
    # Members predict Δs = member index: every next state must be s + k for an integer k < N.
    class Spread(KnownDynamics):
        def _sample_normalized(self, x):
            mean = torch.arange(self.num_samples, dtype=x.dtype).view(1, -1, 1).expand(x.shape[0], -1, self.observation_dim)
            return mean, torch.full_like(mean, 1e-12)

    env = BayesianModelEnv(Spread(2, num_samples=5), torch.zeros(3, 2), batch_size=200, seed=0)
    td = env.rand_step(env.reset())
    delta = td["next", "observation"]
    assert torch.allclose(delta[:, 0], delta[:, 1], atol=1e-4)  # one member per actor, for all dims
    picked = delta[:, 0].round()
    assert set(picked.tolist()) == {0.0, 1.0, 2.0, 3.0, 4.0}


def test_same_seed_same_rollout_and_bad_arguments():
    model, obs = fitted("ensemble")
    a = BayesianModelEnv(model, obs, batch_size=4, seed=3)
    b = BayesianModelEnv(model, obs, batch_size=4, seed=3)
    torch.manual_seed(0)
    ra = a.rollout(3)
    torch.manual_seed(0)
    rb = b.rollout(3)
    assert torch.equal(ra["next", "observation"], rb["next", "observation"])
    with pytest.raises(ValueError, match="propagation='median'"):
        BayesianModelEnv(model, obs, propagation="median")
    with pytest.raises(ValueError, match="start_states of shape"):
        BayesianModelEnv(model, torch.randn(5, 4))
    with pytest.raises(ValueError, match="batch_size=0"):
        BayesianModelEnv(model, obs, batch_size=0)


@pytest.mark.parametrize("covariance", ["diagonal", "full"])
@pytest.mark.parametrize("kind", ["ensemble", "laplace-mc"])
def test_moments_step_draws_once_and_samples_around_its_own_predictions(kind, covariance):
    model, obs = fitted(kind)
    env = BayesianModelEnv(model, obs, batch_size=16, propagation="moments", moments_covariance=covariance, seed=0)
    calls = []
    original = model._sample_normalized
    model._sample_normalized = lambda x: calls.append(1) or original(x)
    td = env.reset()
    td["action"] = env.action_spec.rand()
    env.step(td.clone())  # fills a Laplace model's draw pool from the generator
    calls.clear()
    noise_state = env._generator.get_state()
    out = env.step(td)["next"]
    assert len(calls) == 1  # one pass of the model per imagined step
    # Brute force: the next state is the moment-matched Gaussian of the written predictions
    # (the epistemic part over N − 1, as the authors' var(dim=0)), driven by the step's own
    # standard-normal draw.
    loc, var = out["prediction", "loc"], out["prediction", "var"]
    mean = loc.mean(-2)
    dev = loc - mean.unsqueeze(-2)
    cov = torch.einsum("bnd,bne->bde", dev, dev) / (loc.shape[-2] - 1) + torch.diag_embed(var.mean(-2))
    noise = torch.randn(mean.shape, generator=torch.Generator().set_state(noise_state))
    if covariance == "diagonal":
        expected = mean + cov.diagonal(dim1=-2, dim2=-1).sqrt() * noise
    else:
        expected = mean + (torch.linalg.cholesky(cov) @ noise.unsqueeze(-1)).squeeze(-1)
    torch.testing.assert_close(out["observation"], expected, rtol=1e-4, atol=1e-4)


def test_laplace_steps_draw_their_posterior_samples_from_the_env_generator():
    """With the draw pool (the default) a Laplace MC env's rollout depends on its seed alone,
    not on the global RNG; reseeding drops the draws not taken yet; every step's samples are
    fresh; a pool of one draws at every step."""
    model, obs = fitted("laplace-mc")
    a = BayesianModelEnv(model, obs, batch_size=4, propagation="moments", seed=3)
    b = BayesianModelEnv(model, obs, batch_size=4, propagation="moments", seed=3)
    action = torch.rand(4, a.action_spec.shape[-1]) * 2 - 1

    def rollout(env, steps):  # fixed actions: spec.rand() would draw from the global RNG
        return env.rollout(steps, policy=lambda td: td.set("action", action))

    torch.manual_seed(0)
    ra = rollout(a, 20)  # past one refill of the pool
    torch.manual_seed(1)
    rb = rollout(b, 20)
    assert torch.equal(ra["next", "observation"], rb["next", "observation"])
    loc = ra["next", "prediction", "delta_loc"]
    assert not torch.equal(loc[:, 0], loc[:, 1])
    rollout(a, 3)  # leaves draws in a's pool
    a.set_seed(3)
    assert torch.equal(rollout(a, 20)["next", "observation"], ra["next", "observation"])
    single = BayesianModelEnv(model, obs, batch_size=4, propagation="moments", seed=3, draw_pool_size=1)
    rs = rollout(single, 3)["next", "prediction", "delta_loc"]
    assert not torch.equal(rs[:, 1], rs[:, 2])
    with pytest.raises(ValueError, match="draw_pool_size=0"):
        BayesianModelEnv(model, obs, draw_pool_size=0)


def test_task_reward_transform_on_the_imagined_env_equals_reward_fn():
    from torchrl_bmbrl.envs import Task, TaskReward

    task = Task("toy-imagined", env_id="Pendulum-v1", reward_fn=lambda s, a, s2: (s2 - s).sum(-1) - a.square().sum(-1))
    model, obs = fitted("ensemble")
    env = TransformedEnv(BayesianModelEnv(model, obs, batch_size=4, seed=0), TaskReward(task))
    check_env_specs(env)
    rollout = env.rollout(3)
    expected = task.reward(rollout["observation"], rollout["action"], rollout["next", "observation"])
    torch.testing.assert_close(rollout["next", "reward"].squeeze(-1), expected)


def test_task_reward_takes_a_registered_name_and_refuses_anything_else_at_construction():
    from torchrl_bmbrl.envs import Task, TaskReward, register_task

    task = register_task(Task("toy-by-name", env_id="Pendulum-v1", reward_fn=lambda s, a, s2: (s2 - s).sum(-1)), overwrite=True)
    assert TaskReward("toy-by-name").task is task
    assert TaskReward(task).task is task
    # An unknown name: the registry's own error, naming it and listing the registered ones.
    with pytest.raises(ValueError, match=r"Unknown task 'no-such-task'; registered tasks: \[.*'toy-by-name'"):
        TaskReward("no-such-task")
    # Neither a Task nor a name: refused before any step runs, naming the value.
    for bad in (None, 3, task.reward_fn):
        with pytest.raises(TypeError, match=r"TaskReward\(task=.*\): expected a Task or the name of a registered task"):
            TaskReward(bad)
