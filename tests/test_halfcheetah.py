"""The authors' 19-D HalfCheetah (``env=halfcheetah``): each entry against MuJoCo's own state,
the tasks against hand computations, the coverage probe, the recipes on both layouts and run
dirs saved on the 17-D layout."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict
from tiny import EVALUATION, EXPLORATION
from torchrl.envs.utils import check_env_specs

from torchrl_bmbrl.configs.options import list_recipes
from torchrl_bmbrl.configs.recipes import ConfigError, load_config
from torchrl_bmbrl.envs import halfcheetah, halfcheetah_v5, make_env
from torchrl_bmbrl.envs.halfcheetah import MagellanHalfCheetah
from torchrl_bmbrl.envs.tasks import get_task
from torchrl_bmbrl.metrics.coverage import GridAxis, StateGrid, exploration_metrics, get_probe
from torchrl_bmbrl.storage.results import read_rows, rename_legacy_tasks


def _expected(data, x_velocity: float) -> np.ndarray:
    """The 19 entries, by hand from MuJoCo's state."""
    qpos, qvel = np.asarray(data.qpos), np.asarray(data.qvel)
    return np.array([x_velocity, qpos[1], math.sin(qpos[2]), math.cos(qpos[2]), *qpos[3:], *qvel])


def test_each_entry_is_mujocos_state_after_a_reset_and_every_step():
    env = MagellanHalfCheetah()
    data = env.unwrapped.data
    rng = np.random.default_rng(0)
    for seed in (0, 1):  # a second reset, after an episode
        obs, _ = env.reset(seed=seed)
        assert obs.shape == (19,) and obs[0] == 0.0
        np.testing.assert_allclose(obs, _expected(data, 0.0), rtol=0, atol=1e-12)
        for _ in range(20):
            torso_before = float(data.body("torso").xpos[0])
            obs, *_ = env.step(rng.uniform(-1, 1, 6))
            velocity = (float(data.body("torso").xpos[0]) - torso_before) / 0.05
            np.testing.assert_allclose(obs, _expected(data, velocity), rtol=0, atol=1e-9)
            assert obs[0] != data.qvel[0]  # the step average, not MuJoCo's instantaneous velocity
            assert abs(obs[2] ** 2 + obs[3] ** 2 - 1) < 1e-12


def test_the_step_averaged_velocity_is_close_to_but_not_gymnasiums_x_velocity():
    # xpos after mj_step holds the last substep's start: the authors' (mujoco-py) reading, kept.
    env = MagellanHalfCheetah()
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    ours, gymnasiums = np.array([(lambda out: (out[0][0], out[4]["x_velocity"]))(env.step(rng.uniform(-1, 1, 6)))
                                 for _ in range(300)]).T
    assert np.corrcoef(ours, gymnasiums)[0, 1] > 0.9
    assert 0.05 * gymnasiums.std() < np.abs(ours - gymnasiums).mean() < 0.5 * gymnasiums.std()


def test_the_torchrl_env_passes_its_specs_and_matches_mujoco_to_float32():
    env = make_env(halfcheetah.ENV_ID, seed=3, max_episode_steps=100)
    check_env_specs(env)
    check_env_specs(make_env(halfcheetah.ENV_ID, seed=3, max_episode_steps=100, observation_noise_std=0.02))
    assert env.observation_spec["observation"].shape == (19,) and env.action_spec.shape == (6,)
    data = env.base_env._env.unwrapped.data
    td = env.reset()
    assert td["observation"][0] == 0
    for _ in range(15):
        torso_before = float(data.body("torso").xpos[0])
        td = env.rand_step(td)
        velocity = (float(data.body("torso").xpos[0]) - torso_before) / 0.05
        next_obs = td["next", "observation"].double().numpy()
        np.testing.assert_allclose(next_obs, _expected(data, velocity), rtol=1e-6, atol=1e-6)
        assert abs(next_obs[2] ** 2 + next_obs[3] ** 2 - 1) < 1e-6
        td = td["next"].clone()


def test_actions_are_clipped_like_the_authors_bounded_actions_env():
    one, two = MagellanHalfCheetah(), MagellanHalfCheetah()
    one.reset(seed=4)
    two.reset(seed=4)
    action = np.array([3.0, -2.0, 0.5, 1.5, -0.2, -9.0])
    np.testing.assert_array_equal(one.step(action)[0], two.step(np.clip(action, -1, 1))[0])


def test_task_rewards_equal_hand_computations_on_recorded_steps():
    env = make_env(halfcheetah.ENV_ID, seed=5, max_episode_steps=30, observation_noise_std=0.02)
    rollout = env.rollout(30)
    s, a, s2 = rollout["observation"], rollout["action"], rollout["next", "observation"]
    control = -0.1 * (a**2).sum(-1)
    running, flipping = get_task("halfcheetah-running"), get_task("halfcheetah-flipping")
    assert running.env_id == flipping.env_id == halfcheetah.ENV_ID and running.episode_length == 100
    torch.testing.assert_close(running.reward(s, a, s2), s2[:, 0] + control)
    torch.testing.assert_close(flipping.reward(s, a, s2), s2[:, 12] + control)
    for k in range(30):  # the real-step path: numpy, one transition
        step = (s[k].numpy(), a[k].numpy(), s2[k].numpy())
        assert running.reward(*step) == pytest.approx(float(s2[k, 0]) - 0.1 * float((a[k].double() ** 2).sum()), abs=1e-6)
        assert flipping.reward(*step) == pytest.approx(float(s2[k, 12]) - 0.1 * float((a[k].double() ** 2).sum()), abs=1e-6)
    with pytest.raises(ValueError, match=r"\[\.\.\., 19\]"):
        running.reward(torch.zeros(2, 17), torch.zeros(2, 6), torch.zeros(2, 17))


def test_the_angle_axis_from_sine_and_cosine_bins_as_the_wrapped_raw_angle():
    angle = torch.linspace(-3 * math.pi, 3 * math.pi, 721, dtype=torch.float64)
    offset = torch.remainder(angle + math.pi, math.pi / 6)
    angle = angle[torch.minimum(offset, math.pi / 6 - offset) > 1e-6]  # off the cell edges, where the two round apart
    wrapped = StateGrid([GridAxis("a", 0, -math.pi, math.pi, 12, wrap=True)]).cells(angle[:, None])
    sincos = StateGrid([GridAxis("a", 0, -math.pi, math.pi, 12, cos_index=1)]).cells(torch.stack([angle.sin(), angle.cos()], -1))
    assert torch.equal(wrapped, sincos)
    with pytest.raises(ValueError, match="cos_index=1"):
        GridAxis("a", 0, -math.pi, math.pi, 12, wrap=True, cos_index=1)


@pytest.mark.parametrize("angle", [0.2, 1.5, 1.6, 3.0, -1.6, 2 * math.pi + 3.0, -2 * math.pi - 0.3])
def test_both_layouts_agree_on_cells_and_upside_down_for_one_physical_state(angle):
    # The same state written in both layouts: x velocity 2.5, body angle `angle`, angular velocity 3.
    v5 = torch.zeros(1, 17)
    v5[0, halfcheetah_v5.X_VELOCITY_INDEX], v5[0, halfcheetah_v5.BODY_ANGLE_INDEX], v5[0, halfcheetah_v5.ANGULAR_VELOCITY_INDEX] = 2.5, angle, 3.0
    authors = torch.zeros(1, 19)
    authors[0, 0], authors[0, 2], authors[0, 3], authors[0, 12] = 2.5, math.sin(angle), math.cos(angle), 3.0
    metrics = [
        exploration_metrics(env_id, TensorDict({"observation": s, ("next", "observation"): s}, [1]))
        for env_id, s in ((halfcheetah_v5.ENV_ID, v5), (halfcheetah.ENV_ID, authors))
    ]
    assert metrics[0]["upside_down_steps"] == metrics[1]["upside_down_steps"] == int(math.cos(angle) < 0)
    grids = [get_probe(e).grid for e in (halfcheetah_v5.ENV_ID, halfcheetah.ENV_ID)]
    assert grids[0].cells(v5).item() == grids[1].cells(authors).item()


def test_the_recipes_run_the_authors_layout_and_refuse_mismatched_tasks():
    cfg = load_config("LapMCEnt", [])
    assert cfg.env == halfcheetah.ENV_ID and list(cfg.evaluation.tasks) == ["halfcheetah-running", "halfcheetah-flipping"]
    stock = load_config("LapMCEnt", ["env=halfcheetah_v5"])
    assert stock.env == "HalfCheetah-v5" and list(stock.evaluation.tasks) == ["halfcheetah_v5-running", "halfcheetah_v5-flipping"]
    # Only the env and its tasks differ (and the run dir).
    a, b = OmegaConf.to_container(cfg), OmegaConf.to_container(stock)
    for c in (a, b):
        c.pop("env"), c.pop("run_dir"), c["evaluation"].pop("tasks")
    assert a == b
    with pytest.raises(ConfigError, match=r"evaluation.tasks='halfcheetah-running'.*env=halfcheetah_v5 selects them"):
        load_config("LapMCEnt", ["env=HalfCheetah-v5"])


# The default call runs the paper's method and the two baselines on the authors' layout; the slow
# call every other recipe (the quickstart, which explores two methods and plans both tasks, among
# them) and gymnasium's layout.
DEFAULT_RECIPES = ("LapMCEnt", "MAX", "Random")


@pytest.mark.parametrize("env", ["halfcheetah", pytest.param("halfcheetah_v5", marks=pytest.mark.slow)])
@pytest.mark.parametrize("recipe", [r if r in DEFAULT_RECIPES else pytest.param(r, marks=pytest.mark.slow) for r in list_recipes()])
def test_every_halfcheetah_recipe_runs_on_both_layouts(recipe, env, tmp_path):
    from torchrl_bmbrl.pipelines.commands import evaluate, explore

    tasks = ["evaluation.tasks=[halfcheetah-running]" if env == "halfcheetah" else "evaluation.tasks=[halfcheetah_v5-flipping]"]
    sac = ["evaluation.policy.updates_per_step=1"] if recipe.startswith("SAC") else []
    # Each recipe's own model kind, at tiny sizes.
    kind = load_config(recipe, [f"env={env}"]).exploration.model.kind
    tiny = [o for o in EXPLORATION if not o.startswith("exploration.model.kind=")]
    tiny += {"laplace": ["exploration.model.subnet_size=40"], "dropout": ["exploration.model.dropout_after=1"]}.get(kind, [])
    cfg = load_config(recipe, [f"env={env}", f"run_dir={tmp_path / 'run'}", "progress=false", *tiny, *EVALUATION[1:], *tasks, *sac])
    explore(cfg)
    evaluate(cfg)
    rows = read_rows(tmp_path / "run" / "evaluation.csv")
    assert [(r["step"], r["task"]) for r in rows] == [("30", tasks[0].split("[")[1][:-1])]
    assert math.isfinite(float(rows[0]["return"]))


@pytest.mark.slow  # two runs
def test_a_run_dir_saved_on_the_17d_layout_resumes_under_halfcheetah_v5(tmp_path):
    from torchrl_bmbrl.pipelines.commands import evaluate, explore
    from torchrl_bmbrl.pipelines.exploration import ExplorationRun

    def start(cfg):
        explore(cfg)
        evaluate(cfg)

    run_dir = tmp_path / "old"
    stock = ["env=halfcheetah_v5", f"run_dir={run_dir}", "progress=false", *EXPLORATION, *EVALUATION[1:],
             "evaluation.tasks=[halfcheetah_v5-running,halfcheetah_v5-flipping]"]
    start(load_config("Random", stock))
    # Make it look as an earlier version wrote it: the stock layout's tasks under the old names.
    for name in ("evaluation.csv", "summary.csv", "config.yaml"):
        path = run_dir / name
        path.write_text(path.read_text().replace("halfcheetah_v5-", "halfcheetah-"))
    before = read_rows(run_dir / "evaluation.csv")
    assert {r["task"] for r in before} == {"halfcheetah-running", "halfcheetah-flipping"}
    # On today's default layout it is refused, naming the override that resumes it.
    with pytest.raises(ValueError, match="env=halfcheetah_v5: add that override"):
        ExplorationRun(load_config("Random", [f"run_dir={run_dir}", "progress=false", *EXPLORATION])).run()
    # With env=halfcheetah_v5 it resumes: nothing is re-evaluated, and it reports under today's names.
    start(load_config("Random", [*stock, "exploration.steps=40", "evaluation.steps=[30]"]))
    after = read_rows(run_dir / "evaluation.csv")
    assert [(r["task"], r["return"]) for r in after] == [(r["task"].replace("halfcheetah-", "halfcheetah_v5-"), r["return"]) for r in before]
    assert {r["task"] for r in read_rows(run_dir / "summary.csv")} == {"halfcheetah_v5-running", "halfcheetah_v5-flipping"}
    # A 19-D run dir that names the 19-D tasks is not touched.
    new = tmp_path / "new"
    start(load_config("Random", [f"run_dir={new}", "progress=false", *EXPLORATION, *EVALUATION]))
    text = (new / "evaluation.csv").read_text()
    assert rename_legacy_tasks(new) == 0 and (new / "evaluation.csv").read_text() == text


def test_an_env_without_tasks_refuses_another_envs_task_at_load_and_explores_with_none(tmp_path):
    import corridor

    from torchrl_bmbrl.configs.recipes import ConfigError
    from torchrl_bmbrl.envs import register_env
    from torchrl_bmbrl.pipelines.evaluation import EvaluationRun

    register_env("toy-untasked", lambda **kw: corridor.Corridor(), overwrite=True)
    with pytest.raises(ConfigError, match=r"evaluation.tasks='halfcheetah-running': expected tasks of env='toy-untasked', "
                                          r"which has none registered: evaluation.tasks=\[\]"):
        load_config("Random", ["env=toy-untasked", f"run_dir={tmp_path}"])
    cfg = load_config("Random", ["env=toy-untasked", "evaluation.tasks=[]", f"run_dir={tmp_path}", "progress=false", "logger=none"])
    assert list(cfg.evaluation.tasks) == []
    # A config changed after it was validated still meets the evaluation's own check.
    cfg.evaluation.tasks = ["halfcheetah-running"]
    with pytest.raises(ValueError, match=r"'halfcheetah-running' runs in '\S+MagellanHalfCheetah-v5', but the model learns env 'toy-untasked'"):
        EvaluationRun(cfg)
