"""Twenty random byte flips in the transition log of a 2000-step exploration, each repaired
with ``bmbrl repair --apply`` and resumed with the same ``bmbrl explore`` command.

Per trial (positions from a seeded generator) it writes the byte position, the record it hit,
the records kept and quarantined, the step the run resumed from, whether the resumed run has
the full step count and whether every kept transition equals the clean run's.

Usage::

    python studies/repair_trials.py --out docs/results/reliability/repair_trials.csv
    python studies/repair_trials.py --recipe quickstart --overrides exploration.mode=random
"""

from __future__ import annotations

import argparse
import pathlib
import shutil
import subprocess
import sys
import tempfile

import torch

from torchrl_bmbrl.storage.run_files import write_csv
from torchrl_bmbrl.storage.transition_log import DATA, TransitionLog


def bmbrl(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "torchrl_bmbrl.cli", *args], capture_output=True, text=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--recipe", default="quickstart")
    parser.add_argument("--overrides", nargs="*", default=["exploration.mode=random"])
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0, help="the positions' generator")
    parser.add_argument("--work", type=pathlib.Path, default=None, help="where the run dirs go (default: a temp dir)")
    parser.add_argument("--out", type=pathlib.Path, default=None)
    args = parser.parse_args()
    work = args.work or pathlib.Path(tempfile.mkdtemp(prefix="repair_trials_"))
    clean = work / "clean"
    command = ["explore", args.recipe, *args.overrides, "progress=false", "logger=none"]
    done = bmbrl(*command, f"run_dir={clean}")
    if done.returncode:
        raise SystemExit(f"the clean run failed:\n{done.stderr[-2000:]}")
    reference = TransitionLog.open(clean, repair=False)
    steps, size = len(reference), reference.record_size
    observations = reference.read()["observation"]
    generator = torch.Generator().manual_seed(args.seed)
    positions = torch.randint(0, steps * size, (args.trials,), generator=generator).tolist()
    rows = []
    for trial, position in enumerate(positions):
        run = work / f"trial{trial}"
        shutil.rmtree(run, ignore_errors=True)
        shutil.copytree(clean, run)
        data = bytearray((run / DATA).read_bytes())
        data[position] ^= 0x01 << (trial % 8)
        (run / DATA).write_bytes(bytes(data))
        repaired = bmbrl("repair", str(run), "--apply")
        kept = len(TransitionLog.open(run, repair=False))
        quarantined = steps - kept
        resumed = bmbrl(*command, f"run_dir={run}")
        log = TransitionLog.open(run, repair=False)
        rows.append({
            "trial": trial, "position": position, "record": position // size, "kept": kept, "quarantined": quarantined,
            "resumed_from": kept, "repair_rc": repaired.returncode, "explore_rc": resumed.returncode, "final_steps": len(log),
            "kept_equal": bool(torch.equal(log.read()["observation"][:kept], observations[:kept])),
        })
        print(rows[-1], flush=True)
        shutil.rmtree(run)
    print("\n| trial | byte | record | kept | quarantined | resumed from | final steps | kept = clean |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['trial']} | {r['position']} | {r['record']} | {r['kept']} | {r['quarantined']} | {r['resumed_from']} | "
              f"{r['final_steps']} | {'yes' if r['kept_equal'] else 'NO'} |")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        write_csv(args.out, rows, fields=list(rows[0]))


if __name__ == "__main__":
    main()
