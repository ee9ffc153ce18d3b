"""Solving a task with no model at all: offline RL (IQL) on the real data relabelled by the task.

ExORL's yardstick of an exploration dataset (Yarats et al. 2022): explore reward-free, relabel
every real transition with the task's reward, train a model-free agent offline on them. What it
reaches measures what the data hold for the task without the world model in between, beside
what the planner (``kind: mpc``) or the in-model SAC (``kind: sac``) gets out of a model fitted
on the same data.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from typing import Callable

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictModuleBase
from torch import nn
from torchrl.data import TensorSpec
from torchrl.envs.utils import ExplorationType
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import IQLLoss

from torchrl_bmbrl.agents.sac import _FixedExplorationPolicy
from torchrl_bmbrl.configs.schema import OfflineSolverConfig
from torchrl_bmbrl.envs.tasks import Task
from torchrl_bmbrl.models.base import BayesianWorldModel
from torchrl_bmbrl.objectives.optim import make_adam
from torchrl_bmbrl.objectives.sac import ForeachSoftUpdate
from torchrl_bmbrl.seeding import as_default_generator, generator_of
from torchrl_bmbrl.solvers.base import TaskSolver, action_bounds
from torchrl_bmbrl.trainers.in_model import task_relabel

logger = logging.getLogger(__name__)


class _Standardized(nn.Module):
    """``net(cat((s − mean) / std, *rest))``: the data's observation statistics inside the
    network, so the policy reads raw observations (HalfCheetah's velocities are ~10× its angles)."""

    def __init__(self, net: nn.Module, mean: torch.Tensor, std: torch.Tensor):
        super().__init__()
        self.net = net
        self.register_buffer("mean", mean)
        self.register_buffer("std", std)

    def forward(self, observation: torch.Tensor, *rest: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([(observation - self.mean) / self.std, *rest], -1))


@dataclasses.dataclass
class IQLAgent:
    """What one IQL training leaves (:meth:`OfflineSolver.fit`): its tanh-Gaussian actor, its
    state value and the reward scale it trained on.

    The value network learnt the discounted return of the *standardised* reward
    ``(r − reward_loc) / reward_scale`` at ``gamma``; :func:`iql_value` undoes the
    standardisation, so that its unit is the task reward's discounted return.

    Example:
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from torchrl_bmbrl.envs.tasks import Task
        >>> task = Task("toy-right", env_id="none", reward_fn=lambda s, a, s2: s2[..., 0])
        >>> s, a = torch.rand(64, 1), torch.rand(64, 1) * 2 - 1
        >>> data = TensorDict({"observation": s, "action": a, ("next", "observation"): s + 0.1 * a}, [64])
        >>> agent = OfflineSolver(updates=5, batch_size=16, hidden_sizes=(8,), gamma=0.9).fit(
        ...     task, data=data, action_spec=Bounded(-1.0, 1.0, shape=(1,)), seed=0)
        >>> agent.gamma, agent.policy(TensorDict({"observation": torch.zeros(2, 1)}, [2]))["action"].shape
        (0.9, torch.Size([2, 1]))
    """

    actor: ProbabilisticActor
    value: TensorDictModuleBase
    reward_loc: float
    reward_scale: float
    gamma: float
    #: The deterministic policy (the tanh of the Gaussian mean) that acts in the real env.
    policy: TensorDictModuleBase = dataclasses.field(init=False, repr=False)

    def __post_init__(self):
        self.policy = _FixedExplorationPolicy(self.actor, ExplorationType.DETERMINISTIC)


def iql_value(agent: IQLAgent) -> Callable[[torch.Tensor], torch.Tensor]:
    """The agent's state value in the task reward's unit: ``V(s) = reward_scale · V̂(s) +
    reward_loc / (1 − γ)``, ``[R]`` for ``s [R, D]`` (``V̂``: the network, trained on the
    standardised reward; a constant reward ``c`` per step is worth ``c / (1 − γ)``).

    Example:
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from torchrl_bmbrl.envs.tasks import Task
        >>> task = Task("toy-right", env_id="none", reward_fn=lambda s, a, s2: s2[..., 0])
        >>> s, a = torch.rand(64, 1), torch.rand(64, 1) * 2 - 1
        >>> data = TensorDict({"observation": s, "action": a, ("next", "observation"): s + 0.1 * a}, [64])
        >>> agent = OfflineSolver(updates=5, batch_size=16, hidden_sizes=(8,)).fit(
        ...     task, data=data, action_spec=Bounded(-1.0, 1.0, shape=(1,)), seed=0)
        >>> iql_value(agent)(torch.zeros(4, 1)).shape
        torch.Size([4])
    """
    offset = agent.reward_loc / (1.0 - agent.gamma)

    @torch.no_grad()
    def value(state: torch.Tensor) -> torch.Tensor:
        td = TensorDict({"observation": state}, batch_size=state.shape[:1])
        return agent.value(td).get("state_value").reshape(state.shape[0]) * agent.reward_scale + offset

    return value


def iql_actor(agent: IQLAgent, *, generator: torch.Generator | None = None) -> Callable[[torch.Tensor], torch.Tensor]:
    """The agent's sampled actor as a function of raw states, ``π(s) -> [R, A]`` for ``s [R, D]``:
    an MPC plan's policy prior (its samples from ``generator``; default: torch's global one).

    Example:
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from torchrl_bmbrl.envs.tasks import Task
        >>> task = Task("toy-right", env_id="none", reward_fn=lambda s, a, s2: s2[..., 0])
        >>> s, a = torch.rand(64, 1), torch.rand(64, 1) * 2 - 1
        >>> data = TensorDict({"observation": s, "action": a, ("next", "observation"): s + 0.1 * a}, [64])
        >>> agent = OfflineSolver(updates=5, batch_size=16, hidden_sizes=(8,)).fit(
        ...     task, data=data, action_spec=Bounded(-1.0, 1.0, shape=(1,)), seed=0)
        >>> actions = iql_actor(agent, generator=torch.Generator().manual_seed(0))(torch.zeros(5, 1))
        >>> actions.shape, bool(actions.abs().max() <= 1.0)
        (torch.Size([5, 1]), True)
    """
    policy = _FixedExplorationPolicy(agent.actor, ExplorationType.RANDOM)

    @torch.no_grad()
    def actor(state: torch.Tensor) -> torch.Tensor:
        td = TensorDict({"observation": state}, batch_size=state.shape[:1])
        if generator is None:
            return policy(td).get("action")
        with as_default_generator(generator):
            return policy(td).get("action")

    return actor


class OfflineSolver(TaskSolver):
    """Implicit Q-learning (IQL, Kostrikov et al. 2021) on the real transitions rewarded by the task.

    No model: the ``model`` argument of :meth:`solve` is ignored (:attr:`uses_model` is False,
    so the evaluation fits none), and so is ``start_state``. Every real transition of ``data``
    is rewarded by ``task.reward(s, a, s')``
    (:func:`~torchrl_bmbrl.trainers.in_model.task_relabel`), and TorchRL's
    :class:`~torchrl.objectives.IQLLoss` trains a tanh-Gaussian actor, two Q networks (with
    Polyak targets) and a state value on them for ``updates`` minibatch steps. The value is an
    expectile of the target Q over the data's own actions, the Q networks regress on
    ``r + γ V(s')``, and the actor is advantage-weighted regression onto the data's actions
    (weights ``exp(β (min Q − V))``, capped at 100): IQL never queries an action the data do
    not hold, and has no behaviour-cloning weight to tune per task. The deterministic actor (the
    tanh of its Gaussian mean) acts.

    Two choices of the data's scale, so that one ``beta`` serves every task: observations are
    standardised by the data's mean and std inside each network (the policy reads raw
    observations), and rewards by theirs (IQL's paper rescales locomotion rewards for the same
    reason; a shift of the reward moves every Q and V alike and leaves the advantages as they
    were, the scale divides them). The real episodes are time-limited (truncated, never
    terminated), so every transition bootstraps, ``done`` or not.

    One trained policy serves every real episode of a (step, task): :meth:`solve` trains on the
    first call for a ``(data, task, seed, device)`` and returns the same policy for the next
    (:attr:`shares_across_episodes`: the evaluation then hands every episode of a (step, task)
    the seed of its first episode, so a resumed evaluation trains the policy an uninterrupted
    one did). The cache holds the policies of one ``data`` object, the latest.

    Keyword Args:
        updates: minibatch gradient steps (IQL's paper: 10⁶; at a few thousand transitions a
            few thousand steps are hundreds of passes over the data).
        batch_size: transitions per step, drawn uniformly with replacement.
        lr: Adam's learning rate of every network.
        hidden_sizes: widths of the hidden layers of the actor, of each Q network and of V.
        expectile: ``τ`` of the value's expectile regression, in ``[0.5, 1)`` (0.5: the mean,
            SARSA's value of the data's policy; towards 1: the best action the data hold.
            IQL's MuJoCo setting: 0.7).
        beta: the inverse temperature of the actor's advantage weights, ``> 0`` (TorchRL's
            ``temperature``; small: behaviour cloning, large: the greedy action of Q. IQL's
            MuJoCo setting: 3).
        gamma: the discount, in ``[0, 1)``.
        tau: the Q targets' Polyak step ``θ' ← (1 − τ) θ' + τ θ``, in ``(0, 1]``.

    Raises:
        ValueError: on an out-of-range option, naming it (the checks of
            :class:`~torchrl_bmbrl.configs.schema.OfflineSolverConfig`).

    Example:
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from torchrl_bmbrl.envs.tasks import Task
        >>> task = Task("toy-right", env_id="none", reward_fn=lambda s, a, s2: s2[..., 0])
        >>> s, a = torch.rand(64, 1), torch.rand(64, 1) * 2 - 1
        >>> data = TensorDict({"observation": s, "action": a, ("next", "observation"): s + 0.1 * a}, [64])
        >>> solver = OfflineSolver(updates=5, batch_size=16, hidden_sizes=(8,))
        >>> policy = solver.solve(None, task, data=data, action_spec=Bounded(-1.0, 1.0, shape=(1,)), seed=0)
        >>> policy(TensorDict({"observation": torch.zeros(3, 1)}, [3]))["action"].shape
        torch.Size([3, 1])
        >>> solver.solve(None, task, data=data, action_spec=Bounded(-1.0, 1.0, shape=(1,)), seed=0) is policy
        True
    """

    uses_model = False
    shares_across_episodes = True

    def __init__(self, *, updates: int = 3000, batch_size: int = 256, lr: float = 3e-4,
                 hidden_sizes: tuple[int, ...] | list[int] = (256, 256), expectile: float = 0.7, beta: float = 3.0,
                 gamma: float = 0.99, tau: float = 0.005):
        config = OfflineSolverConfig(updates=updates, batch_size=batch_size, lr=lr, hidden_sizes=list(hidden_sizes),
                                     expectile=expectile, beta=beta, gamma=gamma, tau=tau)
        self.options = {f.name: getattr(config, f.name) for f in dataclasses.fields(config) if f.name != "kind"}
        #: Statistics of the last training (seconds, updates, the last losses); None before any.
        self.last_stats: dict | None = None
        self._cached_data: TensorDictBase | None = None
        self._agents: dict[tuple, IQLAgent] = {}

    def solve(self, model: BayesianWorldModel | None, task: Task, *, start_state: torch.Tensor | None = None,
              data: TensorDictBase, action_spec: TensorSpec, seed: int,
              device: torch.device | str = "cpu") -> TensorDictModuleBase:
        return self.agent(task, data=data, action_spec=action_spec, seed=seed, device=device).policy

    def agent(self, task: Task, *, data: TensorDictBase, action_spec: TensorSpec, seed: int,
              device: torch.device | str = "cpu") -> IQLAgent:
        """The IQL agent of ``(data, task, seed, device)``: trained by :meth:`fit` on the first
        call, the same agent on the next (the cache :meth:`solve` reads)."""
        device = torch.device(device)
        # Keyed on the data object itself (the evaluation passes one per step) and kept alive
        # with it, so an id cannot be reused by another step's data while cached.
        if data is not self._cached_data:
            self._cached_data, self._agents = data, {}
        key = (task.name, int(seed), str(device))
        if key not in self._agents:
            self._agents[key] = self.fit(task, data=data, action_spec=action_spec, seed=seed, device=device)
        return self._agents[key]

    def train(self, task: Task, *, data: TensorDictBase, action_spec: TensorSpec, seed: int,
              device: torch.device | str = "cpu") -> TensorDictModuleBase:
        """A fresh IQL agent trained on ``data`` rewarded by ``task``; returns its deterministic
        policy (no cache) and writes its statistics to :attr:`last_stats`."""
        return self.fit(task, data=data, action_spec=action_spec, seed=seed, device=device).policy

    def fit(self, task: Task, *, data: TensorDictBase, action_spec: TensorSpec, seed: int,
            device: torch.device | str = "cpu") -> IQLAgent:
        """A fresh IQL agent trained on ``data`` rewarded by ``task`` (no cache), whole: its
        actor and its state value (an MPC plan's terminal value, :func:`iql_value`); writes its
        statistics to :attr:`last_stats`."""
        o, device = self.options, torch.device(device)
        start = time.perf_counter()
        batch = task_relabel(data, task.reward, device=device)
        observation = batch["observation"]
        mean, std = observation.mean(0), observation.std(0).clamp_min(1e-6)
        reward = batch["next", "reward"]
        reward_loc, reward_scale = reward.mean(), reward.std().clamp_min(1e-6)
        batch["next", "reward"] = (reward - reward_loc) / reward_scale
        generator = generator_of(seed, device=device)
        # The networks' initial weights come from nn.Linear's draws on torch's default
        # generator: here, from this solve's stream.
        with as_default_generator(generator):
            loss, actor = self._build(observation.shape[-1], action_spec, mean, std, device)
        updater = ForeachSoftUpdate(loss, eps=1.0 - o["tau"])
        params = [p for p in loss.parameters() if p.requires_grad]
        optimizer = make_adam(params, lr=o["lr"])
        n = batch.shape[0]
        for _ in range(o["updates"]):
            index = torch.randint(n, (o["batch_size"],), generator=generator, device=device)
            losses = loss(batch[index])
            # The three losses touch disjoint parameters (the actor's and V's read Q's targets,
            # Q's reads V detached), so one backward and one Adam are IQL's three optimisers.
            total = losses["loss_actor"] + losses["loss_qvalue"] + losses["loss_value"]
            optimizer.zero_grad(set_to_none=True)
            total.backward()
            optimizer.step()
            updater.step()
        values = {k: float(losses[k].detach()) for k in ("loss_actor", "loss_qvalue", "loss_value")}
        if not all(math.isfinite(v) for v in values.values()):
            raise FloatingPointError(f"OfflineSolver: IQL training on {task.name!r} ended with non-finite losses {values}.")
        self.last_stats = {"seconds": time.perf_counter() - start, "updates": o["updates"], "transitions": n, **values}
        logger.info("offline solver: %d IQL updates on %d transitions of %s in %.1f s", o["updates"], n, task.name,
                    self.last_stats["seconds"])
        return IQLAgent(actor=actor, value=loss.value_network, reward_loc=float(reward_loc),
                        reward_scale=float(reward_scale), gamma=o["gamma"])

    def _build(self, obs_dim: int, action_spec: TensorSpec, mean: torch.Tensor, std: torch.Tensor,
               device: torch.device) -> tuple[IQLLoss, ProbabilisticActor]:
        o = self.options
        low, high = (bound.to(device) for bound in action_bounds(action_spec))
        act_dim = low.shape[-1]

        def mlp(inputs: int, outputs: int) -> nn.Module:
            net = MLP(in_features=inputs, out_features=outputs, num_cells=list(o["hidden_sizes"]),
                      activation_class=nn.ReLU, device=device)
            return _Standardized(net, mean, std)

        actor_net = nn.Sequential(mlp(obs_dim, 2 * act_dim), NormalParamExtractor())
        actor = ProbabilisticActor(
            TensorDictModule(actor_net, in_keys=["observation"], out_keys=["loc", "scale"]),
            in_keys=["loc", "scale"], distribution_class=TanhNormal,
            distribution_kwargs={"low": low, "high": high}, out_keys=["action"],
        )
        qvalue = ValueOperator(mlp(obs_dim + act_dim, 1), in_keys=["observation", "action"])
        value = ValueOperator(mlp(obs_dim, 1), in_keys=["observation"])
        loss = IQLLoss(actor, qvalue, value, num_qvalue_nets=2, temperature=o["beta"], expectile=o["expectile"],
                       loss_function="l2")
        loss.make_value_estimator(gamma=o["gamma"])
        return loss, actor
