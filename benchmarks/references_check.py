"""The project's plain references against the maintainers' originals, in one process: time ratios and output agreement.

Run: ``python benchmarks/references_check.py --shared DIR [--rounds 5] [--threads 1] [--seeds 0 1 2]
[--episode-steps 100] [--transitions 2000 --epochs 20]``, where DIR is a folder holding ``cem_reference.py``,
``sac_reference.py`` and ``step_reference.py``: the plain-PyTorch references that the project's own
(``benchmarks/references/``) were written to replace. Nothing else in the project reads them.

For each pair it times ours and theirs in interleaved rounds (the median of each, so that load hits both
alike) and compares what they compute where it is a deterministic function of the inputs:

- ``step``: at 8 and 32 samples, our ``PlainStep`` holding their weights and normalisers, on their state and
  action batch and the same standard normals: the largest difference of the next states and of the utilities;
- ``sac``: at 2 x 64 (batch 256) and 2 x 256 (batch 4096), v1 and v2, our ``PlainSAC`` given their initial
  weights, then three updates of both on one batch, torch's seed set alike before each: the largest difference
  of any parameter or target weight afterwards;
- ``cem``: on one DeepEnsemble (8 x 2 x 128, fitted on random HalfCheetah transitions), both planners from the
  same states with generators of the same seed: the largest difference of the plans; then one real episode of
  the task per seed with each planner: the two returns.

It prints a Markdown table of the results.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import pathlib
import platform
import runpy
import statistics
import sys
import time

import torch
from references import cem, sac, step


def load(path: pathlib.Path, argv: list[str] | None = None) -> dict:
    """Runs the file at ``path`` as a script that is not ``__main__`` and returns its globals; a top-level timing
    loop runs silenced, with ``argv`` as its arguments, and leaves torch's global generator as it was."""
    if not path.exists():
        sys.exit(f"{path} not found: --shared must name a folder holding cem_reference.py, sac_reference.py and step_reference.py")
    saved, sys.argv = sys.argv, [str(path), *(argv or [])]
    try:
        with contextlib.redirect_stdout(io.StringIO()), torch.random.fork_rng():
            return runpy.run_path(str(path))
    finally:
        sys.argv = saved


def interleaved(fns: dict, *, calls: int, rounds: int) -> dict[str, float]:
    """Median ms per call of each function over ``rounds`` interleaved rounds of ``calls`` calls."""
    for fn in fns.values():
        fn()
    times = {name: [] for name in fns}
    for _ in range(rounds):
        for name, fn in fns.items():
            start = time.perf_counter()
            for _ in range(calls):
                fn()
            times[name].append((time.perf_counter() - start) / calls * 1e3)
    return {name: statistics.median(values) for name, values in times.items()}


def largest(pairs) -> float:
    return max(float((a.detach() - b.detach()).abs().max()) for a, b in pairs)


def check_step(shared: pathlib.Path, rounds: int) -> list[tuple]:
    rows = []
    for samples in (8, 32):
        theirs = load(shared / "step_reference.py", [str(samples)])
        g = theirs["step"].__globals__
        ours = step.PlainStep(samples)
        ours.layers = [(g["W1"], g["b1"]), (g["W2"], g["b2"]), (g["W3"], g["b3"])]
        ours.input_loc, ours.input_scale, ours.delta_loc, ours.delta_scale = g["mu_in"], g["sd_in"], g["mu_d"], g["sd_d"]
        s, a = g["s"], g["a"]
        their_step = torch.no_grad()(lambda: theirs["step"](s, a))
        pairs = []
        for k in range(3):
            torch.manual_seed(k)
            their_next, their_utility = their_step()
            torch.manual_seed(k)
            our_next, our_utility = ours(s, a, torch.randn(their_next.shape))
            pairs += [(our_next, their_next), (our_utility, their_utility)]
        ms = interleaved({"ours": lambda: ours(s, a), "theirs": their_step}, calls=200, rounds=rounds)
        rows.append(("step", f"{samples} samples x 2x64, 32 actors", ms, f"next state and utility: max diff {largest(pairs):.1e} (3 draws)"))
    return rows


def copy_weights(theirs, ours: sac.PlainSAC) -> None:
    """Gives ``ours`` the weights of ``theirs`` (their twin Qs: one list of w1, b1, w2, b2, w3, b3)."""
    with torch.no_grad():
        ours.actor.load_state_dict(theirs.actor.state_dict())
        for layer in range(3):
            ours.q.weights[layer].copy_(theirs.q[2 * layer])
            ours.q.biases[layer].copy_(theirs.q[2 * layer + 1])
        if ours.value is not None:
            ours.value.load_state_dict(theirs.value.state_dict())
    ours.sync_targets()


def sac_pairs(theirs, ours: sac.PlainSAC):
    mine = [*ours.actor.parameters(), *(p for layer in range(3) for p in (ours.q.weights[layer], ours.q.biases[layer]))]
    their = [*theirs.actor.parameters(), *theirs.q]
    if ours.value is not None:
        mine, their = mine + list(ours.value.parameters()), their + list(theirs.value.parameters())
    target = ours.target if ours.version == 1 else [ours.target[i // 2 + 3 * (i % 2)] for i in range(6)]  # theirs: w, b per layer
    return list(zip(mine + target, their + theirs.target))


def check_sac(shared: pathlib.Path, rounds: int) -> list[tuple]:
    module = load(shared / "sac_reference.py")
    rows = []
    for hidden, n in ((64, 256), (256, 4096)):
        data = sac.random_batch(n, 17, 6, generator=torch.Generator().manual_seed(0))
        for version in (1, 2):
            torch.manual_seed(0)
            theirs = module["PlainSAC"](17, 6, hidden=hidden, version=version)
            ours = sac.PlainSAC(17, 6, hidden=hidden, version=version)
            copy_weights(theirs, ours)
            before = largest(sac_pairs(theirs, ours))
            for k in range(3):
                torch.manual_seed(10 + k)
                theirs.update(*data)
                torch.manual_seed(10 + k)
                ours.update(*data)
            after = largest(sac_pairs(theirs, ours))
            ms = interleaved({"ours": lambda: ours.update(*data), "theirs": lambda: theirs.update(*data)},
                             calls=10 if hidden <= 64 else 2, rounds=rounds)
            rows.append(("sac", f"v{version}, 2x{hidden}, batch {n}", ms,
                         f"weights after 3 updates: max diff {after:.1e} (before: {before:.0e})"))
    return rows


def episode(planner, shift, model, task, seed: int, steps: int):
    """One real episode of ``task`` with ``planner``, its generator and the env at ``seed``: return, s per step."""
    from torchrl.envs.utils import step_mdp

    from torchrl_bmbrl.envs.real import make_env

    env = make_env(task.env_id, seed=seed, max_episode_steps=task.episode_length)
    generator = torch.Generator().manual_seed(seed)
    td, mean, total = env.reset(), torch.zeros(20, env.action_spec.shape[-1]), 0.0
    start = time.perf_counter()
    for _ in range(steps):
        mean = planner(model, td["observation"].reshape(1, -1), task.reward, mean, generator=generator)
        td["action"] = mean[0].clone()
        td = env.step(td)
        total += float(task.reward(td["observation"], td["action"], td["next", "observation"]))
        td = step_mdp(td)
        mean = shift(mean)
    return total, (time.perf_counter() - start) / steps


def check_cem(shared: pathlib.Path, rounds: int, *, seeds, steps: int, transitions: int, epochs: int) -> list[tuple]:
    from torchrl_bmbrl.envs.real import make_env
    from torchrl_bmbrl.envs.tasks import get_task
    from torchrl_bmbrl.models import DeepEnsemble

    theirs = load(shared / "cem_reference.py")
    task = get_task("halfcheetah-running")
    torch.manual_seed(0)
    env = make_env(task.env_id, seed=0, max_episode_steps=task.episode_length)
    data = env.rollout(transitions, break_when_any_done=False).reshape(-1)
    model = DeepEnsemble(data["observation"].shape[-1], data["action"].shape[-1], num_members=8, hidden_sizes=(128, 128))
    model.fit(data, epochs=epochs, seed=0)
    warm = torch.zeros(20, data["action"].shape[-1])
    pairs = []
    for k, index in enumerate((0, 777, 1555)):
        state = data["observation"][index:index + 1]
        pairs.append((cem.plan(model, state, task.reward, warm, generator=torch.Generator().manual_seed(k)),
                      theirs["plan"](model, state, task.reward, warm, generator=torch.Generator().manual_seed(k))))
    state = data["observation"][:1]
    ms = interleaved({"ours": lambda: cem.plan(model, state, task.reward, warm),
                      "theirs": lambda: theirs["plan"](model, state, task.reward, warm)}, calls=1, rounds=rounds)
    rows = [("cem", "plan: 300 x 20 x 5, 30 elites, 8 x 2x128", ms, f"plans from 3 states: max diff {largest(pairs):.1e}")]
    returns, per_step = {"ours": [], "theirs": []}, {"ours": [], "theirs": []}
    for seed in seeds:
        for name, planner, shift in (("theirs", theirs["plan"], theirs["shift"]), ("ours", cem.plan, cem.shift)):
            total, seconds = episode(planner, shift, model, task, seed, steps)
            returns[name].append(total)
            per_step[name].append(seconds * 1e3)
    scores = ", ".join(f"{o:.2f} / {t:.2f}" for o, t in zip(returns["ours"], returns["theirs"]))
    rows.append(("cem", f"{task.name}, {steps}-step real episodes, seeds {' '.join(map(str, seeds))}",
                 {name: statistics.median(v) for name, v in per_step.items()}, f"returns ours / theirs: {scores}"))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--shared", type=pathlib.Path, required=True,
                        help="a folder holding cem_reference.py, sac_reference.py and step_reference.py")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1, help="torch's threads (1: the robust choice on a busy machine)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="one real CEM episode per seed and planner")
    parser.add_argument("--episode-steps", type=int, default=100)
    parser.add_argument("--transitions", type=int, default=2000, help="random transitions the CEM's model is fitted on")
    parser.add_argument("--epochs", type=int, default=20)
    parser.add_argument("--only", nargs="+", choices=("step", "sac", "cem"), default=["step", "sac", "cem"])
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    start = time.perf_counter()
    rows = []
    if "step" in args.only:
        rows += check_step(args.shared, args.rounds)
    if "sac" in args.only:
        rows += check_sac(args.shared, args.rounds)
    if "cem" in args.only:
        rows += check_cem(args.shared, args.rounds, seeds=args.seeds, steps=args.episode_steps, transitions=args.transitions,
                          epochs=args.epochs)
    load_avg = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    print(f"torch {torch.__version__}, {torch.get_num_threads()} thread(s), {os.cpu_count()} CPUs ({platform.processor() or platform.machine()}), "
          f"load average {load_avg}; {args.rounds} interleaved rounds; {time.perf_counter() - start:.0f} s")
    print()
    print("| reference | sizes | ours ms | theirs ms | ours / theirs | outputs |")
    print("|---|---|---|---|---|---|")
    for name, sizes, ms, outputs in rows:
        print(f"| {name} | {sizes} | {ms['ours']:.2f} | {ms['theirs']:.2f} | {ms['ours'] / ms['theirs']:.2f} | {outputs} |")


if __name__ == "__main__":
    main()
