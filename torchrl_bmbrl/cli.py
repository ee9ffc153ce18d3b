"""Command line: ``bmbrl explore|evaluate|run|config|plot|calibrate|recipes``.

Examples::

    bmbrl config LapMCEnt                      # every setting a run will use, as YAML
    bmbrl run quickstart                       # explore, evaluate, print the table, plot
    bmbrl explore MAX seed=1 device=cuda       # a paper-scale recipe with overrides
    bmbrl evaluate MAX seed=1 evaluation.steps=[2000,4000]
    bmbrl plot runs/ --out runs/returns.png
    bmbrl calibrate calibration_quick
"""

from __future__ import annotations

import argparse
import logging
import pathlib
import sys
import time

logger = logging.getLogger("torchrl_bmbrl")


def _load(args):
    from torchrl_bmbrl.trainers.config import load_config

    return load_config(args.recipe, args.overrides)


def explore(cfg):
    if cfg.exploration.mode == "model_free":
        from torchrl_bmbrl.trainers.model_free import ModelFreeTrainer

        return ModelFreeTrainer(cfg).run()
    from torchrl_bmbrl.trainers.exploration import ExplorationTrainer

    return ExplorationTrainer(cfg).run()


def evaluate(cfg):
    if cfg.exploration.mode == "model_free":
        logger.info("%s is model-free: it was evaluated while training (bmbrl explore).", cfg.method)
        from torchrl_bmbrl.trainers.results import read_rows

        return read_rows(pathlib.Path(cfg.run_dir) / "evaluation.csv")
    from torchrl_bmbrl.trainers.evaluation import EvaluationTrainer

    return EvaluationTrainer(cfg).run()


def run(cfg) -> str:
    """Explores, evaluates, plots (with the methods of ``cfg.compare`` alongside); returns the
    printed report."""
    from torchrl_bmbrl.trainers.config import comparison_configs
    from torchrl_bmbrl.trainers.results import format_table, summarize
    from torchrl_bmbrl.trainers.plotting import collect_rows, format_coverage, plot_returns

    start = time.perf_counter()
    configs = [cfg, *comparison_configs(cfg)]
    rows = []
    for c in configs:
        explore(c)
        rows += evaluate(c)
    run_dirs = [pathlib.Path(c.run_dir) for c in configs]
    run_dir = run_dirs[0]
    figure = plot_returns(collect_rows(run_dirs), run_dir / "returns.png")
    dirs = "\n".join(f"run dir: {d}  (evaluation.csv, summary.csv, exploration_metrics.csv, logs/)" for d in run_dirs)
    return (
        f"{format_table(summarize(rows), score=cfg.evaluation.score)}\n\n"
        f"{format_coverage(configs)}\n\n"
        f"{dirs}\nfigure:  {figure}\nwall time: {time.perf_counter() - start:.0f} s"
    )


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
            from torchrl_bmbrl.trainers.config import list_recipes

            print("explore / evaluate / run:\n  " + "\n  ".join(list_recipes()))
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
            cfg = _load(args)
            if cfg.threads is not None:
                import torch

                torch.set_num_threads(cfg.threads)
            if args.command == "explore":
                explore(cfg)
                print(f"buffer: {pathlib.Path(cfg.run_dir) / 'buffer'}")
            elif args.command == "evaluate":
                from torchrl_bmbrl.trainers.results import format_table, summarize

                print(format_table(summarize(evaluate(cfg)), score=cfg.evaluation.score))
            else:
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
