"""One SAC update of the library against the plain-PyTorch floor (``benchmarks/references/sac.py``).

Run: ``python benchmarks/sac_update.py [--rounds 7] [--device cpu|cuda]`` (about a minute on 2
CPU cores). For each size of issue 20's table (2 × 64 at batch 256, the quickstart's; 2 × 256 at
batch 4096, the authors') and each SAC version, prints the median ms of
``make_sac(...).update(batch)`` at the library's defaults (the authors' SAC: v1, orthogonal init,
log-std range, regulariser, clip at 5) and of the reference's ``PlainSAC.update`` of the same
version, timed in interleaved rounds of the same run, and their ratio (targets: 1.3× or less at
2 × 64, 1.1× or less at 2 × 256). The reference has no gradient clipping and no regulariser;
v2 is TorchRL's ``SACLoss`` v2 (``version=2``), against the reference's v2. For v1 it also
times the plain path (``fused=False``: TorchRL's ``SACLoss`` itself) in the same rounds, so the
fast path's gain is measured on the device where it runs.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from references import sac as ref
from tensordict import TensorDict
from torchrl.data import Bounded

from torchrl_bmbrl.agents.sac import SACConfig, make_sac

OBS, ACT = 17, 6
SIZES = ((64, 256), (256, 4096))


def batch_td(n: int, device) -> TensorDict:
    g = torch.Generator().manual_seed(0)
    td = TensorDict({
        "observation": torch.randn(n, OBS, generator=g), "action": torch.rand(n, ACT, generator=g) * 2 - 1,
        ("next", "observation"): torch.randn(n, OBS, generator=g), ("next", "reward"): torch.randn(n, 1, generator=g),
        ("next", "done"): torch.zeros(n, 1, dtype=torch.bool), ("next", "terminated"): torch.zeros(n, 1, dtype=torch.bool),
    }, [n])
    return td.to(device)


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def interleaved(fns: dict, *, calls: int, rounds: int, device) -> dict[str, float]:
    """Median ms per call of each function, the rounds interleaved so that load hits all alike."""
    for fn in fns.values():
        for _ in range(3):
            fn()
    times = {name: [] for name in fns}
    for _ in range(rounds):
        for name, fn in fns.items():
            sync(device)
            start = time.perf_counter()
            for _ in range(calls):
                fn()
            sync(device)
            times[name].append((time.perf_counter() - start) / calls * 1e3)
    return {name: statistics.median(values) for name, values in times.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    device = torch.device(args.device)
    spec = Bounded(-torch.ones(ACT), torch.ones(ACT), shape=(ACT,))
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, device {device}")
    print(f"{'size':<16}{'version':>8}{'ours ms':>10}{'reference ms':>14}{'ratio':>8}  target")
    for hidden, n in SIZES:
        td = batch_td(n, device)
        s, a, r, s2, d = (x.to(device) for x in ref.random_batch(n, OBS, ACT))
        for version in (1, 2):
            torch.manual_seed(0)
            agent = make_sac(OBS, spec, config=SACConfig(hidden_sizes=[hidden, hidden], batch_size=n, version=version),
                             device=device)
            plain = ref.PlainSAC(OBS, ACT, hidden=hidden, version=version).to(device)
            calls = 20 if hidden <= 64 else 3
            fns = {"ours": lambda: agent.update(td), "reference": lambda: plain.update(s, a, r, s2, d)}
            if version == 1:
                torch.manual_seed(0)
                loss_module = make_sac(OBS, spec, config=SACConfig(hidden_sizes=[hidden, hidden], batch_size=n, fused=False),
                                       device=device)
                fns["SACLoss"] = lambda: loss_module.update(td)
            ms = interleaved(fns, calls=calls, rounds=args.rounds, device=device)
            target = 1.3 if hidden <= 64 else 1.1
            ratio = ms["ours"] / ms["reference"]
            plain_path = f"  (fused=False: {ms['SACLoss']:.2f} ms, x{ms['SACLoss'] / ms['ours']:.2f} of the default)" if "SACLoss" in ms else ""
            print(f"2x{hidden}, b {n:<6}{version:>8}{ms['ours']:>10.2f}{ms['reference']:>14.2f}{ratio:>8.2f}  "
                  f"<= {target} {'met' if ratio <= target else 'missed'}{plain_path}")


if __name__ == "__main__":
    main()
