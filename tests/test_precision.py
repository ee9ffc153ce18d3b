"""``precision: bf16`` and ``compile``: options that must reproduce the fp32 eager outputs.

bf16 autocast runs the models' matmuls with an 8-bit mantissa, so a prediction moves by about
0.4% of its scale; what exploration needs is that the utilities still order the candidate
transitions as fp32 does (rank correlation at least 0.99 on the same inputs).
"""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from test_bayesian_model_env import fitted
from torchrl.data import Bounded

from torchrl_bmbrl.agents.sac import SACConfig
from torchrl_bmbrl.configs.schema import PolicyConfig
from torchrl_bmbrl.envs.bayesian_model_env import BayesianModelEnv
from torchrl_bmbrl.models import DeepEnsemble, MCDropout
from torchrl_bmbrl.models.laplace import SubnetLaplace
from torchrl_bmbrl.models.precision import autocast
from torchrl_bmbrl.trainers.in_model import make_agent, make_imagined_env
from torchrl_bmbrl.utilities import make_utility


def spearman(a: torch.Tensor, b: torch.Tensor) -> float:
    ra, rb = (x.argsort().argsort().double() for x in (a, b))
    ra, rb = ra - ra.mean(), rb - rb.mean()
    return float((ra @ rb) / (ra.norm() * rb.norm()))


def trained(kind: str):
    # Wide enough that bf16 rounding accumulates over real dot products (64 hidden units).
    g = torch.Generator().manual_seed(0)
    n, obs_dim, act_dim = 1024, 4, 2
    obs, act = torch.randn(n, obs_dim, generator=g), torch.rand(n, act_dim, generator=g) * 2 - 1
    next_obs = obs + 0.3 * torch.sin(obs * 2) * act.sum(-1, keepdim=True)
    data = TensorDict({"observation": obs, "action": act, ("next", "observation"): next_obs}, [n])
    small = dict(hidden_sizes=(64, 64))
    model = {
        "ensemble": lambda: DeepEnsemble(obs_dim, act_dim, num_members=8, **small),
        "dropout": lambda: MCDropout(obs_dim, act_dim, num_samples=8, **small),
        "laplace-mc": lambda: SubnetLaplace(obs_dim, act_dim, num_samples=8, subnet_size=100, **small),
    }[kind]()
    model.fit(data, epochs=3, batch_size=128, seed=0)
    return model


@pytest.mark.parametrize("kind", ["ensemble", "dropout", "laplace-mc"])
def test_bf16_utilities_rank_inputs_as_fp32_does(kind):
    model = trained(kind)
    g = torch.Generator().manual_seed(1)
    # Inside and well outside the data: the utilities must span a range to be ranked.
    obs = torch.randn(512, 4, generator=g) * torch.linspace(0.5, 3.0, 512).unsqueeze(-1)
    act = torch.rand(512, 2, generator=g) * 2 - 1
    predictions = {}
    for precision in ("fp32", "bf16"):
        torch.manual_seed(2)  # the same dropout masks / posterior samples
        with torch.no_grad(), autocast(precision, "cpu"):
            td = model(TensorDict({"observation": obs, "action": act}, [512]))
        assert td["prediction", "delta_loc"].dtype == (torch.float32 if precision == "fp32" else torch.bfloat16)
        predictions[precision] = td.apply(lambda x: x.float())
    fp32, bf16 = predictions["fp32"], predictions["bf16"]
    scale = fp32["prediction", "delta_loc"].abs().max()
    assert (fp32["prediction", "delta_loc"] - bf16["prediction", "delta_loc"]).abs().max() < 0.02 * scale
    for name in ("jrd", "entropy", "disagreement"):
        utility = make_utility(name)
        u32, u16 = (utility(p.clone())["utility"].squeeze(-1) for p in (fp32, bf16))
        assert u32.std() > 0
        assert spearman(u32, u16) >= 0.99, name


@pytest.mark.parametrize("kind", ["ensemble", "laplace-mc", "laplace-linearized"])
@pytest.mark.parametrize("sampling", ["ts1", "moments"])
def test_bf16_imagined_step_stays_close_to_fp32_and_in_the_model_dtype(kind, sampling):
    model, obs = fitted(kind)
    out = {}
    for precision in ("fp32", "bf16"):
        env = BayesianModelEnv(model, obs, batch_size=32, propagation=sampling, seed=0, precision=precision)
        torch.manual_seed(0)
        td = env.reset()
        td["action"] = env.action_spec.rand()
        out[precision] = env.step(td)["next"]
    for key in ("observation", ("prediction", "delta_loc"), ("prediction", "loc")):
        a, b = out["fp32"][key], out["bf16"][key]
        assert b.dtype == torch.float32
        torch.testing.assert_close(b, a, rtol=0.02, atol=0.02 * float(a.abs().max()))
    with pytest.raises(ValueError, match="precision='fp16'"):
        BayesianModelEnv(model, obs, precision="fp16")


def test_compiled_imagined_step_matches_eager():
    model, obs = fitted("ensemble")
    rollouts = []
    for compile_ in (False, True):
        env = BayesianModelEnv(model, obs, batch_size=8, propagation="ts1", seed=0, compile=compile_)
        torch.manual_seed(0)
        rollouts.append(env.rollout(3))
    eager, compiled = rollouts
    for key in (("next", "observation"), ("next", "prediction", "delta_loc"), ("next", "prediction", "var")):
        torch.testing.assert_close(compiled[key], eager[key], rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="cudagraphs=True on device cpu"):
        BayesianModelEnv(model, obs, cudagraphs=True)


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_bf16_compile_and_cudagraphs_on_cuda_match_fp32_eager():
    model, obs = fitted("ensemble")
    model = model.to("cuda")
    steps = {}
    for precision, option in (("fp32", None), ("bf16", None), ("fp32", "compile"), ("fp32", "cudagraphs")):
        env = BayesianModelEnv(model, obs, batch_size=32, seed=0, device="cuda", precision=precision,
                               compile=option == "compile", cudagraphs=option == "cudagraphs")
        torch.manual_seed(0)
        # 5 steps: the CUDA graph is recorded on the third and replayed after it.
        steps[precision, option] = env.rollout(5)["next", "observation"]
    reference = steps["fp32", None]
    torch.testing.assert_close(steps["fp32", "compile"], reference, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(steps["fp32", "cudagraphs"], reference, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(steps["bf16", None], reference, rtol=0.02, atol=0.02 * float(reference.abs().max()))


def test_policy_config_options_reach_the_agent_and_the_imagined_env():
    model, obs = fitted("ensemble")
    spec = Bounded(-torch.ones(2), torch.ones(2), shape=(2,))
    cfg = PolicyConfig(num_actors=4, horizon=3, precision="bf16", compile=False, sac=SACConfig(hidden_sizes=[8], batch_size=4))
    agent = make_agent(model, spec, cfg, capacity=16)
    env = make_imagined_env(model, obs, spec, cfg, observation_transform=agent.observation_transform, seed=0)
    assert agent.precision == "bf16" and env.base_env.precision == "bf16"
    rollout = env.rollout(3, agent.policy())
    assert rollout["next", "observation"].dtype == torch.float32 and torch.isfinite(rollout["next", "observation"]).all()
