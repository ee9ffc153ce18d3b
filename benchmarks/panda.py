"""Control steps per second of the Panda tabletop env, against raw PyBullet stepping.

Run on one core, e.g.::

    taskset -c 0 python benchmarks/panda.py
    python benchmarks/panda.py --cpu 0 --steps 4000

It prints, all measured in the same run: the time to build the env and to reset it; the raw
physics rate of the same scene (``p.stepSimulation`` substeps per second, and that rate divided
by the 12 substeps of a control step: the ceiling for control steps); the env's control steps
per second under uniform random actions (100-step episodes, resets included) and under the
scripted controller; and the ratio of each to the ceiling (the fraction of time spent in
physics; the rest is validation, motor commands, the spring, contact checks and the state).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import pybullet as p

from torchrl_bmbrl.envs.panda import EPISODE_LENGTH, PandaTabletopEnv, ScriptedPandaController
from torchrl_bmbrl.envs.panda.env import SUBSTEPS


def raw_substeps_per_second(env: PandaTabletopEnv, substeps: int) -> float:
    env.reset(seed=0)
    env.step(np.zeros(8, dtype=np.float32))  # motors hold still, the spring is set
    client = env._client  # the benchmark's one look inside: the same world, stepped bare
    start = time.perf_counter()
    for _ in range(substeps):
        p.stepSimulation(physicsClientId=client)
    return substeps / (time.perf_counter() - start)


def env_steps_per_second(env: PandaTabletopEnv, steps: int, *, controller=None) -> float:
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1.0, 1.0, (steps, 8)).astype(np.float32)
    start = time.perf_counter()
    for t in range(steps):
        if t % EPISODE_LENGTH == 0:
            obs, _ = env.reset(seed=t)
            if controller is not None:
                controller.reset(obs)
        action = controller(obs) if controller is not None else actions[t]
        obs, *_ = env.step(action)
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000, help="control steps per measurement")
    parser.add_argument("--cpu", type=int, default=None, help="pin the process to this core")
    parser.add_argument("--repeats", type=int, default=3, help="best of this many runs")
    args = parser.parse_args()
    if args.steps < EPISODE_LENGTH or args.repeats < 1:
        parser.error(f"--steps must be >= {EPISODE_LENGTH} and --repeats >= 1")
    if args.cpu is not None:
        os.sched_setaffinity(0, {args.cpu})
    cores = sorted(os.sched_getaffinity(0))
    print(f"cores: {cores if len(cores) < 8 else f'{len(cores)} cores'}")

    start = time.perf_counter()
    env = PandaTabletopEnv()
    print(f"build: {time.perf_counter() - start:.3f} s")
    start = time.perf_counter()
    for seed in range(20):
        env.reset(seed=seed)
    print(f"reset: {(time.perf_counter() - start) / 20 * 1e3:.2f} ms")

    # Repeats interleave the three measurements, so that a busy spell of a shared machine
    # does not fall on one of them only; each keeps its best run.
    controller = ScriptedPandaController(env, task="move_block")
    raw = random_rate = scripted_rate = 0.0
    for _ in range(args.repeats):
        raw = max(raw, raw_substeps_per_second(env, args.steps * SUBSTEPS))
        random_rate = max(random_rate, env_steps_per_second(env, args.steps))
        scripted_rate = max(
            scripted_rate, env_steps_per_second(env, args.steps, controller=controller)
        )
    ceiling = raw / SUBSTEPS
    print(f"raw stepSimulation: {raw:,.0f} substeps/s = {ceiling:,.0f} control steps/s ceiling")
    print(f"env, random actions: {random_rate:,.0f} control steps/s "
          f"(ratio to ceiling {random_rate / ceiling:.2f})")
    print(f"env + scripted controller: {scripted_rate:,.0f} control steps/s "
          f"(ratio to ceiling {scripted_rate / ceiling:.2f})")
    env.close()


if __name__ == "__main__":
    main()
