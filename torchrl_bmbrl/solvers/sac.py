"""Solving a task with a SAC agent trained inside the model (the authors' protocol), and the
agent's critic and actor as a planner's terminal value and policy prior."""

from __future__ import annotations

from typing import Callable

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import TensorSpec

from torchrl_bmbrl.agents.sac import SACAgent
from torchrl_bmbrl.envs.tasks import Task
from torchrl_bmbrl.models.base import BayesianWorldModel
from torchrl_bmbrl.seeding import as_default_generator, generator_of
from torchrl_bmbrl.solvers.base import TaskSolver
from torchrl_bmbrl.trainers.in_model import PolicyConfig, imagined_start_states, task_relabel, train_in_model


class SACSolver(TaskSolver):
    """A fresh SAC task agent per real episode, trained in the model; its deterministic policy acts.

    The authors' schedule (:func:`~torchrl_bmbrl.trainers.in_model.train_in_model`): the replay
    is pre-filled with the real transitions rewarded by the task, ``policy.reactive_updates``
    updates run on them, then imagined episodes from the episode's reset state
    (``policy.start_states="current"``) or from buffer states, rewarded by
    ``task.reward(s, a, s')``, minus ``penalty × u`` with ``penalty > 0``
    (:class:`~torchrl_bmbrl.utilities.UncertaintyPenalty`, MOPO's pessimism).

    :meth:`train` returns the trained agent itself: the MPC solver's ``terminal_value:
    sac_in_model`` plans with its critic and actor (:func:`sac_value`, :func:`sac_actor`).

    Args:
        policy: the agent, imagined env and schedule (``evaluation.policy``).

    Keyword Args:
        penalty: ``λ`` of the uncertainty penalty on imagined rewards (0: none, the authors').

    Example:
        >>> from torchrl_bmbrl.configs import load_config
        >>> policy = load_config("quickstart").evaluation.policy
        >>> solver = SACSolver(policy, penalty=1.0)  # MOPO-style pessimism
        >>> solver.penalty, list(solver.policy.sac.hidden_sizes)
        (1.0, [64, 64])
    """

    def __init__(self, policy: PolicyConfig, *, penalty: float = 0.0):
        if not penalty >= 0:
            raise ValueError(f"penalty={penalty!r}: expected a non-negative coefficient.")
        self.policy, self.penalty = policy, penalty
        self.last_stats: dict | None = None

    def train(self, model: BayesianWorldModel, task: Task, *, start_state: torch.Tensor, data: TensorDictBase,
              action_spec: TensorSpec, seed: int, device: torch.device | str = "cpu") -> SACAgent:
        """The trained agent for ``task`` in ``model`` (the arguments of :meth:`solve`); its
        training statistics go to :attr:`last_stats`."""
        device = torch.device(device)
        prefill = task_relabel(data, task.reward, device=device)
        # TorchRL's SAC draws from torch's default generator: here, from this solve's stream.
        with as_default_generator(generator_of(seed, device=device)):
            agent, self.last_stats = train_in_model(
                model, imagined_start_states(self.policy, start_state, data), action_spec, self.policy, reward_fn=task.reward, prefill=prefill,
                device=device, seed=seed, progress=False, penalty=self.penalty,
            )
        return agent

    def solve(self, model: BayesianWorldModel, task: Task, *, start_state: torch.Tensor, data: TensorDictBase,
              action_spec: TensorSpec, seed: int, device: torch.device | str = "cpu") -> TensorDictModuleBase:
        agent = self.train(model, task, start_state=start_state, data=data, action_spec=action_spec, seed=seed, device=device)
        return agent.policy(deterministic=True)


def sac_actor(agent: SACAgent, *, deterministic: bool = False,
              generator: torch.Generator | None = None) -> Callable[[torch.Tensor], torch.Tensor]:
    """The agent's actor as a function of raw states: ``π(s) -> [R, A]`` for ``s [R, D]``.

    Args:
        agent: a SAC agent (its observation transform, if any, is applied first).

    Keyword Args:
        deterministic: the tanh of the Gaussian mean; otherwise a sample of the policy.
        generator: the samples' source (default: torch's global generator); on the agent's device.

    Example:
        >>> from torchrl.data import Bounded
        >>> from torchrl_bmbrl.agents.sac import SACConfig, make_sac
        >>> agent = make_sac(3, Bounded(-2.0, 2.0, shape=(1,)), config=SACConfig(hidden_sizes=(8,)))
        >>> actions = sac_actor(agent, generator=torch.Generator().manual_seed(0))(torch.zeros(5, 3))
        >>> actions.shape, bool(actions.abs().max() <= 2.0)
        (torch.Size([5, 1]), True)
    """
    policy = agent.policy(deterministic=deterministic)
    action_key = policy.out_keys[0]

    @torch.no_grad()
    def actor(state: torch.Tensor) -> torch.Tensor:
        td = TensorDict({"observation": state.to(agent.device)}, batch_size=state.shape[:1])
        if generator is None or deterministic:
            return policy(td).get(action_key)
        with as_default_generator(generator):
            return policy(td).get(action_key)

    return actor


def sac_value(agent: SACAgent) -> Callable[[torch.Tensor], torch.Tensor]:
    """The agent's critic as a state value of raw states: ``V(s) = min_i Q_i(s, π(s))``, ``[R]``.

    ``π(s)`` is the deterministic action (the tanh of the Gaussian mean) and the minimum runs
    over SAC's two Q networks (clipped double Q, the critic's own bootstrap); its unit is the
    discounted return at the agent's ``gamma`` (``evaluation.policy.sac.gamma``).

    Example:
        >>> from torchrl.data import Bounded
        >>> from torchrl_bmbrl.agents.sac import SACConfig, make_sac
        >>> agent = make_sac(3, Bounded(-1.0, 1.0, shape=(2,)), config=SACConfig(hidden_sizes=(8,)))
        >>> sac_value(agent)(torch.zeros(4, 3)).shape
        torch.Size([4])
    """
    actor = agent.policy(deterministic=True)
    qvalue = agent.loss.qvalue_network
    params = agent.loss.qvalue_network_params

    @torch.no_grad()
    def value(state: torch.Tensor) -> torch.Tensor:
        td = actor(TensorDict({"observation": state.to(agent.device)}, batch_size=state.shape[:1]))
        inputs = td.select(*qvalue.in_keys)
        values = []
        for i in range(params.batch_size[0]):
            with params[i].to_module(qvalue):
                values.append(qvalue(inputs.clone(False)).get(qvalue.out_keys[0]))
        return torch.stack(values).amin(0).reshape(state.shape[0])

    return value
