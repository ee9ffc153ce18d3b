"""The evaluation pipeline: for saved buffers, learn task policies in a model, score them for real."""

from __future__ import annotations

import logging
import pathlib
import time
import zlib

import torch
from omegaconf import OmegaConf
from torchrl.envs.utils import step_mdp

from torchrl_bmbrl.configs.factories import make_model
from torchrl_bmbrl.configs.schema import RunConfig
from torchrl_bmbrl.envs.real import make_env
from torchrl_bmbrl.envs.tasks import Task, get_task
from torchrl_bmbrl.models.laplace import SubnetLaplace
from torchrl_bmbrl.pipelines.planning import fit_model, plan_in_model, task_relabel
from torchrl_bmbrl.seeding import drawing_from, stream_generator, stream_seed
from torchrl_bmbrl.storage.buffers import load_buffer, transitions
from torchrl_bmbrl.storage.loggers import make_logger, progress_bar
from torchrl_bmbrl.storage.results import append_rows, carried_hyperparameters, read_rows, write_summary
from torchrl_bmbrl.storage.run_files import save_tensors

logger = logging.getLogger(__name__)

@torch.no_grad()
def run_real_episode(env, policy, task: Task, *, device, tensordict=None) -> float:
    """Runs ``task.episode_length`` real steps with ``policy``; returns the task score.

    The score is the task's reward of each real transition, summed (``score="sum"``) or its
    best value (``score="max"``, the Panda tasks).

    Args:
        tensordict: the output of ``env.reset()`` the episode starts from (default: a new reset).
    """
    td = env.reset() if tensordict is None else tensordict
    rewards = []
    for _ in range(task.episode_length):
        td["action"] = policy(td.select("observation").to(device))["action"].to(td.device)
        td = env.step(td)
        rewards.append(float(task.reward(td["observation"], td["action"], td["next", "observation"])))
        if td["next", "done"].any():
            break
        td = step_mdp(td)
    return sum(rewards) if task.score == "sum" else max(rewards)


def evaluation_model_config(cfg: RunConfig):
    """The evaluation model's config: the method's own model or the ensemble, with
    ``evaluation.epochs`` and ``evaluation.train_noise`` (none by default: the authors train
    their evaluation models without it; see
    :class:`~torchrl_bmbrl.configs.schema.EvaluationConfig`). The exploration's
    ``max_updates`` cap does not carry over: the evaluation model is fitted a few times per run,
    for its full ``evaluation.epochs``."""
    ev = cfg.evaluation
    own = ev.model == "method" and cfg.exploration.mode in ("active", "reactive")
    return OmegaConf.merge(cfg.exploration.model if own else ev.ensemble,
                           {"epochs": ev.epochs, "train_noise": ev.train_noise, "max_updates": None})


class EvaluationTrainer:
    """Scores the exploration buffer of a run at chosen steps on each task.

    For every ``step`` in ``evaluation.steps``: fit the evaluation model on the first ``step``
    real transitions (``evaluation.model="method"``: the exploration's own model class, the
    authors' code; an ensemble for a method without a model; ``"ensemble"``: the
    ``evaluation.ensemble`` for every method), with ``evaluation.epochs``. Then per task and
    for each of ``evaluation.episodes`` real episodes (the authors' schedule): reset the real env
    (each episode's seeded from ``(seed, step, task, episode)``); train a **fresh** SAC task agent
    whose replay is pre-filled with the real transitions rewarded by the task, ``reactive_updates`` SAC updates on them, the
    replay kept, then imagined episodes from the episode's reset state (reward
    ``task.reward(s, a, s')``); run its deterministic policy for that real episode. The fitted
    evaluation model is saved to ``<run_dir>/evaluation_model_<step>.pt``. Rows ``step, method, task,
    episode, return`` are appended to ``<run_dir>/evaluation.csv`` as they come, and
    combinations already there are skipped, so an interrupted evaluation resumes.

    Args:
        cfg: a validated :class:`~torchrl_bmbrl.configs.schema.RunConfig`.

    Keyword Args:
        run_dir: overrides ``cfg.run_dir``; it must hold the ``buffer`` of an exploration.
    """

    def __init__(self, cfg: RunConfig, *, run_dir: str | pathlib.Path | None = None):
        self.cfg = cfg
        self.run_dir = pathlib.Path(run_dir or cfg.run_dir)
        self.device = torch.device(cfg.device)
        self.csv_path = self.run_dir / "evaluation.csv"
        self.tasks = [get_task(name) for name in cfg.evaluation.tasks]

    def run(self) -> list[dict]:
        """Evaluates every (step, task, episode) not yet in the CSV; returns all rows."""
        cfg, ev = self.cfg, self.cfg.evaluation
        buffer_path = self.run_dir / "transitions.bin"
        if not buffer_path.exists():
            raise FileNotFoundError(f"{buffer_path} does not exist: run the exploration first (bmbrl explore ...).")
        buffer = load_buffer(self.run_dir)
        done = {(int(r["step"]), r["task"], int(r["episode"])) for r in read_rows(self.csv_path) if r["method"] == cfg.method}
        metrics = make_logger(cfg, self.run_dir, "evaluate")
        todo = [(s, t.name, k) for s in ev.steps for t in self.tasks for k in range(ev.episodes) if (s, t.name, k) not in done]
        bar = progress_bar(total=len(todo), desc=f"evaluate {cfg.method}", enabled=cfg.progress)
        for step in sorted(set(s for s, _, _ in todo)):
            if len(buffer) < step:
                raise ValueError(f"evaluation.steps has {step}, but {buffer_path} holds only {len(buffer)} transitions.")
            data = transitions(buffer, step)
            obs_dim, act_dim = data["observation"].shape[-1], data["action"].shape[-1]
            start = time.perf_counter()
            model_cfg = evaluation_model_config(cfg)
            init = stream_generator(cfg.seed, "model_init", step=step, device=self.device)
            model = make_model(model_cfg, obs_dim, act_dim, device=self.device, generator=init)
            carried = carried_hyperparameters(self.run_dir, step) if isinstance(model, SubnetLaplace) else None
            if carried is not None:
                # The authors' evaluation model starts from the exploration's carried λ and σ.
                model.set_hyperparameters(**carried)
            fit_model(model, data, model_cfg, seed=cfg.seed + step)
            # Kept for held-out checks on other runs' buffers (tensors only: load with weights_only).
            save_tensors({"step": step, "model": model.state_dict()}, self.run_dir / f"evaluation_model_{step}.pt")
            logger.info("step %d: evaluation model (%s) fitted in %.1f s", step, model_cfg.kind, time.perf_counter() - start)
            for task in self.tasks:
                prefill = task_relabel(data, task.reward, device=self.device)
                for episode in range(ev.episodes):
                    if (step, task.name, episode) not in todo:
                        continue
                    # Each episode its own real env (its reset, its observation noise) and its own
                    # random stream, from (seed, step, task, episode): a resumed evaluation redoes an
                    # episode exactly, whatever it skipped.
                    index = zlib.crc32(f"{task.name}/{episode}".encode())
                    env = make_env(
                        task.env_id, seed=stream_seed(cfg.seed, "evaluation_env", step, index),
                        observation_noise_std=ev.observation_noise, max_episode_steps=task.episode_length, **task.env_kwargs,
                    )
                    try:
                        reset = env.reset()
                        with drawing_from(stream_generator(cfg.seed, "evaluation", step=step, index=index, device=self.device)):
                            if ev.policy.start_states == "current":
                                start_states = reset["observation"].reshape(1, -1)
                            else:
                                start_states = data["observation"]
                            agent, stats = plan_in_model(
                                model, start_states, env.action_spec, ev.policy, reward_fn=task.reward, prefill=prefill,
                                device=self.device, seed=cfg.seed + step + episode, progress=False,
                            )
                            score = run_real_episode(env, agent.policy(deterministic=True), task, device=self.device, tensordict=reset)
                    finally:
                        env.close()
                    row = {"step": step, "method": cfg.method, "task": task.name, "episode": episode, "return": score}
                    append_rows(self.csv_path, [row])
                    metrics.log_scalar(f"evaluate/{task.name}", score, step)
                    logger.info("step %d, %s, episode %d: return %.2f", step, task.name, episode, score)
                    bar.update(1)
        bar.close()
        rows = read_rows(self.csv_path)
        write_summary(rows, self.run_dir / "summary.csv")
        return rows
