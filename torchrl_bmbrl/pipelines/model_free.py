"""The model-free baseline: SAC trained on the real environment, one policy per task."""

from __future__ import annotations

import dataclasses
import logging
import pathlib

import torch
from omegaconf import OmegaConf
from torchrl.envs import TransformedEnv

from torchrl_bmbrl.agents.sac import make_sac
from torchrl_bmbrl.configs.schema import RunConfig
from torchrl_bmbrl.envs.real import make_env
from torchrl_bmbrl.envs.tasks import TaskReward, get_task
from torchrl_bmbrl.pipelines.evaluation import run_real_episode
from torchrl_bmbrl.seeding import as_default_generator, stream_generator, stream_seed
from torchrl_bmbrl.storage.buffers import save_buffer
from torchrl_bmbrl.storage.loggers import make_logger
from torchrl_bmbrl.storage.results import append_rows, read_rows, rename_legacy_tasks, write_summary
from torchrl_bmbrl.storage.run_files import write_text
from torchrl_bmbrl.trainers.hooks import EvaluateTasks
from torchrl_bmbrl.trainers.in_model import sac_config
from torchrl_bmbrl.trainers.sac import make_sac_trainer

logger = logging.getLogger(__name__)


class ModelFreeRun:
    """SAC on the real env with the task reward, for ``exploration.steps`` real steps per task.

    This is the paper's model-free reference: it spends ``n_tasks × steps`` real steps where
    the model-based pipeline spends ``steps`` once. At each of ``evaluation.steps`` the
    deterministic policy runs ``evaluation.episodes`` real episodes on a separate env; rows
    go to ``<run_dir>/evaluation.csv`` in the evaluation pipeline's format. The real
    transitions a task's SAC collected (rewarded by that task) are snapshotted to
    ``<run_dir>/buffer_<task>/`` when its training ends (read them with
    :func:`~torchrl_bmbrl.storage.buffers.load_buffer`), e.g. to fit a model on data no
    explorer chose. SAC settings are
    ``evaluation.policy.sac``; the first ``exploration.warmup_steps`` actions are random, and
    each later real step is followed by ``evaluation.policy.updates_per_step`` updates.

    Each task is a TorchRL trainer (:func:`~torchrl_bmbrl.trainers.sac.make_sac_trainer`)
    on the real env with a :class:`~torchrl_bmbrl.envs.tasks.TaskReward`, and an
    :class:`~torchrl_bmbrl.trainers.hooks.EvaluateTasks` hook at ``evaluation.steps``.

    Example:
        >>> import tempfile
        >>> from torchrl_bmbrl.configs import load_config
        >>> baseline = ModelFreeRun(load_config("SAC"), run_dir=tempfile.mkdtemp())
        >>> baseline.cfg.exploration.mode, baseline.cfg.evaluation.tasks, baseline.csv_path.name
        ('model_free', ['halfcheetah-running', 'halfcheetah-flipping'], 'evaluation.csv')
    """

    def __init__(self, cfg: RunConfig, *, run_dir: str | pathlib.Path | None = None):
        self.cfg = cfg
        self.run_dir = pathlib.Path(run_dir or cfg.run_dir)
        self.device = torch.device(cfg.device)
        self.csv_path = self.run_dir / "evaluation.csv"

    def run(self) -> list[dict]:
        """Trains and evaluates each task not yet in ``evaluation.csv``; returns all its rows."""
        cfg, ex, ev = self.cfg, self.cfg.exploration, self.cfg.evaluation
        self.run_dir.mkdir(parents=True, exist_ok=True)
        rename_legacy_tasks(self.run_dir)
        # The run's settings beside its results, as the exploration pipeline writes them.
        write_text(self.run_dir / "config.yaml", OmegaConf.to_yaml(cfg))
        metrics = make_logger(cfg, self.run_dir, "model_free")
        done = {(int(r["step"]), r["task"]) for r in read_rows(self.csv_path) if r["method"] == cfg.method}
        for task_name in ev.tasks:
            task = get_task(task_name)
            if all((s, task.name) in done for s in ev.steps):
                continue
            # TorchRL's SAC and collector draw from torch's default generator: here, from this stream.
            index = ev.tasks.index(task_name)
            with as_default_generator(stream_generator(cfg.seed, "sac", index=index, device=self.device)):
                env = TransformedEnv(
                    make_env(task.env_id, seed=stream_seed(cfg.seed, "real_env", index=index), max_episode_steps=task.episode_length,
                             **task.env_kwargs),
                    TaskReward(task),
                )
                eval_env = make_env(task.env_id, seed=stream_seed(cfg.seed, "evaluation_env", index=index),
                                    max_episode_steps=task.episode_length, **task.env_kwargs)
                sac = sac_config(ev.policy)
                sac = dataclasses.replace(sac, replay_capacity=min(sac.replay_capacity, ex.steps))
                agent = make_sac(env.observation_spec["observation"].shape[-1], env.action_spec, config=sac, device=self.device,
                                 precision=ev.policy.precision)
                trainer = make_sac_trainer(
                    env, agent, total_steps=ex.steps, random_steps=ex.warmup_steps,
                    updates_per_step=ev.policy.updates_per_step, progress=cfg.progress,
                    # Model-free SAC learns from each real step as it comes (no frozen real episodes).
                    update_schedule="step",
                )
                greedy = agent.policy(deterministic=True)

                def evaluate(step, task=task, greedy=greedy, eval_env=eval_env):
                    if (step, task.name) in done:
                        return
                    rows = [
                        {"step": step, "method": cfg.method, "task": task.name, "episode": k,
                         "return": run_real_episode(eval_env, greedy, task, device=self.device)}
                        for k in range(ev.episodes)
                    ]
                    append_rows(self.csv_path, rows)
                    mean = sum(r["return"] for r in rows) / len(rows)
                    metrics.log_scalar(f"evaluate/{task.name}", mean, step)
                    logger.info("SAC %s, step %d: mean return %.2f", task.name, step, mean)

                EvaluateTasks(evaluate, steps=ev.steps).register(trainer)
                trainer.train()
                save_buffer(agent.replay_buffer, self.run_dir / f"buffer_{task.name}")
        rows = read_rows(self.csv_path)
        write_summary(rows, self.run_dir / "summary.csv")
        return rows
