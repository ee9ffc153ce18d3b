"""The exploration / evaluation pipeline: config errors, resume, CSV, active vs random coverage."""

import csv

import corridor  # noqa: F401  (registers "toy-corridor")
import pytest
import torch

from torchrl_bmbrl.configs.recipes import ConfigError, load_config
from torchrl_bmbrl.envs.tasks import get_task
from torchrl_bmbrl.pipelines.evaluation import EvaluationRun
from torchrl_bmbrl.pipelines.exploration import ExplorationRun
from torchrl_bmbrl.storage.buffers import load_buffer, transitions

TINY_MODEL = ["hidden_sizes=[16,16]", "num_samples=4", "epochs=5", "batch_size=64"]
TINY_POLICY = ["episodes=1", "horizon=5", "num_actors=8", "warmup_episodes=1", "reactive_updates=2", "sac.hidden_sizes=[16]", "sac.batch_size=32"]


def tiny(tmp_path, *extra, kind="ensemble", steps=40):
    overrides = [
        f"run_dir={tmp_path}", "progress=false", "logger=none", f"exploration.steps={steps}",
        "exploration.warmup_steps=20", "exploration.replan_every=10", "exploration.save_every=10",
        "exploration.episode_length=25", f"exploration.model.kind={kind}", "exploration.model.subnet_size=20",
        f"evaluation.steps=[{steps}]", "evaluation.episodes=2", "evaluation.model=ensemble", "evaluation.epochs=5",
        # The evaluation these tests were written for: the in-model SAC, fitted for `epochs` only.
        "evaluation.min_updates=null", "evaluation.solver.kind=sac", "evaluation.solver.penalty=0.0",
        "evaluation.tasks=[halfcheetah-running,halfcheetah-flipping]",
        *(f"exploration.model.{o}" for o in TINY_MODEL), *(f"evaluation.ensemble.{o}" for o in TINY_MODEL),
        *(f"exploration.policy.{o}" for o in TINY_POLICY), *(f"evaluation.policy.{o}" for o in TINY_POLICY),
        *extra,
    ]
    return load_config("quickstart", overrides)


@pytest.mark.parametrize(
    "override, key",
    [
        ("exploration.stepz=10", "exploration.stepz"),
        ("exploration.steps=many", "exploration.steps"),
        ("exploration.warmup_steps=900", "exploration.warmup_steps"),
        ("exploration.model.num_samples=1", "exploration.model.num_samples"),
        ("evaluation.ensemble.kind=gp", "evaluation.ensemble.kind"),
        ("evaluation.model=gp", "evaluation.model"),
        ("exploration.policy.start_states=random", "exploration.policy.start_states"),
        ("exploration.model.objective=mle", "exploration.model.objective"),
        ("exploration.model.train_noise.state=-1", "exploration.model.train_noise.state"),
        ("exploration.model.kind=dropout exploration.model.dropout_after=3", "exploration.model.dropout_after"),
        ("evaluation.policy.sac.version=3", "evaluation.policy.sac.version"),
        ("exploration.policy.moments_covariance=dense", "exploration.policy.moments_covariance"),
        ("exploration.utility.name=curiosity", "exploration.utility.name"),
        ("evaluation.tasks=[halfcheetah-jumping]", "evaluation.tasks"),
        ("evaluation.steps=[100000]", "evaluation.steps"),
    ],
)
@pytest.mark.slow  # a recipe composed per case
def test_config_errors_name_the_key(override, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        load_config("quickstart", ["exploration.steps=600", *override.split()])


def test_recipe_without_method_and_unknown_recipe(tmp_path):
    recipe = tmp_path / "nomethod.yaml"
    recipe.write_text("env: HalfCheetah-v5\n")
    with pytest.raises(ConfigError, match="method"):
        load_config(recipe)
    with pytest.raises(ConfigError, match="Unknown recipe 'LapMCEnd'"):
        load_config("LapMCEnd")


# Each preset is the paper's method: its exploration mode, model, predictive and utility
# (Table 1 of the paper; PERX and Random as the authors' baselines, SAC model-free), and the
# imagination its utility reads (moment-matched for the entropy, TS1 for JRD and PERX).
PRESETS = {
    "LapMCEnt": ("active", "laplace", "mc", "entropy", "moments"),
    "LapLinEnt": ("active", "laplace", "linearized", "entropy", "moments"),
    "LapMCRenyi": ("active", "laplace", "mc", "jrd", "ts1"),
    "MCDropEnt": ("active", "dropout", None, "entropy", "moments"),
    "MCDropRenyi": ("active", "dropout", None, "jrd", "ts1"),
    "MAX": ("active", "ensemble", None, "jrd", "ts1"),
    "EnsEnt": ("active", "ensemble", None, "entropy", "moments"),
    "PERX": ("reactive", "ensemble", None, "prediction_error", "ts1"),
    "Random": ("random", None, None, None, None),
    "SAC": ("model_free", None, None, None, None),
    "SAC_200k": ("model_free", None, None, None, None),
}


@pytest.mark.parametrize("name", [*PRESETS, "quickstart"])
def test_every_preset_is_its_methods_ingredients_and_takes_a_device_value(name):
    cfg = load_config(name, ["device=cuda"])  # device is a value: nothing is built here
    method = name.replace("quickstart", "LapMCEnt")
    assert cfg.method == method and cfg.device == "cuda"
    mode, kind, predictive, utility, sampling = PRESETS[method]
    ex = cfg.exploration
    assert ex.mode == mode
    if kind is not None:  # the model-based explorers: what the paper's method name says
        assert (ex.model.kind, ex.utility.name) == (kind, utility)
        if kind == "laplace":
            assert ex.model.predictive == predictive
        # The quickstart imagines with the predictive mean (one of its departures, docs/recipes.md).
        assert ex.policy.sampling == ("mean" if name == "quickstart" else sampling)
    assert ex.steps == {"SAC_200k": 200_000, "quickstart": 2000}.get(name, 20_000)


@pytest.mark.slow  # a run, a kill and a resume
def test_exploration_resumes_into_the_same_buffer_and_evaluation_writes_one_row_per_episode(tmp_path):
    torch.manual_seed(0)
    ExplorationRun(tiny(tmp_path, steps=30)).run()
    first = transitions(load_buffer(tmp_path)).clone()
    assert first.shape == (30,)
    # A longer run on the same dir continues the buffer: the first 30 transitions are kept.
    ExplorationRun(tiny(tmp_path, steps=50)).run()
    buffer = transitions(load_buffer(tmp_path))
    assert buffer.shape == (50,)
    assert torch.equal(buffer[:30]["observation"], first["observation"])
    assert torch.equal(buffer[:30]["action"], first["action"])
    assert torch.isfinite(buffer["next", "observation"]).all()
    # Consecutive transitions chain within an episode.
    done = buffer["next", "done"].squeeze(-1)
    chained = (buffer["observation"][1:] == buffer["next", "observation"][:-1]).all(-1)
    inside = [i for i in range(49) if not done[i] and i != 29]  # 29 -> 30 crosses the resume
    assert chained[inside].all() and not chained[done[:-1]].any()
    # A different run may not reuse the dir.
    with pytest.raises(ValueError, match="different run"):
        ExplorationRun(tiny(tmp_path, "seed=3", steps=50)).run()

    cfg = tiny(tmp_path, steps=50)
    rows = EvaluationRun(cfg).run()
    assert len(rows) == 1 * 2 * 2  # steps x tasks x episodes
    keys = {(r["step"], r["method"], r["task"], r["episode"]) for r in rows}
    assert len(keys) == len(rows)
    with open(tmp_path / "evaluation.csv") as f:
        assert next(csv.reader(f)) == ["step", "method", "task", "episode", "return"]
    # Re-running skips what is done; an interrupted evaluation computes only what is missing.
    assert len(EvaluationRun(cfg).run()) == 4
    lines = (tmp_path / "evaluation.csv").read_text().splitlines()
    (tmp_path / "evaluation.csv").write_text("\n".join(lines[:-1]) + "\n")
    rows = EvaluationRun(cfg).run()
    assert len(rows) == 4 and len({(r["task"], r["episode"]) for r in rows}) == 4
    # The recomputed episode draws from its own stream, (seed, "evaluation", step, episode): the
    # same task agent and the same score as the uninterrupted evaluation's.
    assert (tmp_path / "evaluation.csv").read_text().splitlines() == lines


@pytest.mark.slow  # two runs
def test_a_run_dir_saved_by_an_older_schema_resumes(tmp_path):
    # A config.yaml written before the model sections were narrowed (every kind's fields) and
    # before SACConfig's target_entropy / loss_function were recipe keys still resumes; a run that
    # differs in a setting still does not.
    from omegaconf import OmegaConf

    ExplorationRun(tiny(tmp_path, steps=25)).run()
    old = OmegaConf.to_container(OmegaConf.load(tmp_path / "config.yaml"))
    old["exploration"]["model"].update(subnet_size=20, dropout=0.25, predictive="mc")
    for section in ("exploration", "evaluation"):
        for key in ("target_entropy", "loss_function"):
            old[section]["policy"]["sac"].pop(key)
    old["exploration"]["mpc"].pop("uncertainty")  # a key added after the run was made
    (tmp_path / "config.yaml").write_text(OmegaConf.to_yaml(OmegaConf.create(old)))
    assert len(ExplorationRun(tiny(tmp_path, steps=30)).run()) == 30
    with pytest.raises(ValueError, match="different run"):
        ExplorationRun(tiny(tmp_path, "exploration.policy.sac.loss_function=l1", steps=35)).run()


@pytest.mark.parametrize("kind", ["laplace", "dropout"])
def test_exploration_runs_with_each_model(tmp_path, kind):
    ExplorationRun(tiny(tmp_path / "active", kind=kind, steps=30)).run()
    ExplorationRun(tiny(tmp_path / "random", "exploration.mode=random", steps=30)).run()
    active, random = (transitions(load_buffer(tmp_path / name)) for name in ("active", "random"))
    assert len(active) == 30
    # Both start from the seed's random warm-up (20 steps); after it the model's agent acts.
    torch.testing.assert_close(active["action"][:20], random["action"][:20])
    assert (active["action"][20:] - random["action"][20:]).abs().amax(-1).min() > 1e-3


def test_reactive_and_random_modes(tmp_path):
    def scalars(run):
        return {p.stem for p in (run / "logs").rglob("*.csv")}

    from torchrl_bmbrl.solvers.exploration import ExplorationSolver

    class Recording(ExplorationSolver):  # each fresh agent's training statistics
        def train(self, *args, **kwargs):
            agent = super().train(*args, **kwargs)
            self.stats.append(self.last_stats)
            return agent

    perx, active = tmp_path / "perx", tmp_path / "active"
    runs = {}
    for name, cfg in (("perx", tiny(perx, "exploration.mode=reactive", "exploration.utility.name=prediction_error",
                                    "logger=csv", steps=30)),
                      ("active", tiny(active, "logger=csv", steps=30))):
        solver = runs[name] = Recording.from_config(cfg.exploration)
        solver.stats = []
        ExplorationRun(cfg, solver=solver).run()
    # Reactive: each agent trains on the relabelled real data only: its SAC updates, and not
    # one imagined step. The active agents of the same schedule step the model.
    reactive = cfg.exploration.policy.reactive_updates
    assert runs["perx"].stats and all(s["env_steps"] == 0 and s["updates"] == reactive for s in runs["perx"].stats)
    assert runs["active"].stats and all(s["env_steps"] > 0 and s["updates"] > reactive for s in runs["active"].stats)
    assert "utility_real_mean" in scalars(perx) and "utility_real_mean" in scalars(active)
    assert "imagined_return" in scalars(active) and "imagined_return" not in scalars(perx)
    ExplorationRun(tiny(tmp_path / "random", "exploration.mode=random", steps=30)).run()
    a = transitions(load_buffer(tmp_path / "random"))
    assert (a["action"].abs() <= 1).all() and a["action"].std() > 0.3


def coverage(positions: torch.Tensor) -> float:
    """Fraction of the corridor's 20 cells of length 0.5 that were visited."""
    cells = (positions.clamp(0, 9.999) / 0.5).long().unique()
    return len(cells) / 20


@pytest.mark.parametrize("planner", ["sac", "mpc"])
@pytest.mark.slow  # two explorations per planner
def test_active_exploration_covers_more_of_the_corridor_than_random(tmp_path, planner):
    common = [
        "env=toy-corridor", "evaluation.tasks=[toy-corridor-right]", "exploration.steps=200",
        "exploration.warmup_steps=40", "exploration.replan_every=40", "exploration.episode_length=40",
        "exploration.observation_noise=0.0", "evaluation.steps=[200]", "seed=0",
    ]
    model = ["exploration.model.kind=ensemble", "exploration.model.num_samples=5", "exploration.model.hidden_sizes=[32,32]",
             "exploration.model.epochs=30", "exploration.model.batch_size=32", "exploration.model.lr=3e-3"]
    policy = ["exploration.policy.episodes=8", "exploration.policy.horizon=15", "exploration.policy.num_actors=32",
              "exploration.policy.warmup_episodes=1", "exploration.policy.reactive_updates=20",
              "exploration.policy.sac.hidden_sizes=[32,32]", "exploration.policy.sac.batch_size=128"]
    base = ["progress=false", "logger=none"]
    # The MPC explorer maximises the same utility over its horizon instead of training an agent.
    mpc = ["exploration.planner=mpc", "exploration.mpc.horizon=10", "exploration.mpc.candidates=64",
           "exploration.mpc.elites=8", "exploration.mpc.iterations=3"] if planner == "mpc" else []
    active = load_config("quickstart", [*base, f"run_dir={tmp_path / 'active'}", *common, *model, *policy, *mpc,
                                        "exploration.utility.name=jrd", "exploration.utility.squash=false"])
    random = load_config("quickstart", [*base, f"run_dir={tmp_path / 'random'}", *common, "exploration.mode=random"])
    torch.manual_seed(0)
    cov_active = coverage(transitions(ExplorationRun(active).run())["next", "observation"])
    cov_random = coverage(transitions(ExplorationRun(random).run())["next", "observation"])
    assert cov_active >= cov_random + 0.25, (cov_active, cov_random)


def test_panda_recipe_explores_once_and_scores_both_tasks_from_one_buffer(tmp_path, monkeypatch):
    cfg = load_config("quickstart", ["env=panda",
        f"run_dir={tmp_path}", "progress=false", "logger=none", "exploration.steps=30", "exploration.warmup_steps=20",
        "exploration.replan_every=10", "evaluation.steps=[30]", "evaluation.episodes=1", "evaluation.model=ensemble", "evaluation.epochs=5",
        *(f"exploration.model.{o}" for o in TINY_MODEL), *(f"evaluation.ensemble.{o}" for o in TINY_MODEL),
        *(f"exploration.policy.{o}" for o in TINY_POLICY), *(f"evaluation.policy.{o}" for o in TINY_POLICY),
    ])
    ExplorationRun(cfg).run()
    # Record the real evaluation episodes, as the simulator sees them.
    from torchrl_bmbrl.envs.panda.env import PandaTabletopEnv

    episodes, reset, step = [], PandaTabletopEnv.reset, PandaTabletopEnv.step

    def recording_reset(self, **kwargs):
        obs, info = reset(self, **kwargs)
        episodes.append({"obs": [obs.copy()], "action": []})
        return obs, info

    def recording_step(self, action):
        out = step(self, action)
        episodes[-1]["obs"].append(out[0].copy())
        episodes[-1]["action"].append(action.copy())
        return out

    monkeypatch.setattr(PandaTabletopEnv, "reset", recording_reset)
    monkeypatch.setattr(PandaTabletopEnv, "step", recording_step)
    rows = EvaluationRun(cfg).run()
    episodes = [e for e in episodes if e["action"]]  # building an env resets it once more
    assert [r["task"] for r in rows] == cfg.evaluation.tasks and len(episodes) == 2
    # The paper's Panda score is the best of the task's rewards of the episode's recorded states.
    for row, episode in zip(rows, episodes):
        task = get_task(row["task"])
        obs = torch.as_tensor(episode["obs"], dtype=torch.float32)
        actions = torch.as_tensor(episode["action"], dtype=torch.float32)
        assert task.score == "max" and len(actions) == task.episode_length
        best = max(float(task.reward(obs[t], actions[t], obs[t + 1])) for t in range(len(actions)))
        assert float(row["return"]) == pytest.approx(best, rel=1e-5, abs=1e-6), row
    assert transitions(load_buffer(tmp_path))["observation"].shape == (30, 47)


def test_model_free_sac_baseline_writes_the_evaluation_csv(tmp_path):
    from torchrl_bmbrl.pipelines.model_free import ModelFreeRun

    cfg = load_config("SAC", [
        f"run_dir={tmp_path}", "progress=false", "logger=none", "exploration.steps=60", "exploration.warmup_steps=20",
        "evaluation.steps=[30,60]", "evaluation.episodes=1", "evaluation.tasks=[halfcheetah-running]",
        "evaluation.policy.sac.hidden_sizes=[16]", "evaluation.policy.sac.batch_size=16",
    ])
    rows = ModelFreeRun(cfg).run()
    assert [(int(r["step"]), r["task"], r["method"]) for r in rows] == [(30, "halfcheetah-running", "SAC"), (60, "halfcheetah-running", "SAC")]
    assert len(ModelFreeRun(cfg).run()) == 2  # done steps are not trained again
    assert load_config(tmp_path / "config.yaml").method == "SAC"  # its settings beside its results
    # The real transitions it learned from, in order: each step starts where the last ended
    # (within an episode), rewarded by the task.
    data = transitions(load_buffer(tmp_path / "buffer_halfcheetah-running"))
    assert data.shape == (60,)
    task = get_task("halfcheetah-running")
    within = ~data["next", "done"][:-1].squeeze(-1)
    assert within.sum() >= 50
    torch.testing.assert_close(data["next", "observation"][:-1][within], data["observation"][1:][within])
    torch.testing.assert_close(data["next", "reward"].squeeze(-1),
                               task.reward(data["observation"], data["action"], data["next", "observation"]).reshape(-1))


def test_every_method_of_a_seed_explores_from_the_same_warm_up(tmp_path):
    # Through the CLI, as a user compares methods: LapMCEnt (Laplace), MAX (ensemble),
    # MCDropEnt (MC dropout) and Random at one seed take the same 20 random warm-up steps, whatever
    # each built before them (a model's initial weights come from their own stream); only after
    # the warm-up do they differ.
    from tiny import EXPLORATION

    from torchrl_bmbrl.cli import main

    base = [o for o in EXPLORATION if not o.startswith("exploration.model.kind")]
    runs = {"LapMCEnt": ["exploration.model.kind=laplace", "exploration.model.subnet_size=20"],
            "MAX": ["exploration.model.kind=ensemble"],
            "MCDropEnt": ["exploration.model.kind=dropout", "exploration.model.dropout_after=1"], "Random": []}
    buffers = {}
    for method, extra in runs.items():
        run_dir = tmp_path / method
        assert main(["explore", method, *base, *extra, "seed=3", f"run_dir={run_dir}", "progress=false"]) == 0
        buffers[method] = transitions(load_buffer(run_dir))
    first = buffers["LapMCEnt"]
    for method, data in buffers.items():
        assert data.shape[0] == 30
        for key in ("observation", "action", ("next", "observation")):
            torch.testing.assert_close(data[key][:20], first[key][:20], rtol=0, atol=0, msg=f"{method} {key}")
    assert not torch.equal(buffers["Random"]["action"][20:], first["action"][20:])
