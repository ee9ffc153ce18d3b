"""The exploration pipeline: random warm-up, then refit → re-plan → act, saving the real buffer."""

from __future__ import annotations

import copy
import json
import logging
import os
import pathlib
import shutil
import time

import torch
from omegaconf import OmegaConf
from tensordict import TensorDictBase
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from torchrl_bmbrl.envs.real import make_env
from torchrl_bmbrl.trainers.builders import fit_model, make_model, make_utility_module, plan_in_model, relabel
from torchrl_bmbrl.trainers.config import RunConfig
from torchrl_bmbrl.trainers.logging import make_logger, progress_bar
from torchrl_bmbrl.trainers.policy import train_policy_in_env
from torchrl_bmbrl.trainers.transition_log import HEADER, TransitionLog

logger = logging.getLogger(__name__)

TRANSITION_KEYS = (
    "observation",
    "action",
    ("next", "observation"),
    ("next", "reward"),
    ("next", "done"),
    ("next", "terminated"),
    ("next", "truncated"),
)


def new_buffer(capacity: int) -> TensorDictReplayBuffer:
    return TensorDictReplayBuffer(storage=LazyTensorStorage(max(int(capacity), 1)))


def load_buffer(path: str | pathlib.Path, capacity: int | None = None) -> TensorDictReplayBuffer:
    """The real transitions of a run as a TorchRL replay buffer, in collection order.

    Args:
        path: a run dir (its durable ``transitions.bin`` log is read), a folder holding a
            transition log, or a buffer snapshot saved with ``ReplayBuffer.dumps``.
        capacity: the buffer's capacity (default: the number of transitions).

    Raises:
        FileNotFoundError: if ``path`` holds neither a log nor a snapshot.
    """
    path = pathlib.Path(path)
    for folder in (path, path.parent):
        if (folder / HEADER).exists():
            data = TransitionLog.open(folder, repair=False).read()
            break
    else:
        meta = path / "storage" / "storage_metadata.json"
        if not meta.exists():
            raise FileNotFoundError(f"{path} holds no transition log ({HEADER}) and no replay-buffer snapshot.")
        n = json.loads(meta.read_text())["len"]
        snapshot = new_buffer(n)
        snapshot.loads(str(path))
        data = snapshot.storage[:n]
    buffer = new_buffer(max(capacity or 0, len(data)))
    if len(data):
        buffer.extend(data)
    return buffer


def save_buffer(buffer: TensorDictReplayBuffer, path: pathlib.Path) -> None:
    """Snapshots ``buffer`` with TorchRL's ``dumps``; the previous snapshot survives a failed save."""
    tmp = path.with_name(path.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    buffer.dumps(str(tmp))
    old = path.with_name(path.name + ".old")
    if path.exists():
        path.rename(old)
    tmp.rename(path)
    shutil.rmtree(old, ignore_errors=True)


def transitions(buffer: TensorDictReplayBuffer, upto: int | None = None) -> TensorDictBase:
    """The first ``upto`` real transitions, in the order they were collected."""
    n = len(buffer) if upto is None else min(upto, len(buffer))
    return buffer.storage[:n]


class EnvironmentStepError(RuntimeError):
    """The real environment failed during a step; the collected data is intact."""


def _resumable_part(cfg) -> dict:
    """The settings a resumed run must share with the original (it may run longer)."""
    part = {"env": cfg.env, "method": cfg.method, "seed": cfg.seed, **OmegaConf.to_container(cfg.exploration)}
    part.pop("steps")
    part.pop("save_every")
    return part


class ExplorationTrainer:
    """Explores a real environment with a Bayesian model and an exploration policy.

    The loop (paper, §Pipeline): ``warmup_steps`` uniformly random actions; then every
    ``replan_every`` steps refit the world model on all real data and re-plan:

    - ``mode="active"``: train SAC inside the model on the utility (the imagined env with a
      :class:`~torchrl_bmbrl.utilities.UtilityReward`), its replay pre-filled with the real
      transitions relabelled by the utility;
    - ``mode="reactive"``: train SAC on the real transitions relabelled by the utility only
      (PERX's prediction error needs the true next state);
    - ``mode="random"``: never fit, act uniformly at random.

    The deterministic policy then acts in the real env. Every real transition is appended
    to ``<run_dir>/transitions.bin`` (a :class:`TransitionLog`) before the next step, and
    lives in a TorchRL replay buffer whose snapshot is saved to ``<run_dir>/buffer`` every
    ``save_every`` steps and at the end. A run restarted on the same ``run_dir`` (after a
    kill, or with a larger ``exploration.steps``) resumes from the log's last transition.

    Args:
        cfg: a validated :class:`~torchrl_bmbrl.trainers.config.RunConfig`.

    Keyword Args:
        run_dir: overrides ``cfg.run_dir``.
    """

    def __init__(self, cfg: RunConfig, *, run_dir: str | pathlib.Path | None = None):
        self.cfg = cfg
        self.run_dir = pathlib.Path(run_dir or cfg.run_dir)
        self.device = torch.device(cfg.device)
        ex = cfg.exploration
        self.env = make_env(
            cfg.env, seed=cfg.seed, observation_noise_std=ex.observation_noise, max_episode_steps=ex.episode_length
        )
        self.observation_dim = self.env.observation_spec["observation"].shape[-1]
        self.action_dim = self.env.action_spec.shape[-1]
        self.snapshot_path = self.run_dir / "buffer"
        self.state_path = self.run_dir / "exploration.json"
        self.checkpoint_path = self.run_dir / "checkpoint.pt"
        self.timings: dict[str, float] = {"fit_s": 0.0, "plan_s": 0.0, "act_s": 0.0}

    def _prepare_run_dir(self) -> int:
        self.run_dir.mkdir(parents=True, exist_ok=True)
        config_path = self.run_dir / "config.yaml"
        text = OmegaConf.to_yaml(self.cfg)
        if config_path.exists() and config_path.read_text() != text:
            old = OmegaConf.load(config_path)
            if _resumable_part(old) != _resumable_part(self.cfg):
                raise ValueError(
                    f"{config_path} holds a different run (method {old.method!r}, env {old.env!r}, seed {old.seed}): "
                    "resuming needs the same env, method, seed and exploration settings (only exploration.steps "
                    "and save_every may change); use another run_dir."
                )
        config_path.write_text(text)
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
        """
        cfg, ex = self.cfg, self.cfg.exploration
        step = self._prepare_run_dir()
        torch.manual_seed(cfg.seed + step)
        metrics = make_logger(cfg, self.run_dir, "explore")
        self.env.set_seed(cfg.seed + step)
        model = agent = None
        if ex.mode in ("active", "reactive"):
            model = make_model(ex.model, self.observation_dim, self.action_dim, device=self.device)
            utility = make_utility_module(ex.utility, model)
            agent = self._load_checkpoint(model, step)
        td = self.env.reset()
        bar = progress_bar(total=ex.steps, initial=step, desc=f"explore {cfg.method}", enabled=cfg.progress)
        try:
            while step < ex.steps:
                policy = None
                if model is not None and step >= ex.warmup_steps:
                    if agent is None or (step - ex.warmup_steps) % ex.replan_every == 0:
                        agent = self._replan(model, utility, agent, step, metrics)
                        self._save_checkpoint(model, agent, step)
                    policy = agent.policy(deterministic=True)
                start = time.perf_counter()
                if policy is None:
                    td = self.env.rand_action(td)
                else:
                    with torch.no_grad():
                        td["action"] = policy(td.select("observation").to(self.device))["action"].to(td.device)
                td, next_root = self._step_env(td, step)
                self._record(td.select(*TRANSITION_KEYS))
                td = next_root
                step += 1
                self.timings["act_s"] += time.perf_counter() - start
                bar.update(1)
                if step % ex.save_every == 0 or step == ex.steps:
                    self.save(step)
        finally:
            bar.close()
            if self.log is not None:
                self.log.close()
        metrics.log_scalar("explore/steps", step, step)
        return self.buffer

    def _step_env(self, td, step):
        try:
            td, next_root = self.env.step_and_maybe_reset(td)
        except Exception as err:
            raise EnvironmentStepError(
                f"The real env {self.cfg.env!r} raised at step {step}: {err!r}. The {step} transitions "
                f"before it are in {self.run_dir / 'transitions.bin'}; rerun the same command to resume."
            ) from err
        bad = [k for k in TRANSITION_KEYS if not torch.isfinite(td.get(k).float()).all()]
        if bad:
            raise EnvironmentStepError(
                f"The real env {self.cfg.env!r} returned non-finite {bad} at step {step}; nothing of that step "
                f"was written. The {step} transitions before it are in {self.run_dir / 'transitions.bin'}."
            )
        return td, next_root

    def _save_checkpoint(self, model, agent, step: int) -> None:
        state = {"step": step, "model": model.state_dict(), "agent": agent.state_dict()}
        tmp = self.checkpoint_path.with_suffix(".tmp")
        torch.save(state, tmp)
        os.replace(tmp, self.checkpoint_path)

    def _load_checkpoint(self, model, step: int):
        """The model and policy of the last re-plan, or None (then the run refits)."""
        if not self.checkpoint_path.exists() or step < self.cfg.exploration.warmup_steps:
            return None
        try:
            state = torch.load(self.checkpoint_path, map_location=self.device, weights_only=False)
            model.load_state_dict(state["model"])
            from torchrl_bmbrl.objectives.sac import make_sac
            from torchrl_bmbrl.trainers.builders import sac_config

            agent = make_sac(self.observation_dim, self.env.action_spec, config=sac_config(self.cfg.exploration.policy, device=self.device))
            agent.load_state_dict(state["agent"])
        except Exception as err:  # a torn or foreign file must not cost the collected data
            logger.warning(
                "%s is unreadable (%s: %s); expected a checkpoint of this run. Refitting from the %d logged transitions.",
                self.checkpoint_path, type(err).__name__, err, step,
            )
            return None
        logger.info("Restored the model and policy of step %d from %s", state["step"], self.checkpoint_path)
        return agent

    def _check_log_matches_env(self) -> None:
        meta = self.log.meta
        expected = {"env": self.cfg.env, "observation_dim": self.observation_dim, "action_dim": self.action_dim}
        found = {k: meta.get(k) for k in expected}
        if found != expected:
            raise ValueError(
                f"{self.run_dir / HEADER} was written for {found}; this run expects {expected}. "
                "Use another run_dir for another environment."
            )

    def _record(self, transition: TensorDictBase) -> None:
        # The log first: once it returns, the transition survives a kill of this process.
        if self.log is None:
            meta = {"env": self.cfg.env, "observation_dim": self.observation_dim, "action_dim": self.action_dim}
            self.log = TransitionLog.create(self.run_dir, transition, meta=meta, fsync=self.cfg.exploration.fsync)
        self.log.append(transition)
        self.buffer.extend(transition.unsqueeze(0))

    def save(self, step: int) -> None:
        save_buffer(self.buffer, self.snapshot_path)
        self.state_path.write_text(json.dumps({"step": step, "timings": self.timings}))
        logger.info("Saved a snapshot of %d transitions to %s", step, self.snapshot_path)

    def _reactive_update(self, agent, relabelled):
        """PERX-style: SAC updates on the real transitions relabelled by the utility only."""
        from torchrl_bmbrl.objectives.sac import make_sac
        from torchrl_bmbrl.trainers.builders import check_finite_agent, sac_config

        ex = self.cfg.exploration
        if agent is None:
            agent = make_sac(self.observation_dim, self.env.action_spec, config=sac_config(ex.policy, device=self.device))
        agent.replay_buffer.empty()
        stats = train_policy_in_env(
            self.env, agent, episodes=0, steps_per_episode=1, warmup_episodes=0, prefill=relabelled,
            reactive_updates=max(ex.policy.reactive_updates, 1),
        )
        check_finite_agent(agent)
        return agent, stats

    def _refit(self, model, data, step) -> list[float]:
        """Fits the model; on non-finite numbers retries from fresh weights, then keeps the last good model."""
        cfg, ex = self.cfg, self.cfg.exploration
        last_good = copy.deepcopy(model.state_dict()) if model.normalizer.fitted else None
        probe = data[: min(len(data), 256)]
        for attempt, reinit in enumerate((ex.model.reinitialize, True)):
            try:
                losses = fit_model(model, data, ex.model, seed=cfg.seed * 1_000_003 + step + attempt, reinitialize=reinit)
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

    def _replan(self, model, utility, agent, step, metrics):
        cfg, ex = self.cfg, self.cfg.exploration
        data = transitions(self.buffer)
        start = time.perf_counter()
        losses = self._refit(model, data, step)
        self.timings["fit_s"] += time.perf_counter() - start
        start = time.perf_counter()
        relabelled = relabel(model, utility, data)
        try:
            if ex.mode == "active":
                agent, stats = plan_in_model(
                    model, data["observation"], self.env.action_spec, ex.policy, utility=utility, prefill=relabelled,
                    device=self.device, seed=cfg.seed + step,
                )
            else:
                agent, stats = self._reactive_update(agent, relabelled)
        except FloatingPointError as err:
            if agent is None:
                raise
            logger.warning("step %d: re-planning failed (%s); acting with the previous policy.", step, err)
            stats = {}
        self.timings["plan_s"] += time.perf_counter() - start
        utility_mean = relabelled["next", "reward"].mean().item()
        metrics.log_scalar("explore/model_loss", losses[-1] if losses else float("nan"), step)
        metrics.log_scalar("explore/utility_real_mean", utility_mean, step)
        if stats.get("episode_returns"):
            metrics.log_scalar("explore/imagined_return", stats["episode_returns"][-1], step)
        logger.info("step %d: refit (loss %.3f) and re-plan, mean utility of real data %.4f", step, losses[-1] if losses else float("nan"), utility_mean)
        return agent
