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
from torchrl_bmbrl.seeding import stream_generator, stream_seed
from torchrl_bmbrl.solvers.exploration import ExplorationSolver
from torchrl_bmbrl.storage.buffers import TRANSITION_KEYS, new_buffer, save_buffer, transitions
from torchrl_bmbrl.storage.loggers import make_logger
from torchrl_bmbrl.storage.results import (
    FAULT_FIELDS,
    FAULTS_CSV,
    HYPERPARAMETERS_CSV,
    METRICS_CSV,
    read_rows,
    rename_legacy_tasks,
    write_metrics_row,
)
from torchrl_bmbrl.storage.run_files import save_tensors, write_csv, write_text
from torchrl_bmbrl.storage.run_lock import locked_run_dir
from torchrl_bmbrl.storage.transition_log import HEADER, TransitionLog
from torchrl_bmbrl.trainers.exploration import ExplorationTrainer, PlanningState, zero_timings

logger = logging.getLogger(__name__)


class EnvironmentStepError(RuntimeError):
    """The real environment failed during a step; the collected data is intact."""


class NonFiniteStepError(EnvironmentStepError):
    """The real env returned a non-finite observation or reward; nothing of the step was written.

    :class:`ExplorationRun` refuses such a step and goes on from a reset
    (``exploration.max_env_faults``); a trainer of your own that uses :class:`RunDirRecorder`
    gets it from :meth:`RunDirRecorder.check`.

    Args:
        message: what happened, where the data is.

    Keyword Args:
        step: the log index the transition would have had.
        entries: the offending entries and values, e.g. ``["next.observation[3]=nan"]``.

    Example:
        >>> err = NonFiniteStepError("...", step=300, entries=["next.reward=nan"])
        >>> err.step, err.entries
        (300, ['next.reward=nan'])
    """

    def __init__(self, message: str, *, step: int, entries: list[str]):
        super().__init__(message)
        self.step, self.entries = int(step), list(entries)


class EnvironmentFaultLimitError(RuntimeError):
    """More real steps returned non-finite values than ``exploration.max_env_faults`` allows.

    Every good transition is in the log and each refused step in ``env_faults.csv``; the same
    command with a larger ``exploration.max_env_faults`` resumes the run. (Not an
    :class:`EnvironmentStepError`: a sweep retries those, and a retry would stop the same way.)
    """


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
    # How many faulty steps a run tolerates is not part of what it explores: raising it resumes.
    part.pop("max_env_faults", None)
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

    Its deterministic policy then acts in the real env (``exploration.deploy="stochastic"``
    samples it). The loop is an
    :class:`~torchrl_bmbrl.trainers.exploration.ExplorationTrainer` (:meth:`make_trainer`), a
    TorchRL ``Trainer`` whose hooks share one
    :class:`~torchrl_bmbrl.trainers.exploration.PlanningState`; a re-plan is the ``solver``'s
    work. Every real transition is appended to ``<run_dir>/transitions.bin`` (a
    :class:`TransitionLog`) before the next step, and lives in a TorchRL replay buffer whose
    snapshot is saved to ``<run_dir>/buffer`` every ``save_every`` steps and at the end
    (:class:`RunDirRecorder`). A run restarted on the same ``run_dir`` (after a kill, or with a
    larger ``exploration.steps``) resumes from the log's last transition.

    A real step that returns a non-finite observation or reward (a simulator that blew up) is
    refused before it reaches the log, the model or the policy: a warning names its step and
    entries, ``env_faults.csv`` keeps a row of it, the episode ends and the run goes on from a
    reset of the env, as a resumed run would from that step (re-seeded from ``(seed, step,
    faults so far)``, so that a retry does not replay the same fault). The
    ``exploration_metrics.csv`` rows count the faults (``env_faults``). One fault more than
    ``exploration.max_env_faults`` stops the run with :class:`EnvironmentFaultLimitError`.

    Args:
        cfg: a validated :class:`~torchrl_bmbrl.configs.schema.RunConfig`.

    Keyword Args:
        run_dir: overrides ``cfg.run_dir``.
        solver: what a refit and a re-plan do (default: ``ExplorationSolver.from_config(cfg.exploration)``,
            none for a random run); a study or a test that watches or changes re-plans passes a
            subclass.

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
        ex = cfg.exploration
        if solver is None and ex.mode in ("active", "reactive"):  # a random run has no model to solve in
            solver = ExplorationSolver.from_config(ex)
        self.solver = solver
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
            EnvironmentStepError: the real env raised; every transition before it is in the
                log, nothing of the failed step is.
            EnvironmentFaultLimitError: more real steps returned non-finite values than
                ``exploration.max_env_faults`` allows (each was refused; the log holds every
                good transition; the same command with a larger maximum resumes).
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
        try:
            self._check_fault_limit(step)
            self.env.set_seed(self._env_seed(step))  # a resumed run reseeds where it stopped
            if step >= ex.steps:
                if self.recorder.saved_step() < step:
                    # Every step is logged, but the last save was cut short (a kill, a full disk).
                    self.recorder.save(step, self.recorder.saved_timings())
            while step < ex.steps:
                timings = dict(self.trainer.timings) if self.trainer is not None else None
                self.trainer = self.make_trainer(step)
                if timings is not None:  # the same run goes on: its time so far, not the checkpoint's
                    self.trainer.timings.update(timings)
                try:
                    self._train(self.trainer, step)
                    step = ex.steps
                except NonFiniteStepError as fault:
                    step = self._refuse(fault)
        finally:
            self.recorder.close()
            self.env.close(raise_if_closed=False)
        self.recorder.metrics.log_scalar("explore/steps", step, step)
        return self.buffer

    def _env_seed(self, step: int) -> int:
        # After a refused step the env restarts where a resumed run would, but not from the
        # reset that led to the fault (a fault right after it would recur forever): the count
        # of faults so far picks another. A run without faults draws what it always drew.
        return stream_seed(self.cfg.seed, "real_env", step, len(self.recorder.fault_steps))

    def _refuse(self, fault: NonFiniteStepError) -> int:
        """Counts a refused step, stops past the maximum, and resets the env: the next trainer
        starts a new episode at the step the log has reached (the refused one's)."""
        step = len(self.recorder.buffer)  # what the log holds: the refused step added nothing
        count = self.recorder.refuse(step, fault.entries)
        limit = self.cfg.exploration.max_env_faults
        logger.warning(
            "step %d: the real env %r returned non-finite values (%s); the step was refused (nothing of it is in "
            "the log), the episode ends and the run goes on from a reset. Env fault %d of at most %d "
            "(exploration.max_env_faults; %s).", step, self.cfg.env, ", ".join(fault.entries), count, limit,
            self.run_dir / FAULTS_CSV,
        )
        self._check_fault_limit(step)
        self.env.set_seed(self._env_seed(step))
        return step

    def _check_fault_limit(self, step: int) -> None:
        count, limit = len(self.recorder.fault_steps), self.cfg.exploration.max_env_faults
        if count > limit:
            raise EnvironmentFaultLimitError(
                f"The real env {self.cfg.env!r} returned non-finite values at {count} real step{'s' * (count != 1)} (the last at step "
                f"{self.recorder.fault_steps[-1]}), more than exploration.max_env_faults={limit}. Each was refused "
                f"({self.run_dir / FAULTS_CSV}); the {step} good transitions are in {self.run_dir / 'transitions.bin'}. "
                f"Check the simulator, then rerun the same command with exploration.max_env_faults={count} or more "
                "to resume."
            )

    @property
    def timings(self) -> dict[str, float]:
        """Seconds spent fitting, planning and acting in this run."""
        return self.trainer.timings if self.trainer is not None else zero_timings()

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
            device=self.device, progress=cfg.progress,
            close_env=False,  # the run closes it: after a refused step the next trainer resets it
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
    :meth:`check` refuses a transition with a non-finite value before any of it is written,
    and :meth:`refuse` keeps a row of it in ``env_faults.csv``.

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
        self.faults_path = self.run_dir / FAULTS_CSV
        #: The log index of each refused step so far (``env_faults.csv``), in order.
        self.fault_steps: list[int] = []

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
        self.fault_steps = [int(r["step"]) for r in self._fault_rows()]
        return len(self.buffer)

    def _fault_rows(self) -> list[dict]:
        # Rows of steps the log does not reach (a log cut back by hand) are not this run's.
        return [r for r in read_rows(self.faults_path) if (s := _step_of(r)) is not None and s <= len(self.buffer)]

    def close(self) -> None:
        if self.log is not None:
            self.log.close()

    def check(self, transition: TensorDictBase, step: int) -> None:
        """Raises :class:`NonFiniteStepError` on non-finite values (named as
        :func:`non_finite_entries` names them), before anything is written."""
        bad = non_finite_entries(transition)
        if bad:
            raise NonFiniteStepError(
                f"The real env {self.cfg.env!r} returned non-finite values at step {step} ({', '.join(bad)}); nothing "
                f"of that step was written. The {step} transitions before it are in {self.run_dir / 'transitions.bin'}.",
                step=step, entries=bad,
            )

    def refuse(self, step: int, entries: list[str]) -> int:
        """Keeps a row of a refused step (the log index it would have had, its offending
        entries) in ``env_faults.csv``; returns the run's count of refused steps."""
        self.fault_steps.append(int(step))
        rows = [*self._fault_rows(), {"step": step, "fault": len(self.fault_steps), "entries": "; ".join(entries)}]
        # Rewritten whole (a handful of rows), so that a row of a step past the log never stays.
        write_csv(self.faults_path, rows, fields=FAULT_FIELDS)
        if self.metrics is not None:
            self.metrics.log_scalar("explore/env_faults", len(self.fault_steps), step)
        return len(self.fault_steps)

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
        """Logs a refit; what the model carries between fits (a Laplace model's λ, σ) goes to
        ``hyperparameters.csv``, the model's health figures to the step's row of
        ``exploration_metrics.csv``; warns once per run when the posterior is the prior."""
        carried = model.carried_values()
        if carried:
            # What the authors' buffer carries into the next fit and into the evaluation model.
            write_metrics_row(self.run_dir / HYPERPARAMETERS_CSV, {"step": step, **carried})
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
            return zero_timings()

    def save(self, step: int, timings: dict) -> None:
        """Saves the buffer's snapshot, the exploration metrics and ``exploration.json``."""
        save_buffer(self.buffer, self.snapshot_path)
        quality = exploration_metrics(self.cfg.env, transitions(self.buffer, step))
        # The steps refused before this one (a refused step happens before its log index is filled).
        quality["env_faults"] = sum(s < step for s in self.fault_steps)
        write_metrics_row(self.run_dir / METRICS_CSV, {"step": step, **quality}, merge=True, trailing=HEALTH_FIELDS)
        # Last: a save is complete once exploration.json has its step.
        write_text(self.state_path, json.dumps({"step": step, "timings": timings}))
        if self.metrics is not None:
            for name, value in quality.items():
                self.metrics.log_scalar(f"explore/{name}", value, step)
        logger.info("Saved a snapshot of %d transitions to %s (%s)", step, self.snapshot_path, quality)


def non_finite_entries(transition: TensorDictBase, *, limit: int = 8) -> list[str]:
    """The non-finite values of a real transition's kept entries, as ``name[index]=value``
    (``name[:]=value`` when every element of an entry is that value: a simulator that blew up).

    Keyword Args:
        limit: at most this many elements named per entry (then ``... (k in all)``).

    Example:
        >>> from tensordict import TensorDict
        >>> nan, inf = float("nan"), float("inf")
        >>> step = TensorDict({"observation": torch.tensor([0.0, nan, inf]), ("next", "observation"): torch.full((3,), nan),
        ...                    ("next", "reward"): torch.tensor([inf])}, [])
        >>> non_finite_entries(step)
        ['observation[1]=nan, observation[2]=inf', 'next.observation[:]=nan', 'next.reward[0]=inf']
    """
    out = []
    for key in TRANSITION_KEYS:
        value = transition.get(key, None)
        if value is None or not value.is_floating_point():
            continue
        bad = (~torch.isfinite(value)).reshape(-1).nonzero().reshape(-1).tolist()
        if not bad:
            continue
        name = ".".join(key) if isinstance(key, tuple) else key
        flat = value.reshape(-1)
        values = {str(flat[i].item()) for i in bad}
        if len(bad) == len(flat) > 1 and len(values) == 1:
            out.append(f"{name}[:]={values.pop()}")
            continue
        named = ", ".join(f"{name}[{i}]={flat[i].item()}" for i in bad[:limit])
        out.append(named + (f" ... ({len(bad)} in all)" if len(bad) > limit else ""))
    return out


def _step_of(row: dict) -> int | None:
    try:
        return int(row["step"])
    except (KeyError, TypeError, ValueError):
        return None
