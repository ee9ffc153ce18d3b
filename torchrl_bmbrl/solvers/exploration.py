"""The exploration's solver: the task of a re-plan is the utility, solved as a task solver solves one.

:class:`ExplorationSolver` is a :class:`~torchrl_bmbrl.solvers.TaskSolver` whose task is an
:class:`~torchrl_bmbrl.envs.tasks.ExplorationTask`, the utility at one real step: ``solve`` returns the policy that
explores next, from the current real state, as a task solver returns a task's policy. An
:class:`~torchrl_bmbrl.trainers.exploration.ExplorationTrainer` asks it at each re-plan (the
:class:`~torchrl_bmbrl.trainers.hooks.Replan` hook), after :meth:`ExplorationSolver.fit` at each
refit. A study or a test that wants to see or change a re-plan subclasses it and hands it to
:class:`~torchrl_bmbrl.pipelines.exploration.ExplorationRun` (``solver=``).
"""

from __future__ import annotations

import copy
import logging

import torch
from omegaconf import OmegaConf
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import TensorSpec

from torchrl_bmbrl.configs.factories import fit_model
from torchrl_bmbrl.envs.tasks import ExplorationTask
from torchrl_bmbrl.metrics.health import HEALTH_INPUTS, model_health
from torchrl_bmbrl.models.base import BayesianWorldModel
from torchrl_bmbrl.seeding import as_default_generator, stream_generator, stream_seed
from torchrl_bmbrl.solvers.base import TaskSolver, action_bounds
from torchrl_bmbrl.solvers.mpc import MPCPolicy
from torchrl_bmbrl.trainers.in_model import PolicyConfig, imagined_start_states, relabel, train_in_model, train_reactive

logger = logging.getLogger(__name__)

__all__ = ["ExplorationSolver", "ExplorationTask"]

# The exploring planner's options that are a task solver's only (refused at load unless at
# their defaults, see ExplorationConfig): MPCPolicy takes the rest.
_TASK_ONLY_MPC_OPTIONS = ("kind", "backend", "terminal_value")


class ExplorationSolver(TaskSolver):
    """Fits the model, and solves the exploration task: the utility, from the current real state.

    - :meth:`fit` (at each refit): the model on all real data (fresh weights or a warm start),
      retried from fresh weights on non-finite numbers, else the last good model kept;
    - :meth:`solve` (at each re-plan): the real data rewarded by the utility (:meth:`relabel`),
      then with ``mode="active"`` a fresh SAC agent trained inside the model on the utility,
      its replay pre-filled with the relabelled data (the authors'); with ``"reactive"`` only
      SAC updates on the relabelled data (PERX); with ``mpc`` options, a planner that
      maximises the utility instead (no agent trains). It returns the policy that acts;
      :meth:`train` returns the agent itself.

    Every draw comes from the run's named streams (:mod:`torchrl_bmbrl.seeding`) at the step:
    ``"model_fit"``, ``"health"``, ``"posterior"`` (the relabelling), ``"sac"`` and
    ``"imagination"`` (the agent), ``"act"`` (the planner).

    Args:
        policy: the agent, imagined env and schedule (``exploration.policy``).

    Keyword Args:
        model: how :meth:`fit` fits the model (``exploration.model``).
        mode: ``"active"`` (train in the model) or ``"reactive"`` (on the relabelled data only).
        mpc: the options of an :class:`~torchrl_bmbrl.solvers.MPCPolicy` that plans instead of
            an agent (``exploration.planner="mpc"``); ``None``: a SAC agent.
        deterministic: the agent's policy acts with the tanh of the Gaussian mean (the
            authors'); ``False``, with samples of it.

    Attributes:
        last_stats: the last :meth:`train`'s statistics (``episode_returns``: the imagined
            returns; ``entropy_bonus``: a SAC agent's at the last real states, see
            :meth:`~torchrl_bmbrl.agents.sac.SACAgent.entropy_bonus`).
        last_relabelled: the real data as the last :meth:`train` rewarded it.

    Example:
        >>> from torchrl_bmbrl.configs.recipes import load_config
        >>> from torchrl_bmbrl.configs.factories import make_model
        >>> from tensordict import TensorDict
        >>> cfg = load_config("quickstart", ["exploration.model.kind=ensemble", "exploration.model.epochs=1",
        ...                                  "exploration.model.hidden_sizes=[8]"])
        >>> data = TensorDict({"observation": torch.randn(32, 3), "action": torch.randn(32, 2),
        ...                    ("next", "observation"): torch.randn(32, 3)}, [32])
        >>> solver = ExplorationSolver.from_config(cfg.exploration)
        >>> len(solver.fit(make_model(cfg.exploration.model, 3, 2), data, seed=0, step=32))
        1
    """

    def __init__(self, policy: PolicyConfig, *, model, mode: str = "active", mpc: dict | None = None,
                 deterministic: bool = True):
        if mode not in ("active", "reactive"):
            raise ValueError(f"mode={mode!r}: expected 'active' or 'reactive' (a random run has no solver).")
        if mpc is not None and mode == "reactive":
            raise ValueError("mpc options with mode='reactive': the planner imagines, a reactive utility needs the true next state.")
        self.policy, self.model_fit, self.mode, self.mpc = policy, model, mode, mpc
        self.deterministic = bool(deterministic)
        self.last_stats: dict | None = None
        self.last_relabelled: TensorDictBase | None = None

    @classmethod
    def from_config(cls, exploration) -> ExplorationSolver:
        """The solver of an ``exploration`` config section (its ``policy``, ``model``, ``mode``,
        ``planner`` with ``mpc``, and ``deploy``)."""
        mpc = None
        if exploration.planner == "mpc":
            section = exploration.mpc
            options = OmegaConf.to_container(section) if OmegaConf.is_config(section) else dict(vars(section))
            mpc = {k: v for k, v in options.items() if k not in _TASK_ONLY_MPC_OPTIONS}
        return cls(exploration.policy, model=exploration.model, mode=exploration.mode, mpc=mpc,
                   deterministic=exploration.deploy == "deterministic")

    def fit(self, model: BayesianWorldModel, data: TensorDictBase, *, seed: int, step: int) -> list[float]:
        """Fits ``model`` on ``data``, the first ``step`` real transitions of the run of ``seed``;
        returns the epoch losses (empty when every attempt failed and the last good model was kept)."""
        last_good = copy.deepcopy(model.state_dict()) if model.normalizer.fitted else None
        probe = data[: min(len(data), 256)]
        for attempt, reinit in enumerate((self.model_fit.reinitialize, True)):
            try:
                losses = fit_model(model, data, self.model_fit, seed=stream_seed(seed, "model_fit", step, attempt),
                                   reinitialize=reinit)
                with torch.no_grad():
                    pred = model.predict(probe["observation"], probe["action"])
                if not (torch.isfinite(pred.loc).all() and torch.isfinite(pred.var).all()):
                    raise FloatingPointError("non-finite predictions after the fit")
                return losses
            except (FloatingPointError, torch.linalg.LinAlgError, RuntimeError) as err:
                logger.warning("step %d: model fit failed (%s)%s", step, err, "; retrying from fresh weights" if attempt == 0 else "")
        if last_good is None:
            raise FloatingPointError(f"step {step}: the world model could not be fitted to finite values, even from fresh weights.")
        model.load_state_dict(last_good)
        logger.warning("step %d: keeping the last good model (skipping this refit).", step)
        return []

    def health(self, model: BayesianWorldModel, data: TensorDictBase, *, seed: int, step: int) -> dict[str, float]:
        """The fitted model's :func:`~torchrl_bmbrl.metrics.health.model_health` on ``data``,
        every draw (the subset, posterior or dropout samples) from the ``"health"`` stream at
        ``step``, so that no other stream moves."""
        generator = stream_generator(seed, "health", step=step, device=model.device)
        model.sample_generator = generator
        try:
            with as_default_generator(generator):
                return model_health(model, data, generator=stream_generator(seed, "health", step=step))
        finally:
            model.sample_generator = None

    def relabel(self, model: BayesianWorldModel, utility, data: TensorDictBase, *, seed: int, step: int) -> TensorDictBase:
        """``data`` rewarded by ``utility`` under ``model``, its posterior or dropout samples
        drawn from the ``"posterior"`` stream at ``step``."""
        model.sample_generator = stream_generator(seed, "posterior", step=step, device=model.device)
        try:
            return relabel(model, utility, data)
        finally:
            model.sample_generator = None

    def train(self, model: BayesianWorldModel, task: ExplorationTask, *, start_state: torch.Tensor,
              data: TensorDictBase, action_spec: TensorSpec, seed: int, device: torch.device | str = "cpu"):
        """The exploring agent for ``task`` (the arguments of :meth:`solve`): a SAC agent, or
        the :class:`~torchrl_bmbrl.solvers.MPCPolicy` that plans with ``mpc`` options. Its
        statistics go to :attr:`last_stats`, the relabelled data to :attr:`last_relabelled`."""
        device, step = torch.device(device), task.step
        relabelled = self.relabel(model, task.utility, data, seed=seed, step=step)
        # TorchRL's SAC draws from torch's default generator: in a re-plan, from its own stream.
        with as_default_generator(stream_generator(seed, "sac", step=step, device=device)):
            if self.mpc is not None:
                self.last_stats, self.last_relabelled = {}, relabelled
                return self.mpc_policy(model, task, action_spec, seed=seed, device=device)
            if self.mode == "active":
                agent, stats = train_in_model(
                    model, imagined_start_states(self.policy, start_state, data), action_spec, self.policy,
                    utility=task.utility, prefill=relabelled, device=device, seed=stream_seed(seed, "imagination", step),
                )
            else:
                agent, stats = train_reactive(model, action_spec, self.policy, relabelled, device=device)
        # SAC's entropy bonus at the real states, which the utility's spread competes with.
        states = data["observation"][-HEALTH_INPUTS:]
        with as_default_generator(stream_generator(seed, "health", step=step, index=1, device=device)):
            stats["entropy_bonus"] = agent.entropy_bonus(states)
        self.last_stats, self.last_relabelled = stats, relabelled
        return agent

    def solve(self, model: BayesianWorldModel, task: ExplorationTask, *, start_state: torch.Tensor,
              data: TensorDictBase, action_spec: TensorSpec, seed: int,
              device: torch.device | str = "cpu") -> TensorDictModuleBase:
        """The policy that explores from the real state ``start_state`` (``data``: the real
        transitions so far): the trained agent's (its deterministic one unless
        ``deterministic=False``), or the planner itself (a plan is its own exploration noise)."""
        agent = self.train(model, task, start_state=start_state, data=data, action_spec=action_spec, seed=seed, device=device)
        return agent if isinstance(agent, MPCPolicy) else agent.policy(deterministic=self.deterministic)

    def mpc_policy(self, model: BayesianWorldModel, task: ExplorationTask, action_spec: TensorSpec, *, seed: int,
                   device: torch.device | str = "cpu") -> MPCPolicy:
        """The planner that maximises ``task``'s utility, drawn from the run's ``"act"`` stream
        at the task's step."""
        low, high = action_bounds(action_spec)
        return MPCPolicy(model, None, utility=task.utility, action_low=low, action_high=high,
                         generator=stream_generator(seed, "act", step=task.step, device=torch.device(device)), **self.mpc)
