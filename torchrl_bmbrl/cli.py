"""Command line: ``bmbrl explore|evaluate|run|config|plot|calibrate|recipes``.

``explore``, ``evaluate``, ``run`` and ``calibrate`` call the entry points of the recipe scripts
(``recipes/explore.py`` ..., installed as :mod:`torchrl_bmbrl.recipes`); a recipe is a
``method/`` option, ``env=`` and ``scale=`` select those groups' options.

Examples::

    bmbrl config LapMCEnt env=panda            # every setting a run will use, as YAML
    bmbrl run quickstart                       # explore, evaluate, print the table, plot
    bmbrl explore MAX seed=1 device=cuda       # a paper-scale recipe with overrides
    bmbrl run MAX env=panda scale=cpu          # the Panda scene, at the CPU study's size
    bmbrl evaluate MAX seed=1 evaluation.steps=[2000,4000]
    bmbrl plot runs/ --out runs/returns.png
    bmbrl calibrate calibration_quick
"""

from __future__ import annotations

import argparse
import logging
import pathlib
import sys

logger = logging.getLogger("torchrl_bmbrl")


def _load(args):
    from torchrl_bmbrl.trainers.config import load_config

    return load_config(args.recipe, args.overrides)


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
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    if not args.verbose:
        # TorchRL announces every storage it allocates on stdout; keep the report readable.
        import torchrl  # noqa: F401  (it sets its logger's level on import)

        logging.getLogger("torchrl").setLevel(logging.WARNING)

    from torchrl_bmbrl.trainers.exploration import EnvironmentStepError

    try:
        if args.command == "recipes":
            from torchrl_bmbrl.trainers.config import list_options, list_recipes

            print("explore / evaluate / run:\n  " + "\n  ".join(list_recipes()))
            print("  env=" + "|".join(list_options("env")) + "   scale=" + "|".join(list_options("scale")))
            print("calibrate:\n  " + "\n  ".join(list_recipes("calibration")))
        elif args.command == "plot":
            from torchrl_bmbrl.trainers.plotting import collect_rows, plot_returns

            print(f"figure: {plot_returns(collect_rows(args.paths), args.out)}")
        elif args.command == "config":
            from torchrl_bmbrl.trainers.config import to_yaml

            print(to_yaml(_load(args)), end="")
        elif args.command == "calibrate":
            from torchrl_bmbrl.trainers.calibration import main as calibrate

            return calibrate([args.recipe, *args.overrides])
        else:
            from torchrl_bmbrl.recipes import start

            cfg = _load(args)
            start(cfg)
            if args.command == "explore":
                from torchrl_bmbrl.recipes.explore import explore

                explore(cfg)
                print(f"buffer: {pathlib.Path(cfg.run_dir) / 'buffer'}")
            elif args.command == "evaluate":
                from torchrl_bmbrl.recipes.evaluate import report

                print(report(cfg))
            else:
                from torchrl_bmbrl.recipes.run import run

                print(run(cfg))
    except (ValueError, FileNotFoundError) as err:  # bad config, data or run dir: the message says which
        print(f"bmbrl: error: {err}", file=sys.stderr)
        return 2
    except EnvironmentStepError as err:
        print(f"bmbrl: error: {err}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
