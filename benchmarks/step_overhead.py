"""Per-step overhead of the imagined env at small sizes: TorchRL machinery vs the bare forward.

Run: ``python benchmarks/step_overhead.py [recipe] [key=value ...] [--steps 200]``
(default: the quickstart's sizes; add ``device=cuda`` on a GPU).

For the recipe's exploration model, utility and imagined-env settings, prints the time per
imagined step of

- the bare forward: the model and the utility on one batch of ``num_actors`` states (what a
  hand-written loop would run), the baseline;
- the env: ``TransformedEnv.step_and_maybe_reset`` (horizon counter, utility reward,
  observation normalisation) with a fixed action batch;
- the collector: a TorchRL ``Collector`` driving the env with the SAC actor, one batch per step;
- the episode collector: :class:`~torchrl_bmbrl.collectors.ImaginedEpisodeCollector`, what the
  SAC trainer runs by default for the episode schedule (without its updates), whole episodes
  timed and divided by the horizon, with the env step's fixed actions and with the actor;

each as a ratio against the bare forward measured in the same run (target: 1.5 or less), and the
env step and the episode collector's step against the plain-PyTorch imagined step of
``benchmarks/references/step.py`` with as many samples, timed in the same interleaved rounds (issue 20's
target: 2 or less), for the eager path, with ``--compile`` for the model step compiled by ``torch.compile``, and on
CUDA for the model step replayed as a CUDA graph (``policy.cudagraphs``).
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from references.step import PlainStep
from tensordict import TensorDict
from torchrl.collectors import Collector

from torchrl_bmbrl.collectors import ImaginedEpisodeCollector
from torchrl_bmbrl.configs.factories import fit_model, make_model, make_utility_module
from torchrl_bmbrl.configs.recipes import load_config
from torchrl_bmbrl.envs.real import make_env
from torchrl_bmbrl.models.base import PredictiveMoments
from torchrl_bmbrl.trainers.in_model import make_agent, make_imagined_env

#: The plain-PyTorch step's row.
REFERENCE_STEP = "plain reference step"


def reference_step(num_samples: int):
    """The plain reference's step (``benchmarks/references/step.py``) at ``num_samples`` samples, ready to call."""
    step = PlainStep(num_samples)
    s, a = step.example_inputs()
    return lambda: step(s, a)


#: The imagined step of the trainer's default collector (:class:`ImaginedEpisodeCollector`), with
#: fixed actions as the env step has (the issue's figure against the reference), and with the actor.
EPISODE_STEP = "episode collector step"
EPISODE_STEP_WITH_ACTOR = "episode collector step (with the actor)"


def per_step(fns: dict, calls: dict[str, int], device: torch.device, repeats: int = 5) -> dict[str, float]:
    """Median seconds per call of each ``fns`` entry over ``repeats`` runs of ``calls[name]`` calls,
    the runs interleaved so that a change in machine load hits every variant alike."""
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    for fn in fns.values():
        fn()
    sync()
    times = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            start = time.perf_counter()
            for _ in range(calls[name]):
                fn()
            sync()
            times[name].append((time.perf_counter() - start) / calls[name])
    return {name: statistics.median(values) for name, values in times.items()}


def measure(cfg, model, utility, start_states, action_spec, device, steps, *, option: str) -> dict[str, float]:
    policy_cfg = cfg.exploration.policy
    policy_cfg.compile, policy_cfg.cudagraphs = option == "compile", option == "cudagraphs"
    agent = make_agent(model, action_spec, policy_cfg, device=device)
    env = make_imagined_env(model, start_states, action_spec, policy_cfg, utility=utility,
                            observation_transform=agent.observation_transform, device=device, seed=0)
    b = policy_cfg.num_actors
    obs = start_states[:b].to(device)
    action = action_spec.rand((b,)).to(device)
    model_inputs = TensorDict({"observation": obs, "action": action}, [b], device=device)
    forward = env.base_env._predict  # the env's own (eager or compiled) model forward
    pool = env.base_env._draw_pool  # and its posterior draws, made for many steps at once

    @torch.no_grad()
    def bare():
        with model.drawing_from(pool):
            pred = forward(model_inputs["observation"], model_inputs["action"])
        if policy_cfg.sampling == "moments" and not model.closed_form_moments:
            PredictiveMoments.from_samples(pred["prediction", "loc"], pred["prediction", "var"])
        return utility(pred)

    td = env.reset()
    actor = agent.policy(deterministic=False)
    acting_input = td.clone()

    @torch.no_grad()
    def act():
        return actor(acting_input.clone())

    def env_step():
        # Reset at the horizon, as a rollout does: a fixed action run past it drives the
        # imagined state (and the model's predictions) to non-finite values.
        nonlocal td
        td["action"] = action
        _, td = env.step_and_maybe_reset(td)

    # Whole episodes of the trainer's default collector, one call per episode (divided below).
    horizon = policy_cfg.horizon
    fixed = ImaginedEpisodeCollector(env, lambda td: td.set("action", action), total_frames=b * horizon * 10**6)
    with_actor = ImaginedEpisodeCollector(env, agent.policy(deterministic=False), total_frames=b * horizon * 10**6)
    fixed_episodes, actor_episodes = iter(fixed), iter(with_actor)
    collector = Collector(env, agent.policy(deterministic=False), frames_per_batch=b, total_frames=-1,
                          policy_device=device, env_device=device, storing_device=device, track_traj_ids=False,
                          trust_policy=True, auto_register_policy_transforms=False)
    batches = iter(collector)
    fns = {"bare model + utility": bare, "env step": env_step, "actor forward alone": act,
           "collector batch (with the actor)": lambda: next(batches),
           EPISODE_STEP: lambda: next(fixed_episodes), EPISODE_STEP_WITH_ACTOR: lambda: next(actor_episodes)}
    if device.type == "cpu":
        fns[REFERENCE_STEP] = reference_step(model.num_samples)
    calls = {name: max(1, steps // horizon) if name in (EPISODE_STEP, EPISODE_STEP_WITH_ACTOR) else steps for name in fns}
    out = per_step(fns, calls, device)
    for name in (EPISODE_STEP, EPISODE_STEP_WITH_ACTOR):
        out[name] /= horizon
    collector.shutdown()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recipe", nargs="?", default="quickstart")
    parser.add_argument("overrides", nargs="*")
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--compile", action="store_true", help="also measure the torch.compile'd model step")
    args = parser.parse_args()
    cfg = load_config(args.recipe, ["logger=none", "progress=false", *args.overrides])
    ex = cfg.exploration
    device = torch.device(cfg.device)
    torch.manual_seed(0)
    real = make_env(cfg.env, seed=0, max_episode_steps=ex.episode_length)
    data = real.rollout(max(ex.warmup_steps, 256), break_when_any_done=False)
    model = make_model(ex.model, data["observation"].shape[-1], data["action"].shape[-1], device=device)
    fit_model(model, data, ex.model, seed=0)
    utility = make_utility_module(ex.utility, model)
    print(f"recipe {args.recipe}: {ex.model.kind} {list(ex.model.hidden_sizes)} x{ex.model.num_samples}, "
          f"{ex.utility.name}, {ex.policy.num_actors} actors, sampling {ex.policy.sampling}, device {device}, "
          f"threads {torch.get_num_threads()}")
    options = ["eager"] + (["compile"] if args.compile else []) + (["cudagraphs"] if device.type == "cuda" else [])
    for option in options:
        start = time.perf_counter()
        times = measure(cfg, model, utility, data["observation"], real.action_spec, device, args.steps, option=option)
        label = {"eager": "eager", "compile": "torch.compile'd model step", "cudagraphs": "CUDA-graph model step"}[option]
        print(f"{label} (measured in {time.perf_counter() - start:.0f} s, compilation included):")
        base = times["bare model + utility"]
        for name, seconds in times.items():
            verdict = "ok" if seconds / base <= 1.5 else "MISSED"
            target = "" if name.startswith(("bare", "actor", "plain", "episode")) else f"  (target <= 1.5: {verdict})"
            print(f"  {name:<34} {seconds * 1e3:8.2f} ms  x{seconds / base:5.2f} of the bare forward{target}")
        if REFERENCE_STEP in times:
            for name in ("env step", EPISODE_STEP):
                ratio = times[name] / times[REFERENCE_STEP]
                print(f"  {name} against the plain reference: x{ratio:.2f} (target <= 2: {'ok' if ratio <= 2 else 'MISSED'})")
        bookkeeping = times["collector batch (with the actor)"] - times["env step"] - times["actor forward alone"]
        print(f"  the collector's own bookkeeping: {bookkeeping * 1e3:.2f} ms per batch")


if __name__ == "__main__":
    main()
