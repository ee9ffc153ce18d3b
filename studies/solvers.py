"""Which task solver turns a learned model into task returns? (docs/solving.md, issue 31)

Each solver of :data:`SOLVERS` (``evaluation.solver`` / ``evaluation.policy`` overrides over
``scale=cpu20k``) is scored on fixed data: the evaluation model of ``scale=cpu20k`` (an
8-member 2 x 128 ensemble, 60 epochs) is fitted on the data with each evaluation seed, and
each task is scored on real episodes exactly as the evaluation pipeline scores them
(:meth:`~torchrl_bmbrl.pipelines.evaluation.EvaluationRun.score_episode`'s streams: reset,
solve, run). The data sets:

- ``learnability``: the ~20k varied transitions of ``studies/learnability.py`` (seed 10; run
  it first: ``python studies/learnability.py --budgets``, which makes only the data);
- ``random5k``: a fresh Random exploration of 5000 steps at seed 77 (``--env halfcheetah``:
  seed 91; seed 77's actions were tuned on in the 17-D probes, and Random acts alike on both
  layouts), used nowhere before; ``--data-seed`` makes another, once those have been tuned on
  (seed 92 checks the uncertainty penalty tuned on seed 91);
- ``reference``: the 5000 random transitions that the plain CEM reference (``benchmarks/references/cem.py``)
  draws run alone (``studies/reference_seeds.py``; ``--data-seed k`` its draw at data seed ``k``), where
  its one episode flipped 68.7 on the 17-D layout.

Rows (data, solver, seed, task, episode, return, imagined return per 100 steps, seconds) go
to the CSV as they come; rows already there are skipped, so the study resumes.

Usage::

    python studies/solvers.py --data learnability --solvers mpc sac --seeds 10 11 12 --episodes 3
    python studies/solvers.py --data random5k --solvers mpc --seeds 10 11 12 --episodes 3
"""

from __future__ import annotations

import argparse
import logging
import pathlib
import time

import torch
from reference_seeds import reference_rollout  # studies/reference_seeds.py: the reference's own random data

from torchrl_bmbrl.configs.factories import make_model
from torchrl_bmbrl.configs.recipes import load_config
from torchrl_bmbrl.envs.tasks import get_task
from torchrl_bmbrl.pipelines.commands import start as start_run
from torchrl_bmbrl.pipelines.evaluation import evaluation_model_config, fit_evaluation_model, make_episode_env, record_clip, run_real_episode
from torchrl_bmbrl.pipelines.exploration import ExplorationRun
from torchrl_bmbrl.seeding import as_default_generator, evaluation_seeds, generator_of
from torchrl_bmbrl.solvers import MPCPolicy, SACSolver, make_solver
from torchrl_bmbrl.storage.buffers import load_buffer, transitions
from torchrl_bmbrl.storage.loggers import ReportingLogger
from torchrl_bmbrl.storage.results import append_rows, read_rows

SCALE = "cpu20k"
#: Where `studies/learnability.py --env <env>` leaves its data, beside --out.
LEARNABILITY_DIRS = {"halfcheetah_v5": "learnability", "halfcheetah": "learnability_halfcheetah"}
#: The seed of the fresh Random buffer of `--data random5k`, per layout.
RANDOM5K_SEEDS = {"halfcheetah_v5": 77, "halfcheetah": 91}
# Each solver spells out what it departs from, so the rows do not move with the presets
# (scale=cpu20k's solver was mpc_p8_c500_i3, and is mpc_p8_c500_i3_spread1 since both were measured here).
MPC = ["evaluation.solver.kind=mpc", "evaluation.solver.particles=1", "evaluation.solver.candidates=300",
       "evaluation.solver.elites=30", "evaluation.solver.iterations=5", "evaluation.solver.penalty=0.0",
       "evaluation.solver.uncertainty=members"]
#: The CPU presets' planner until the particles' penalty (mpc_p8_c500_i3): 8 particles, 500
#: candidates, 3 iterations; with the penalty (mpc_p8_c500_i3_spread1) it is theirs since.
PRESET = [*MPC, "evaluation.solver.particles=8", "evaluation.solver.candidates=500", "evaluation.solver.elites=50",
          "evaluation.solver.iterations=3"]
SAC = ["evaluation.solver.kind=sac", "evaluation.solver.penalty=0.0"]
#: name -> overrides over scale=cpu20k (evaluation.solver.* and evaluation.policy.*).
SOLVERS = {
    # scale=cpu20k's in-model SAC before this issue (the learnability check's 50 episodes).
    "sac": SAC,
    "sac_pessimistic1": [*SAC, "evaluation.solver.penalty=1.0"],
    # The plain CEM reference's planner (benchmarks/references/cem.py): 300 x 20 x 5, 30 elites, TS∞ member means.
    "mpc": MPC,
    "mpc_h30": [*MPC, "evaluation.solver.horizon=30"],
    "mpc_icem": [*MPC, "evaluation.solver.noise_beta=2.0", "evaluation.solver.keep_elites=0.3", "evaluation.solver.momentum=0.1"],
    "mpc_icem_c500": [*MPC, "evaluation.solver.noise_beta=2.0", "evaluation.solver.keep_elites=0.3",
                      "evaluation.solver.momentum=0.1", "evaluation.solver.candidates=500", "evaluation.solver.elites=50"],
    "mpc_mean": [*MPC, "evaluation.solver.propagation=mean"],
    "mpc_p4": [*MPC, "evaluation.solver.particles=4"],
    # Every member once per candidate (its return: the ensemble's average), at the reference's cost per candidate.
    "mpc_p8": [*MPC, "evaluation.solver.particles=8"],
    # 4 particles per candidate (a balanced random half of the members each) and more candidates: 0.83 x mpc_p8's rows.
    "mpc_p4_c500": [*MPC, "evaluation.solver.particles=4", "evaluation.solver.candidates=500", "evaluation.solver.elites=50"],
    # Every member per candidate, 500 candidates, 3 iterations: mpc_p8's model evaluations per step.
    "mpc_p8_c500_i3": PRESET,
    # The presets' planner with a shorter horizon: probes for data with little skill in it (the Random buffer).
    "mpc_p8_c500_i3_h10": [*PRESET, "evaluation.solver.horizon=10"],
    "mpc_p8_c500_i3_h5": [*PRESET, "evaluation.solver.horizon=5"],
    # The presets' planner, pessimistic at no extra cost: the reward minus λ x the spread of each
    # candidate's 8 particles (one per member), probes for the Random buffer's exploitation.
    "mpc_p8_c500_i3_spread0.3": [*PRESET, "evaluation.solver.penalty=0.3", "evaluation.solver.uncertainty=particles"],
    "mpc_p8_c500_i3_spread1": [*PRESET, "evaluation.solver.penalty=1.0", "evaluation.solver.uncertainty=particles"],
    "mpc_p8_c500_i3_spread3": [*PRESET, "evaluation.solver.penalty=3.0", "evaluation.solver.uncertainty=particles"],
    # ... the std of each step's reward over the particles instead (a lower confidence bound per step).
    # The same fitted for 240 epochs: ~4700 minibatch updates on 5000 transitions, what 60 epochs
    # give on the 20k learnability data (60 epochs of 5000 are ~1200).
    "mpc_p8_c500_i3_spread1_e240": [*PRESET, "evaluation.solver.penalty=1.0", "evaluation.solver.uncertainty=particles",
                                    "evaluation.epochs=240"],
    # The same with evaluation.min_updates=4680 (60 epochs of 20k transitions), the CPU presets' since.
    "mpc_p8_c500_i3_spread1_u4680": [*PRESET, "evaluation.solver.penalty=1.0", "evaluation.solver.uncertainty=particles",
                                     "evaluation.min_updates=4680"],
    "mpc_p8_c500_i3_rstd1": [*PRESET, "evaluation.solver.penalty=1.0", "evaluation.solver.uncertainty=reward"],
    # The presets' planner plus a value at the horizon (issue 44): gamma^20 x min Q(s_20, pi(s_20)) of the
    # in-model SAC of evaluation.policy, trained per real episode, the planner discounting at its gamma.
    "mpc_p8_c500_i3_spread1_sacv": [*PRESET, "evaluation.solver.penalty=1.0", "evaluation.solver.uncertainty=particles",
                                    "evaluation.solver.terminal_value=sac_in_model", "evaluation.solver.discount=0.99"],
    # ... and 24 of the 500 candidates the SAC actor's own imagined trajectories (TD-MPC2's share is 24 of 512).
    "mpc_p8_c500_i3_spread1_sacv_prior24": [*PRESET, "evaluation.solver.penalty=1.0", "evaluation.solver.uncertainty=particles",
                                            "evaluation.solver.terminal_value=sac_in_model", "evaluation.solver.discount=0.99",
                                            "evaluation.solver.prior_candidates=24"],
    # The presets' planner plus the off-policy value (issue 44): gamma^H x V(s_H) of IQL trained on the
    # relabelled real data (no model; the `offline` solver's agent at its defaults, gamma 0.99), the
    # planner discounting at its gamma; then 24 of the candidates its actor's, then shorter horizons.
    "mpc_p8_c500_i3_spread1_iqlv": [*PRESET, "evaluation.solver.penalty=1.0", "evaluation.solver.uncertainty=particles",
                                    "evaluation.solver.terminal_value=offline", "evaluation.solver.discount=0.99"],
    "mpc_p8_c500_i3_spread1_iqlv_prior24": [*PRESET, "evaluation.solver.penalty=1.0", "evaluation.solver.uncertainty=particles",
                                            "evaluation.solver.terminal_value=offline", "evaluation.solver.discount=0.99",
                                            "evaluation.solver.prior_candidates=24"],
    "mpc_p8_c500_i3_spread1_iqlv_prior24_h10": [*PRESET, "evaluation.solver.penalty=1.0", "evaluation.solver.uncertainty=particles",
                                                "evaluation.solver.terminal_value=offline", "evaluation.solver.discount=0.99",
                                                "evaluation.solver.prior_candidates=24", "evaluation.solver.horizon=10"],
    "mpc_p8_c500_i3_spread1_iqlv_prior24_h5": [*PRESET, "evaluation.solver.penalty=1.0", "evaluation.solver.uncertainty=particles",
                                               "evaluation.solver.terminal_value=offline", "evaluation.solver.discount=0.99",
                                               "evaluation.solver.prior_candidates=24", "evaluation.solver.horizon=5"],
    # TorchRL's TdMpc2Planner over the model's mean (backend=tdmpc2) at TD-MPC2's sizes, IQL's value and actor.
    "tdmpc2_iqlv_prior24": [*MPC, "evaluation.solver.backend=tdmpc2", "evaluation.solver.planner=mppi",
                            "evaluation.solver.propagation=mean", "evaluation.solver.temperature=0.5",
                            "evaluation.solver.candidates=512", "evaluation.solver.elites=64", "evaluation.solver.iterations=6",
                            "evaluation.solver.horizon=3", "evaluation.solver.init_std=2.0",
                            "evaluation.solver.terminal_value=offline", "evaluation.solver.discount=0.99",
                            "evaluation.solver.prior_candidates=24"],
    # No model at all: IQL on the relabelled real data (ExORL's yardstick), one policy per (seed, task).
    "offline": ["evaluation.solver.kind=offline"],
    "mpc_p8_c200": [*MPC, "evaluation.solver.particles=8", "evaluation.solver.candidates=200", "evaluation.solver.elites=20"],
    "mpc_p8_icem_c200": [*MPC, "evaluation.solver.particles=8", "evaluation.solver.candidates=200", "evaluation.solver.elites=20",
                         "evaluation.solver.noise_beta=2.0", "evaluation.solver.keep_elites=0.3", "evaluation.solver.momentum=0.1"],
    "mpc_pen0.3": [*MPC, "evaluation.solver.penalty=0.3"],
    "mpc_pen1": [*MPC, "evaluation.solver.penalty=1.0"],
    "mpc_pen3": [*MPC, "evaluation.solver.penalty=3.0"],
    "mpc_pen10": [*MPC, "evaluation.solver.penalty=10.0"],
    "mpc_pen1_h30": [*MPC, "evaluation.solver.penalty=1.0", "evaluation.solver.horizon=30"],
    "mpc_c500": [*MPC, "evaluation.solver.candidates=500", "evaluation.solver.elites=50"],
    "mpc_mppi": [*MPC, "evaluation.solver.planner=mppi", "evaluation.solver.temperature=1.0"],
    # A larger evaluation model with weight decay (PETS's HalfCheetah ensemble is 4 x 200 with decay).
    "mpc_model3x200": [*MPC, "evaluation.ensemble.hidden_sizes=[200,200,200]", "evaluation.ensemble.weight_decay=0.00005"],
    "mpc_pen1_model3x200": [*MPC, "evaluation.solver.penalty=1.0", "evaluation.ensemble.hidden_sizes=[200,200,200]",
                            "evaluation.ensemble.weight_decay=0.00005"],
    # The evaluation model fitted longer: 200 epochs (the schema's default) instead of cpu20k's 60.
    "mpc_pen1_e200": [*MPC, "evaluation.solver.penalty=1.0", "evaluation.epochs=200"],
}
#: Overrides that change the evaluation model (a solver with some fits its own).
MODEL_KEYS = ("evaluation.ensemble", "evaluation.epochs", "evaluation.min_updates", "evaluation.model")
FIELDS = ["data", "solver", "seed", "task", "episode", "return", "imagined_per_100", "seconds"]

logger = logging.getLogger("solvers")


class Recorder(torch.nn.Module):
    """Wraps an MPC policy and keeps the best imagined return of each planning call."""

    def __init__(self, policy: MPCPolicy):
        super().__init__()
        self.policy, self.imagined = policy, []

    def forward(self, tensordict):
        out = self.policy(tensordict)
        self.imagined.append(float(self.policy.last_imagined_return.mean()) / self.policy.horizon)
        return out


def data_dir(name: str, out: pathlib.Path, *, env: str, seed: int | None = None) -> pathlib.Path:
    """The run dir holding the transitions of data set ``name`` on ``env`` (made here for
    ``random5k``, at ``seed``: default :data:`RANDOM5K_SEEDS`)."""
    if name == "learnability":
        path = out.parent / LEARNABILITY_DIRS[env] / "varied"
        if not (path / "transitions.bin").exists():
            raise FileNotFoundError(f"{path}: run `python studies/learnability.py --budgets` first (it makes the data).")
        return path
    path = out / data_label(name, env, seed)
    seed = RANDOM5K_SEEDS[env] if seed is None else seed
    cfg = load_config("Random", [f"scale={SCALE}", f"seed={seed}", "progress=false", "logger=none", f"run_dir={path}",
                                 "exploration.steps=5000", "evaluation.steps=[5000]", f"env={env}"])
    ExplorationRun(cfg).run()  # resumes / skips when done
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("runs/solvers"))
    parser.add_argument("--csv", type=pathlib.Path, default=pathlib.Path("docs/results/solvers/solvers.csv"))
    parser.add_argument("--data", default="learnability", choices=["learnability", "random5k", "reference"])
    parser.add_argument("--solvers", nargs="+", default=["mpc"], choices=list(SOLVERS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[10, 11, 12])
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--env", default="halfcheetah_v5", choices=["halfcheetah", "halfcheetah_v5"],
                        help="the layout of the data (the learnability data of docs/results/20k.md is halfcheetah_v5)")
    parser.add_argument("--tasks", nargs="+", help="default: the env's tasks")
    parser.add_argument("--video", type=pathlib.Path,
                        help="record each episode as <video>/<task>_<solver>_seed<k>_episode<i>.gif (rows go to --csv as usual)")
    parser.add_argument("--episode", type=int, nargs="+", help="only these episode indices (with --video: the clips to record)")
    parser.add_argument("--data-seed", type=int, help="random5k: another fresh buffer's seed (its rows and dir are named after it)")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    args.tasks = args.tasks or list(load_config("Random", [f"env={args.env}"]).evaluation.tasks)
    label = data_label(args.data, args.env, args.data_seed)
    if args.data == "reference":
        env_id = get_task(args.tasks[0]).env_id
        data = reference_rollout(env_id, args.data_seed or 0)[1]
    else:
        data = transitions(load_buffer(data_dir(args.data, args.out, env=args.env, seed=args.data_seed)))
    n = len(data)
    done = {(r["data"], r["solver"], int(r["seed"]), r["task"], int(r["episode"])) for r in read_rows(args.csv)}
    args.csv.parent.mkdir(parents=True, exist_ok=True)
    for seed in args.seeds:
        models = {}
        for name in args.solvers:
            model_overrides = [o for o in SOLVERS[name] if o.startswith(MODEL_KEYS)]
            model_dir = args.out / label / (f"model_seed{seed}" + (f"_{name}" if model_overrides else ""))
            cfg = study_config(seed, model_dir, n, args.env, SOLVERS[name])
            start_run(cfg)  # one torch thread, as the study's runs
            todo = [(t, k) for t in args.tasks for k in range(args.episodes) if (label, name, seed, t, k) not in done
                    and (args.episode is None or k in args.episode)]
            if not todo:
                continue
            solver = make_solver(cfg.evaluation.solver, cfg.evaluation.policy)
            if solver.uses_model and model_dir not in models:
                models[model_dir] = load_or_fit(cfg, data, n)
            model = models.get(model_dir)
            for task_name, episode in todo:
                task = get_task(task_name)
                seeds = evaluation_seeds(seed, n, task.name, episode)
                if solver.shares_across_episodes:  # as the evaluation: one policy per (seed, task), from episode 0's stream
                    seeds["solver"] = evaluation_seeds(seed, n, task.name, 0)["solver"]
                env = make_episode_env(task, seed=seeds["env"], observation_noise=cfg.evaluation.observation_noise,
                                       video=args.video is not None)
                recorder = None
                if args.video is not None:  # as the evaluation records its clips
                    clips = ReportingLogger(None, args.video, csv=True, video_dir=args.video)
                    recorder = record_clip(env, clips, f"{task.name}_{name}_seed{seed}_episode{episode}")
                start = time.perf_counter()
                reset = env.reset()
                policy = solver.solve(model, task, start_state=reset["observation"], data=data, action_spec=env.action_spec,
                                      seed=seeds["solver"])
                if isinstance(policy, MPCPolicy):
                    policy = Recorder(policy)
                with as_default_generator(generator_of(seeds["solver"])):
                    score = run_real_episode(env, policy, task, device="cpu", tensordict=reset)
                seconds = time.perf_counter() - start
                if recorder is not None:
                    recorder.dump()
                env.close()
                if isinstance(policy, Recorder):
                    imagined = 100 * sum(policy.imagined) / len(policy.imagined)
                elif isinstance(solver, SACSolver):
                    imagined = 100 * solver.last_stats["episode_returns"][-1] / cfg.evaluation.policy.horizon
                else:
                    imagined = float("nan")
                row = {"data": label, "solver": name, "seed": seed, "task": task.name, "episode": episode,
                       "return": round(score, 3), "imagined_per_100": round(imagined, 2), "seconds": round(seconds, 1)}
                append_rows(args.csv, [row], fields=FIELDS)
                logger.info("%s", row)


def data_label(name: str, env: str, seed: int | None) -> str:
    """The rows' ``data`` and the folder name of a data set: the authors' layout is kept apart
    from the 17-D one, and a random5k buffer at another seed than the default from both."""
    label = name if env == "halfcheetah_v5" else f"{name}_{env}"
    default = {"random5k": RANDOM5K_SEEDS[env], "reference": 0}.get(name)
    return label if seed is None or default is None or seed == default else f"{label}_seed{seed}"


def study_config(seed: int, model_dir: pathlib.Path, n: int, env: str, overrides: list[str]):
    """``scale=cpu20k``'s config at ``seed`` for ``n`` transitions, its evaluation model kept in ``model_dir``."""
    # No fit floor unless a solver asks: the rows were measured before scale=cpu20k took min_updates.
    return load_config("Random", [f"scale={SCALE}", f"seed={seed}", "progress=false", "logger=none",
                                  f"run_dir={model_dir}", f"evaluation.steps=[{n}]", f"exploration.steps={n}",
                                  f"env={env}", "evaluation.min_updates=null", *overrides])


def load_or_fit(cfg, data, n):
    """The seed's evaluation model: fitted once per (data, seed) and kept in its run dir."""
    run_dir = pathlib.Path(cfg.run_dir)
    path = run_dir / f"evaluation_model_{n}.pt"
    if path.exists():
        model_cfg = evaluation_model_config(cfg)
        model = make_model(model_cfg, data["observation"].shape[-1], data["action"].shape[-1])
        model.load_state_dict(torch.load(path, weights_only=True)["model"])
        return model
    run_dir.mkdir(parents=True, exist_ok=True)
    return fit_evaluation_model(cfg, data, step=n, run_dir=run_dir, device="cpu")


if __name__ == "__main__":
    main()
