"""One re-plan cycle at the paper's sizes: time split, achieved GFLOP/s, bf16 and Adam variants.

Run: ``python benchmarks/replan.py [--device cpu|cuda] [--data 1280] [--steps 8] [--updates 8]``
(about 2 minutes on 2 CPU cores; ``--model laplace`` for the LapMCEnt model).

A paper re-plan (MAX's HalfCheetah sizes) is a refit of a 32-member 4 × 512 ensemble (50
epochs, batch 256 per member), 2500 imagined steps of 128 actors with the JRD utility, and 2600
SAC updates at batch 4096 (256 × 256 networks). Episode counts are reduced here; per-part costs
are measured on the real sizes and scaled to a full re-plan.

Prints, each figure against a baseline measured in the same run:

1. the time split of a re-plan, and for each part the achieved GFLOP/s (FLOPs counted from the
   matmul shapes with ``torch.utils.flop_counter``'s formulas) against a plain fp32 matmul of the part's
   dominant shape (target: at least 60%);
2. ``precision: bf16`` against fp32 for imagination and SAC (target: a re-plan at least 1.6×
   faster), with the CPU's bf16 capability (AMX / AVX512-BF16) that decides it;
3. the model-fit epoch with PyTorch's default for-loop Adam, foreach and fused (ours), against a
   MAX-style stacked ``baddbmm`` ensemble trained with default Adam (target: ours at 0.85× or less).
"""

from __future__ import annotations

import argparse
import math
import pathlib
import statistics
import time

import torch
from tensordict import TensorDict
from torch import nn
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils.flop_counter import flop_registry
from torchrl.data import Bounded
from torchrl.envs import Compose, StepCounter, TransformedEnv
from torchrl.envs.utils import step_mdp

import torchrl_bmbrl.objectives.optim as optim
from torchrl_bmbrl.agents.sac import SACConfig, make_sac
from torchrl_bmbrl.envs.bayesian_model_env import BayesianModelEnv
from torchrl_bmbrl.models import DeepEnsemble
from torchrl_bmbrl.models.laplace import SubnetLaplace
from torchrl_bmbrl.utilities import UtilityReward, make_utility

OBS, ACT = 17, 6  # HalfCheetah
PAPER = dict(epochs=50, imagined_steps=2500, updates=2600, replans=790, final_data=20_000, warmup=256)
# Evaluation at 10 checkpoints (2000, 4000, ... 20000 transitions): a 200-epoch ensemble fit, then
# per task (2) and real episode (3) a task policy of 250 × 100 imagined steps and as many updates.
EVALUATION = dict(points=10, epochs=200, mean_data=11_000, policies=6, steps=25_000, updates=25_100)


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def timeit(fn, device, *, repeats=3, warmup=1) -> float:
    """Median seconds of ``fn()``."""
    for _ in range(warmup):
        fn()
    sync(device)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        sync(device)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


class CountFlops(TorchDispatchMode):
    """FLOPs of every matmul-type kernel run inside, from its operand shapes (PyTorch's own
    formulas; ``FlopCounterMode`` itself trips over TensorDict modules in its module tracker)."""

    def __init__(self):
        super().__init__()
        self.total = 0
        self.ops = 0  # ATen ops run: about the kernel launches of a GPU step

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        out = func(*args, **kwargs)
        if func._overloadpacket not in VIEW_OPS:
            self.ops += 1
        formula = flop_registry.get(func._overloadpacket)
        if formula is not None:
            self.total += formula(*args, **kwargs, out_val=out)
        return out


VIEW_OPS = {torch.ops.aten.view, torch.ops.aten._unsafe_view, torch.ops.aten.t, torch.ops.aten.transpose,
            torch.ops.aten.expand, torch.ops.aten.unsqueeze, torch.ops.aten.squeeze, torch.ops.aten.select,
            torch.ops.aten.slice, torch.ops.aten.permute, torch.ops.aten.split, torch.ops.aten.detach,
            torch.ops.aten.alias, torch.ops.aten.reshape, torch.ops.aten._reshape_alias}
OPS: dict[str, int] = {}


def count_flops(fn, name: str | None = None) -> int:
    with CountFlops() as counter:
        fn()
    if name is not None:
        OPS[name] = counter.ops
    return counter.total


def matmul_rate(shape_a, shape_b, device, dtype=torch.float32) -> float:
    """GFLOP/s of a plain (batched) matmul ``a @ b``."""
    a, b = torch.randn(shape_a, device=device, dtype=dtype), torch.randn(shape_b, device=device, dtype=dtype)
    flops = 2 * math.prod(shape_a) * shape_b[-1]
    return flops / timeit(lambda: a @ b, device, repeats=5) / 1e9


def bf16_capability() -> str:
    if not torch.cuda.is_available():
        flags = ""
        cpuinfo = pathlib.Path("/proc/cpuinfo")
        if cpuinfo.exists():
            flags = next((line for line in cpuinfo.read_text().splitlines() if line.startswith("flags")), "")
        found = [f for f in ("amx_bf16", "avx512_bf16") if f in flags.split()]
        return f"CPU bf16 instructions: {found or 'none (bf16 is emulated through fp32)'}"
    return f"GPU: {torch.cuda.get_device_name()}"


class MaxStyleEnsemble(nn.Module):
    """The baseline: MAX's ensemble layout (stacked ``(E, in, out)`` weights, ``baddbmm``,
    swish, soft-bounded log-variance), trained with PyTorch's default Adam."""

    def __init__(self, d_in, d_out, hidden, depth, members, device):
        super().__init__()
        sizes = [d_in] + [hidden] * depth + [2 * d_out]
        self.weights = nn.ParameterList(
            nn.Parameter(torch.randn(members, i, o, device=device) / math.sqrt(i)) for i, o in zip(sizes[:-1], sizes[1:])
        )
        self.biases = nn.ParameterList(nn.Parameter(torch.zeros(members, 1, o, device=device)) for o in sizes[1:])
        self.d_out = d_out
        self.max_logvar, self.min_logvar = -1.0, -5.0

    def loss(self, x, t):
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            x = torch.baddbmm(b, x, w)
            if i < len(self.weights) - 1:
                x = x * torch.sigmoid(x)
        mean, logvar = x.split(self.d_out, -1)
        logvar = self.max_logvar - nn.functional.softplus(self.max_logvar - logvar)
        logvar = self.min_logvar + nn.functional.softplus(logvar - self.min_logvar)
        return (((mean - t) ** 2) * torch.exp(-logvar) + logvar).mean()


def max_style_epoch(x, t, args, device) -> float:
    model = MaxStyleEnsemble(x.shape[-1], t.shape[-1], args.width, args.depth, args.members, device)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    n = x.shape[0]
    order = torch.stack([torch.randperm(n, device=device) for _ in range(args.members)])

    def epoch():
        for start in range(0, n, 256):
            idx = order[:, start : start + 256]
            loss = model.loss(x[idx], t[idx])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()

    return timeit(epoch, device)


def our_epoch(model, data, device, implementation) -> float:
    """One fit epoch with ``implementation`` Adam: ``fit(1 + 2 epochs) − fit(1 epoch)``, halved."""
    original = optim.make_adam

    def patched(params, **kwargs):
        return original(params, **kwargs, implementation=implementation)

    optim.make_adam = patched
    try:
        one = timeit(lambda: model.fit(data, epochs=1, batch_size=256, seed=0), device, repeats=1)
        three = timeit(lambda: model.fit(data, epochs=3, batch_size=256, seed=0), device, repeats=1, warmup=0)
    finally:
        optim.make_adam = original
    return (three - one) / 2


def make_model(args, device):
    if args.model == "laplace":
        return SubnetLaplace(OBS, ACT, num_samples=args.members, hidden_sizes=(args.width,) * args.depth, subnet_size=1000, device=device)
    return DeepEnsemble(OBS, ACT, num_members=args.members, hidden_sizes=(args.width,) * args.depth, device=device)


def report(name, seconds, flops, reference):
    rate = flops / seconds / 1e9
    ok = "ok" if rate >= 0.6 * reference else "MISSED"
    print(f"  {name:<34} {seconds * 1e3:9.1f} ms  {flops / 1e9:8.2f} GFLOP  {rate:7.1f} GFLOP/s  "
          f"matmul {reference:7.1f} GFLOP/s  -> {rate / reference:5.2f} of it (target >= 0.60: {ok})")
    return rate / reference


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--model", choices=("ensemble", "laplace"), default="ensemble")
    parser.add_argument("--members", type=int, default=32)
    parser.add_argument("--width", type=int, default=512)
    parser.add_argument("--depth", type=int, default=4)
    parser.add_argument("--actors", type=int, default=128)
    parser.add_argument("--sac-batch", type=int, default=4096)
    parser.add_argument("--sac-width", type=int, default=256)
    parser.add_argument("--data", type=int, default=1280, help="transitions the fit epoch runs over")
    parser.add_argument("--steps", type=int, default=8, help="imagined steps timed per precision")
    parser.add_argument("--updates", type=int, default=8, help="SAC updates timed per precision")
    args = parser.parse_args()
    device = torch.device(args.device)
    torch.manual_seed(0)
    print(f"device {device}, torch {torch.__version__}, threads {torch.get_num_threads()}; {bf16_capability()}")
    print(f"model: {args.model} {args.members} x {args.depth}x{args.width}; {args.actors} imagined actors; "
          f"SAC batch {args.sac_batch}, {args.sac_width}x{args.sac_width}")

    # Data: a smooth random dynamics, so the fit and the predictions are not degenerate.
    n = args.data
    obs = torch.randn(n, OBS, device=device)
    act = torch.rand(n, ACT, device=device) * 2 - 1
    data = TensorDict({"observation": obs, "action": act,
                       ("next", "observation"): obs + 0.1 * torch.tanh(obs[:, :1] * act.sum(-1, keepdim=True))}, [n])
    batches = math.ceil(n / 256)

    # --- 1. time split and GFLOP/s ----------------------------------------------------
    model = make_model(args, device)
    # One epoch's FLOPs: a fit of 2 epochs minus a fit of 1 on one batch (what a fit does once,
    # e.g. a Laplace posterior, cancels), times the batches of an epoch.
    one_batch = data[:256]
    fit_flops = batches * (count_flops(lambda: model.fit(one_batch, epochs=2, batch_size=256, seed=0), "fit 2")
                           - count_flops(lambda: model.fit(one_batch, epochs=1, batch_size=256, seed=0), "fit 1"))
    OPS["fit batch"] = OPS.pop("fit 2") - OPS.pop("fit 1")
    epoch = our_epoch(model, data, device, None)
    ref_fit = matmul_rate((args.members, 256, args.width), (args.members, args.width, args.width), device)

    spec = Bounded(-torch.ones(ACT, device=device), torch.ones(ACT, device=device), shape=(ACT,), device=device)

    def imagined_env(precision):
        env = BayesianModelEnv(model, obs, batch_size=args.actors, propagation="ts1", device=device, seed=0, precision=precision)
        return TransformedEnv(env, Compose(StepCounter(50), UtilityReward(make_utility("jrd", decay=0.1))))

    def imagination(precision):
        env = imagined_env(precision)
        td = env.reset()
        action = spec.rand((args.actors,))

        def one_step():
            nonlocal td
            td["action"] = action
            td = step_mdp(env.step(td))

        flops = count_flops(one_step, "imagined step")
        return timeit(lambda: [one_step() for _ in range(args.steps)], device) / args.steps, flops

    ref_img = matmul_rate((args.members, args.actors, args.width), (args.members, args.width, args.width), device)

    def sac(precision):
        agent = make_sac(OBS, spec, config=SACConfig(hidden_sizes=[args.sac_width] * 2, batch_size=args.sac_batch,
                                                     replay_capacity=args.sac_batch), device=device, precision=precision)
        b = args.sac_batch
        batch = TensorDict({
            "observation": torch.randn(b, OBS, device=device), "action": spec.rand((b,)),
            ("next", "observation"): torch.randn(b, OBS, device=device), ("next", "reward"): torch.randn(b, 1, device=device),
            ("next", "done"): torch.zeros(b, 1, dtype=torch.bool, device=device),
            ("next", "terminated"): torch.zeros(b, 1, dtype=torch.bool, device=device)}, [b], device=device)
        flops = count_flops(lambda: agent.update(batch), "SAC update")
        return timeit(lambda: [agent.update(batch) for _ in range(args.updates)], device) / args.updates, flops

    ref_sac = matmul_rate((args.sac_batch, args.sac_width), (args.sac_width, args.sac_width), device)
    t_img, f_img = imagination("fp32")
    # The step's parts: the model's forward (compute-bound) and the JRD utility on its output
    # (pairwise over members, elementwise: memory-bound).
    inputs = TensorDict({"observation": obs[: args.actors], "action": spec.rand((args.actors,))}, [args.actors])
    with torch.no_grad():
        t_fwd = timeit(lambda: model(inputs.clone()), device)
        f_fwd = count_flops(lambda: model(inputs.clone()))
        jrd, predicted = make_utility("jrd", decay=0.1), model(inputs.clone())
        t_jrd = timeit(lambda: jrd(predicted.clone()), device)
    t_sac, f_sac = sac("fp32")

    print("\n1. one paper re-plan, per-part cost (fp32) vs a plain fp32 matmul of the part's shape, same run")
    report(f"model fit epoch ({n} transitions)", epoch, fit_flops, ref_fit)
    report(f"imagined step + JRD ({args.actors} actors)", t_img, f_img, ref_img)
    report("  of which the model's forward", t_fwd, f_fwd, ref_img)
    print(f"  {'  of which the JRD utility':<34} {t_jrd * 1e3:9.1f} ms  (memory-bound: {args.members}² member pairs "
          f"per actor, no matmul); the rest (sampling, TorchRL step) {(t_img - t_fwd - t_jrd) * 1e3:.1f} ms")
    report(f"SAC update (batch {args.sac_batch})", t_sac, f_sac, ref_sac)
    mean_data = (PAPER["warmup"] + PAPER["final_data"]) / 2
    parts = {
        f"refit, {PAPER['epochs']} epochs at the run's mean {mean_data:.0f} transitions": PAPER["epochs"] * epoch * mean_data / n,
        f"{PAPER['imagined_steps']} imagined steps": PAPER["imagined_steps"] * t_img,
        f"{PAPER['updates']} SAC updates": PAPER["updates"] * t_sac,
    }
    total = sum(parts.values())
    print(f"  a paper re-plan at these rates: {total:.0f} s")
    for name, seconds in parts.items():
        print(f"    {name:<52} {seconds:8.0f} s  {100 * seconds / total:5.1f}%")
    print(f"  a paper run ({PAPER['replans']} re-plans): {total * PAPER['replans'] / 3600:.1f} h")
    # FLOP totals for wall-time estimates on other hardware (docs/benchmarks.md).
    per_transition_epoch = fit_flops / n
    ev = EVALUATION
    explore_flops = PAPER["replans"] * (PAPER["epochs"] * mean_data * per_transition_epoch
                                        + PAPER["imagined_steps"] * f_img + PAPER["updates"] * f_sac)
    evaluation_flops = ev["points"] * (ev["epochs"] * ev["mean_data"] * per_transition_epoch
                                       + ev["policies"] * (ev["steps"] * f_img + ev["updates"] * f_sac))
    print(f"  FLOPs: fit {per_transition_epoch / 1e6:.1f} MFLOP per transition-epoch, imagined step {f_img / 1e9:.2f} GFLOP, "
          f"SAC update {f_sac / 1e9:.2f} GFLOP; a paper run's exploration {explore_flops / 1e15:.1f} PFLOP, "
          f"its evaluation {evaluation_flops / 1e15:.1f} PFLOP")
    print(f"  ATen ops (about the kernel launches on a GPU): fit batch {OPS['fit batch']}, "
          f"imagined step {OPS['imagined step']}, SAC update {OPS['SAC update']}")
    eval_seconds = ev["points"] * (ev["epochs"] * epoch * ev["mean_data"] / n + ev["policies"] * (ev["steps"] * t_img + ev["updates"] * t_sac))
    print(f"  the evaluation at these rates: {eval_seconds / 3600:.1f} h")

    # --- 2. bf16 --------------------------------------------------------------------
    t_img16, _ = imagination("bf16")
    t_sac16, _ = sac("bf16")
    fp32_policy = PAPER["imagined_steps"] * t_img + PAPER["updates"] * t_sac
    bf16_policy = PAPER["imagined_steps"] * t_img16 + PAPER["updates"] * t_sac16
    fp32_replan = parts_total = total
    bf16_replan = parts_total - fp32_policy + bf16_policy  # the fit stays fp32
    print(f"\n2. precision bf16 vs fp32 (same run): imagined step {t_img * 1e3:.1f} -> {t_img16 * 1e3:.1f} ms "
          f"(x{t_img / t_img16:.2f}), SAC update {t_sac * 1e3:.1f} -> {t_sac16 * 1e3:.1f} ms (x{t_sac / t_sac16:.2f})")
    print(f"  paper re-plan (fit in fp32): {fp32_replan:.0f} -> {bf16_replan:.0f} s: x{fp32_replan / bf16_replan:.2f} "
          f"(target >= 1.6: {'ok' if fp32_replan / bf16_replan >= 1.6 else 'MISSED'}); {bf16_capability()}")

    # --- 3. Adam implementations vs a MAX-style ensemble ------------------------------
    x = torch.randn(n, OBS + ACT, device=device)
    t = torch.randn(n, OBS, device=device)
    if args.model == "ensemble":
        # Interleaved rounds, so that a drift of the machine's speed hits both sides alike.
        epochs = {"MAX-style": [], "single": [], "foreach": [], "fused": []}
        for round_ in range(2):
            for name in epochs if round_ == 0 else ("MAX-style", "fused"):
                seconds = max_style_epoch(x, t, args, device) if name == "MAX-style" else our_epoch(model, data, device, name)
                epochs[name].append(seconds)
        baseline = statistics.mean(epochs["MAX-style"])
        print(f"\n3. model-fit epoch ({n} transitions) vs a MAX-style baddbmm ensemble with default Adam, same run, "
              f"interleaved: {baseline:.2f} s (rounds: {', '.join(f'{v:.2f}' for v in epochs['MAX-style'])})")
        for implementation in ("single", "foreach", "fused"):
            seconds = statistics.mean(epochs[implementation])
            verdict = f" (target <= 0.85: {'ok' if seconds / baseline <= 0.85 else 'MISSED'})" if implementation == "fused" else ""
            rounds = ", ".join(f"{v:.2f}" for v in epochs[implementation])
            print(f"  ours, {implementation:<8} Adam {seconds:6.2f} s ({rounds})  -> {seconds / baseline:5.2f} x MAX-style{verdict}")

if __name__ == "__main__":
    main()
