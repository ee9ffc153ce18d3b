"""Does a world model tell novel HalfCheetah states from its training data, and does its utility?

The quickstart's setting: 2000 random-action transitions of the 19-D HalfCheetah as training
data; as novel inputs, the 300 transitions of a bang-bang explorer (each action dimension at
±1, held for 10 steps, which flips and speeds the body) farthest from the training data (the
nearest training input in the model's normalised ``(s, a)``), against 300 training inputs. Each
variant is the quickstart's exploration model (2 × 128, 20 epochs) with its listed overrides.
Per variant and model seed it writes:

- ``shrinkage``: the posterior over the prior variance (Laplace only);
- ``share``: the epistemic share of the predictive on the training inputs;
- ``novel_over_train``: the mean epistemic variance (trace, normalised units) on the novel
  inputs over that on the training inputs;
- ``auroc_<utility>``: the probability that a novel input's utility exceeds a training
  input's (0.5: the utility cannot tell them apart), for the entropy (the presets', epistemic
  only), ``mutual_information`` (BALD) and ``jrd`` (MAX's, decay 0.1), all unsquashed;
- ``rank_<utility>``: the Spearman correlation of the utility with the distance to the training
  data over a graded pool (the bang-bang transitions and as many fresh random-action ones, from
  in-distribution to far), which the farthest 300 alone cannot show;
- ``fit_s``: the fit's wall time.

Usage::

    python studies/novel_states.py --seeds 0 1 2 --out docs/results/evidence4/novel_states.csv
"""

from __future__ import annotations

import argparse
import pathlib
import time

import torch
from tensordict import TensorDict

from torchrl_bmbrl.configs.factories import fit_model, make_model
from torchrl_bmbrl.configs.recipes import load_config
from torchrl_bmbrl.envs.real import make_env
from torchrl_bmbrl.metrics.health import epistemic_share
from torchrl_bmbrl.storage.run_files import write_csv
from torchrl_bmbrl.utilities import make_utility

#: name -> overrides of the quickstart's exploration model.
VARIANTS = {
    "ensemble": ["exploration.model.kind=ensemble", "exploration.model.num_samples=5"],
    "laplace (quickstart)": [],
    "laplace linearised": ["exploration.model.predictive=linearized"],
    "laplace noise x1": ["exploration.model.noise_multiplier=1.0"],
    "laplace validation prior": ["exploration.model.prior_precision=validation"],
    "laplace saliency subnet": ["exploration.model.subnet_selection=saliency"],
    "laplace fit floor 2000": ["exploration.model.min_updates=2000"],
    "laplace saliency linearised": ["exploration.model.subnet_selection=saliency", "exploration.model.predictive=linearized"],
}
UTILITIES = {"entropy": {}, "mutual_information": {}, "jrd": {"decay": 0.1}}


def collect(env_id: str, steps: int, *, seed: int, hold: int | None) -> TensorDict:
    """``steps`` real transitions: uniform random actions, or (``hold``) bang-bang ones held
    for ``hold`` steps."""
    env = make_env(env_id, seed=seed, observation_noise_std=0.02, max_episode_steps=100)
    g = torch.Generator().manual_seed(seed)
    low, high = env.action_spec.space.low, env.action_spec.space.high
    out, td = [], env.reset()
    action = None
    for t in range(steps):
        if hold is None:
            action = low + (high - low) * torch.rand(low.shape, generator=g)
        elif t % hold == 0:
            action = torch.where(torch.rand(low.shape, generator=g) < 0.5, low, high)
        td["action"] = action
        td = env.step(td)
        out.append(td.select("observation", "action", ("next", "observation")).clone())
        td = env.reset() if td["next", "done"].any() else td["next"].exclude("reward", "done", "terminated", "truncated")
    return torch.stack(out)


def auroc(novel: torch.Tensor, train: torch.Tensor) -> float:
    """``P(novel > train) + ½ P(novel = train)`` over all pairs."""
    diff = novel.reshape(-1, 1) - train.reshape(1, -1)
    return ((diff > 0).double().mean() + 0.5 * (diff == 0).double().mean()).item()


def spearman(a: torch.Tensor, b: torch.Tensor) -> float:
    """The rank correlation of two vectors (no ties expected)."""
    ra, rb = (v.argsort().argsort().double() for v in (a, b))
    return torch.corrcoef(torch.stack([ra, rb]))[0, 1].item()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--out", type=pathlib.Path, default=None)
    args = parser.parse_args()
    base = load_config("quickstart", [])
    train = collect(base.env, 2000, seed=100, hold=None)
    pool = collect(base.env, 2000, seed=101, hold=10)
    graded = torch.cat([pool, collect(base.env, 2000, seed=102, hold=None)])
    rows = []
    for name in args.variants:
        cfg = load_config("quickstart", VARIANTS[name])
        for seed in args.seeds:
            torch.manual_seed(seed)
            model = make_model(cfg.exploration.model, train["observation"].shape[-1], train["action"].shape[-1],
                               generator=torch.Generator().manual_seed(seed))
            start = time.perf_counter()
            fit_model(model, train, cfg.exploration.model, seed=seed)
            fit_s = time.perf_counter() - start
            x_train = model.normalizer.normalize_input(torch.cat([train["observation"], train["action"]], -1))
            x_pool = model.normalizer.normalize_input(torch.cat([pool["observation"], pool["action"]], -1))
            distance = torch.cdist(x_pool, x_train).min(-1).values
            x_graded = model.normalizer.normalize_input(torch.cat([graded["observation"], graded["action"]], -1))
            graded_distance = torch.cdist(x_graded, x_train).min(-1).values
            novel = pool[distance.topk(300).indices]
            seen = train[torch.randperm(len(train), generator=torch.Generator().manual_seed(seed))[:300]]
            model.sample_generator = torch.Generator().manual_seed(seed)
            row = {"variant": name, "seed": seed, "fit_s": fit_s, "novel_distance": distance.topk(300).values.mean().item()}
            shrinkage = model.posterior_shrinkage()
            row["shrinkage"] = float("nan") if shrinkage is None else shrinkage
            row["share"] = epistemic_share(model, seen["observation"], seen["action"])
            variance = {}
            for label, td in (("novel", novel), ("train", seen)):
                moments = model.predict_moments(td["observation"], td["action"], normalized=True)
                variance[label] = moments.epistemic_cov.diagonal(dim1=-2, dim2=-1).sum(-1)
            row["novel_over_train"] = (variance["novel"].mean() / variance["train"].mean()).item()
            closed = "delta_epistemic_cov" in {k[-1] for k in model.out_keys}
            for utility, options in UTILITIES.items():
                if closed and utility != "jrd":
                    options = {**options, "source": "covariance"}
                module = make_utility(utility, squash=False, **options)
                values = {label: module(model(td.select("observation", "action").clone()))["utility"].reshape(-1)
                          for label, td in (("novel", novel), ("train", seen))}
                row[f"auroc_{utility}"] = auroc(values["novel"], values["train"])
                spread = module(model(graded.select("observation", "action").clone()))["utility"].reshape(-1)
                row[f"rank_{utility}"] = spearman(spread, graded_distance)
            rows.append(row)
            print(" ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()), flush=True)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        write_csv(args.out, rows, fields=list(rows[0]))
    names = list(dict.fromkeys(r["variant"] for r in rows))
    keys = ["shrinkage", "share", "novel_over_train", *(f"auroc_{u}" for u in UTILITIES), *(f"rank_{u}" for u in UTILITIES), "fit_s"]
    print("\n| variant | " + " | ".join(keys) + " |\n|---|" + "---|" * len(keys))
    for name in names:
        mine = [r for r in rows if r["variant"] == name]
        cells = []
        for k in keys:
            values = torch.tensor([r[k] for r in mine], dtype=torch.float64)
            cells.append(f"{values.mean().item():.3g}" + (f" ± {values.std().item():.2g}" if len(mine) > 1 else ""))
        print(f"| {name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
