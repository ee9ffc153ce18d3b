"""The exploration's solver: from the run's real data to the agent that explores next.

:class:`ExplorationSolver` is what an :class:`~torchrl_bmbrl.trainers.exploration.ExplorationTrainer`
asks at each re-plan, as a :class:`~torchrl_bmbrl.solvers.TaskSolver` is asked for a task's
policy: fit the world model, reward the real data with its utility, and solve the exploration
task from the current real state. A study or a test that wants to see or change a re-plan
subclasses it and hands it to :class:`~torchrl_bmbrl.pipelines.exploration.ExplorationRun`
(``solver=``); the trainer and the run dir stay as they are.
"""

from __future__ import annotations

import copy
import logging

import torch
from omegaconf import OmegaConf
from tensordict import TensorDictBase
from torchrl.data import TensorSpec

from torchrl_bmbrl.configs.factories import fit_model
from torchrl_bmbrl.configs.schema import RunConfig
from torchrl_bmbrl.metrics.health import HEALTH_INPUTS, model_health
from torchrl_bmbrl.models.base import BayesianWorldModel
from torchrl_bmbrl.seeding import as_default_generator, stream_generator, stream_seed
from torchrl_bmbrl.solvers.base import action_bounds
from torchrl_bmbrl.solvers.mpc import MPCPolicy
from torchrl_bmbrl.trainers.in_model import imagined_start_states, relabel, train_in_model, train_reactive

logger = logging.getLogger(__name__)


class ExplorationSolver:
    """Fits the model, relabels the real data and makes a fresh exploring agent, as ``cfg`` says.

    - :meth:`fit`: the model on all real data (fresh weights or a warm start), retried from
      fresh weights on non-finite numbers, else the last good model kept;
    - :meth:`relabel`: the real transitions rewarded by the model's utility;
    - :meth:`solve`: ``exploration.mode="active"``, a fresh SAC agent trained inside the model
      on the utility, its replay pre-filled with the relabelled data (the authors');
      ``"reactive"``, only SAC updates on the relabelled data (PERX); with
      ``exploration.planner="mpc"``, a planner that maximises the utility instead.

    Every draw comes from the run's named streams (:mod:`torchrl_bmbrl.seeding`) at the step.

    Args:
        cfg: a validated :class:`~torchrl_bmbrl.configs.schema.RunConfig`.

    Example:
        >>> from torchrl_bmbrl.configs.recipes import load_config
        >>> from torchrl_bmbrl.configs.factories import make_model
        >>> from tensordict import TensorDict
        >>> cfg = load_config("quickstart", ["exploration.model.kind=ensemble", "exploration.model.epochs=1",
        ...                                  "exploration.model.hidden_sizes=[8]"])
        >>> data = TensorDict({"observation": torch.randn(32, 3), "action": torch.randn(32, 2),
        ...                    ("next", "observation"): torch.randn(32, 3)}, [32])
        >>> solver = ExplorationSolver(cfg)
        >>> len(solver.fit(make_model(cfg.exploration.model, 3, 2), data, step=32))
        1
    """

    def __init__(self, cfg: RunConfig):
        self.cfg = cfg
        self.device = torch.device(cfg.device)

    def fit(self, model: BayesianWorldModel, data: TensorDictBase, step: int) -> list[float]:
        """Fits ``model`` on ``data``, the first ``step`` real transitions; returns the epoch
        losses (empty when every attempt failed and the last good model was kept)."""
        ex = self.cfg.exploration
        last_good = copy.deepcopy(model.state_dict()) if model.normalizer.fitted else None
        probe = data[: min(len(data), 256)]
        for attempt, reinit in enumerate((ex.model.reinitialize, True)):
            try:
                losses = fit_model(model, data, ex.model, seed=stream_seed(self.cfg.seed, "model_fit", step, attempt),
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

    def health(self, model: BayesianWorldModel, data: TensorDictBase, step: int) -> dict[str, float]:
        """The fitted model's :func:`~torchrl_bmbrl.metrics.health.model_health` on ``data``,
        every draw (the subset, posterior or dropout samples) from the ``"health"`` stream at
        ``step``, so that no other stream moves."""
        generator = stream_generator(self.cfg.seed, "health", step=step, device=self.device)
        model.sample_generator = generator
        try:
            with as_default_generator(generator):
                return model_health(model, data, generator=stream_generator(self.cfg.seed, "health", step=step))
        finally:
            model.sample_generator = None

    def relabel(self, model: BayesianWorldModel, utility, data: TensorDictBase, step: int) -> TensorDictBase:
        """``data`` rewarded by ``utility`` under ``model``, its posterior or dropout samples
        drawn from the ``"posterior"`` stream at ``step``."""
        model.sample_generator = stream_generator(self.cfg.seed, "posterior", step=step, device=self.device)
        try:
            return relabel(model, utility, data)
        finally:
            model.sample_generator = None

    def solve(self, model: BayesianWorldModel, utility, *, observation: torch.Tensor, data: TensorDictBase,
              relabelled: TensorDictBase, action_spec: TensorSpec, step: int):
        """A fresh agent for the real state ``observation`` (``data``: the real transitions,
        ``relabelled``: them rewarded by :meth:`relabel` at this step).

        Returns:
            ``(agent, stats)``: an object whose ``policy(deterministic)`` acts, and the
            statistics of its training (``episode_returns``: the imagined returns;
            ``entropy_bonus``: a SAC agent's at the last real states, see
            :meth:`~torchrl_bmbrl.agents.sac.SACAgent.entropy_bonus`).
        """
        ex, seed = self.cfg.exploration, self.cfg.seed
        # TorchRL's SAC draws from torch's default generator: in a re-plan, from its own stream.
        with as_default_generator(stream_generator(seed, "sac", step=step, device=self.device)):
            if ex.planner == "mpc":
                return PlannerAgent(self.mpc_policy(model, utility, action_spec, step)), {}
            if ex.mode == "active":
                agent, stats = train_in_model(
                    model, imagined_start_states(ex.policy, observation, data), action_spec, ex.policy, utility=utility,
                    prefill=relabelled, device=self.device, seed=stream_seed(seed, "imagination", step),
                )
            else:
                agent, stats = train_reactive(model, action_spec, ex.policy, relabelled, device=self.device)
        # SAC's entropy bonus at the real states, which the utility's spread competes with.
        states = data["observation"][-HEALTH_INPUTS:]
        with as_default_generator(stream_generator(seed, "health", step=step, index=1, device=self.device)):
            stats["entropy_bonus"] = agent.entropy_bonus(states)
        return agent, stats

    def mpc_policy(self, model: BayesianWorldModel, utility, action_spec: TensorSpec, step: int) -> MPCPolicy:
        """``exploration.planner: mpc``: plans that maximise the utility, drawn from the run's
        ``"act"`` stream at ``step``."""
        mpc = self.cfg.exploration.mpc
        options = OmegaConf.to_container(mpc) if OmegaConf.is_config(mpc) else vars(mpc)
        # backend and terminal_value are refused at load for the exploring planner unless at their defaults.
        options = {k: v for k, v in options.items() if k not in ("kind", "backend", "terminal_value")}
        low, high = action_bounds(action_spec)
        return MPCPolicy(model, None, utility=utility, action_low=low, action_high=high,
                         generator=stream_generator(self.cfg.seed, "act", step=step, device=self.device), **options)


class PlannerAgent:
    """An MPC planner where the exploration expects an agent: its ``policy`` is the planner
    whatever ``deterministic`` says (a plan is its own exploration noise)."""

    def __init__(self, planner: MPCPolicy):
        self.planner = planner

    def policy(self, deterministic: bool = True) -> MPCPolicy:
        return self.planner
