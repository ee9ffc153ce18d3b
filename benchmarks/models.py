"""World-model speed, each figure a ratio against a baseline measured in the same run.

Run: ``python benchmarks/models.py [--members 32] [--width 512] [--device cpu]``

Prints:
- ensemble forward+backward: stacked weights (one batched matmul per layer) vs a Python
  loop over per-member MLPs, and the achieved GFLOP/s of the stacked version against a
  plain matmul of the same size;
- MC-dropout: ``N`` masks in one batched pass vs ``N`` looped passes, at the paper's batch
  and at imagination/acting sizes, with the FLOP-ratio bound of the batched pass;
- subnetwork Laplace: GGN (posterior) fit time on 18k transitions, predictive time for 128
  inputs (MC and linearised), relative to one MAP epoch on the same data.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from tensordict import TensorDict
from torch import nn

from torchrl_bmbrl.models import DeepEnsemble, MCDropout
from torchrl_bmbrl.objectives import WorldModelLoss
from torchrl_bmbrl.objectives.world_model import gaussian_nll


def timeit(fn, *, repeats: int = 5, warmup: int = 1, device="cpu") -> float:
    """Median wall time of ``fn()`` in seconds."""
    sync = torch.cuda.synchronize if torch.device(device).type == "cuda" else (lambda: None)
    for _ in range(warmup):
        fn()
    sync()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        sync()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def looped_members(model: DeepEnsemble) -> nn.ModuleList:
    """The same ensemble as ``E`` separate nn.Sequential MLPs (the baseline)."""
    members = nn.ModuleList()
    for e in range(model.num_members):
        layers = []
        for i, layer in enumerate(model.net.layers):
            lin = nn.Linear(layer.in_features, layer.out_features, device=layer.weight.device)
            with torch.no_grad():
                lin.weight.copy_(layer.weight[e].T)
                lin.bias.copy_(layer.bias[e, 0])
            layers += [lin] + ([nn.SiLU()] if i < len(model.net.layers) - 1 else [])
        members.append(nn.Sequential(*layers))
    return members


def bench_ensemble(args, obs_dim, act_dim):
    d_in, e, b = obs_dim + act_dim, args.members, args.batch
    model = DeepEnsemble(obs_dim, act_dim, num_members=e, hidden_sizes=(args.width,) * 4, device=args.device)
    x = torch.randn(e, b, d_in, device=args.device)
    t = torch.randn(e, b, obs_dim, device=args.device)
    loss = WorldModelLoss(model)

    def stacked():
        model.zero_grad(set_to_none=True)
        loss.objective_loss(x, t).backward()

    members = looped_members(model)

    def looped():
        members.zero_grad(set_to_none=True)
        loss = 0.0
        for i, member in enumerate(members):
            mean, raw = member(x[i]).split(obs_dim, -1)
            loss = loss + gaussian_nll(mean, -5 + 4 * torch.sigmoid(raw), t[i])
        loss.backward()

    t_stacked = timeit(stacked, device=args.device)
    t_loop = timeit(looped, device=args.device)
    sizes = [d_in, *(args.width,) * 4, 2 * obs_dim]
    # forward 2·B·in·out per layer and member; backward twice that (input and weight grads).
    flops = 3 * 2 * e * b * sum(i * o for i, o in zip(sizes[:-1], sizes[1:]))
    a = torch.randn(e * b, args.width, device=args.device)
    w = torch.randn(args.width, args.width, device=args.device)
    mm_flops = 2 * e * b * args.width * args.width
    t_mm = timeit(lambda: a @ w, repeats=10, device=args.device)
    gflops, mm_gflops = flops / t_stacked / 1e9, mm_flops / t_mm / 1e9
    print(f"ensemble fwd+bwd ({e} x 4x{args.width}, batch {b}/member): stacked {t_stacked * 1e3:.1f} ms, "
          f"loop {t_loop * 1e3:.1f} ms -> speed-up x{t_loop / t_stacked:.2f}")
    print(f"ensemble training throughput: {gflops:.1f} GFLOP/s vs plain matmul ({e * b}x{args.width} @ "
          f"{args.width}x{args.width}) {mm_gflops:.1f} GFLOP/s -> {100 * gflops / mm_gflops:.0f}% of matmul")


def bench_dropout(args, obs_dim, act_dim):
    model = MCDropout(obs_dim, act_dim, num_samples=args.members, hidden_sizes=(args.width,) * 4, device=args.device)
    sizes = [args.width] * 4
    # FLOPs per input and sample: looped runs every layer N times, batched the layers before
    # the dropout once; their ratio bounds the speed-up when both passes are compute-bound.
    layer = [i * o for i, o in zip([obs_dim + act_dim, *sizes], [*sizes, 2 * obs_dim])]
    k = model.dropout_after
    bound = sum(layer) / (sum(layer[:k]) / args.members + sum(layer[k:]))
    for batch in (args.batch, 32, 1):
        obs = torch.randn(batch, obs_dim, device=args.device)
        act = torch.randn(batch, act_dim, device=args.device)
        x = torch.randn(batch, obs_dim + act_dim, device=args.device)

        @torch.no_grad()
        def batched():
            model.predict(obs, act)

        @torch.no_grad()
        def looped():
            for _ in range(args.members):
                model._forward(x, None)

        t_b, t_l = timeit(batched, device=args.device), timeit(looped, device=args.device)
        print(f"MC-dropout predict ({args.members} samples x {batch} inputs): batched {t_b * 1e3:.2f} ms, "
              f"looped {t_l * 1e3:.2f} ms -> speed-up x{t_l / t_b:.2f} (FLOP-ratio bound x{bound:.2f})")


def bench_laplace(args, obs_dim, act_dim):
    try:
        from torchrl_bmbrl.models import SubnetLaplace
    except ImportError:
        print("subnet Laplace: not available")
        return
    n = args.transitions
    data = TensorDict(
        {
            "observation": torch.randn(n, obs_dim),
            "action": torch.rand(n, act_dim) * 2 - 1,
            ("next", "observation"): torch.randn(n, obs_dim),
        },
        [n],
    ).to(args.device)
    model = SubnetLaplace(
        obs_dim, act_dim, num_samples=args.members, hidden_sizes=(args.width,) * 4, subnet_size=args.subnet,
        device=args.device,
    )
    start = time.perf_counter()
    model.fit(data, epochs=1, batch_size=256, seed=0)
    t_fit = time.perf_counter() - start
    start = time.perf_counter()
    model.fit_posterior(data)
    t_post = time.perf_counter() - start
    obs, act = data["observation"][:128], data["action"][:128]
    with torch.no_grad():
        t_mc = timeit(lambda: model.predict(obs, act), device=args.device)
        model.predictive = "linearized"
        t_lin = timeit(lambda: model.predict_moments(obs, act), device=args.device)
    print(f"subnet Laplace ({args.subnet} weights, {n} transitions): MAP epoch + posterior {t_fit:.2f} s, "
          f"posterior (GGN + marglik + Cholesky) alone {t_post:.2f} s -> x{t_post / (t_fit - t_post):.2f} of one MAP epoch")
    print(f"subnet Laplace predictive, 128 inputs: MC ({args.members} samples) {t_mc * 1e3:.1f} ms, "
          f"linearised {t_lin * 1e3:.1f} ms -> linearised/MC x{t_lin / t_mc:.2f}")


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--members", type=int, default=32)
    parser.add_argument("--width", type=int, default=512)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--transitions", type=int, default=18_000)
    parser.add_argument("--subnet", type=int, default=1000)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--only", choices=["ensemble", "dropout", "laplace"], default=None)
    args = parser.parse_args()
    torch.manual_seed(0)
    obs_dim, act_dim = 17, 6  # HalfCheetah
    print(f"torch {torch.__version__}, device {args.device}, threads {torch.get_num_threads()}")
    for name, bench in (("ensemble", bench_ensemble), ("dropout", bench_dropout), ("laplace", bench_laplace)):
        if args.only in (None, name):
            bench(args, obs_dim, act_dim)


if __name__ == "__main__":
    main()
