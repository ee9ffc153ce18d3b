"""The exploration run: a run dir around an :class:`~torchrl_bmbrl.trainers.exploration.ExplorationTrainer`.

:class:`ExplorationRun` checks the run dir's config, opens its :class:`RunDirRecorder` (the
durable transition log, the replay buffer, snapshots, checkpoints), and builds the trainer
for the rest of the run with the method's
:class:`~torchrl_bmbrl.solvers.exploration.ExplorationSolver`. Rerunning it on the same run
dir resumes.
"""

from __future__ import annotations

import json
import logging
import math
import pathlib

import torch
from omegaconf import OmegaConf
from tensordict import TensorDictBase
from torchrl.data import TensorDictReplayBuffer

from torchrl_bmbrl.configs.factories import make_model, make_utility_module
from torchrl_bmbrl.configs.options import env_options
from torchrl_bmbrl.configs.recipes import ConfigError, typed_config
from torchrl_bmbrl.configs.schema import RunConfig, kind_fields
from torchrl_bmbrl.envs.real import make_env
from torchrl_bmbrl.metrics.coverage import exploration_metrics
from torchrl_bmbrl.metrics.health import HEALTH_FIELDS, PRIOR_LIKE, utility_health
from torchrl_bmbrl.models.laplace import SubnetLaplace
from torchrl_bmbrl.seeding import stream_generator, stream_seed
from torchrl_bmbrl.solvers.exploration import ExplorationSolver
from torchrl_bmbrl.storage.buffers import TRANSITION_KEYS, new_buffer, save_buffer, transitions
from torchrl_bmbrl.storage.loggers import make_logger
from torchrl_bmbrl.storage.results import HYPERPARAMETERS_CSV, METRICS_CSV, rename_legacy_tasks, write_metrics_row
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
    :class:`~torchrl_bmbrl.trainers.exploration.PlanningState`; a re-plan is the ``solver``'s
    work. Every real transition is appended to ``<run_dir>/transitions.bin`` (a
    :class:`TransitionLog`) before the next step, and lives in a TorchRL replay buffer whose
    snapshot is saved to ``<run_dir>/buffer`` every ``save_every`` steps and at the end
    (:class:`RunDirRecorder`). A run restarted on the same ``run_dir`` (after a kill, or with a
    larger ``exploration.steps``) resumes from the log's last transition.

    Args:
        cfg: a validated :class:`~torchrl_bmbrl.configs.schema.RunConfig`.

    Keyword Args:
        run_dir: overrides ``cfg.run_dir``.
        solver: what a re-plan does (default: ``ExplorationSolver(cfg)``); a study or a test
            that watches or changes re-plans passes a subclass.

    Example:
        >>> import tempfile
        >>> from torchrl_bmbrl.configs import load_config
        >>> exploration = ExplorationRun(load_config("quickstart"), run_dir=tempfile.mkdtemp())
        >>> exploration.observation_dim, exploration.action_dim, len(exploration.buffer)  # .run() would fill it
        (19, 6, 0)
    """

    def __init__(self, cfg: RunConfig, *, run_dir: str | pathlib.Path | None = None,
                 solver: ExplorationSolver | None = None):
        self.cfg = cfg
        self.run_dir = pathlib.Path(run_dir or cfg.run_dir)
        self.device = torch.device(cfg.device)
        self.solver = solver if solver is not None else ExplorationSolver(cfg)
        ex = cfg.exploration
        self.env = make_env(
            cfg.env, seed=stream_seed(cfg.seed, "real_env"), observation_noise_std=ex.observation_noise,
            max_episode_steps=ex.episode_length,
        )
        self.observation_dim = self.env.observation_spec["observation"].shape[-1]
        self.action_dim = self.env.action_spec.shape[-1]
        self.recorder = RunDirRecorder(self.run_dir, cfg, observation_dim=self.observation_dim, action_dim=self.action_dim)
        self.state: PlanningState | None = None  # the model-based runs' planning state
        self.trainer: ExplorationTrainer | None = None

    @property
    def buffer(self) -> TensorDictReplayBuffer:
        """The real transitions so far (a TorchRL replay buffer)."""
        return self.recorder.buffer

    def _check_config(self) -> None:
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
        self._check_config()
        step = self.recorder.open(make_logger(cfg, self.run_dir, "explore"))
        self.env.set_seed(stream_seed(cfg.seed, "real_env", step))  # a resumed run reseeds where it stopped
        try:
            if step < ex.steps:
                self.trainer = self.make_trainer(step)
                self._train(self.trainer, step)
                step = ex.steps
            elif self.recorder.saved_step() < step:
                # Every step is logged, but the last save was cut short (a kill, a full disk).
                self.recorder.save(step, self.recorder.saved_timings())
        finally:
            self.recorder.close()
        self.recorder.metrics.log_scalar("explore/steps", step, step)
        return self.buffer

    @property
    def timings(self) -> dict[str, float]:
        """Seconds spent fitting, planning and acting in this run."""
        return self.trainer.timings if self.trainer is not None else {"fit_s": 0.0, "plan_s": 0.0, "act_s": 0.0}

    def make_trainer(self, start_step: int) -> ExplorationTrainer:
        """The :class:`~torchrl_bmbrl.trainers.exploration.ExplorationTrainer` of the rest of
        the run, from real step ``start_step``, with the planning state of the last checkpoint
        (a model-based run that resumes)."""
        cfg, ex = self.cfg, self.cfg.exploration
        if ex.mode in ("active", "reactive"):
            init = stream_generator(cfg.seed, "model_init", device=self.device)
            model = make_model(ex.model, self.observation_dim, self.action_dim, device=self.device, generator=init)
            self.state = PlanningState(model=model, utility=make_utility_module(ex.utility, model))
        trainer = ExplorationTrainer(
            self.env, self.state, solver=self.solver, recorder=self.recorder, start_step=start_step, total_steps=ex.steps,
            warmup_steps=ex.warmup_steps, replan_every=ex.replan_every, save_every=ex.save_every, seed=cfg.seed,
            deterministic=ex.deploy == "deterministic", device=self.device, progress=cfg.progress,
        )
        if self.state is not None and start_step >= ex.warmup_steps:
            self.recorder.restore(trainer, self.state, device=self.device)
        return trainer

    def _train(self, trainer: ExplorationTrainer, start_step: int) -> None:
        try:
            trainer.train()
        except EnvironmentStepError:
            raise
        except Exception as err:
            if trainer.phase != "env":
                raise
            step = start_step + trainer.collected_frames
            raise EnvironmentStepError(
                f"The real env {self.cfg.env!r} raised at step {step}: {err!r}. The {step} transitions "
                f"before it are in {self.run_dir / 'transitions.bin'}; rerun the same command to resume."
            ) from err


class RunDirRecorder:
    """An exploration run dir's writer: what an :class:`~torchrl_bmbrl.trainers.exploration.ExplorationTrainer`
    keeps (its :class:`~torchrl_bmbrl.trainers.exploration.ExplorationRecorder`).

    Each real transition goes to ``transitions.bin`` (a :class:`TransitionLog`, so it survives
    a kill) and then to a replay buffer; :meth:`save` writes the buffer's snapshot
    (``buffer``), a row of ``exploration_metrics.csv`` and, last, ``exploration.json``;
    :meth:`checkpoint` writes ``checkpoint.pt`` (tensors only), which :meth:`restore` reads.

    Args:
        run_dir: the run dir.
        cfg: the run's config (env, steps, ``fsync``).

    Keyword Args:
        observation_dim, action_dim: the real env's sizes (the log's layout is checked against them).
    """

    def __init__(self, run_dir: pathlib.Path, cfg: RunConfig, *, observation_dim: int, action_dim: int):
        self.run_dir, self.cfg = pathlib.Path(run_dir), cfg
        self.meta = {"env": cfg.env, "observation_dim": observation_dim, "action_dim": action_dim}
        self.snapshot_path = self.run_dir / "buffer"
        self.state_path = self.run_dir / "exploration.json"
        self.checkpoint_path = self.run_dir / "checkpoint.pt"
        self.buffer = new_buffer(cfg.exploration.steps)
        self.log: TransitionLog | None = None
        self.metrics = None
        self.refitted_at: int | None = None
        self.warned_prior_like = False

    def open(self, metrics) -> int:
        """Reads the run dir's log into the buffer; returns the number of real steps it holds."""
        self.metrics = metrics
        self.buffer = new_buffer(self.cfg.exploration.steps)
        if (self.run_dir / HEADER).exists():
            self.log = TransitionLog.open(self.run_dir, fsync=self.cfg.exploration.fsync)
            found = {k: self.log.meta.get(k) for k in self.meta}
            if found != self.meta:
                raise ValueError(
                    f"{self.run_dir / HEADER} was written for {found}; this run expects {self.meta}. "
                    "Use another run_dir for another environment."
                )
            if len(self.log):
                self.buffer.extend(self.log.read().exclude("step"))
            logger.info("Resuming exploration from %s at step %d", self.run_dir / "transitions.bin", len(self.log))
        else:
            self.log = None  # created from the first transition, which fixes the layout
        return len(self.buffer)

    def close(self) -> None:
        if self.log is not None:
            self.log.close()

    def check(self, transition: TensorDictBase, step: int) -> None:
        """Raises :class:`EnvironmentStepError` on non-finite values, before anything is written."""
        bad = [k for k in TRANSITION_KEYS if not torch.isfinite(transition.get(k).float()).all()]
        if bad:
            raise EnvironmentStepError(
                f"The real env {self.cfg.env!r} returned non-finite {bad} at step {step}; nothing of that step "
                f"was written. The {step} transitions before it are in {self.run_dir / 'transitions.bin'}."
            )

    def record(self, transition: TensorDictBase) -> None:
        """Appends one real transition: to the log first (it then survives a kill), then to the buffer."""
        if self.log is None:
            self.log = TransitionLog.create(self.run_dir, transition, meta=self.meta, fsync=self.cfg.exploration.fsync)
        self.log.append(transition)
        self.buffer.extend(transition.unsqueeze(0))

    def transitions(self, step: int | None = None) -> TensorDictBase:
        """The first ``step`` real transitions (all with ``None``)."""
        return transitions(self.buffer, step)

    def fitted(self, model, step: int, losses: list[float], size: int, *, health: dict[str, float]) -> None:
        """Logs a refit; a Laplace model's carried (λ, σ) go to ``hyperparameters.csv``, the
        model's health figures to the step's row of ``exploration_metrics.csv``; warns once per
        run when the posterior is the prior."""
        if isinstance(model, SubnetLaplace):
            # What the authors' buffer carries into the next fit and into the evaluation model.
            prior, noise = model.hyperparameters
            write_metrics_row(self.run_dir / HYPERPARAMETERS_CSV, {"step": step, "prior_precision": prior, "noise_std": noise})
        write_metrics_row(self.run_dir / METRICS_CSV, {"step": step, **health}, merge=True, trailing=HEALTH_FIELDS)
        self.refitted_at = step
        shrinkage = health.get("posterior_shrinkage", math.nan)
        if shrinkage >= PRIOR_LIKE and not self.warned_prior_like:
            self.warned_prior_like = True
            logger.warning(
                "step %d: the posterior variance of the Bayesian weights is %.1f%% of the prior's on average: the "
                "data barely constrain them, so sampled (MC) predictions show mostly the prior. Options that change "
                "it: exploration.model.prior_precision (a larger float, or 'validation'), "
                "exploration.model.predictive=linearized, exploration.model.subnet_size, "
                "exploration.model.noise_multiplier (docs/laplace.md).", step, 100 * shrinkage,
            )
        loss = losses[-1] if losses else float("nan")
        self.metrics.log_scalar("explore/model_loss", loss, step)
        for name, value in health.items():
            self.metrics.log_scalar(f"explore/{name}", value, step)
        logger.info("step %d: refit on %d transitions (loss %.3f; %s)", step, size, loss,
                    ", ".join(f"{k} {v:.4g}" for k, v in health.items()))

    def planned(self, step: int, relabelled: TensorDictBase, stats: dict) -> None:
        """Logs a fresh agent: the mean utility of the real data, and its last imagined return;
        the first after a refit adds the utility's spread against SAC's entropy bonus to the
        step's row of ``exploration_metrics.csv``."""
        utility_mean = relabelled["next", "reward"].mean().item()
        self.metrics.log_scalar("explore/utility_real_mean", utility_mean, step)
        if step == self.refitted_at:
            figures = utility_health(relabelled, stats.get("entropy_bonus"))
            write_metrics_row(self.run_dir / METRICS_CSV, {"step": step, **figures}, merge=True, trailing=HEALTH_FIELDS)
            for name, value in figures.items():
                self.metrics.log_scalar(f"explore/{name}", value, step)
        if stats.get("episode_returns"):
            self.metrics.log_scalar("explore/imagined_return", stats["episode_returns"][-1], step)
        logger.info("step %d: fresh %s agent, mean utility of real data %.4f", step, self.cfg.exploration.mode, utility_mean)

    def checkpoint(self, step: int, state: dict) -> None:
        """Writes the trainer's modules (the planning state with the model, the hooks), as
        TorchRL's ``Trainer.state_dict`` holds them, without the collector."""
        save_tensors({"step": step, "trainer": state}, self.checkpoint_path)

    def restore(self, trainer: ExplorationTrainer, state: PlanningState, *, device) -> bool:
        """Restores the trainer's state of the last re-plan; False when there is none (then the
        run refits)."""
        if not self.checkpoint_path.exists():
            return False
        try:
            # A run dir may come from elsewhere: tensors only, never unpickled code.
            saved = torch.load(self.checkpoint_path, map_location=device, weights_only=True)
            if "trainer" in saved:
                trainer.load_checkpoint_state(saved["trainer"])
            else:  # a checkpoint written before the trainer's: the model alone
                state.model.load_state_dict(saved["model"])
                state.fitted = True
        except Exception as err:  # a torn or foreign file must not cost the collected data
            logger.warning(
                "%s is unreadable (%s: %s); expected a checkpoint of this run. Refitting from the %d logged transitions.",
                self.checkpoint_path, type(err).__name__, err, len(self.buffer),
            )
            return False
        logger.info("Restored the model of step %d from %s", saved["step"], self.checkpoint_path)
        return True

    def saved_step(self) -> int:
        """The step of the last complete save (``exploration.json``, written last); -1 if none."""
        try:
            return int(json.loads(self.state_path.read_text())["step"])
        except (OSError, ValueError, KeyError, TypeError):
            return -1

    def saved_timings(self) -> dict[str, float]:
        """The timings of the last save (zeros if none)."""
        try:
            return dict(json.loads(self.state_path.read_text())["timings"])
        except (OSError, ValueError, KeyError, TypeError):
            return {"fit_s": 0.0, "plan_s": 0.0, "act_s": 0.0}

    def save(self, step: int, timings: dict) -> None:
        """Saves the buffer's snapshot, the exploration metrics and ``exploration.json``."""
        save_buffer(self.buffer, self.snapshot_path)
        quality = exploration_metrics(self.cfg.env, transitions(self.buffer, step))
        write_metrics_row(self.run_dir / METRICS_CSV, {"step": step, **quality}, merge=True, trailing=HEALTH_FIELDS)
        # Last: a save is complete once exploration.json has its step.
        write_text(self.state_path, json.dumps({"step": step, "timings": timings}))
        if self.metrics is not None:
            for name, value in quality.items():
                self.metrics.log_scalar(f"explore/{name}", value, step)
        logger.info("Saved a snapshot of %d transitions to %s (%s)", step, self.snapshot_path, quality)
