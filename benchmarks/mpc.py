"""Time per real step of the MPC solver against the plain-PyTorch CEM reference and TorchRL's planner.

Run: ``python benchmarks/mpc.py [--transitions 2000] [--calls 3] [--candidates 300 --horizon 20
--iterations 5 --elites 30] [--particles 8 [--penalty 1 --uncertainty particles]] [--value --prior 24 --value-horizons 20 10 5]
[--members 8 --hidden 128 128] [--device cpu]`` (the CPU presets' solver: ``--candidates 500 --elites 50
--iterations 3 --particles 8 --penalty 1``)

On one HalfCheetah model (an ensemble fitted briefly on random transitions: the timing does not
depend on its quality) and one real state, times a planning call (one real step) of

- the plain-PyTorch CEM of ``benchmarks/references/cem.py``, its ``plan`` (every member predicts
  every candidate, each candidate follows one member's mean), the baseline;
- :class:`~torchrl_bmbrl.solvers.MPCPolicy` at the same candidates, horizon, iterations and
  elites with ``propagation="ts_inf"`` (each member predicts only its own particles), with
  ``--particles`` TS∞ particles per candidate (returns averaged) and with ``"ts1"`` (every
  member predicts every candidate, as the reference);
- TorchRL's :class:`~torchrl.modules.CEMPlanner` over the batch-free
  :class:`~torchrl_bmbrl.envs.BayesianModelEnv` (``torchrl_planner``, ``ts_inf``);
- with ``--value``, the particles' (and penalty's) planner with a terminal value and ``--prior``
  policy-prior candidates (``terminal_value: offline``: IQL's value and actor, here after a few
  updates, since the timing does not depend on their quality), at each of ``--value-horizons``;
- with ``--tdmpc2``, TorchRL's :class:`~torchrl.modules.planners.TdMpc2Planner` over the model
  (:func:`~torchrl_bmbrl.solvers.tdmpc2.tdmpc2_planner`: the predictive mean, the task's reward,
  IQL's value and actor) against :class:`~torchrl_bmbrl.solvers.MPCPolicy` doing the same work
  (``propagation="mean"``, MPPI, the same value, prior, candidates, elites, iterations, horizon:
  TD-MPC2's 512, 64, 6, 3 and 24 prior candidates by default, ``--tdmpc2-sizes``), its overhead
  the ratio of the two;

interleaved over ``--calls`` rounds, and prints each median and its ratio to the reference
(issue 31's target for the MPC solver: 1.3 or less).
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from references import cem
from tensordict import TensorDict

from torchrl_bmbrl.envs.real import make_env
from torchrl_bmbrl.envs.tasks import get_task
from torchrl_bmbrl.models import DeepEnsemble
from torchrl_bmbrl.solvers import MPCPolicy, OfflineSolver, iql_actor, iql_value, tdmpc2_planner, torchrl_planner


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--transitions", type=int, default=2000)
    parser.add_argument("--calls", type=int, default=3)
    parser.add_argument("--candidates", type=int, default=300)
    parser.add_argument("--horizon", type=int, default=20)
    parser.add_argument("--iterations", type=int, default=5)
    parser.add_argument("--elites", type=int, default=30)
    parser.add_argument("--particles", type=int, default=1, help="TS-inf particles per candidate (a second MPCPolicy row)")
    parser.add_argument("--penalty", type=float, default=0.0, help="a third MPCPolicy row with the particles and this penalty")
    parser.add_argument("--uncertainty", default="particles", help="the penalty's measure (members, particles, reward)")
    parser.add_argument("--value", action="store_true", help="rows with IQL's terminal value and policy prior")
    parser.add_argument("--prior", type=int, default=24, help="policy-prior candidates of the --value rows")
    parser.add_argument("--value-horizons", type=int, nargs="+", default=[20, 10, 5], help="the --value rows' horizons")
    parser.add_argument("--tdmpc2", action="store_true", help="TorchRL's TdMpc2Planner against MPCPolicy at the same work")
    parser.add_argument("--tdmpc2-sizes", type=int, nargs=5, default=[512, 64, 6, 3, 24],
                        metavar=("CANDIDATES", "ELITES", "ITERATIONS", "HORIZON", "PRIOR"), help="the --tdmpc2 rows' sizes")
    parser.add_argument("--members", type=int, default=8)
    parser.add_argument("--hidden", type=int, nargs="+", default=[128, 128])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    task = get_task("halfcheetah-running")
    torch.manual_seed(0)
    env = make_env(task.env_id, seed=0, max_episode_steps=task.episode_length)
    data = env.rollout(args.transitions, break_when_any_done=False).reshape(-1)
    model = DeepEnsemble(env.observation_spec["observation"].shape[-1], env.action_spec.shape[-1], num_members=args.members,
                         hidden_sizes=tuple(args.hidden), device=args.device)
    model.fit(data, epochs=2, seed=0)
    state = data["observation"][:1].to(args.device)
    sizes = dict(candidates=args.candidates, iterations=args.iterations, elites=args.elites)
    warm = torch.zeros(args.horizon, 6, device=args.device)
    fast = {p: MPCPolicy(model, task.reward, horizon=args.horizon, propagation=p, **sizes,
                         generator=torch.Generator(device=args.device).manual_seed(0)) for p in ("ts_inf", "ts1")}
    particles = MPCPolicy(model, task.reward, horizon=args.horizon, propagation="ts_inf", particles=args.particles, **sizes,
                          generator=torch.Generator(device=args.device).manual_seed(0))
    penalised = MPCPolicy(model, task.reward, horizon=args.horizon, propagation="ts_inf", particles=args.particles, **sizes,
                          penalty=args.penalty, uncertainty=args.uncertainty,
                          generator=torch.Generator(device=args.device).manual_seed(0)) if args.penalty else None
    valued, same_work = {}, {}
    if args.value or args.tdmpc2:
        agent = OfflineSolver(updates=5).fit(task, data=data, action_spec=env.action_spec, seed=0, device=args.device)
    for h in args.value_horizons if args.value else []:
        valued[h] = MPCPolicy(model, task.reward, horizon=h, propagation="ts_inf", particles=args.particles, **sizes,
                              penalty=args.penalty, uncertainty=args.uncertainty, discount=agent.gamma,
                              value_fn=iql_value(agent), prior_candidates=args.prior,
                              actor=iql_actor(agent, generator=torch.Generator(device=args.device).manual_seed(1)),
                              generator=torch.Generator(device=args.device).manual_seed(0))
    if args.tdmpc2:
        c, e, i, h, prior = args.tdmpc2_sizes

        def shared():  # the same options, each planner with generators of its own
            return dict(value_fn=iql_value(agent), actor=iql_actor(agent, generator=torch.Generator(device=args.device).manual_seed(1)),
                        horizon=h, candidates=c, elites=e, iterations=i, prior_candidates=prior, discount=agent.gamma,
                        temperature=0.5, generator=torch.Generator(device=args.device).manual_seed(0))

        same_work = {
            f"MPCPolicy mean, MPPI, value, {prior} prior, {c}x{h}x{i}": MPCPolicy(
                model, task.reward, propagation="mean", planner="mppi", **shared()),
            f"TorchRL TdMpc2Planner, {c}x{h}x{i}": tdmpc2_planner(model, task.reward, **shared()),
        }
    planner = torchrl_planner(model, task.reward, horizon=args.horizon, propagation="ts_inf", seed=0, **sizes)
    calls = {
        "references.cem.plan": lambda: cem.plan(model, state, task.reward, warm, **sizes),
        "MPCPolicy ts_inf": lambda: fast["ts_inf"].plan(state),
        **({f"MPCPolicy ts_inf, {args.particles} particles": lambda: particles.plan(state)} if args.particles > 1 else {}),
        **({f"  + penalty ({args.uncertainty})": lambda: penalised.plan(state)} if args.penalty else {}),
        **{f"  + value, {args.prior} prior, h={h}": (lambda p=p: p.plan(state)) for h, p in valued.items()},
        "MPCPolicy ts1": lambda: fast["ts1"].plan(state),
        "TorchRL CEMPlanner ts_inf": lambda: planner(TensorDict({"observation": state[0]}, device=args.device)),
        **{name: (lambda p=p: p(TensorDict({"observation": state[0]}, device=args.device))) for name, p in same_work.items()},
    }
    times = {name: [] for name in calls}
    for name, call in calls.items():
        call()  # warm-up
    for _ in range(args.calls):
        for name, call in calls.items():
            start = time.perf_counter()
            call()
            if args.device.startswith("cuda"):
                torch.cuda.synchronize()
            times[name].append(time.perf_counter() - start)
    base = statistics.median(times["references.cem.plan"])
    print(f"one planning call: {args.candidates} candidates x {args.horizon} steps x {args.iterations} iterations, "
          f"{args.members} x {args.hidden} ensemble, {args.threads} thread(s), {args.device}")
    for name, values in times.items():
        median = statistics.median(values)
        print(f"{name:50s} {median * 1e3:9.1f} ms   x{median / base:.2f} of the reference")
    if same_work:
        ours, theirs = (statistics.median(times[name]) for name in same_work)
        print(f"TdMpc2Planner's overhead over the library's loop at the same work: x{theirs / ours:.2f}")


if __name__ == "__main__":
    main()
