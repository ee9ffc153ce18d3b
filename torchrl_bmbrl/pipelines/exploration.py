"""The exploration run: a run dir's owner around an :class:`~torchrl_bmbrl.trainers.exploration.ExplorationTrainer`.

:class:`ExplorationRun` prepares the run dir (config check, the durable transition log, the
replay buffer), builds the trainer for the rest of the run, and does what its hooks call
back for: record each transition, refit the model, relabel the real data, plan a fresh agent,
save snapshots and checkpoints. Rerunning it on the same run dir resumes.
"""

from __future__ import annotations

import copy
import json
import logging
import pathlib
import time

import torch
from omegaconf import OmegaConf
from tensordict import TensorDictBase
from torchrl.data import TensorDictReplayBuffer

from torchrl_bmbrl.configs.factories import fit_model, make_model, make_utility_module
from torchrl_bmbrl.configs.options import env_options
from torchrl_bmbrl.configs.recipes import ConfigError, typed_config
from torchrl_bmbrl.configs.schema import RunConfig, kind_fields
from torchrl_bmbrl.envs.real import make_env
from torchrl_bmbrl.metrics.coverage import exploration_metrics
from torchrl_bmbrl.models.laplace import SubnetLaplace
from torchrl_bmbrl.pipelines.training import relabel, train_in_model, train_reactive
from torchrl_bmbrl.seeding import drawing_from, stream_generator, stream_seed
from torchrl_bmbrl.solvers import MPCPolicy, action_bounds
from torchrl_bmbrl.storage.buffers import TRANSITION_KEYS, new_buffer, save_buffer, transitions
from torchrl_bmbrl.storage.loggers import make_logger
from torchrl_bmbrl.storage.results import HYPERPARAMETERS_CSV, rename_legacy_tasks, write_metrics_row
from torchrl_bmbrl.storage.run_files import save_tensors, write_text
from torchrl_bmbrl.storage.run_lock import locked_run_dir
from torchrl_bmbrl.storage.transition_log import HEADER, TransitionLog
from torchrl_bmbrl.trainers.exploration import ExplorationTrainer, PlanningState

logger = logging.getLogger(__name__)


class EnvironmentStepError(RuntimeError):
    """The real environment failed during a step; the collected data is intact."""


def _resumable_part(cfg) -> dict:
    """The settings a resumed run must share with the original (it may run longer).

    A run dir's saved config is read through today's schema first, so keys added since it was
    written take their defaults (the behaviour it ran with) and its model section lists its own
    kind's fields only.
    """
    try:
        cfg = typed_config(cfg, [], RunConfig)
    except ConfigError:  # a config from another version of the schema: compared as it is
        pass
    part = {"env": cfg.env, "method": cfg.method, "seed": cfg.seed, **_without_targets(OmegaConf.to_container(cfg.exploration))}
    # Runs saved before the model sections were narrowed to their kind list every kind's fields.
    part["model"] = {k: v for k, v in part["model"].items() if k in kind_fields(part["model"]["kind"])}
    part.pop("steps")
    part.pop("save_every")
    return part


def _without_targets(settings):
    # `_target_` follows the compared `kind` / `name`, and runs saved before it existed lack it.
    if isinstance(settings, dict):
        return {k: _without_targets(v) for k, v in settings.items() if k != "_target_"}
    return settings


class ExplorationRun:
    """Explores a real environment with a Bayesian model and an exploration policy.

    The loop (the authors' ``main.py``): ``warmup_steps`` uniformly random
    actions; then every ``replan_every`` steps a world model is refitted on all real data and
    the policy is discarded. Whenever there is no policy (after a refit, and after a real
    episode ends) a **fresh** SAC agent is trained, from the current real state:

    - ``mode="active"``: its replay is pre-filled with every real transition relabelled by
      the utility, ``reactive_updates`` SAC updates run on it, the replay is emptied (with
      ``policy.reset_replay``), and the agent trains inside the model on the utility (the
      imagined env with a :class:`~torchrl_bmbrl.utilities.UtilityReward`), every imagined
      actor starting from the current real state (``policy.start_states="current"``) or from
      buffer states (``"buffer"``);
    - ``mode="reactive"``: only the reactive updates on the relabelled real transitions
      (PERX's prediction error needs the true next state);
    - ``mode="random"``: never fit, act uniformly at random.

    The deterministic policy then acts in the real env. The loop is an
    :class:`~torchrl_bmbrl.trainers.exploration.ExplorationTrainer` (:meth:`make_trainer`), a
    TorchRL ``Trainer`` whose hooks share one
    :class:`~torchrl_bmbrl.trainers.exploration.PlanningState`. Every real transition is appended
    to ``<run_dir>/transitions.bin`` (a :class:`TransitionLog`) before the next step, and
    lives in a TorchRL replay buffer whose snapshot is saved to ``<run_dir>/buffer`` every
    ``save_every`` steps and at the end. A run restarted on the same ``run_dir`` (after a
    kill, or with a larger ``exploration.steps``) resumes from the log's last transition.

    Args:
        cfg: a validated :class:`~torchrl_bmbrl.configs.schema.RunConfig`.

    Keyword Args:
        run_dir: overrides ``cfg.run_dir``.
    """

    def __init__(self, cfg: RunConfig, *, run_dir: str | pathlib.Path | None = None):
        self.cfg = cfg
        self.run_dir = pathlib.Path(run_dir or cfg.run_dir)
        self.device = torch.device(cfg.device)
        ex = cfg.exploration
        self.env = make_env(
            cfg.env, seed=stream_seed(cfg.seed, "real_env"), observation_noise_std=ex.observation_noise,
            max_episode_steps=ex.episode_length,
        )
        self.observation_dim = self.env.observation_spec["observation"].shape[-1]
        self.action_dim = self.env.action_spec.shape[-1]
        self.snapshot_path = self.run_dir / "buffer"
        self.state_path = self.run_dir / "exploration.json"
        self.checkpoint_path = self.run_dir / "checkpoint.pt"
        self.state: PlanningState | None = None  # the model-based runs' planning state
        self.trainer: ExplorationTrainer | None = None
        self.metrics = None
        self._timings = {"fit_s": 0.0, "plan_s": 0.0, "act_s": 0.0}  # a random run's
        self._phase = "hooks"  # where the trainer is: "env" (collecting), "plan" or "hooks"
        self._step_started, self._planned_in_step = 0.0, 0.0

    def _prepare_run_dir(self) -> int:
        self.run_dir.mkdir(parents=True, exist_ok=True)
        rename_legacy_tasks(self.run_dir)
        config_path = self.run_dir / "config.yaml"
        text = OmegaConf.to_yaml(self.cfg)
        if config_path.exists() and config_path.read_text() != text:
            old = OmegaConf.load(config_path)
            if _resumable_part(old) != _resumable_part(self.cfg):
                option = env_options().get(old.env) if old.env != self.cfg.env else None
                hint = f" It was run on env={option}: add that override to resume it." if option else ""
                raise ValueError(
                    f"{config_path} holds a different run (method {old.method!r}, env {old.env!r}, seed {old.seed}): "
                    "resuming needs the same env, method, seed and exploration settings (only exploration.steps "
                    f"and save_every may change); use another run_dir.{hint}"
                )
        write_text(config_path, text)
        self.buffer = new_buffer(self.cfg.exploration.steps)
        if (self.run_dir / HEADER).exists():
            self.log = TransitionLog.open(self.run_dir, fsync=self.cfg.exploration.fsync)
            self._check_log_matches_env()
            if len(self.log):
                self.buffer.extend(self.log.read().exclude("step"))
            logger.info("Resuming exploration from %s at step %d", self.run_dir / "transitions.bin", len(self.log))
        else:
            self.log = None  # created from the first transition, which fixes the layout
        return len(self.buffer)

    def run(self) -> TensorDictReplayBuffer:
        """Runs (or resumes) the exploration until ``exploration.steps`` real steps.

        Returns:
            The buffer of real transitions.

        Raises:
            EnvironmentStepError: the real env raised or returned non-finite values; every
                transition before it is in the log, nothing of the failed step is.
            RunDirLockedError: another process or thread runs in this run dir (the lock is
                re-entrant: a recipe holding it already may call this).
        """
        # The recipes lock their run dirs; a study or a script that calls this directly must
        # not become a second writer either.
        with locked_run_dir(self.run_dir, command="explore"):
            return self._run()

    def _run(self) -> TensorDictReplayBuffer:
        cfg, ex = self.cfg, self.cfg.exploration
        step = self._prepare_run_dir()
        metrics = self.metrics = make_logger(cfg, self.run_dir, "explore")
        self.env.set_seed(stream_seed(cfg.seed, "real_env", step))  # a resumed run reseeds where it stopped
        try:
            if step < ex.steps:
                self.trainer = self.make_trainer(step)
                self._train(self.trainer, step)
                step = ex.steps
            elif self._saved_step() < step:
                # Every step is logged, but the last save was cut short (a kill, a full disk).
                self.save(step)
        finally:
            if self.log is not None:
                self.log.close()
        metrics.log_scalar("explore/steps", step, step)
        return self.buffer

    @property
    def timings(self) -> dict[str, float]:
        """Seconds spent fitting, planning and acting in this run."""
        return self.state.timings if self.state is not None else self._timings

    def make_trainer(self, start_step: int) -> ExplorationTrainer:
        """The :class:`~torchrl_bmbrl.trainers.exploration.ExplorationTrainer` of the rest of
        the run, from real step ``start_step``, with the planning state of the last checkpoint
        (a model-based run that resumes)."""
        cfg, ex = self.cfg, self.cfg.exploration
        if ex.mode in ("active", "reactive"):
            init = stream_generator(cfg.seed, "model_init", device=self.device)
            model = make_model(ex.model, self.observation_dim, self.action_dim, device=self.device, generator=init)
            self.state = PlanningState(model=model, utility=make_utility_module(ex.utility, model), timings=self._timings)
        trainer = ExplorationTrainer(
            self, self.env, self.state, start_step=start_step, total_steps=ex.steps, warmup_steps=ex.warmup_steps,
            replan_every=ex.replan_every, save_every=ex.save_every, seed=cfg.seed, deterministic=ex.deploy == "deterministic",
            device=self.device, progress=cfg.progress,
        )
        if self.state is not None:
            self._load_checkpoint(trainer, start_step)
        return trainer

    # --- what the trainer's hooks call back for --------------------------------------------------
    def record(self, transition: TensorDictBase) -> None:
        """Appends one real transition: to the log first (it then survives a kill), then to the buffer."""
        if self.log is None:
            meta = {"env": self.cfg.env, "observation_dim": self.observation_dim, "action_dim": self.action_dim}
            self.log = TransitionLog.create(self.run_dir, transition, meta=meta, fsync=self.cfg.exploration.fsync)
        self.log.append(transition)
        self.buffer.extend(transition.unsqueeze(0))

    def check_transition(self, transition: TensorDictBase, step: int) -> None:
        """Raises :class:`EnvironmentStepError` on non-finite values, before anything is written."""
        self._check_transition(transition, step)

    def refit(self, step: int) -> None:
        """Refits the model on the first ``step`` real transitions."""
        self._refit(self.state.model, transitions(self.buffer), step, self.metrics)

    def relabel(self, step: int) -> TensorDictBase:
        """The first ``step`` real transitions rewarded by the utility under the current model."""
        return self._relabel(self.state.model, self.state.utility, step)

    def plan(self, observation: torch.Tensor, step: int, fallback):
        """A fresh agent for the real state ``observation`` (``fallback`` acts if SAC diverges)."""
        self._phase = "plan"
        started = time.perf_counter()
        agent = self._plan(self.state.model, self.state.utility, observation, step, self.metrics, fallback=fallback)
        self._save_checkpoint(step)
        self._planned_in_step += time.perf_counter() - started
        self._phase = "env"
        return agent

    def before_step(self) -> None:
        self._before_step()

    def after_step(self, batch: TensorDictBase) -> None:
        self._after_step(batch)

    def _before_step(self) -> None:
        self._phase, self._step_started, self._planned_in_step = "env", time.perf_counter(), 0.0

    def _after_step(self, batch: TensorDictBase) -> None:
        # Acting time: the policy and the env step, without a re-plan that happened inside.
        self.timings["act_s"] += time.perf_counter() - self._step_started - self._planned_in_step
        self._phase = "hooks"

    def _train(self, trainer: ExplorationTrainer, start_step: int) -> None:
        self._phase = "hooks"
        try:
            trainer.train()
        except EnvironmentStepError:
            raise
        except Exception as err:
            if self._phase != "env":
                raise
            step = start_step + trainer.collected_frames
            raise EnvironmentStepError(
                f"The real env {self.cfg.env!r} raised at step {step}: {err!r}. The {step} transitions "
                f"before it are in {self.run_dir / 'transitions.bin'}; rerun the same command to resume."
            ) from err

    def _check_transition(self, transition: TensorDictBase, step: int) -> None:
        bad = [k for k in TRANSITION_KEYS if not torch.isfinite(transition.get(k).float()).all()]
        if bad:
            raise EnvironmentStepError(
                f"The real env {self.cfg.env!r} returned non-finite {bad} at step {step}; nothing of that step "
                f"was written. The {step} transitions before it are in {self.run_dir / 'transitions.bin'}."
            )

    def _save_checkpoint(self, step: int) -> None:
        # The trainer's modules (the planning state with the model, the hooks), as TorchRL's
        # Trainer.state_dict holds them, without the collector: a resumed run starts a new real
        # episode, which re-plans anyway.
        save_tensors({"step": step, "trainer": self.trainer.checkpoint_state()}, self.checkpoint_path)

    def _load_checkpoint(self, trainer: ExplorationTrainer, step: int) -> bool:
        """Restores the trainer's state of the last re-plan; False when there is none (then the
        run refits)."""
        if not self.checkpoint_path.exists() or step < self.cfg.exploration.warmup_steps:
            return False
        try:
            # A run dir may come from elsewhere: tensors only, never unpickled code.
            state = torch.load(self.checkpoint_path, map_location=self.device, weights_only=True)
            if "trainer" in state:
                trainer.load_checkpoint_state(state["trainer"])
            else:  # a checkpoint written before the trainer's: the model alone
                self.state.model.load_state_dict(state["model"])
                self.state.fitted = True
        except Exception as err:  # a torn or foreign file must not cost the collected data
            logger.warning(
                "%s is unreadable (%s: %s); expected a checkpoint of this run. Refitting from the %d logged transitions.",
                self.checkpoint_path, type(err).__name__, err, step,
            )
            return False
        logger.info("Restored the model of step %d from %s", state["step"], self.checkpoint_path)
        return True

    def _check_log_matches_env(self) -> None:
        meta = self.log.meta
        expected = {"env": self.cfg.env, "observation_dim": self.observation_dim, "action_dim": self.action_dim}
        found = {k: meta.get(k) for k in expected}
        if found != expected:
            raise ValueError(
                f"{self.run_dir / HEADER} was written for {found}; this run expects {expected}. "
                "Use another run_dir for another environment."
            )

    def _saved_step(self) -> int:
        """The step of the last complete save (``exploration.json``, written last); -1 if none."""
        try:
            return int(json.loads(self.state_path.read_text())["step"])
        except (OSError, ValueError, KeyError, TypeError):
            return -1

    def save(self, step: int) -> None:
        """Saves the buffer's snapshot, the exploration metrics and ``exploration.json``."""
        metrics = self.metrics
        save_buffer(self.buffer, self.snapshot_path)
        quality = exploration_metrics(self.cfg.env, transitions(self.buffer, step))
        write_metrics_row(self.run_dir / "exploration_metrics.csv", {"step": step, **quality})
        # Last: a save is complete once exploration.json has its step.
        write_text(self.state_path, json.dumps({"step": step, "timings": self.timings}))
        if metrics is not None:
            for name, value in quality.items():
                metrics.log_scalar(f"explore/{name}", value, step)
        logger.info("Saved a snapshot of %d transitions to %s (%s)", step, self.snapshot_path, quality)

    def _refit(self, model, data, step, metrics=None) -> list[float]:
        """Fits the model on ``data``; on non-finite numbers retries from fresh weights, then
        keeps the last good model."""
        cfg, ex = self.cfg, self.cfg.exploration
        start = time.perf_counter()
        last_good = copy.deepcopy(model.state_dict()) if model.normalizer.fitted else None
        probe = data[: min(len(data), 256)]
        losses = []
        for attempt, reinit in enumerate((ex.model.reinitialize, True)):
            try:
                losses = fit_model(model, data, ex.model, seed=stream_seed(cfg.seed, "model_fit", step, attempt), reinitialize=reinit)
                with torch.no_grad():
                    pred = model.predict(probe["observation"], probe["action"])
                if not (torch.isfinite(pred.loc).all() and torch.isfinite(pred.var).all()):
                    raise FloatingPointError("non-finite predictions after the fit")
                break
            except (FloatingPointError, torch.linalg.LinAlgError, RuntimeError) as err:
                logger.warning("step %d: model fit failed (%s)%s", step, err, "; retrying from fresh weights" if attempt == 0 else "")
                losses = []
        else:
            if last_good is None:
                raise FloatingPointError(f"step {step}: the world model could not be fitted to finite values, even from fresh weights.")
            model.load_state_dict(last_good)
            logger.warning("step %d: keeping the last good model (skipping this refit).", step)
        self.timings["fit_s"] += time.perf_counter() - start
        if isinstance(model, SubnetLaplace):
            # What the authors' buffer carries into the next fit and into the evaluation model.
            prior, noise = model.hyperparameters
            write_metrics_row(self.run_dir / HYPERPARAMETERS_CSV, {"step": step, "prior_precision": prior, "noise_std": noise})
        if metrics is not None:
            metrics.log_scalar("explore/model_loss", losses[-1] if losses else float("nan"), step)
        logger.info("step %d: refit on %d transitions (loss %.3f)", step, len(data), losses[-1] if losses else float("nan"))
        return losses

    def _plan(self, model, utility, observation: torch.Tensor, step: int, metrics, *, fallback=None):
        """A fresh agent for the state ``observation`` the policy is about to act in.

        If SAC diverges (non-finite parameters), ``fallback`` (the previous agent) acts instead.
        """
        try:
            return self._train_agent(model, utility, observation, step, metrics)
        except FloatingPointError as err:
            if fallback is None:
                raise
            logger.warning("step %d: re-planning failed (%s); acting with the previous policy.", step, err)
            return fallback

    def _relabel(self, model, utility, step: int) -> TensorDictBase:
        start = time.perf_counter()
        # The posterior / dropout samples that reward the real data: this re-plan's own stream.
        model.sample_generator = stream_generator(self.cfg.seed, "posterior", step=step, device=self.device)
        try:
            relabelled = relabel(model, utility, transitions(self.buffer, step))
        finally:
            model.sample_generator = None
        self.timings["plan_s"] += time.perf_counter() - start
        return relabelled

    def _mpc_policy(self, model, utility, step: int) -> MPCPolicy:
        """``exploration.planner: mpc``: plans that maximise the utility, drawn from the run's
        ``"act"`` stream at ``step``."""
        mpc = self.cfg.exploration.mpc
        options = OmegaConf.to_container(mpc) if OmegaConf.is_config(mpc) else vars(mpc)
        options = {k: v for k, v in options.items() if k not in ("kind", "backend")}
        low, high = action_bounds(self.env.action_spec)
        return MPCPolicy(model, None, utility=utility, action_low=low, action_high=high,
                         generator=stream_generator(self.cfg.seed, "act", step=step, device=self.device), **options)

    def _train_agent(self, model, utility, observation, step, metrics):
        cfg, ex = self.cfg, self.cfg.exploration
        data = transitions(self.buffer)
        start = time.perf_counter()
        # The RelabelWithUtility hook rewarded the real data under this model just before.
        relabelled = self.state.take_relabelled()
        if relabelled is None or len(relabelled) != len(data):
            raise RuntimeError(f"step {step}: planning without the real data relabelled at this step.")
        start_states = observation.reshape(1, -1) if ex.policy.start_states == "current" else data["observation"]
        # TorchRL's SAC draws from torch's default generator: in a re-plan, from its own stream.
        with drawing_from(stream_generator(cfg.seed, "sac", step=step, device=self.device)):
            if ex.planner == "mpc":
                agent, stats = PlannerAgent(self._mpc_policy(model, utility, step)), {}
            elif ex.mode == "active":
                agent, stats = train_in_model(
                    model, start_states, self.env.action_spec, ex.policy, utility=utility, prefill=relabelled,
                    device=self.device, seed=stream_seed(cfg.seed, "imagination", step),
                )
            else:
                agent, stats = train_reactive(model, self.env.action_spec, ex.policy, relabelled, device=self.device)
        self.timings["plan_s"] += time.perf_counter() - start
        utility_mean = relabelled["next", "reward"].mean().item()
        metrics.log_scalar("explore/utility_real_mean", utility_mean, step)
        if stats.get("episode_returns"):
            metrics.log_scalar("explore/imagined_return", stats["episode_returns"][-1], step)
        logger.info("step %d: fresh %s agent, mean utility of real data %.4f", step, ex.mode, utility_mean)
        return agent


class PlannerAgent:
    """An MPC planner where the exploration expects an agent: its ``policy`` is the planner
    whatever ``deterministic`` says (a plan is its own exploration noise)."""

    def __init__(self, planner: MPCPolicy):
        self.planner = planner

    def policy(self, deterministic: bool = True) -> MPCPolicy:
        return self.planner
