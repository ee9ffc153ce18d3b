"""The 1-D toy with a gap: is the sampled (MC) predictive's inflation the method's own, or ours?

One MAP network and one posterior, read by both libraries: the library's ``SubnetLaplace``
(``predictive="mc"`` and ``"linearized"``) and laplace-torch's subnetwork Laplace on the same
mean network, data, subnet and ``(λ, σ)`` (``pred_type="nn"`` and ``"glm"``). For the evidence's
``λ`` and two stronger fixed priors it writes the epistemic variance on the data, in the gap
between the two clusters and outside them, the posterior's shrinkage and its effective number of
parameters; then, on the evidence's posterior, the MC variance on the data of draws scaled
towards the mean by ``c``, over ``c²`` times the linearised variance (which tends to 1 where the
network is linear over the posterior's reach).

Needs laplace-torch: ``pip install --no-deps -r tests/requirements-laplace-reference.txt``.

Usage::

    python studies/laplace_toy.py --out docs/results/evidence4/laplace_toy.csv
"""

from __future__ import annotations

import argparse
import csv
import pathlib
import warnings

import torch
from tensordict import TensorDict
from torch import nn
from torch.utils.data import DataLoader, TensorDataset

from torchrl_bmbrl.models import SubnetLaplace
from torchrl_bmbrl.models.laplace.predictive import mc_forward

F64 = torch.float64
REGIONS = {
    "data": None,  # the training inputs
    "gap": torch.linspace(-0.3, 0.3, 20),
    "outside": torch.cat([torch.linspace(-3.5, -2.7, 10), torch.linspace(2.7, 3.5, 10)]),
}


def toy_data(n: int = 600, seed: int = 0) -> TensorDict:
    """``n`` points in two clusters, ``x ∈ [−2, −0.7] ∪ [0.7, 2]``, ``Δs = sin 2x + 0.05 ε``."""
    g = torch.Generator().manual_seed(seed)
    half = n // 2
    x = torch.cat([torch.rand(half, 1, generator=g) * 1.3 - 2.0, torch.rand(n - half, 1, generator=g) * 1.3 + 0.7])
    y = torch.sin(2 * x) + 0.05 * torch.randn(x.shape, generator=g)
    x, y = x.to(F64), y.to(F64)
    return TensorDict({"observation": x, "action": torch.zeros_like(x), ("next", "observation"): x + y}, [n])


def mean_network(model: SubnetLaplace) -> nn.Sequential:
    """The model's mean path as a plain MLP, parameters in the order of its subnet vector."""
    d, modules = model.observation_dim, []
    for i, layer in enumerate(model.net.layers):
        last = i == len(model.net.layers) - 1
        copy = nn.Linear(layer.in_features, d if last else layer.out_features, dtype=F64)
        with torch.no_grad():
            copy.weight.copy_(layer.weight[:d] if last else layer.weight)
            copy.bias.copy_(layer.bias[:d] if last else layer.bias)
        modules += [copy] if last else [copy, nn.SiLU()]
    return nn.Sequential(*modules)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=1, help="the network's initial weights")
    parser.add_argument("--samples", type=int, default=4000, help="posterior draws per sampled predictive")
    parser.add_argument("--out", type=pathlib.Path, default=None, help="a CSV of the figures")
    args = parser.parse_args()
    import laplace  # the reference, installed for the tests only

    data = toy_data()
    model = SubnetLaplace(1, 1, hidden_sizes=(64, 64), subnet_size=200, num_samples=args.samples, dtype=F64,
                          generator=torch.Generator().manual_seed(args.seed))
    losses = model.fit(data, epochs=150, batch_size=32, lr=1e-2, seed=0)
    x_train, t = model.normalized_batch(*model.training_tensors(data))
    fitted_prior, sigma = model.fitted_prior_precision.item(), model.fitted_noise_std.item()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        la = laplace.Laplace(mean_network(model), "regression", subset_of_weights="subnetwork", hessian_structure="full",
                             subnetwork_indices=model.subnet_index.clone())
        la.fit(DataLoader(TensorDataset(x_train, t), batch_size=128))
    print(f"MAP loss {losses[-1]:.3f}; evidence: λ = {fitted_prior:.4g}, σ = {sigma:.4g} (normalised units)")

    def inputs(points):
        raw = data["observation"] if points is None else points.reshape(-1, 1).to(F64)
        return raw, model.normalizer.normalize_input(torch.cat([raw, torch.zeros_like(raw)], -1))

    rows = []
    for prior in (fitted_prior, 100.0, 1000.0):
        model.prior_precision = prior
        model.fit_posterior(data)  # σ from the evidence at this λ; the MAP network is unchanged
        la.prior_precision = torch.tensor(prior, dtype=F64)
        la.sigma_noise = torch.tensor(model.fitted_noise_std.item(), dtype=F64)
        std = model.posterior_covariance().diagonal().sqrt()
        shrinkage = model.posterior_shrinkage()
        row = {"prior_precision": prior, "noise_std": model.fitted_noise_std.item(), "shrinkage": shrinkage,
               "effective_parameters": model.subnet_size * (1 - shrinkage),
               "posterior_std_median": std.median().item(), "prior_std": prior**-0.5,
               "at_prior": (std > 0.95 * prior**-0.5).double().mean().item()}
        for region, points in REGIONS.items():
            raw, x = inputs(points)
            zeros = torch.zeros_like(raw)
            model.predictive, model.sample_generator = "mc", torch.Generator().manual_seed(0)
            row[f"ours_mc_{region}"] = model.predict(raw, zeros, normalized=True).loc.var(-2).mean().item()
            model.predictive = "linearized"
            row[f"ours_linearized_{region}"] = model.predict_moments(raw, zeros, normalized=True).epistemic_cov.mean().item()
            model.predictive = "mc"
            _, var = la(x, pred_type="nn", link_approx="mc", n_samples=args.samples, generator=torch.Generator().manual_seed(1))
            row[f"laplace_torch_nn_{region}"] = var.mean().item()
            row[f"laplace_torch_glm_{region}"] = la(x, pred_type="glm")[1].mean().item()
        rows.append(row)

    # Draws scaled towards the mean: where the MC variance is c² times the linearised one, the
    # network is linear over the draws' reach.
    model.prior_precision = fitted_prior
    model.fit_posterior(data)
    la.prior_precision = torch.tensor(fitted_prior, dtype=F64)
    la.sigma_noise = torch.tensor(model.fitted_noise_std.item(), dtype=F64)
    draws = la.sample(args.samples, generator=torch.Generator().manual_seed(2))[:, model.subnet_index]
    offsets = (draws - model.posterior_mean).T
    _, x = inputs(None)
    model.predictive = "linearized"
    linear = model.predict_moments(data["observation"], data["action"], normalized=True).epistemic_cov.mean().item()
    scaling = []
    for c in (1.0, 0.3, 0.1, 0.03, 0.01):
        scaled = torch.cat([offsets.new_zeros(offsets.shape[0], 1), c * offsets], 1)
        mean, _ = mc_forward(model.net, model._layout(), x, scaled)
        scaling.append({"c": c, "mc_over_c2_linearized": (mean.var(-2).mean().item() / (c * c * linear))})

    # The explorer's candidates on the same toy (this library alone: the two agree above): the
    # subnet rule and the prior, each model fitted afresh from the same initial weights.
    candidates = []
    for selection, prior_mode in (("magnitude", "marglik"), ("saliency", "marglik"), ("magnitude", "validation"),
                                  ("saliency", "validation")):
        variant = SubnetLaplace(1, 1, hidden_sizes=(64, 64), subnet_size=200, num_samples=args.samples, dtype=F64,
                                subnet_selection=selection, prior_precision=prior_mode,
                                generator=torch.Generator().manual_seed(args.seed))
        variant.fit(data, epochs=150, batch_size=32, lr=1e-2, seed=0)
        row = {"selection": selection, "prior": prior_mode, "prior_precision": variant.fitted_prior_precision.item(),
               "shrinkage": variant.posterior_shrinkage()}
        for predictive in ("mc", "linearized"):
            variant.predictive, variant.sample_generator = predictive, torch.Generator().manual_seed(0)
            var = {}
            for region, points in REGIONS.items():
                raw, _ = inputs(points)
                var[region] = variant.predict_moments(raw, torch.zeros_like(raw), normalized=True).epistemic_cov.mean().item()
            row[f"{predictive}_data"] = var["data"]
            row[f"{predictive}_gap_ratio"] = var["gap"] / var["data"]
            row[f"{predictive}_outside_ratio"] = var["outside"] / var["data"]
        candidates.append(row)

    keys = ["prior_precision", "shrinkage", "effective_parameters", "posterior_std_median", "prior_std", "at_prior"]
    print("| λ | shrinkage | effective params | median posterior std | prior std | share at the prior |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print("| " + " | ".join(f"{r[k]:.3g}" for k in keys) + " |")
    print("\n| λ | predictive | data | gap / data | outside / data |\n|---|---|---|---|---|")
    for r in rows:
        for name in ("ours_mc", "laplace_torch_nn", "ours_linearized", "laplace_torch_glm"):
            on = r[f"{name}_data"]
            print(f"| {r['prior_precision']:.3g} | {name} | {on:.3g} | {r[f'{name}_gap'] / on:.3g} | {r[f'{name}_outside'] / on:.3g} |")
    print("\n| c | MC variance on the data / (c² · linearised) |\n|---|---|")
    for s in scaling:
        print(f"| {s['c']:g} | {s['mc_over_c2_linearized']:.3g} |")
    print("\n| subnet | prior | λ | shrinkage | MC on data | MC gap / data | MC outside / data | "
          "lin. on data | lin. gap / data | lin. outside / data |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in candidates:
        cells = [r[k] for k in ("prior_precision", "shrinkage", "mc_data", "mc_gap_ratio", "mc_outside_ratio",
                                "linearized_data", "linearized_gap_ratio", "linearized_outside_ratio")]
        print(f"| {r['selection']} | {r['prior']} | " + " | ".join(f"{v:.3g}" for v in cells) + " |")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        flat = ([{"table": "posterior", **r} for r in rows] + [{"table": "scaling", **s} for s in scaling]
                + [{"table": "candidates", **r} for r in candidates])
        fields = list(dict.fromkeys(k for r in flat for k in r))
        with args.out.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=fields)
            writer.writeheader()
            writer.writerows(flat)
        print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
