"""Command line: ``bmbrl explore|evaluate|run|sweep|config|plot|calibrate|recipes|repair``.

``explore``, ``evaluate``, ``run`` and ``calibrate`` call the commands the recipe scripts call
(:mod:`torchrl_bmbrl.pipelines.commands`, :mod:`torchrl_bmbrl.experiments.calibration.command`); a recipe is a
``method/`` option, ``env=`` and ``scale=`` select those groups' options.

Examples::

    bmbrl config LapMCEnt env=panda            # every setting a run will use, as YAML
    bmbrl run quickstart                       # explore, evaluate, print the table, plot
    bmbrl explore MAX seed=1 device=cuda       # a paper-scale recipe with overrides
    bmbrl run MAX env=panda scale=cpu          # the Panda scene, at the CPU study's size
    bmbrl evaluate MAX seed=1 evaluation.steps=[2000,4000]
    bmbrl sweep LapMCEnt MAX Random --seeds 0-2 scale=cpu --jobs 2   # a grid on Ray (pip install -e .[ray])
    bmbrl plot runs/ --out runs/returns.png
    bmbrl calibrate calibration_quick
    bmbrl repair runs/MAX/seed1 --apply        # keep the whole records of a damaged run dir
"""

from __future__ import annotations

import argparse
import logging
import pathlib
import sys

logger = logging.getLogger("torchrl_bmbrl")


def _load(args):
    from torchrl_bmbrl.configs.recipes import load_config

    return load_config(args.recipe, args.overrides)


def _sweep(args) -> int:
    from torchrl_bmbrl.experiments.sweep.report import format_sweep_table
    from torchrl_bmbrl.experiments.sweep.scheduler import run_sweep
    from torchrl_bmbrl.experiments.sweep.schema import RayMissingError

    recipes = [item for item in args.items if "=" not in item]
    overrides = [item for item in args.items if "=" in item]
    try:
        result = run_sweep(
            recipes, seeds=args.seeds, overrides=overrides, sweep_dir=args.sweep_dir, address=args.address,
            num_cpus=args.num_cpus, num_gpus=args.num_gpus, jobs=args.jobs, max_retries=args.max_retries,
            progress=not args.no_progress,
        )
    except RayMissingError as err:
        print(f"bmbrl: error: {err}", file=sys.stderr)
        return 2
    if result.summary:
        print(format_sweep_table(result.summary))
    counts = {}
    for cell in result.cells:
        counts[cell["status"]] = counts.get(cell["status"], 0) + 1
    print(f"\ncells: {', '.join(f'{k} {v}' for k, v in sorted(counts.items()))}")
    for cell in result.failed:
        print(f"FAILED {cell['cell']} after {cell['attempts']} attempts: {cell['error']}")
    print(f"state:   {result.sweep_dir / 'sweep.csv'}")
    if result.summary:
        print(f"summary: {result.sweep_dir / 'summary.csv'}")
    if result.figure:
        print(f"figure:  {result.figure}")
    print(f"wall time: {result.wall_s:.0f} s")
    return 1 if result.failed else 0


def _repair(args) -> int:
    """``bmbrl repair``: the findings file by file; 1 when a file is refused (or, without
    ``--apply``, damaged), 0 when the run dir is healthy or was repaired."""
    from torchrl_bmbrl.storage.repair import check_run_dir, repair_run_dir

    findings = (repair_run_dir if args.apply else check_run_dir)(args.run_dir, salvage=args.salvage)
    for finding in findings:
        print(finding)
    statuses = {f.status for f in findings}
    if statuses <= {"ok"}:
        print(f"{args.run_dir}: healthy, nothing to repair")
        return 0
    if "damaged" in statuses:
        print(f"run `bmbrl repair {args.run_dir} --apply` to repair it (docs/reliability.md)")
    return 1 if statuses & {"damaged", "refused"} else 0


def _override_hint(extra: list[str]) -> str:
    """For ``--seed 1`` (or ``--seed=1``), the ``key=value`` spelling that was meant."""
    for i, item in enumerate(extra):
        if item.startswith("--") and len(item) > 2:
            key, _, value = item[2:].partition("=")
            if not value and i + 1 < len(extra) and not extra[i + 1].startswith("-"):
                value = extra[i + 1]
            return f" (overrides are key=value, without dashes: write {key.replace('-', '_')}={value or '...'})"
    return ""


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="bmbrl", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True)
    for name, help_ in (
        ("explore", "collect real transitions with a method preset"),
        ("evaluate", "score saved buffers on the tasks"),
        ("run", "explore, evaluate, print the table and draw the figure"),
    ):
        p = sub.add_parser(name, help=help_)
        p.add_argument("recipe", help="recipe name (bmbrl recipes) or path to a YAML file")
        p.add_argument("overrides", nargs="*", help="key=value overrides, e.g. device=cuda seed=1")
    p = sub.add_parser("sweep", help="recipes x seeds on Ray, one task per run (resumable; docs/sweeps.md)")
    p.add_argument("items", nargs="+", metavar="RECIPE|key=value", help="recipes, then key=value overrides for every run")
    p.add_argument("--seeds", default="0", help="e.g. 0-4, 0,2,5 or 0-2,7 (default: 0)")
    p.add_argument("--sweep-dir", default="runs/sweep", help="run dirs <sweep-dir>/<recipe>/seed<k>, sweep.csv, summary.csv")
    p.add_argument("--address", default=None, help="Ray cluster: auto, ray://host:10001 (default: RAY_ADDRESS, else a local Ray)")
    p.add_argument("--num-cpus", type=float, default=1, help="CPUs per run (its torch threads; default 1)")
    p.add_argument("--num-gpus", type=float, default=0, help="GPUs per run (> 0 sets device=cuda; default 0)")
    p.add_argument("--jobs", type=int, default=None, help="at most this many runs at once (default: as resources allow)")
    p.add_argument("--max-retries", type=int, default=3, help="retries of a run whose worker died (default 3)")
    p.add_argument("--no-progress", action="store_true", help="no live bar (the counts are still logged)")
    p = sub.add_parser("config", help="print the fully resolved, validated config of a recipe as YAML")
    p.add_argument("recipe", help="recipe name (bmbrl recipes) or path to a YAML file")
    p.add_argument("overrides", nargs="*", help="key=value overrides")
    p = sub.add_parser("plot", help="task return vs real steps from run dirs")
    p.add_argument("paths", nargs="+", help="run dirs (searched for evaluation.csv) or CSV files")
    p.add_argument("--out", default="returns.png")
    p = sub.add_parser("calibrate", help="AUSE, training/inference time and storage per model")
    p.add_argument("recipe")
    p.add_argument("overrides", nargs="*")
    sub.add_parser("recipes", help="list the shipped recipes")
    p = sub.add_parser("repair", help="check every file of a run dir; with --apply, keep what is whole (docs/reliability.md)")
    p.add_argument("run_dir")
    p.add_argument("--apply", action="store_true", help="repair: quarantine the damaged records, rebuild or set aside the rest")
    p.add_argument("--salvage", action="store_true", help="offer back the whole records after a damaged one, renumbered")
    # `bmbrl sweep A B --seeds 0-4 key=value`: overrides may follow the options, which argparse
    # does not take for a positional list, so the sweep collects the leftovers itself.
    args, extra = parser.parse_known_args(argv)
    if extra and (args.command != "sweep" or any(item.startswith("-") for item in extra)):
        parser.error(f"unrecognized arguments: {' '.join(extra)}{_override_hint(extra)}")
    if extra:
        args.items += extra
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    if not args.verbose:
        # TorchRL announces every storage it allocates on stdout; keep the report readable.
        import torchrl  # noqa: F401  (it sets its logger's level on import)

        logging.getLogger("torchrl").setLevel(logging.WARNING)

    from torchrl_bmbrl.pipelines.exploration import EnvironmentFaultLimitError, EnvironmentStepError
    from torchrl_bmbrl.storage.run_files import RunWriteError
    from torchrl_bmbrl.storage.run_lock import RunDirLockedError

    try:
        if args.command == "recipes":
            from torchrl_bmbrl.configs.options import list_options, list_recipes

            print("explore / evaluate / run:\n  " + "\n  ".join(list_recipes()))
            print("  env=" + "|".join(list_options("env")) + "   scale=" + "|".join(list_options("scale")))
            print("calibrate:\n  " + "\n  ".join(list_recipes("calibration")))
        elif args.command == "plot":
            from torchrl_bmbrl.experiments.figures import collect_rows, plot_returns

            print(f"figure: {plot_returns(collect_rows(args.paths), args.out)}")
        elif args.command == "sweep":
            return _sweep(args)
        elif args.command == "repair":
            return _repair(args)
        elif args.command == "config":
            from torchrl_bmbrl.configs.recipes import to_yaml

            print(to_yaml(_load(args)), end="")
        elif args.command == "calibrate":
            from torchrl_bmbrl.experiments.calibration.command import main as calibrate

            return calibrate([args.recipe, *args.overrides])
        else:
            from torchrl_bmbrl.pipelines.commands import explore, report, run, start

            cfg = _load(args)
            start(cfg)
            if args.command == "explore":
                explore(cfg)
                print(f"buffer: {pathlib.Path(cfg.run_dir) / 'buffer'}")
            elif args.command == "evaluate":
                print(report(cfg))
            else:
                print(run(cfg))
    except (ValueError, FileNotFoundError, RunDirLockedError) as err:  # bad config, data or run dir, or a dir in use
        print(f"bmbrl: error: {err}", file=sys.stderr)
        return 2
    except (EnvironmentStepError, EnvironmentFaultLimitError, RunWriteError) as err:  # the data so far is intact: rerun to resume
        print(f"bmbrl: error: {err}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
