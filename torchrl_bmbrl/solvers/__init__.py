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
- :func:`make_solver`: the solver of an ``evaluation.solver`` config section;
- :class:`ExplorationSolver` (``exploration.py``): the exploration's own, from the real data to
  the next exploring agent (fit, relabel with the utility, solve), which the exploration trainer
  calls at each re-plan.
"""

from torchrl_bmbrl.solvers.base import TaskSolver, action_bounds
from torchrl_bmbrl.solvers.exploration import ExplorationSolver
from torchrl_bmbrl.solvers.mpc import MPCPolicy, MPCSolver, epistemic_std, imagined_returns, torchrl_planner
from torchrl_bmbrl.solvers.offline import IQLAgent, OfflineSolver, iql_actor, iql_value
from torchrl_bmbrl.solvers.sac import SACSolver, sac_actor, sac_value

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
    "torchrl_planner",
]


def make_solver(solver, policy) -> TaskSolver:
    """The solver of an ``evaluation.solver`` section (``kind: sac`` trains ``policy``, the
    ``evaluation.policy`` section; ``kind: mpc`` plans, and with ``terminal_value:
    sac_in_model`` trains ``policy``'s agent first for its critic and actor; ``kind: offline``
    trains IQL on the relabelled real data, no model, ``policy`` unused).

    Example:
        >>> from torchrl_bmbrl.configs.recipes import load_config
        >>> cfg = load_config("LapMCEnt", ["evaluation.solver.kind=mpc", "evaluation.solver.horizon=30"])
        >>> solver = make_solver(cfg.evaluation.solver, cfg.evaluation.policy)
        >>> type(solver).__name__, solver.options["horizon"]
        ('MPCSolver', 30)
        >>> cfg = load_config("LapMCEnt", ["evaluation.solver.kind=offline", "evaluation.solver.updates=500"])
        >>> make_solver(cfg.evaluation.solver, cfg.evaluation.policy).options["updates"]
        500
    """
    import dataclasses

    from omegaconf import OmegaConf

    from torchrl_bmbrl.configs.schema import SOLVER_KINDS

    fields = OmegaConf.to_container(solver) if OmegaConf.is_config(solver) else dict(vars(solver))
    kind = fields.pop("kind")
    if kind in SOLVER_KINDS:
        # A section not narrowed to its kind (an AnySolverConfig built in code) holds every
        # kind's fields: each solver takes its own.
        own = {f.name for f in dataclasses.fields(SOLVER_KINDS[kind])}
        fields = {k: v for k, v in fields.items() if k in own}
    if kind == "sac":
        return SACSolver(policy, penalty=fields["penalty"])
    if kind == "mpc":
        return MPCSolver(**fields, policy=policy)
    if kind == "offline":
        return OfflineSolver(**fields)
    raise ValueError(f"solver kind={kind!r}: expected 'sac', 'mpc' or 'offline'.")
