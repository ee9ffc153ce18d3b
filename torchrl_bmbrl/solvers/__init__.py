"""Task solvers: from a fitted world model to a TorchRL policy for one task.

- :class:`TaskSolver` (``base.py``): the interface, ``solve(model, task, ...) -> policy``;
- :class:`SACSolver` (``sac.py``): a SAC agent trained inside the model, the authors' protocol,
  optionally pessimistic (MOPO's uncertainty penalty); :func:`sac_value` and :func:`sac_actor`
  turn its agent into an MPC plan's terminal value and policy prior;
- :class:`MPCSolver` and :class:`MPCPolicy` (``mpc.py``): model-predictive control, CEM or
  MPPI over PETS propagation, re-planning at every real step, optionally with a value at the
  horizon and the actor's own trajectories among the candidates (``terminal_value``);
- :class:`OfflineSolver` (``offline.py``): no model, IQL trained offline on the real data
  relabelled by the task (ExORL's yardstick of a dataset); :func:`iql_value` and
  :func:`iql_actor` turn its agent into an MPC plan's terminal value and policy prior;
- :func:`tdmpc2_planner` (``tdmpc2.py``): TorchRL's ``TdMpc2Planner`` over the model, the task's
  reward as its reward head and a terminal value and actor as its Q ensemble and policy prior;
- :func:`make_solver` (``registry.py``): the solver of an ``evaluation.solver`` config section,
  its registered kind's (:func:`~torchrl_bmbrl.configs.registry.register_solver`);
- :class:`ExplorationSolver` (``exploration.py``): the exploration's, a task solver whose task is
  the utility at a real step (:class:`~torchrl_bmbrl.envs.tasks.ExplorationTask`): it fits the
  model at each refit and solves for the next exploring policy at each re-plan.
"""

from torchrl_bmbrl.solvers.base import TaskSolver, action_bounds
from torchrl_bmbrl.solvers.exploration import ExplorationSolver
from torchrl_bmbrl.solvers.mpc import MPCPolicy, MPCSolver, epistemic_std, imagined_returns, torchrl_planner
from torchrl_bmbrl.solvers.offline import IQLAgent, OfflineSolver, iql_actor, iql_value
from torchrl_bmbrl.solvers.registry import make_solver
from torchrl_bmbrl.solvers.sac import SACSolver, sac_actor, sac_value
from torchrl_bmbrl.solvers.tdmpc2 import tdmpc2_planner

__all__ = [
    "ExplorationSolver",
    "IQLAgent",
    "MPCPolicy",
    "MPCSolver",
    "OfflineSolver",
    "SACSolver",
    "TaskSolver",
    "action_bounds",
    "epistemic_std",
    "imagined_returns",
    "iql_actor",
    "iql_value",
    "make_solver",
    "sac_actor",
    "sac_value",
    "tdmpc2_planner",
    "torchrl_planner",
]

