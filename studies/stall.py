"""Why the quickstart's active explorer stalls (issue 20, item 0): per fresh agent, what the
policy reaches in imagination against what it then collects for real, one candidate cause at a time.

For each variant (the quickstart's LapMCEnt exploration with one setting changed) and seed,
runs the exploration only (no evaluation) into ``<out>/<variant>/seed<k>`` and writes there

- ``exploration_metrics.csv`` (the trainer's: coverage cells every ``save_every`` steps);
- ``agents.csv``: one row per fresh agent, with the segment of real steps it acted in:
  ``imagined_utility`` (mean utility per step of its last stochastic imagined episode),
  ``deployed_utility`` (the same for one imagined episode of the deterministic policy it
  deploys), ``random_action_utility`` and ``zero_action_utility`` (of uniform random and of zero
  actions: how much the imagined reward depends on the actions at all), ``real_utility`` (the model's utility of the
real transitions it then collected),
  ``warmup_utility`` (of the random warm-up's transitions), ``model_nmse`` (the normalised
  squared error of the mean prediction on those real transitions), ``epistemic_share``
  (epistemic / (epistemic + aleatoric) variance of the next state there), ``entropy_std`` and
  ``utility_std`` (the spread across those transitions of the raw entropy and of the squashed
  utility the policy is rewarded with), ``policy_entropy`` and ``alpha_entropy`` (the
  pre-tanh Gaussian entropy of the stochastic policy along its imagined episode, and α times
  it: SAC's bonus per step, which competes with the utility's spread), ``plan_s`` (wall time).

``--report`` aggregates every finished run into ``<report>/stall.csv`` (per variant and step:
coverage, mean ± std over seeds, with Random as a variant), ``<report>/stall_agents.csv`` (per
variant: the per-agent diagnostics, mean over agents and seeds), ``<report>/stall_seeds.csv``
(per variant and seed: cells at 1000 steps, cells added after the warm-up, and cells no Random
run of the study's seeds reached) and ``<report>/stall_coverage.png``.
Resumable: a finished run (``agents.csv`` present) is skipped; an interrupted one resumes its
exploration from the log but its per-agent rows start over.

Usage::

    python studies/stall.py --seeds 11 12 13 --out runs/stall
    python studies/stall.py --report --out runs/stall --report-dir docs/results
"""

from __future__ import annotations

import argparse
import csv
import pathlib
import statistics
import time

import torch
from omegaconf import OmegaConf
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_bmbrl.configs.recipes import load_config
from torchrl_bmbrl.pipelines.exploration import ExplorationRun
from torchrl_bmbrl.solvers.exploration import ExplorationSolver
from torchrl_bmbrl.storage.buffers import transitions
from torchrl_bmbrl.trainers.in_model import make_imagined_env

#: Every variant starts from the quickstart's LapMCEnt run as the authors' algorithm (moment-
#: matched imagination, deterministic deployment, the squash σ(H/100)); the quickstart itself now
#: runs ``mean_stochastic_squash_t10``.
AUTHORS = ["exploration.policy.sampling=moments", "exploration.deploy=deterministic",
           "exploration.utility.squash_temperature=100"]
#: One setting changed at a time against the authors' (the first is the reference).
VARIANTS = {
    "authors": [],
    "random": ["exploration.mode=random"],
    "torchrl_sac": [f"exploration.policy.sac.{k}" for k in (
        "version=2", "activation=relu", "init=torchrl", "log_std=softplus", "grad_clip=null", "action_penalty=0")]
    + ["exploration.policy.update_schedule=step"],
    "budget_x10": ["exploration.policy.episodes=19", "exploration.policy.horizon=50", "exploration.policy.num_actors=64",
                   "exploration.policy.reactive_updates=100"],
    "ts1": ["exploration.policy.sampling=ts1"],
    "no_squash": ["exploration.utility.squash=false"],
    "noise_x1": ["exploration.model.noise_multiplier=1.0"],
    "model_128": ["exploration.model.hidden_sizes=[128,128]"],
    # The squash 3.5·σ(H/100) leaves a few hundredths of reward between states, less than SAC's
    # entropy bonus α·H(π): a sharper squash, or a smaller α.
    "squash_t10": ["exploration.utility.squash_temperature=10"],
    "alpha_0.002": ["exploration.policy.sac.alpha=0.002"],
    # The imagined next state without the predictive's noise, so that only actions move it.
    "sample_mean": ["exploration.policy.sampling=mean"],
    # Act in the real env with the stochastic policy the agent was trained as.
    "act_stochastic": ["exploration.deploy=stochastic"],
    "mean_stochastic": ["exploration.policy.sampling=mean", "exploration.deploy=stochastic",
                        "exploration.utility.squash_temperature=100"],
    # The same, with the utility scaled to ~0: SAC then maximises only its entropy bonus. What
    # mean_stochastic gains over this is the utility's part.
    "mean_stochastic_no_utility": ["exploration.policy.sampling=mean", "exploration.deploy=stochastic",
                                   "exploration.utility.squash_temperature=100", "exploration.utility.squash_scale=1e-6"],
    # The utility's spread between states made larger than SAC's entropy bonus (α·H(π) ≈ 0.17
    # per step against a squashed spread of 0.03–0.08): a sharper squash (the quickstart since
    # this study), or a smaller α.
    "mean_stochastic_squash_t10": ["exploration.policy.sampling=mean", "exploration.deploy=stochastic",
                                   "exploration.utility.squash_temperature=10"],
    # The quickstart (σ(H/10)) at the budget curve's larger budgets: does a utility that
    # matters make more policy pay?
    "quickstart_b320": ["exploration.policy.reactive_updates=50", "exploration.policy.episodes=9",
                        "exploration.policy.horizon=30"],
    "quickstart_b1050": ["exploration.policy.reactive_updates=100", "exploration.policy.episodes=19",
                         "exploration.policy.horizon=50", "exploration.policy.num_actors=64"],
    # 310 updates on the quickstart's 20-step episodes: the update count without the horizon.
    "quickstart_u310_h20": ["exploration.policy.reactive_updates=50", "exploration.policy.episodes=13"],
    # The same 310 updates with a larger entropy bonus: does keeping the policy's entropy up let
    # the budget pay? And the quickstart's budget with a larger α.
    "quickstart_u310_h20_alpha_0.1": ["exploration.policy.reactive_updates=50", "exploration.policy.episodes=13",
                                      "exploration.policy.sac.alpha=0.1"],
    "quickstart_alpha_0.05": ["exploration.policy.sac.alpha=0.05"],
    # TorchRL's softplus log-std (σ ≈ 1 when fresh) for the quickstart's exploration policy: an
    # std that does not hinge on where 100 updates take the authors' −9.
    "quickstart_softplus": ["exploration.policy.sac.log_std=softplus"],
    "mean_stochastic_alpha_0.002": ["exploration.policy.sampling=mean", "exploration.deploy=stochastic",
                                    "exploration.utility.squash_temperature=100", "exploration.policy.sac.alpha=0.002"],
}
AGENT_FIELDS = (
    "step", "end", "imagined_utility", "deployed_utility", "random_action_utility", "zero_action_utility", "real_utility",
    "warmup_utility", "model_nmse",
    "epistemic_share", "entropy_std", "utility_std", "policy_entropy", "alpha_entropy", "plan_s",
)


def _zero_policy(action_spec):
    def policy(td):
        td["action"] = torch.zeros(*td.batch_size, action_spec.shape[-1], device=td.device)
        return td

    return policy


class DiagnosedSolver(ExplorationSolver):
    """The exploration's solver, recording each fresh agent's model, imagined and deployed utility."""

    def __init__(self, cfg):
        ex = cfg.exploration
        super().__init__(ex.policy, model=ex.model, mode=ex.mode, deterministic=ex.deploy == "deterministic")
        self.agents: list[dict] = []

    def train(self, model, task, *, start_state, action_spec, device="cpu", **kwargs):
        start, step, utility = time.perf_counter(), task.step, task.utility
        agent = super().train(model, task, start_state=start_state, action_spec=action_spec, device=device, **kwargs)
        plan_s = time.perf_counter() - start
        policy_cfg = self.policy
        with torch.no_grad():
            env = make_imagined_env(
                model, start_state.reshape(1, -1), action_spec, policy_cfg, utility=utility,
                observation_transform=agent.observation_transform, device=torch.device(device), seed=step + 7,
            )
            returns = {}
            for name, deterministic in (("imagined", False), ("deployed", True)):
                with set_exploration_type(ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM):
                    rollout = env.rollout(policy_cfg.horizon, agent.policy(deterministic=deterministic))
                returns[name] = rollout["next", "reward"].float().mean().item()  # UtilityReward writes the reward
                if not deterministic:
                    # The pre-tanh Gaussian's entropy per step (an upper proxy of the tanh policy's).
                    log_std = rollout["scale"].log()
                    entropy = (0.5 * torch.log(torch.tensor(2 * torch.pi * torch.e)) + log_std).sum(-1).mean().item()
        with torch.no_grad():
            # The imagined reward of actions that ignore the state: uniform random, and zero.
            for name, policy in (("random", None), ("zero", _zero_policy(action_spec))):
                rollout = env.rollout(policy_cfg.horizon, policy)
                returns[name] = rollout["next", "reward"].float().mean().item()
        self.agents.append({
            "step": step, "random_action_utility": returns["random"], "zero_action_utility": returns["zero"],
            "state": {k: v.detach().clone() for k, v in model.state_dict().items()},
            "imagined_utility": returns["imagined"], "deployed_utility": returns["deployed"], "plan_s": plan_s,
            "policy_entropy": entropy, "alpha_entropy": agent.config.alpha * entropy,
        })
        return agent


def _segment_diagnostics(model, utility, data, warmup) -> dict:
    """The model's utility, error and variance split on the real transitions ``data``."""
    with torch.no_grad():
        pred = model(data.select("observation", "action", ("next", "observation")).clone())
        u = utility(pred).get(utility.out_keys[0]).reshape(-1)
        raw = utility.compute(*(pred.get(k) for k in utility.in_keys)).reshape(-1)
        warm = utility(model(warmup.select("observation", "action").clone())).get(utility.out_keys[0]).reshape(-1)
        loc = pred.get(model.prediction_keys["delta_loc"])  # [B, N, D], normalised Δs
        var = pred.get(model.prediction_keys["delta_var"])
        target = model.normalize_delta(data["observation"], data["next", "observation"])
        nmse = (loc.mean(-2) - target).pow(2).mean().item()
        epistemic = loc.var(-2).mean()
        aleatoric = var.mean(-2).mean()
    return {
        "real_utility": u.mean().item(), "warmup_utility": warm.mean().item(), "model_nmse": nmse,
        "epistemic_share": (epistemic / (epistemic + aleatoric)).item(),
        "entropy_std": raw.std().item(), "utility_std": u.std().item(),
    }


def run_one(run_dir: pathlib.Path, seed: int, overrides: list[str]) -> None:
    """The quickstart's exploration with ``overrides`` into ``run_dir``, diagnosed per agent
    (``agents.csv``, written last: a run dir holding it is done and skipped)."""
    if (run_dir / "agents.csv").exists():
        print(f"done already: {run_dir}")
        return
    cfg = load_config("quickstart", [
        f"seed={seed}", f"run_dir={run_dir}", "progress=false", "logger=none", "threads=1",
        # The documented study ran gymnasium's 17-D layout; an `env=halfcheetah` override runs the authors'.
        "exploration.save_every=100", "compare={}", "env=halfcheetah_v5",
        # The quickstart's length when the study ran (2000 since issue 31's end).
        "exploration.steps=1000", "evaluation.steps=[1000]", *overrides,
    ])
    torch.set_num_threads(1)
    start = time.perf_counter()
    trainer = DiagnosedSolver(cfg)
    buffer = ExplorationRun(cfg, solver=trainer).run()
    data = transitions(buffer)
    rows = []
    if cfg.exploration.mode == "active":
        from torchrl_bmbrl.configs.factories import make_model, make_utility_module

        ex = cfg.exploration
        model = make_model(ex.model, data["observation"].shape[-1], data["action"].shape[-1])
        utility = make_utility_module(ex.utility, model)
        warmup = data[: ex.warmup_steps]
        ends = [a["step"] for a in trainer.agents[1:]] + [len(data)]
        for agent, end in zip(trainer.agents, ends):
            model.load_state_dict(agent["state"])
            diag = _segment_diagnostics(model, utility, data[agent["step"] : end], warmup)
            rows.append({"step": agent["step"], "end": end, **{k: agent[k] for k in AGENT_FIELDS if k in agent}, **diag})
    with (run_dir / "agents.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=AGENT_FIELDS)
        writer.writeheader()
        writer.writerows(rows)
    print(f"{run_dir}: {time.perf_counter() - start:.0f} s")


def _finished(out: pathlib.Path, variant: str) -> list[pathlib.Path]:
    return [p.parent for p in sorted((out / variant).glob("seed*/agents.csv"))]


def report(out: pathlib.Path, report_dir: pathlib.Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from torchrl_bmbrl.metrics.coverage import exploration_metrics, get_probe
    from torchrl_bmbrl.storage.buffers import load_buffer

    report_dir.mkdir(parents=True, exist_ok=True)
    table, agents_table, seeds_table = [], [], []
    finished = [d for variant in VARIANTS for d in _finished(out, variant)]
    env = OmegaConf.load(finished[0] / "config.yaml").env if finished else "HalfCheetah-v5"
    probe = get_probe(env)
    random_cells = [probe.grid.occupied(transitions(load_buffer(d))["next", "observation"]) for d in _finished(out, "random")]
    reference = torch.unique(torch.cat(random_cells)) if random_cells else None
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    for variant in VARIANTS:
        dirs = _finished(out, variant)
        if not dirs:
            continue
        per_step: dict[int, list[int]] = {}
        for d in dirs:
            with (d / "exploration_metrics.csv").open() as f:
                rows = list(csv.DictReader(f))
            for row in rows:
                per_step.setdefault(int(row["step"]), []).append(int(row["cells"]))
            data = transitions(load_buffer(d))
            quality = exploration_metrics(env, data, reference=reference)
            warmup = exploration_metrics(env, data[:200])["cells"]
            seeds_table.append({"variant": variant, "seed": d.name[4:], "cells": quality["cells"],
                                "added_after_warmup": quality["cells"] - warmup, "beyond_every_random": quality.get("beyond", "")})
            with (d / "agents.csv").open() as f:
                for row in csv.DictReader(f):
                    agents_table.append({"variant": variant, **row})
        steps = sorted(per_step)
        means = [statistics.fmean(per_step[s]) for s in steps]
        stds = [statistics.pstdev(per_step[s]) for s in steps]
        for s, m, sd in zip(steps, means, stds):
            table.append({"variant": variant, "step": s, "cells_mean": round(m, 2), "cells_std": round(sd, 2),
                          "seeds": len(per_step[s])})
        colour = "k" if variant == "random" else "tab:red" if variant == "mean_stochastic" else plt.cm.tab20(list(VARIANTS).index(variant))
        style = dict(ls="--") if variant == "random" else dict(lw=2.5) if variant == "mean_stochastic" else dict(lw=1)
        (line,) = ax.plot(steps, means, marker="o", ms=3, color=colour, label=f"{variant} ({len(dirs)} seeds)", **style)
        if variant in ("random", "mean_stochastic", "authors"):  # the bands of the others would hide the plot
            ax.fill_between(steps, [m - sd for m, sd in zip(means, stds)], [m + sd for m, sd in zip(means, stds)],
                            color=line.get_color(), alpha=0.12)
    ax.axvline(200, color="grey", lw=0.8, ls=":")
    ax.set_xlabel("real steps (the first 200 random)")
    ax.set_ylabel("occupied coverage cells")
    ax.set_title("Quickstart LapMCEnt (the authors'), one setting changed at a time")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(report_dir / "stall_coverage.png", dpi=120)
    plt.close(fig)
    _write(report_dir / "stall.csv", table)
    _write(report_dir / "stall_seeds.csv", seeds_table)
    numeric = [k for k in AGENT_FIELDS if k not in ("step", "end")]
    summary = []
    for variant in VARIANTS:
        rows = [r for r in agents_table if r["variant"] == variant]
        if rows:
            # Columns added during the study (random/zero-action utility) are missing in its first runs.
            means = {k: [float(r[k]) for r in rows if r.get(k) not in (None, "")] for k in numeric}
            summary.append({"variant": variant, "agents": len(rows),
                            **{k: round(statistics.fmean(v), 4) if v else "" for k, v in means.items()}})
    _write(report_dir / "stall_agents.csv", summary)
    print(f"wrote stall.csv, stall_seeds.csv, stall_agents.csv and stall_coverage.png into {report_dir}")


def _write(path: pathlib.Path, rows: list[dict]) -> None:
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else [])
        writer.writeheader()
        writer.writerows(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[11, 12, 13])
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("runs/stall"))
    parser.add_argument("--report", action="store_true")
    parser.add_argument("--report-dir", type=pathlib.Path, default=pathlib.Path("docs/results"))
    parser.add_argument("overrides", nargs="*", help="key=value overrides for every run")
    args = parser.parse_args()
    if args.report:
        report(args.out, args.report_dir)
        return
    for seed in args.seeds:
        for variant in args.variants:
            run_one(args.out / variant / f"seed{seed}", seed, [*AUTHORS, *VARIANTS[variant], *args.overrides])


if __name__ == "__main__":
    main()
