"""Tables and figures of the CPU study (docs/results/cpu-2k.md) from its run dirs.

Reads every ``<study>/<method>/seed<k>`` run dir (its ``config.yaml``, ``transitions.bin`` and
``evaluation.csv``) and writes into ``--out`` (default ``docs/results``):

- ``coverage.csv``: per env, method and real step, the occupied cells of the env's coverage
  grid (``torchrl_bmbrl.metrics.coverage``), the cells no Random run of that env reached by
  then (``beyond_random``) and the behaviour counts, as mean ± std over seeds;
- ``returns.csv``: per method, task and step, the task score (each seed's mean over its real
  episodes), mean ± std over seeds;
- ``heldout_error.csv``: each method's evaluation model (its last evaluation step) scored on
  every method's buffers: the mean per-transition MAE of the mean next state in raw units, and
  the median transition's MAE in units of each dim's std over the env's buffers (robust to the
  Panda's contact-force spikes), mean ± std over the model's seeds (a model fitted on a wider buffer should predict others' better);
- ``coverage.png`` and ``returns.png``: the same as figures;
- ``configs/<recipe>.yaml``: the resolved config of each recipe's runs (the seed-0 one);
- ``returns_per_seed.csv`` and ``paired.csv``: each seed's task score, and each method's
  per-seed difference to Random and to LapMCEnt (every method of a seed explores from the same
  warm-up, so the seeds pair) and to model-free SAC at equal real steps per task;
- ``cost.csv``: each run's exploration seconds (fit, re-plan, real steps), its evaluation
  seconds, the wall seconds of its cell in the study script's log and its total compute;
- ``outside_seed.csv``: each cell re-run at a seed outside the study (``--extra-seeds``): its
  task scores and coverage cells against the study's seeds of that cell (range, z);
- ``successes.csv``: per method, task and step of the Panda's tasks (:data:`SUCCESS_SCORE`), the
  real episodes that succeeded;
- ``verdicts.csv`` (``--verdicts``): Evidence III's claims (:data:`CLAIMS`) decided per task,
  step and coverage by its pre-written rule (:func:`verdict_rows`);
- ``tables.md``: the tables at the last step, in Markdown, with the learnability check
  (``learnability.csv`` in ``--out``, written by ``studies/learnability.py``) when present.

``returns.png`` draws each seed as a thin line under the mean ± std, and the authors' published
LapMCEnt scores (one run at the paper's sizes, ``AUTHORS``) as stars at their steps.

Usage::

    python studies/report.py runs/study_cpu --out docs/results
    python studies/report.py runs/study_20k --out docs/results/20k
    python studies/report.py runs/study_20k --out docs/results/20k --partial   # a study still running
    python studies/report.py runs/evidence3 --archive docs/results/evidence3/cells  # keep finished cells
    python studies/report.py - --out docs/results/20k --replot   # the figures again, from the CSVs
    python studies/report.py docs/results/evidence3/cells --out docs/results/evidence3 --verdicts
"""

from __future__ import annotations

import argparse
import csv
import pathlib
import statistics
from collections import defaultdict

import torch
from omegaconf import OmegaConf

from torchrl_bmbrl.metrics.coverage import exploration_metrics, get_probe
from torchrl_bmbrl.storage.buffers import load_buffer, transitions
from torchrl_bmbrl.storage.results import read_rows

# The authors' one published HalfCheetah run of LapMCEnt at the paper's sizes: (task, real steps) -> score,
# the same measure as here (the sum of a 100-step episode's rewards).
AUTHORS = {("halfcheetah-running", 2000): -68.0, ("halfcheetah-running", 20000): 357.0,
           ("halfcheetah-flipping", 2000): 29.0, ("halfcheetah-flipping", 20000): 594.0}


def runs(study: pathlib.Path, *, partial: bool = False) -> list[dict]:
    """The study's complete runs: every evaluation row written (runs still going are left out,
    unless ``partial``: then every run dir, with what it has written so far)."""
    out = []
    for config in sorted(study.glob("*/seed*/config.yaml")):
        cfg = OmegaConf.load(config)
        ev = cfg.evaluation
        written = {(int(r["step"]), r["task"], int(r["episode"])) for r in read_rows(config.parent / "evaluation.csv")}
        expected = {(s, t, k) for s in ev.steps for t in ev.tasks for k in range(ev.episodes)}
        if not expected <= written:
            print(f"incomplete, {'kept as it stands' if partial else 'left out'}: {config.parent} "
                  f"({len(expected - written)} evaluation rows missing)")
            if not partial:
                continue
        out.append({"dir": config.parent, "method": cfg.method, "env": cfg.env, "seed": int(cfg.seed),
                    "mode": cfg.exploration.mode, "save_every": int(cfg.exploration.save_every)})
    return out


def mean_std(values: list[float]) -> tuple[float, float]:
    return statistics.fmean(values), statistics.pstdev(values) if len(values) > 1 else 0.0


def occupancy(run: dict) -> dict[int, dict] | None:
    """What the coverage tables read of a run: at each of its save steps and at its last, the
    cell ids its next states occupy by then (``"cells"``, a sorted tensor) and its behaviour
    counts. From the run's ``transitions.bin``, or from the ``occupancy.json`` that
    :func:`archive` keeps of it; ``None`` for a run with neither or an env without a probe."""
    import json

    probe = get_probe(run["env"])
    if probe is None or run["mode"] == "model_free":
        return None
    if (run["dir"] / "transitions.bin").exists():
        data = transitions(load_buffer(run["dir"]))
        n, out = len(data), {}
        for step in sorted({*range(run["save_every"], n + 1, run["save_every"]), n} - {0}):
            behaviours = {k: v for k, v in exploration_metrics(run["env"], data[:step]).items() if k not in ("transitions", "cells")}
            out[step] = {"cells": probe.grid.occupied(data["next", "observation"][:step].reshape(step, -1)), **behaviours}
        return out
    if (run["dir"] / "occupancy.json").exists():
        stored = json.loads((run["dir"] / "occupancy.json").read_text())
        return {int(step): {**record, "cells": torch.tensor(record["cells"], dtype=torch.long)} for step, record in stored.items()}
    return None


def coverage_rows(all_runs: list[dict]) -> list[dict]:
    records, steps = {}, defaultdict(set)
    for run in all_runs:
        if (occupied := occupancy(run)) is None:
            continue
        records[run["method"], run["env"], run["seed"]] = occupied
        steps[run["env"]].update(s for s in occupied if s % run["save_every"] == 0)
    out = []
    for env in sorted(steps):
        for step in sorted(steps[env]):
            # Random's reference: every cell any Random run of this env had reached by this step.
            random_cells = [r[step]["cells"] for (m, e, _), r in records.items() if e == env and m.endswith("Random") and step in r]
            reference = torch.unique(torch.cat(random_cells)) if random_cells else None
            per_method = defaultdict(list)
            for (method, e, seed), r in sorted(records.items()):
                if e == env and step in r:
                    cells = r[step]["cells"]
                    metrics = {"cells": int(cells.numel())}
                    if reference is not None:
                        metrics["beyond"] = int((~torch.isin(cells, reference)).sum())
                    per_method[method].append({**metrics, **{k: v for k, v in r[step].items() if k != "cells"}})
            for method, metrics in sorted(per_method.items()):
                row = {"env": env, "method": method, "step": step, "seeds": len(metrics)}
                for key in metrics[0]:
                    row[f"{key}_mean"], row[f"{key}_std"] = mean_std([m[key] for m in metrics])
                out.append(row)
    return out


def seed_cells(all_runs: list[dict]) -> dict[tuple, float]:
    """(method, "cells", step, seed) -> the coverage cells of that seed's run at its last step, keyed
    like :func:`seed_scores` so that an outside seed's coverage goes through :func:`extra_rows` too."""
    out = {}
    for run in all_runs:
        if (occupied := occupancy(run)) is not None:
            last = max(occupied)
            out[run["method"], "cells", last, run["seed"]] = float(occupied[last]["cells"].numel())
    return out


def seed_episodes(all_runs: list[dict]) -> dict[tuple, list[float]]:
    """(method, task, step, seed) -> the returns of that seed's real episodes, in order."""
    per_seed = defaultdict(list)
    for run in all_runs:
        for r in read_rows(run["dir"] / "evaluation.csv"):
            per_seed[r["method"], r["task"], int(r["step"]), run["seed"]].append(float(r["return"]))
    return dict(sorted(per_seed.items()))


def seed_scores(all_runs: list[dict]) -> dict[tuple, float]:
    """(method, task, step, seed) -> that seed's score: the mean over its real episodes.
    Cells run at seeds outside the study's (``--extra-seeds``) are left to :func:`extra_rows`."""
    return {key: statistics.fmean(values) for key, values in seed_episodes(all_runs).items()}


def return_rows(scores: dict[tuple, float]) -> list[dict]:
    grouped = defaultdict(list)
    for (method, task, step, _), value in scores.items():
        grouped[method, task, step].append(value)
    return [{"method": m, "task": t, "step": s, "seeds": len(v), "mean": mean_std(v)[0], "std": mean_std(v)[1]}
            for (m, t, s), v in sorted(grouped.items())]


def per_seed_rows(scores: dict[tuple, float]) -> list[dict]:
    return [{"method": m, "task": t, "step": s, "seed": k, "score": v} for (m, t, s, k), v in scores.items()]


#: The paper's claims as (method, versus) pairs: active > Random, LapMCEnt >= MAX, model-based > model-free SAC.
COMPARISONS = [(m, "Random") for m in ("LapMCEnt", "LapMCEnt_q", "MAX", "LapLinEnt")] + [("LapMCEnt", "MAX")] + [
    (m, "SAC") for m in ("LapMCEnt", "LapMCEnt_q", "MAX", "LapLinEnt", "Random")] + [
    # Evidence III's control: the same explorer with the utility scaled to ~0.
    ("LapMCEnt_q", "NoUtility")]


def paired_rows(scores: dict[tuple, float]) -> list[dict]:
    """Per task and step, ``method − versus`` seed by seed (the same warm-up for every method of a
    seed; SAC's step is its real steps on that task): mean ± std of the differences, the seeds where
    ``method`` is ahead, and each seed's difference."""
    out = []
    keys = sorted({(t, s) for _, t, s, _ in scores})
    for task, step in keys:
        for method, versus in COMPARISONS:
            seeds = sorted(k for m, t, s, k in scores if (m, t, s) == (method, task, step) and (versus, task, step, k) in scores)
            if not seeds:
                continue
            diffs = [scores[method, task, step, k] - scores[versus, task, step, k] for k in seeds]
            out.append({"task": task, "step": step, "method": method, "versus": versus, "seeds": len(seeds),
                        "diff_mean": mean_std(diffs)[0], "diff_std": mean_std(diffs)[1], "ahead": sum(d > 0 for d in diffs),
                        "per_seed": " ".join(f"{k}:{d:+.1f}" for k, d in zip(seeds, diffs))})
    return out


#: Evidence III's claims (docs/results/evidence-3.md, "How a verdict is decided"), as (claim, method, versus):
#: (1) active exploration beats Random, (2) LapMCEnt >= MAX, (3) the explorers beat model-free SAC
#: at equal real steps, (4) the utility beats its no-utility control (also on coverage).
CLAIMS = [(1, "LapMCEnt", "Random"), (1, "MAX", "Random"), (2, "LapMCEnt", "MAX"),
          (3, "LapMCEnt", "SAC"), (3, "MAX", "SAC"), (4, "LapMCEnt_q", "NoUtility")]


def verdict(signs: list[int], seeds: int) -> str:
    """The rule's verdict from each seed's sign (+1 ahead beyond the spread, -1 behind, 0 neither)."""
    if len(signs) < seeds:
        return f"waiting ({len(signs)} of {seeds} seeds)"
    return "supported" if all(s > 0 for s in signs) else "contradicted" if all(s < 0 for s in signs) else "cannot tell"


def verdict_rows(episodes: dict[tuple, list[float]], cells: dict[tuple, float], *, seeds: int = 3) -> list[dict]:
    """Each claim of :data:`CLAIMS` per task and step, decided seed by seed by the pre-written rule:
    a seed counts as ahead (behind) when ``method − versus`` of its mean scores exceeds (is below
    minus) the larger of the two means' standard errors over the seed's episodes; the verdict is
    *supported* when ahead in all ``seeds`` seeds, *contradicted* when behind in all, and *cannot
    tell* otherwise. Claim 4 is decided on coverage too (cells at the last step, no spread)."""
    def sem(values):
        return statistics.stdev(values) / len(values) ** 0.5 if len(values) > 1 else 0.0

    out = []
    for task, step in sorted({(t, s) for _, t, s, _ in episodes}):
        for claim, method, versus in CLAIMS:
            paired = sorted(k for m, t, s, k in episodes if (m, t, s) == (method, task, step) and (versus, task, step, k) in episodes)
            if not paired:
                continue
            diffs, spreads = [], []
            for k in paired:
                a, b = episodes[method, task, step, k], episodes[versus, task, step, k]
                diffs.append(statistics.fmean(a) - statistics.fmean(b))
                spreads.append(max(sem(a), sem(b)))
            signs = [(d > e) - (d < -e) for d, e in zip(diffs, spreads)]
            out.append({"claim": claim, "measure": task, "step": step, "method": method, "versus": versus,
                        "seeds": len(paired), "ahead": signs.count(1), "behind": signs.count(-1),
                        "verdict": verdict(signs, seeds),
                        "per_seed": " ".join(f"{k}:{d:+.1f}±{e:.1f}" for k, d, e in zip(paired, diffs, spreads))})
    for method, versus in [(m, v) for claim, m, v in CLAIMS if claim == 4]:
        for step in sorted({s for m, _, s, _ in cells if m == method}):
            paired = sorted(k for m, _, s, k in cells if (m, s) == (method, step) and (versus, "cells", step, k) in cells)
            if not paired:
                continue
            diffs = [cells[method, "cells", step, k] - cells[versus, "cells", step, k] for k in paired]
            signs = [(d > 0) - (d < 0) for d in diffs]
            out.append({"claim": 4, "measure": "coverage cells", "step": step, "method": method, "versus": versus,
                        "seeds": len(paired), "ahead": signs.count(1), "behind": signs.count(-1),
                        "verdict": verdict(signs, seeds), "per_seed": " ".join(f"{k}:{d:+.0f}" for k, d in zip(paired, diffs))})
    return out


def evaluation_model(run: dict, step: int, data):
    """The run's evaluation model at ``step``: loaded from ``evaluation_model_<step>.pt``, or
    fitted again on the first ``step`` transitions when the file is missing."""
    from torchrl_bmbrl.configs.factories import fit_model, make_model
    from torchrl_bmbrl.configs.recipes import load_config
    from torchrl_bmbrl.pipelines.evaluation import evaluation_model_config

    cfg = load_config(run["dir"] / "config.yaml", ["progress=false"])
    model_cfg = evaluation_model_config(cfg)
    model = make_model(model_cfg, data["observation"].shape[-1], data["action"].shape[-1])
    path = run["dir"] / f"evaluation_model_{step}.pt"
    if path.exists():
        model.load_state_dict(torch.load(path, weights_only=True)["model"])
    else:
        fit_model(model, data[:step], model_cfg, seed=cfg.seed + step)
    return model


def heldout_error_rows(all_runs: list[dict], *, fit_missing: bool = True) -> list[dict]:
    """Per env: each method's evaluation model (at its last evaluation step, per seed) scored on
    every method's buffers: the per-transition MAE of the mean next state in raw units, averaged
    over the buffer's transitions, then mean ± std over the model's seeds. A run without a saved
    evaluation model is fitted again, or left out when not ``fit_missing`` (a study still running)."""
    # MC-predictive models (LapMCEnt's) sample their posterior: a fixed seed keeps the table the same on a re-run.
    torch.manual_seed(0)
    buffers, models = {}, {}
    for run in all_runs:
        if run["mode"] == "model_free" or not (run["dir"] / "transitions.bin").exists():
            continue
        steps = sorted(int(p.stem.rsplit("_", 1)[1]) for p in run["dir"].glob("evaluation_model_*.pt"))
        if not steps and not fit_missing:
            continue
        data = transitions(load_buffer(run["dir"]))
        buffers[run["env"], run["method"], run["seed"]] = data
        step = steps[-1] if steps else len(data)
        models[run["env"], run["method"], run["seed"]] = evaluation_model(run, step, data)
    out = []
    # Raw MAE is dominated by the widest dims (e.g. the Panda's joint torques on contact); the
    # standardised MAE divides each dim by its std over all of the env's buffers, floored at
    # 1e-3 so that a dim that never moved (the Panda's block: noise of 2e-6) does not dominate.
    scale = {env: torch.cat([d["next", "observation"] for (e, _, _), d in buffers.items() if e == env]).std(0).clamp_min(1e-3)
             for env in {e for e, _, _ in buffers}}
    pairs = defaultdict(list)
    for (env, method, seed), model in models.items():
        for (env_b, method_b, _), data in buffers.items():
            if env_b == env:
                with torch.no_grad():
                    error = (model.predict_moments(data["observation"], data["action"]).loc - data["next", "observation"]).abs()
                # The median transition: a few contact spikes in the Panda's forces (10^5) make
                # the mean follow one transition.
                pairs[env, method, method_b, seed].append((error.mean(-1).mean().item(), (error / scale[env]).mean(-1).median().item()))
    per_seed = defaultdict(list)
    for (env, method, method_b, seed), values in pairs.items():
        per_seed[env, method, method_b].append(tuple(statistics.fmean(v) for v in zip(*values)))
    for (env, method, method_b), values in sorted(per_seed.items()):
        raw, standardised = zip(*values)
        out.append({"env": env, "model_of": method, "buffer_of": method_b, "seeds": len(values),
                    "mae_mean": mean_std(raw)[0], "mae_std": mean_std(raw)[1],
                    "median_std_mae_mean": mean_std(standardised)[0], "median_std_mae_std": mean_std(standardised)[1]})
    return out


def evaluation_seconds(log: pathlib.Path) -> float:
    """Seconds a cell's log shows its evaluation spending: each evaluation model's fit, each
    task agent's SAC training (the SAC line right before an evaluation episode's; the explorer's
    agents log the same line with no episode after it), and each episode's own time since the
    line before it (an MPC solver's planning and every real rollout). Work repeated after a kill
    counts: it was spent."""
    import datetime
    import re

    total, last_sac, last_time = 0.0, None, None
    for line in log.read_text().splitlines() if log.exists() else ():
        stamp = re.match(r"(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3}) ", line)
        now = datetime.datetime.strptime(stamp[1], "%Y-%m-%d %H:%M:%S,%f") if stamp else None
        if match := re.search(r"pipelines\.evaluation: step \d+: evaluation model .* fitted in ([\d.]+) s", line):
            total += float(match[1])
        elif match := re.search(r"SAC on '[^']*': .* in ([\d.]+) s \(updates", line):
            last_sac = float(match[1])
        elif re.search(r"pipelines\.evaluation: step \d+, .*, episode \d+: return", line):
            total += (last_sac or 0.0) + ((now - last_time).total_seconds() if now and last_time else 0.0)
            last_sac = None
        elif stamp:
            last_sac = None
        last_time = now or last_time
    return total


def cost_rows(study: pathlib.Path, all_runs: list[dict]) -> list[dict]:
    """Compute per run, in one-thread seconds:

    - ``fit_s``, ``plan_s``, ``act_s``: the exploration's refits, re-plans and real steps
      (``exploration.json``, summed over resumes);
    - ``eval_s``: the evaluation's model fits and task agents, from the cell's log
      (``<study>/logs/<method>_seed<k>.log``, see :func:`evaluation_seconds`);
    - ``run_wall_s``: the longest complete ``bmbrl run`` of the cell in ``<study>/study.log``
      (a resumed cell's earlier, killed processes wrote no line; a finished cell run again
      writes a few seconds);
    - ``core_s``: the cell's compute, ``fit_s + plan_s + act_s + eval_s``; for model-free SAC,
      whose training is its evaluation, ``run_wall_s``.
    """
    import json
    import re

    walls = defaultdict(int)
    log = study / "study.log"
    if log.exists():
        for line in log.read_text().splitlines():
            match = re.search(r"done\s+(\S+) seed (\d+) in (\d+) s", line)
            if match:
                walls[match[1], int(match[2])] = max(walls[match[1], int(match[2])], int(match[3]))
    out = []
    for run in sorted(all_runs, key=lambda r: (r["method"], r["seed"])):
        timings = {}
        if (run["dir"] / "exploration.json").exists():
            timings = json.loads((run["dir"] / "exploration.json").read_text()).get("timings", {})
        cell = run["dir"].parent.name, run["seed"]
        log, kept = study / "logs" / f"{cell[0]}_seed{cell[1]}.log", run["dir"] / "evaluation_seconds.json"
        seconds = json.loads(kept.read_text())["eval_s"] if kept.exists() and not log.exists() else evaluation_seconds(log)
        eval_s = round(seconds, 1)
        wall = walls.get(cell, "")
        if run["mode"] == "model_free":
            core = wall
        else:
            core = round(sum(timings.get(k, 0.0) for k in ("fit_s", "plan_s", "act_s")) + eval_s, 1) if timings else ""
        out.append({"cell": cell[0], "method": run["method"], "seed": run["seed"], "fit_s": timings.get("fit_s", ""),
                    "plan_s": timings.get("plan_s", ""), "act_s": timings.get("act_s", ""),
                    "eval_s": eval_s, "run_wall_s": wall, "core_s": core})
    return out


def extra_rows(extra: dict[tuple, float], scores: dict[tuple, float]) -> list[dict]:
    """Each outside-seed cell's score against the study's seeds of the same cell: inside their
    range or not, and how many of the study's standard deviations from their mean."""
    out = []
    for (method, task, step, seed), value in extra.items():
        study = [v for (m, t, s, _), v in scores.items() if (m, t, s) == (method, task, step)]
        if not study:
            continue
        mean, sd = mean_std(study)
        out.append({"method": method, "task": task, "step": step, "seed": seed, "score": value,
                    "study_mean": mean, "study_std": sd, "study_min": min(study), "study_max": max(study),
                    "within_range": min(study) <= value <= max(study), "z": (value - mean) / sd if sd > 0 else float("nan")})
    return out


#: Tasks whose score is the best reward of an episode, which is exactly this on success (the Panda's).
SUCCESS_SCORE = {"panda-push-button": 100.0, "panda-move-block": 100.0}


def success_rows(episodes: dict[tuple, list[float]]) -> list[dict]:
    """Per method, task and step of a task with a success score: the real episodes that succeeded,
    over all seeds, and each seed's count."""
    grouped = defaultdict(dict)
    for (method, task, step, seed), values in episodes.items():
        if task in SUCCESS_SCORE:
            grouped[method, task, step][seed] = (sum(v >= SUCCESS_SCORE[task] for v in values), len(values))
    return [{"method": m, "task": t, "step": s, "successes": sum(n for n, _ in by.values()),
             "episodes": sum(e for _, e in by.values()),
             "per_seed": " ".join(f"{k}:{n}/{e}" for k, (n, e) in sorted(by.items()))}
            for (m, t, s), by in sorted(grouped.items())]


def success_table(rows: list[dict]) -> str:
    if not rows:
        return ""
    lines = ["**Successes** (real episodes whose score reached the task's success value, over the seeds)", "",
             "| task | step | method | successes | per seed |", "|---|---|---|---|---|"]
    lines += [f"| {r['task']} | {r['step']} | {r['method']} | {r['successes']}/{r['episodes']} | {r['per_seed']} |"
              for r in rows]
    return "\n".join(lines + ["", ""])


def verdict_table(rows: list[dict]) -> str:
    if not rows:
        return ""
    lines = ["**Verdicts** (the pre-written rule: per seed `method − versus` ± the larger standard error of the "
             "two seeds' episodes; supported when ahead beyond it in every seed, contradicted when behind in every "
             "seed)", "", "| claim | measure | step | method − versus | ahead | behind | verdict | per seed |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['claim']} | {r['measure']} | {r['step']} | {r['method']} − {r['versus']} | {r['ahead']}/{r['seeds']} "
                     f"| {r['behind']}/{r['seeds']} | {r['verdict']} | {r['per_seed']} |")
    return "\n".join(lines + ["", ""])


def outside_seed_table(rows: list[dict]) -> str:
    if not rows:
        return ""
    lines = ["**Outside-seed re-run** (the cell at a seed the study did not use, against the study's seeds; "
             "task `cells`: its coverage at its last step)", "",
             "| method | task | step | seed | score | study mean ± std | study range | within range | z |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['method']} | {r['task']} | {r['step']} | {r['seed']} | {r['score']:.1f} | "
                     f"{r['study_mean']:.1f} ± {r['study_std']:.1f} | [{r['study_min']:.1f}, {r['study_max']:.1f}] | "
                     f"{'yes' if r['within_range'] else 'no'} | {r['z']:+.2f} |")
    return "\n".join(lines) + "\n"


#: The small files of a run dir that the report reads (besides its transitions).
ARCHIVED = ("config.yaml", "evaluation.csv", "summary.csv", "exploration.json", "exploration_metrics.csv", "model_hyperparameters.csv")


def archive(study: pathlib.Path, dest: pathlib.Path) -> list[pathlib.Path]:
    """Keeps what the report reads of every complete run of ``study`` in ``dest``, in the same
    layout: its small files (:data:`ARCHIVED`), its coverage (:func:`occupancy`, as
    ``occupancy.json``), its cell log's :func:`evaluation_seconds` (``evaluation_seconds.json``)
    and the study log's lines. A study whose run dirs will not outlive a session keeps its finished
    cells this way (``python studies/report.py <study> --archive <dest>``), and the report reads
    ``dest`` as a study; held-out errors, which need the buffers, are left out there. Returns
    the archived run dirs."""
    import json

    done = []
    for run in runs(study):
        target = dest / run["dir"].relative_to(study)
        target.mkdir(parents=True, exist_ok=True)
        for name in ARCHIVED:
            if (run["dir"] / name).exists():
                (target / name).write_bytes((run["dir"] / name).read_bytes())
        if (occupied := occupancy(run)) is not None:
            stored = {str(step): {**r, "cells": r["cells"].tolist()} for step, r in occupied.items()}
            (target / "occupancy.json").write_text(json.dumps(stored, separators=(",", ":")) + "\n")
        log = study / "logs" / f"{run['dir'].parent.name}_seed{run['seed']}.log"
        if log.exists():  # the cell's log is large: keep what cost_rows reads of it
            (target / "evaluation_seconds.json").write_text(json.dumps({"eval_s": evaluation_seconds(log)}) + "\n")
        done.append(target)
    if (study / "study.log").exists():
        kept = (dest / "study.log").read_text().splitlines(keepends=True) if (dest / "study.log").exists() else []
        new = [line for line in (study / "study.log").read_text().splitlines(keepends=True) if line not in kept]
        (dest / "study.log").write_text("".join(kept + new))
    return done


def write_csv(rows: list[dict], path: pathlib.Path) -> None:
    fields = list(dict.fromkeys(k for r in rows for k in r))
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows({k: (f"{v:.4g}" if isinstance(v, float) else v) for k, v in r.items()} for r in rows)


def plot_coverage(rows: list[dict], path: pathlib.Path) -> None:
    """Occupied cells and cells beyond Random vs real steps, one panel pair per env."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [(env, field) for env in sorted({r["env"] for r in rows}) for field in ("cells", "beyond")]
    colours = method_colours({r["method"] for r in rows})
    fig, axes = panel_grid(plt, len(panels))
    for ax, (env, field) in zip(axes, panels):
        lines = defaultdict(list)
        for r in rows:
            if r["env"] == env and f"{field}_mean" in r:
                lines[r["method"]].append((r["step"], r[f"{field}_mean"], r[f"{field}_std"]))
        for method, points in sorted(lines.items()):
            x, y, s = zip(*sorted(points))
            ax.plot(x, y, marker="o", markersize=3, color=colours[method], label=method)
            ax.fill_between(x, [a - b for a, b in zip(y, s)], [a + b for a, b in zip(y, s)], color=colours[method], alpha=0.15)
        label_axes(ax, f"{env.split('/')[-1]}: {'occupied cells' if field == 'cells' else 'cells no Random run reached'}",
                   "real steps", "cells (mean ± std over seeds)")
    save_figure(fig, path)


def method_colours(methods) -> dict[str, str]:
    """One colour per method for every panel of a figure (the methods sorted, tab10's order), so
    that one legend serves them all."""
    palette = [f"C{i}" for i in range(10)]
    return {m: palette[i % len(palette)] for i, m in enumerate(sorted(methods))}


def panel_grid(plt, n: int, *, width: float = 4.2, height: float = 3.2):
    """A figure of ``n`` panels, two to a row, sized so that the docs' 736-px column shows its
    text at about the size of the page's own (8.4 inches at 110 dpi: 924 px, scaled by 0.8).
    Returns the figure and its ``n`` axes (a spare cell of an odd count is hidden)."""
    cols = min(2, n)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(width * cols, height * rows), squeeze=False)
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    return fig, list(axes.flat[:n])


def label_axes(ax, title: str, xlabel: str, ylabel: str) -> None:
    ax.set_title(title, fontsize=10)
    ax.set_xlabel(xlabel, fontsize=9)
    ax.set_ylabel(ylabel, fontsize=9)
    ax.tick_params(labelsize=8)
    ax.grid(alpha=0.3)


def save_figure(fig, path: pathlib.Path) -> None:
    """Saves ``fig`` with one legend below its panels, of every label they draw (each once)."""
    import matplotlib.pyplot as plt

    handles = {}
    for ax in fig.axes:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(label, handle)
    columns = min(4, len(handles)) or 1
    legend_rows = -(-len(handles) // columns)
    bottom = 0.28 * legend_rows / fig.get_figheight()  # inches per legend row, as a fraction
    if handles:
        fig.legend(list(handles.values()), list(handles), loc="lower center", ncol=columns, fontsize=9, frameon=False)
    fig.tight_layout(rect=(0, bottom, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_seed_returns(scores: dict[tuple, float], path: pathlib.Path) -> None:
    """Task score vs real steps, one panel per task: each method's mean ± std over seeds, each
    seed a thin line, and the authors' published LapMCEnt points (stars) where they exist."""
    lines = defaultdict(dict)
    for method, task in sorted({(m, t) for m, t, _, _ in scores}):
        cells = {(s, k): v for (m, t, s, k), v in scores.items() if (m, t) == (method, task)}
        steps = sorted({s for s, _ in cells})
        stats = [mean_std([v for (s2, _), v in cells.items() if s2 == s]) for s in steps]
        seeds = [sorted((s, v) for (s, k), v in cells.items() if k == seed) for seed in sorted({k for _, k in cells})]
        lines[task][method] = (steps, [a for a, _ in stats], [b for _, b in stats], seeds)
    draw_returns(lines, path)


def draw_returns(lines: dict, path: pathlib.Path) -> None:
    """``lines[task][method] = (steps, means, stds, per-seed point lists)``, drawn as
    :func:`plot_seed_returns` says (a summary without seeds has no thin lines)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = sorted(lines)
    colours = method_colours({m for by_method in lines.values() for m in by_method})
    fig, axes = panel_grid(plt, len(tasks), height=3.4)
    for ax, task in zip(axes, tasks):
        for method, (steps, y, sd, seeds) in sorted(lines[task].items()):
            colour = colours[method]
            ax.plot(steps, y, marker="o", markersize=3, lw=1.8, color=colour, label=method)
            ax.fill_between(steps, [a - b for a, b in zip(y, sd)], [a + b for a, b in zip(y, sd)], color=colour, alpha=0.12)
            for points in seeds:
                ax.plot(*zip(*points), color=colour, lw=0.7, alpha=0.45)
        # The authors' points and the zero line only where the study's own data reach: a 2k
        # study's panels are not stretched to 20k, a Panda score's to 0.
        last = max(s for steps, *_ in lines[task].values() for s in steps)
        authors = sorted((s, v) for (t, s), v in AUTHORS.items() if t == task and s <= last)
        if authors:
            ax.plot(*zip(*authors), linestyle="none", marker="*", markersize=11, color="black",
                    label="authors' LapMCEnt (one run, paper sizes)")
        low, high = ax.get_ylim()
        if low < 0 < high:
            ax.axhline(0.0, color="grey", lw=0.6)
        measure = "best reward of the episode" if task in SUCCESS_SCORE else "sum of the 100-step episode's rewards"
        label_axes(ax, f"{task}: task score", "real steps (SAC: on this task)", measure)
    save_figure(fig, path)


def learnability_table(path: pathlib.Path) -> list[str]:
    """The learnability check (studies/learnability.py's CSV) as Markdown lines."""
    if not path.exists():
        return []
    with path.open() as f:
        rows = list(csv.DictReader(f))
    lines = ["**Learnability of the evaluation budget**: task policies trained in an ensemble fitted on 20k varied "
             "transitions (10k Random + the last 5k of model-free SAC on each task), 3 real episodes per budget "
             "and task (a fresh agent each); `sac_real_env` is model-free SAC after 20k real steps on the task", "",
             "| budget | SAC updates per agent | SAC hidden | running | flipping | s per agent |", "|---|---|---|---|---|---|"]
    for budget in dict.fromkeys(r["budget"] for r in rows):
        cells = [r for r in rows if r["budget"] == budget]
        score = {}
        # By the task's kind: the CSV names either layout's tasks (halfcheetah-*, halfcheetah_v5-*).
        for task in ("running", "flipping"):
            values = [float(r["return"]) for r in cells if r["task"].endswith(f"-{task}")]
            score[task] = (f"{mean_std(values)[0]:.1f} ± {mean_std(values)[1]:.1f} [" + ", ".join(f"{v:.0f}" for v in values) + "]"
                           if values else "–")
        first = cells[0]
        lines.append(f"| {budget} | {first['updates'] or '–'} | {first['sac_hidden']} | {score['running']} | "
                     f"{score['flipping']} | {first['seconds_per_agent'] or '–'} |")
    return lines + [""]


def markdown_tables(cov: list[dict], ret: list[dict], heldout: list[dict], *, scores: dict | None = None,
                    paired: list[dict] | None = None, cells: dict | None = None, learnability: list[str] = ()) -> str:
    """The last step of each table as Markdown, for the study pages under docs/results/ (with each seed's score, the
    paired differences and each seed's cells when ``scores``, ``paired`` and ``cells`` are given)."""
    lines = list(learnability)
    for env in sorted({r["env"] for r in cov}):
        rows = [r for r in cov if r["env"] == env]
        last = max(r["step"] for r in rows)
        rows = [r for r in rows if r["step"] == last]
        keys = [k[:-5] for k in rows[0] if k.endswith("_mean")]
        lines += [f"**{env}, coverage after {last} real steps** (mean ± std over seeds)", "",
                  "| method | seeds | " + " | ".join(keys) + " |", "|---|---|" + "---|" * len(keys)]
        for r in sorted(rows, key=lambda r: -r["cells_mean"]):
            per_seed = [v for (m, _, step, _), v in sorted((cells or {}).items(), key=lambda kv: kv[0][3])
                        if m == r["method"] and step == last]
            each = " [" + ", ".join(f"{v:.0f}" for v in per_seed) + "]" if per_seed else ""
            lines.append(f"| {r['method']} | {r['seeds']} | " + " | ".join(
                f"{r[k + '_mean']:.1f} ± {r[k + '_std']:.1f}" + (each if k == "cells" else "") if k + "_mean" in r else "–"
                for k in keys) + " |")
        lines.append("")
    for task in sorted({r["task"] for r in ret}):
        rows = [r for r in ret if r["task"] == task]
        steps = sorted({r["step"] for r in rows})
        lines += [f"**{task}, task score** (each seed's mean over its real episodes; mean ± std over seeds)", "",
                  "| method | seeds | " + " | ".join(f"{s} steps" for s in steps) + " |", "|---|---|" + "---|" * len(steps)]
        by_method = defaultdict(dict)
        for r in rows:
            by_method[r["method"]][r["step"]] = r
        for method, by_step in sorted(by_method.items(), key=lambda kv: -kv[1][max(kv[1])]["mean"]):
            seeds = max(r["seeds"] for r in by_step.values())

            def each(step, method=method):
                if scores is None:
                    return ""
                values = [v for (m, t, s, _), v in scores.items() if (m, t, s) == (method, task, step)]
                return " [" + ", ".join(f"{v:.1f}" for v in values) + "]"

            lines.append(f"| {method} | {seeds} | " + " | ".join(
                f"{by_step[s]['mean']:.2f} ± {by_step[s]['std']:.2f}{each(s)}" if s in by_step else "–" for s in steps) + " |")
        lines.append("")
    if paired:
        lines += ["**Paired differences** (`method − versus`, seed by seed; `ahead`: seeds where `method` scores higher)", "",
                  "| task | step | method − versus | seeds | mean ± std | ahead | per seed |", "|---|---|---|---|---|---|---|"]
        for r in paired:
            lines.append(f"| {r['task']} | {r['step']} | {r['method']} − {r['versus']} | {r['seeds']} | "
                         f"{r['diff_mean']:+.1f} ± {r['diff_std']:.1f} | {r['ahead']}/{r['seeds']} | {r['per_seed']} |")
        lines.append("")
    for env in sorted({r["env"] for r in heldout}):
        rows = [r for r in heldout if r["env"] == env]
        models, buffers = sorted({r["model_of"] for r in rows}), sorted({r["buffer_of"] for r in rows})
        cell = {(r["model_of"], r["buffer_of"]): r["median_std_mae_mean"] for r in rows}
        lines += [f"**{env}, prediction error of each method's evaluation model (rows) on each method's buffer "
                  "(columns)**: the median transition's MAE in units of each dim's std, mean over seeds; the "
                  "diagonal is in-sample", "",
                  "| model of \\ buffer of | " + " | ".join(buffers) + " | mean off-diagonal |", "|---|" + "---|" * (len(buffers) + 1)]
        for m in models:
            off = [cell[m, b] for b in buffers if b != m and (m, b) in cell]
            mean_off = f"{statistics.fmean(off):.3f}" if off else "–"
            lines.append(f"| {m} | " + " | ".join(f"{cell[m, b]:.3f}" if (m, b) in cell else "–" for b in buffers)
                         + f" | {mean_off} |")
        lines.append("")
    return "\n".join(lines)


def replot(out: pathlib.Path) -> None:
    """Redraws ``coverage.png`` and ``returns.png`` of a report folder from its own CSVs (the
    same figures as a full report, for a study whose run dirs are gone)."""
    def number(value: str):
        return float(value) if value not in ("", None) else None

    if (out / "coverage.csv").exists():
        cov = [{k: (v if k in ("env", "method") else int(v) if k in ("step", "seeds") else number(v))
                for k, v in r.items() if v != ""} for r in read_rows(out / "coverage.csv")]
        plot_coverage(cov, out / "coverage.png")
    if (out / "returns_per_seed.csv").exists():
        scores = {(r["method"], r["task"], int(r["step"]), int(r["seed"])): float(r["score"])
                  for r in read_rows(out / "returns_per_seed.csv")}
        plot_seed_returns(scores, out / "returns.png")
    elif (out / "returns.csv").exists():  # an older report kept only the summary
        lines = defaultdict(dict)
        for method, task in sorted({(r["method"], r["task"]) for r in read_rows(out / "returns.csv")}):
            rows = sorted((int(r["step"]), float(r["mean"]), float(r["std"])) for r in read_rows(out / "returns.csv")
                          if (r["method"], r["task"]) == (method, task))
            lines[task][method] = ([r[0] for r in rows], [r[1] for r in rows], [r[2] for r in rows], [])
        draw_returns(lines, out / "returns.png")


def main(argv=None) -> None:
    import logging

    import torchrl  # noqa: F401  (sets its logger's level on import; keep the report readable)

    logging.getLogger("torchrl").setLevel(logging.WARNING)
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("study", type=pathlib.Path)
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("docs/results"))
    parser.add_argument("--partial", action="store_true", help="report a running study: every run dir as it stands")
    parser.add_argument("--replot", action="store_true",
                        help="only redraw the figures of --out from its coverage.csv and returns_per_seed.csv")
    parser.add_argument("--archive", type=pathlib.Path, help="only keep the study's complete runs in this folder (see archive())")
    parser.add_argument("--verdicts", action="store_true",
                        help="decide Evidence III's claims by its pre-written rule (verdicts.csv and a table)")
    parser.add_argument("--extra-seeds", type=int, nargs="*", default=[3],
                        help="seeds of the outside-seed re-runs: tabled against the study's spread, not pooled with it")
    args = parser.parse_args(argv)
    if args.archive is not None:
        kept = archive(args.study, args.archive)
        print(f"{len(kept)} complete runs archived in {args.archive}")
        return
    if args.replot:
        replot(args.out)
        return
    args.out.mkdir(parents=True, exist_ok=True)
    every_run = runs(args.study, partial=args.partial)
    all_runs = [r for r in every_run if r["seed"] not in args.extra_seeds]
    cov, episodes = coverage_rows(all_runs), seed_episodes(all_runs)
    scores = {key: statistics.fmean(values) for key, values in episodes.items()}
    ret, paired = return_rows(scores), paired_rows(scores)
    outside, cells = [r for r in every_run if r["seed"] in args.extra_seeds], seed_cells(all_runs)
    extra = extra_rows(seed_scores(outside), scores) + extra_rows(seed_cells(outside), cells)
    write_csv(cov, args.out / "coverage.csv")
    write_csv(ret, args.out / "returns.csv")
    write_csv(per_seed_rows(scores), args.out / "returns_per_seed.csv")
    if paired:
        write_csv(paired, args.out / "paired.csv")
    if extra:
        write_csv(extra, args.out / "outside_seed.csv")
    if successes := success_rows(episodes):
        write_csv(successes, args.out / "successes.csv")
    verdicts = verdict_rows(episodes, cells) if args.verdicts else []
    if verdicts:
        write_csv(verdicts, args.out / "verdicts.csv")
    write_csv(cost_rows(args.study, every_run), args.out / "cost.csv")
    heldout = heldout_error_rows(all_runs, fit_missing=not args.partial)
    write_csv(heldout, args.out / "heldout_error.csv")
    tables = markdown_tables(cov, ret, heldout, scores=scores, paired=paired, cells=cells,
                             learnability=learnability_table(args.out / "learnability.csv"))
    (args.out / "tables.md").write_text(tables + success_table(successes) + verdict_table(verdicts) + outside_seed_table(extra))
    # The resolved config of each method's runs (the seeds differ only in `seed` and `run_dir`).
    (args.out / "configs").mkdir(exist_ok=True)
    for run in sorted(all_runs, key=lambda r: -r["seed"]):
        (args.out / "configs" / f"{run['dir'].parent.name}.yaml").write_text((run["dir"] / "config.yaml").read_text())
    if cov:
        plot_coverage(cov, args.out / "coverage.png")
    if scores:
        plot_seed_returns(scores, args.out / "returns.png")
    print(f"{len(all_runs)} runs: {args.out / 'coverage.csv'}, {args.out / 'returns.csv'}, figures in {args.out}")


if __name__ == "__main__":
    main()
