"""The evaluation pipeline: for saved buffers, learn task policies in a model, score them for real."""

from __future__ import annotations

import logging
import os
import pathlib
import time

import torch
from omegaconf import OmegaConf
from torchrl.envs.utils import step_mdp

from torchrl_bmbrl.configs.factories import fit_model, make_model
from torchrl_bmbrl.configs.schema import RunConfig, evaluation_model_key
from torchrl_bmbrl.envs.real import make_env
from torchrl_bmbrl.envs.recording import RenderingVideoRecorder, renderer
from torchrl_bmbrl.envs.tasks import Task, get_task
from torchrl_bmbrl.models.base import BayesianWorldModel
from torchrl_bmbrl.seeding import as_default_generator, evaluation_seeds, generator_of, stream_generator, stream_seed
from torchrl_bmbrl.solvers import make_solver
from torchrl_bmbrl.storage.buffers import load_buffer, transitions
from torchrl_bmbrl.storage.loggers import NullLogger, make_logger, progress_bar
from torchrl_bmbrl.storage.results import append_rows, carried_hyperparameters, read_rows, rename_legacy_tasks, write_summary
from torchrl_bmbrl.storage.run_files import save_tensors

logger = logging.getLogger(__name__)


@torch.no_grad()
def run_real_episode(env, policy, task: Task, *, device, tensordict=None) -> float:
    """Runs ``task.episode_length`` real steps with ``policy``; returns the task score.

    The score is the task's reward of each real transition, summed (``score="sum"``) or its
    best value (``score="max"``, the Panda tasks).

    Args:
        env: the real env (a :func:`~torchrl_bmbrl.envs.make_env` env refuses non-finite actions).
        policy: a TorchRL policy reading ``observation`` and writing ``action`` (a solver's).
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
    ``evaluation.epochs``, ``evaluation.min_updates`` and ``evaluation.train_noise`` (none by default: the authors train
    their evaluation models without it; see
    :class:`~torchrl_bmbrl.configs.schema.EvaluationConfig`). The exploration's
    ``max_updates`` cap does not carry over: the evaluation model is fitted a few times per run,
    for its full ``evaluation.epochs``."""
    ev = cfg.evaluation
    section = cfg.exploration.model if evaluation_model_key(cfg) == "exploration.model" else ev.ensemble
    return OmegaConf.merge(section, {"epochs": ev.epochs, "min_updates": ev.min_updates, "train_noise": ev.train_noise,
                                     "max_updates": None})


def fit_evaluation_model(cfg: RunConfig, data, *, step: int, run_dir: pathlib.Path, device) -> BayesianWorldModel:
    """Fits the evaluation model of ``step`` on ``data`` (:func:`evaluation_model_config`) and
    saves it to ``<run_dir>/evaluation_model_<step>.pt`` (tensors only: load with ``weights_only``).

    Its initial weights come from the ``model_init`` stream at ``step``, its fit from the
    ``evaluation_fit`` stream at ``step``; a model that carries values between fits (a
    Laplace model's λ and σ) starts from the exploration's at that step, as the authors' does.
    """
    obs_dim, act_dim = data["observation"].shape[-1], data["action"].shape[-1]
    start = time.perf_counter()
    model_cfg = evaluation_model_config(cfg)
    init = stream_generator(cfg.seed, "model_init", step=step, device=device)
    model = make_model(model_cfg, obs_dim, act_dim, device=device, generator=init)
    carried = carried_hyperparameters(run_dir, step) if model.carried_values() else None
    if carried is not None:
        model.set_carried_values(**carried)
    fit_model(model, data, model_cfg, seed=stream_seed(cfg.seed, "evaluation_fit", step))
    save_tensors({"step": step, "model": model.state_dict()}, run_dir / f"evaluation_model_{step}.pt")
    logger.info("step %d: evaluation model (%s) fitted in %.1f s", step, model_cfg.kind, time.perf_counter() - start)
    return model


class EvaluationRun:
    """Scores the exploration buffer of a run at chosen steps on each task: fit, solve, run.

    For every ``step`` in ``evaluation.steps``, **fit** the evaluation model on the first
    ``step`` real transitions (:func:`fit_evaluation_model`: ``evaluation.model="method"``, the
    exploration's own model class, the authors' code, an ensemble for a method without a
    model; ``"ensemble"``: the ``evaluation.ensemble`` for every method). Then per task and for
    each of ``evaluation.episodes`` real episodes: reset the real env, **solve** the task in the
    model from that reset state (``evaluation.solver``, :func:`~torchrl_bmbrl.solvers.make_solver`:
    ``sac`` trains a fresh SAC task agent, the authors' protocol; ``mpc`` plans at every real
    step; ``offline`` trains IQL on the relabelled data once per (step, task), with no model,
    so none is fitted), and **run** the solver's policy for that real episode (:func:`run_real_episode`).
    Every draw of an episode comes from its streams (:func:`~torchrl_bmbrl.seeding.evaluation_seeds`,
    keyed by seed, step, task and episode). Rows ``step, method, task, episode, return`` are
    appended to ``<run_dir>/evaluation.csv`` as they come, and combinations already there are
    skipped, so an interrupted evaluation resumes and redoes an episode exactly.

    Args:
        cfg: a validated :class:`~torchrl_bmbrl.configs.schema.RunConfig`.

    Keyword Args:
        run_dir: overrides ``cfg.run_dir``; it must hold the ``buffer`` of an exploration.

    Example:
        >>> import tempfile
        >>> from torchrl_bmbrl.configs import load_config
        >>> evaluation = EvaluationRun(load_config("quickstart"), run_dir=tempfile.mkdtemp())
        >>> [task.name for task in evaluation.tasks], type(evaluation.solver).__name__
        (['halfcheetah-running', 'halfcheetah-flipping'], 'MPCSolver')
        >>> evaluation.run()  # an empty run dir: nothing explored yet
        Traceback (most recent call last):
            ...
        FileNotFoundError: .../transitions.bin does not exist: run the exploration first (bmbrl explore ...).
    """

    def __init__(self, cfg: RunConfig, *, run_dir: str | pathlib.Path | None = None):
        self.cfg = cfg
        self.run_dir = pathlib.Path(run_dir or cfg.run_dir)
        self.device = torch.device(cfg.device)
        self.csv_path = self.run_dir / "evaluation.csv"
        self.tasks = [get_task(name) for name in cfg.evaluation.tasks]
        for task in self.tasks:
            if task.env_id != cfg.env:
                raise ValueError(f"evaluation.tasks: {task.name!r} runs in {task.env_id!r}, but the model learns env {cfg.env!r}: "
                                 f"expected a task of that env (register one with torchrl_bmbrl.envs.register_task).")
        self.solver = make_solver(cfg.evaluation.solver, cfg.evaluation.policy)
        # What scores and clips go through; run() opens the run's logger.
        self.metrics = NullLogger()

    def run(self) -> list[dict]:
        """Evaluates every (step, task, episode) not yet in the CSV; returns all rows."""
        cfg, ev = self.cfg, self.cfg.evaluation
        buffer_path = self.run_dir / "transitions.bin"
        if not buffer_path.exists():
            raise FileNotFoundError(f"{buffer_path} does not exist: run the exploration first (bmbrl explore ...).")
        buffer = load_buffer(self.run_dir)
        rename_legacy_tasks(self.run_dir)
        done = {(int(r["step"]), r["task"], int(r["episode"])) for r in read_rows(self.csv_path) if r["method"] == cfg.method}
        todo = [(s, t, k) for s in ev.steps for t in self.tasks for k in range(ev.episodes) if (s, t.name, k) not in done]
        too_long = [s for s, _, _ in todo if s > len(buffer)]
        if too_long:
            raise ValueError(f"evaluation.steps has {too_long[0]}, but {buffer_path} holds only {len(buffer)} transitions.")
        metrics = self.metrics = make_logger(cfg, self.run_dir, "evaluate")
        bar = progress_bar(total=len(todo), desc=f"evaluate {cfg.method}", enabled=cfg.progress)
        for step in sorted({s for s, _, _ in todo}):
            data = transitions(buffer, step)
            # A solver without a model (kind: offline) is spared the evaluation model's fit.
            model = fit_evaluation_model(cfg, data, step=step, run_dir=self.run_dir, device=self.device) if self.solver.uses_model else None
            for _, task, episode in [item for item in todo if item[0] == step]:
                score = self.score_episode(model, data, step=step, task=task, episode=episode)
                append_rows(self.csv_path, [{"step": step, "method": cfg.method, "task": task.name, "episode": episode, "return": score}])
                metrics.log_scalar(f"evaluate/{task.name}", score, step)
                logger.info("step %d, %s, episode %d: return %.2f", step, task.name, episode, score)
                bar.update(1)
        bar.close()
        rows = read_rows(self.csv_path)
        write_summary(rows, self.run_dir / "summary.csv")
        return rows

    def score_episode(self, model: BayesianWorldModel | None, data, *, step: int, task: Task, episode: int) -> float:
        """One real episode of ``task``: reset the real env, solve the task from its reset state,
        run the solver's policy; returns the episode's score."""
        ev = self.cfg.evaluation
        seeds = evaluation_seeds(self.cfg.seed, step, task.name, episode)
        if self.solver.shares_across_episodes:
            # One policy per (step, task), trained from its first episode's stream whichever
            # episode asks first: a resumed evaluation trains the policy an uninterrupted one did.
            seeds["solver"] = evaluation_seeds(self.cfg.seed, step, task.name, 0)["solver"]
        env = make_episode_env(task, seed=seeds["env"], observation_noise=ev.observation_noise,
                               video=ev.video and self.cfg.logger != "none" and (ev.video_episodes is None or episode < ev.video_episodes))
        recorder = record_clip(env, self.metrics, f"{task.name}_step{step}_episode{episode}")
        try:
            reset = env.reset()
            policy = self.solver.solve(model, task, start_state=reset["observation"], data=data, action_spec=env.action_spec,
                                       seed=seeds["solver"], device=self.device)
            # A policy that draws from torch's default generator (TorchRL's planners) draws from this episode's stream.
            with as_default_generator(generator_of(seeds["solver"], device=self.device)):
                return run_real_episode(env, policy, task, device=self.device, tensordict=reset)
        finally:
            if recorder is not None:
                recorder.dump()
            env.close()


#: The side, in pixels, of evaluation clips (``evaluation.video``).
VIDEO_SIZE = 200


def make_episode_env(task: Task, *, seed: int, observation_noise: float, video: bool = False):
    """The real env of one evaluation episode; with ``video``, made to render
    (:func:`rendering`) for :func:`record_clip`. An env that cannot render (no EGL, no
    ``rgb_array`` mode) is made without it, with a warning: a clip is never worth an evaluation."""
    kwargs = dict(seed=seed, observation_noise_std=observation_noise, max_episode_steps=task.episode_length, **task.env_kwargs)
    if video:
        env = None
        try:
            env = make_env(task.env_id, **kwargs, **rendering(task.env_id))
            render = renderer(env)
            if render is None:
                raise RuntimeError("the env has no rgb_array render mode")
            render()  # a renderer fails here (EGL starts at its first frame), not in the episode
            return env
        except Exception as err:  # any renderer failure: evaluate without the clip
            if env is not None:
                env.close()
            logger.warning("evaluation.video: %s cannot render (%s: %s); evaluating without a clip.", task.env_id, type(err).__name__, err)
    return make_env(task.env_id, **kwargs)


def record_clip(env, metrics, tag: str) -> RenderingVideoRecorder | None:
    """Appends to ``env`` a recorder of its episode as the clip ``tag`` of the logger
    ``metrics``, if ``env`` renders (:func:`make_episode_env` with ``video``); call its
    ``dump()`` after the episode. Every second frame at half the control rate: the clip plays
    at the real speed."""
    render = renderer(env)
    if render is None:
        return None
    recorder = RenderingVideoRecorder(metrics, tag, render=render, skip=2, fps=10)
    env.append_transform(recorder)
    return recorder


def rendering(env_id: str) -> dict:
    """The :func:`~torchrl_bmbrl.envs.make_env` keywords that make a real env render
    ``VIDEO_SIZE``-pixel frames, for the clips of ``evaluation.video``: MuJoCo renders headless
    through EGL (``MUJOCO_GL=egl`` unless set), the Panda scene with PyBullet's CPU renderer."""
    if env_id.startswith("torchrl_bmbrl/Panda"):
        view = {"render_size": (VIDEO_SIZE, VIDEO_SIZE)}
    else:
        view = {"width": VIDEO_SIZE, "height": VIDEO_SIZE}
        if "HalfCheetah" in env_id:
            view["camera_name"] = "track"  # the asset's camera that follows the torso; the default one stays put
    os.environ.setdefault("MUJOCO_GL", "egl")
    return {"render_mode": "rgb_array", **view}
