"""studies/report.py on a hand-made study: the paired differences, the outside-seed check and the tables."""

import csv
import importlib.util
import pathlib

import pytest
import torch

ROOT = pathlib.Path(__file__).resolve().parents[1]
TASKS = ("halfcheetah-running", "halfcheetah-flipping")


@pytest.fixture(scope="module")
def report():
    spec = importlib.util.spec_from_file_location("study_report", ROOT / "studies" / "report.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def score(method, task, step, seed, episode):
    # Distinct, easy to check by hand: LapMCEnt is Random + 10 + seed, MAX is Random + 1 - seed.
    base = {"Random": 0.0, "LapMCEnt": 10.0 + seed, "MAX": 1.0 - seed, "SAC": -5.0}[method]
    return base + step / 1000 + (0.5 if task == TASKS[1] else 0.0) + episode


def make_run(study, method, seed, *, steps=(2000, 20000), episodes=2, missing=0):
    run = study / method / f"seed{seed}"
    run.mkdir(parents=True)
    mode = "model_free" if method == "SAC" else "active"
    (run / "config.yaml").write_text(
        f"method: {method}\nenv: HalfCheetah-v5\nseed: {seed}\nexploration: {{mode: {mode}, save_every: 1000}}\n"
        f"evaluation: {{steps: {list(steps)}, tasks: {list(TASKS)}, episodes: {episodes}}}\n")
    rows = [(s, t, k) for s in steps for t in TASKS for k in range(episodes)]
    with open(run / "evaluation.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["step", "method", "task", "episode", "return"])
        for s, t, k in rows[: len(rows) - missing]:
            writer.writerow([s, method, t, k, score(method, t, s, seed, k)])


def read(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_paired_differences_outside_seed_and_tables(report, tmp_path):
    study = tmp_path / "study"
    for seed in (0, 1, 2):
        for method in ("Random", "LapMCEnt", "MAX", "SAC"):
            make_run(study, method, seed)
    make_run(study, "LapMCEnt", 3)  # the outside seed: 13 + step/1000 (+0.5 flipping, + episode mean 0.5)
    make_run(study, "MAX", 4, missing=1)  # still running: left out unless --partial
    (study / "LapMCEnt" / "seed1" / "exploration.json").write_text('{"step": 20000, "timings": {"fit_s": 12.5, "plan_s": 40.0, "act_s": 2.0}}')
    # A finished cell run again writes a short line: the longest complete run is the cell's.
    (study / "study.log").write_text("22:00:00 done   LapMCEnt seed 1 in 60 s\n22:01:00 FAILED MAX seed 0 (see x)\n"
                                     "23:00:00 done   LapMCEnt seed 1 in 3 s\n23:10:00 done   SAC seed 2 in 90 s\n")
    # The evaluation's seconds: its model fits and the SAC line before each evaluation episode;
    # the explorer's SAC line (no episode after it) is not the evaluation's.
    stamp = "2026-12-18 00:00:00,000 torchrl_bmbrl"
    (study / "logs").mkdir()
    (study / "logs" / "LapMCEnt_seed1.log").write_text("\n".join([
        f"{stamp}.trainers.sac: SAC on 'reward': 6 episodes, 99 env transitions, 180 updates in 4.0 s (updates 1.0 s); last return 1",
        f"{stamp}.pipelines.exploration: Saved a snapshot",
        f"{stamp}.pipelines.evaluation: step 2000: evaluation model (laplace) fitted in 2.5 s",
        f"{stamp}.trainers.sac: 100 reactive updates on a replay of 2000 transitions: {{}}",
        f"{stamp}.trainers.sac: SAC on 'reward': 50 episodes, 99 env transitions, 2100 updates in 30.0 s (updates 9.0 s); last return 5",
        f"{stamp}.pipelines.evaluation: step 2000, halfcheetah-running, episode 0: return -1.44",
        f"{stamp}.pipelines.evaluation: step 2000, halfcheetah-running, episode 1: return -1.40",
    ]) + "\n")
    out = tmp_path / "out"
    report.main([str(study), "--out", str(out), "--extra-seeds", "3"])
    cost = {(r["method"], r["seed"]): r for r in read(out / "cost.csv")}
    lap = cost["LapMCEnt", "1"]
    assert (lap["fit_s"], lap["plan_s"], lap["eval_s"], lap["run_wall_s"]) == ("12.5", "40", "32.5", "60")
    assert float(lap["core_s"]) == pytest.approx(12.5 + 40 + 2 + 32.5)
    assert cost["MAX", "0"]["run_wall_s"] == "" and cost["MAX", "0"]["fit_s"] == "" and cost["MAX", "0"]["core_s"] == ""
    assert cost["SAC", "2"]["core_s"] == "90"  # model-free: its training is its evaluation

    paired = {(r["task"], int(r["step"]), r["method"], r["versus"]): r for r in read(out / "paired.csv")}
    lap = paired["halfcheetah-running", 20000, "LapMCEnt", "Random"]
    # Seeds 0, 1, 2: LapMCEnt - Random = 10, 11, 12 (episodes cancel out in the pairing).
    assert lap["per_seed"] == "0:+10.0 1:+11.0 2:+12.0"
    assert float(lap["diff_mean"]) == pytest.approx(11.0) and lap["ahead"] == "3"
    vs_max = paired["halfcheetah-flipping", 2000, "LapMCEnt", "MAX"]
    assert vs_max["per_seed"] == "0:+9.0 1:+11.0 2:+13.0"
    assert float(vs_max["diff_std"]) == pytest.approx((8 / 3) ** 0.5, rel=1e-3)
    max_vs_random = paired["halfcheetah-running", 2000, "MAX", "Random"]
    assert max_vs_random["per_seed"] == "0:+1.0 1:+0.0 2:-1.0" and max_vs_random["ahead"] == "1"
    assert paired["halfcheetah-running", 2000, "Random", "SAC"]["per_seed"] == "0:+5.0 1:+5.0 2:+5.0"
    assert not any(k[2] == "LapLinEnt" for k in paired)  # no runs, no rows

    # The outside seed is tabled against the study's seeds, not pooled with them.
    per_seed = read(out / "returns_per_seed.csv")
    assert {r["seed"] for r in per_seed} == {"0", "1", "2"}
    extra = {(r["task"], int(r["step"])): r for r in read(out / "outside_seed.csv")}
    row = extra["halfcheetah-running", 20000]
    assert float(row["score"]) == pytest.approx(33.5) and row["within_range"] == "False"
    assert float(row["study_mean"]) == pytest.approx(31.5) and float(row["z"]) == pytest.approx(2 / (2 / 3) ** 0.5, rel=1e-3)

    tables = (out / "tables.md").read_text()
    assert "| LapMCEnt − Random |" in tables and "Outside-seed re-run" in tables
    assert (out / "returns.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    returns = {(r["method"], r["task"], int(r["step"])): r for r in read(out / "returns.csv")}
    assert returns["MAX", "halfcheetah-running", 20000]["seeds"] == "3"  # the incomplete seed 4 left out

    report.main([str(study), "--out", str(tmp_path / "partial"), "--partial", "--extra-seeds", "3"])
    returns = {(r["method"], r["task"], int(r["step"])): r for r in read(tmp_path / "partial" / "returns.csv")}
    assert returns["MAX", "halfcheetah-running", 2000]["seeds"] == "4"


def test_an_outside_seed_coverage_is_tabled_against_the_study_seeds(report, tmp_path):
    from tensordict import TensorDict

    from torchrl_bmbrl.storage.transition_log import TransitionLog

    def cheetah_run(seed, x_velocities):
        # Every state is zero but its x velocity (HalfCheetah-v5's index 8); -100 and 100 fall in
        # the grid's edge bins and 0 in a middle one, so k distinct velocities occupy k cells.
        log = None
        for v in x_velocities:
            nxt = torch.zeros(17)
            nxt[8] = v
            step = TensorDict({"observation": torch.zeros(17), "action": torch.zeros(6),
                               "next": {"observation": nxt, "reward": torch.zeros(1)}}, [])
            if log is None:
                log = TransitionLog.create(tmp_path / f"seed{seed}", step, meta={"env": "HalfCheetah-v5"})
            log.append(step)
        log.close()
        return {"dir": tmp_path / f"seed{seed}", "method": "LapMCEnt", "env": "HalfCheetah-v5", "seed": seed,
                "mode": "active", "save_every": 2}

    study = [cheetah_run(0, [0.0, 0.0, 0.0, 0.0]), cheetah_run(1, [0.0, 100.0, 0.0, 100.0]),
             cheetah_run(2, [-100.0, 0.0, 100.0, 0.0])]
    outside = [cheetah_run(3, [100.0, -100.0, 100.0, 0.0])]
    cells = report.seed_cells(study)
    assert cells == {("LapMCEnt", "cells", 4, 0): 1.0, ("LapMCEnt", "cells", 4, 1): 2.0, ("LapMCEnt", "cells", 4, 2): 3.0}
    (row,) = report.extra_rows(report.seed_cells(outside), cells)
    assert (row["task"], row["step"], row["seed"], row["score"]) == ("cells", 4, 3, 3.0)
    assert row["within_range"] and row["z"] == pytest.approx(1 / (2 / 3) ** 0.5)
    assert "| LapMCEnt | cells | 4 | 3 | 3.0 |" in report.outside_seed_table([row])
    # The coverage table gives each seed's cells beside the mean ± std.
    tables = report.markdown_tables(report.coverage_rows(study), [], [], cells=cells)
    assert "| LapMCEnt | 3 | 2.0 ± 0.8 [1, 2, 3] |" in tables


def test_a_study_archived_without_its_buffers_reports_the_same(report, tmp_path):
    from tensordict import TensorDict

    from torchrl_bmbrl.storage.transition_log import TransitionLog

    study = tmp_path / "study"
    for method, velocities in (("Random", [0.0, 0.0, 100.0, 0.0]), ("LapMCEnt", [-100.0, 0.0, 100.0, 50.0])):
        for seed in (0, 1):
            make_run(study, method, seed, steps=(2, 4), episodes=1)
            run = study / method / f"seed{seed}"
            config = (run / "config.yaml").read_text().replace("save_every: 1000", "save_every: 2")
            (run / "config.yaml").write_text(config)
            log = None
            for v in velocities[seed:] + velocities[:seed]:
                nxt = torch.zeros(17)
                nxt[8] = v
                step = TensorDict({"observation": torch.zeros(17), "action": torch.zeros(6),
                                   "next": {"observation": nxt, "reward": torch.zeros(1)}}, [])
                log = log or TransitionLog.create(run, step, meta={"env": "HalfCheetah-v5"})
                log.append(step)
            log.close()
    make_run(study, "MAX", 0, steps=(2, 4), episodes=1, missing=1)  # incomplete: not archived
    (study / "study.log").write_text("22:00:00 done   LapMCEnt seed 1 in 60 s\n")
    (study / "logs").mkdir()
    # An MPC solver logs no SAC line: its episode's time is the time since the line before it.
    (study / "logs" / "LapMCEnt_seed1.log").write_text(
        "2026-12-23 00:00:00,000 torchrl_bmbrl.pipelines.evaluation: step 2: evaluation model (ensemble) fitted in 2.5 s\n"
        "2026-12-23 00:01:00,500 torchrl_bmbrl.pipelines.evaluation: step 2, halfcheetah-running, episode 0: return 1.0\n")
    cells = tmp_path / "cells"
    report.main([str(study), "--archive", str(cells)])
    report.main([str(cells), "--archive", str(tmp_path / "again")])  # an archive archives as a study
    assert sorted(p.relative_to(cells).as_posix() for p in cells.glob("*/seed*")) == [
        "LapMCEnt/seed0", "LapMCEnt/seed1", "Random/seed0", "Random/seed1"]
    assert not list(cells.rglob("transitions.bin")) and (cells / "study.log").read_text() == (study / "study.log").read_text()
    import shutil

    shutil.rmtree(study / "MAX")
    # --partial: no evaluation model is fitted for the held-out errors (the archive has none).
    for source, out in ((study, tmp_path / "from_runs"), (cells, tmp_path / "from_cells")):
        report.main([str(source), "--out", str(out), "--extra-seeds", "--partial"])
    for name in ("coverage.csv", "returns.csv", "returns_per_seed.csv", "paired.csv", "cost.csv"):
        assert (tmp_path / "from_runs" / name).read_text() == (tmp_path / "from_cells" / name).read_text(), name
    assert {(r["method"], r["seed"]): r["eval_s"] for r in read(tmp_path / "from_cells" / "cost.csv")}["LapMCEnt", "1"] == "63"
    coverage = {(r["method"], int(r["step"])): r for r in read(tmp_path / "from_cells" / "coverage.csv")}
    # LapMCEnt's 4 velocities fall in 3 cells at step 4 in both seeds; Random's in 2.
    assert coverage["LapMCEnt", 4]["cells_mean"] == "3" and coverage["Random", 4]["cells_mean"] == "2"


def test_verdicts_follow_the_pre_written_rule(report):
    # Three episodes a seed: the standard error of [m, m+1, m+2] is 1/sqrt(3) ~ 0.577.
    def eps(mean, width=1.0):
        return [mean - width, mean, mean + width]

    task, step = "halfcheetah-running", 20000
    episodes = {}
    for seed in (0, 1, 2):
        episodes["Random", task, step, seed] = eps(0.0)
        episodes["LapMCEnt", task, step, seed] = eps(10.0)  # ahead by 10 >> 0.577: every seed
        # MAX is ahead by 0.5 in seeds 0 and 1, within the spread; by 15 at seed 2.
        episodes["MAX", task, step, seed] = eps(15.0 if seed == 2 else 0.5)
        episodes["SAC", task, step, seed] = eps(100.0, width=30.0)  # far ahead, with a wide spread
    for seed in (0, 1):  # the control has two seeds only
        episodes["LapMCEnt_q", task, step, seed] = eps(3.0)
        episodes["NoUtility", task, step, seed] = eps(1.0)
    # The larger of the two errors decides: 3 ahead of a wide-spread (width 6: 3.46) method is not ahead.
    episodes["LapMCEnt", "halfcheetah-flipping", step, 0] = eps(3.0)
    episodes["Random", "halfcheetah-flipping", step, 0] = eps(0.0, width=6.0)
    cells = {("LapMCEnt_q", "cells", step, k): c for k, c in enumerate((200.0, 190.0, 150.0))}
    cells |= {("NoUtility", "cells", step, k): c for k, c in enumerate((210.0, 230.0, 160.0))}
    rows = {(r["measure"], r["method"], r["versus"]): r for r in report.verdict_rows(episodes, cells)}

    assert rows[task, "LapMCEnt", "Random"]["verdict"] == "supported"
    assert rows[task, "LapMCEnt", "Random"]["per_seed"] == "0:+10.0±0.6 1:+10.0±0.6 2:+10.0±0.6"
    assert rows[task, "MAX", "Random"]["verdict"] == "cannot tell" and rows[task, "MAX", "Random"]["ahead"] == 1
    assert rows[task, "LapMCEnt", "MAX"]["verdict"] == "cannot tell"  # behind beyond the spread at seed 2 only
    assert rows[task, "LapMCEnt", "MAX"]["behind"] == 1 and rows[task, "LapMCEnt", "MAX"]["ahead"] == 2
    assert rows[task, "LapMCEnt", "SAC"]["verdict"] == "contradicted"
    assert rows[task, "LapMCEnt_q", "NoUtility"]["verdict"] == "waiting (2 of 3 seeds)"
    flip = rows["halfcheetah-flipping", "LapMCEnt", "Random"]
    assert (flip["ahead"], flip["behind"], flip["seeds"]) == (0, 0, 1)
    coverage = rows["coverage cells", "LapMCEnt_q", "NoUtility"]
    assert coverage["verdict"] == "contradicted" and coverage["per_seed"] == "0:-10 1:-40 2:-10"
    assert report.verdict([1, 1, 0], 3) == "cannot tell" and report.verdict([-1, -1, -1], 3) == "contradicted"


def test_successes_count_the_episodes_at_the_success_score(report):
    episodes = {("Random", "panda-push-button", 2000, 0): [100.0, 100.0, 47.7],
                ("Random", "panda-push-button", 2000, 1): [12.0, 100.0, 99.9],
                ("Random", "halfcheetah-running", 2000, 0): [150.0, 200.0, 300.0]}  # no success score: no row
    rows = report.success_rows(episodes)
    assert rows == [{"method": "Random", "task": "panda-push-button", "step": 2000, "successes": 3, "episodes": 6,
                     "per_seed": "0:2/3 1:1/3"}]
