"""``bmbrl calibrate``: run a calibration recipe, print its table and where its files are."""

from __future__ import annotations

import argparse
import logging
import sys
import time

from torchrl_bmbrl.configs.recipes import ConfigError
from torchrl_bmbrl.experiments.calibration.measure import run_calibration
from torchrl_bmbrl.experiments.calibration.schema import load_calibration_config
from torchrl_bmbrl.storage.run_files import RunWriteError
from torchrl_bmbrl.storage.run_lock import RunDirLockedError

logger = logging.getLogger(__name__)


def calibrate(cfg) -> str:
    """Runs the calibration of a validated ``cfg``; returns the table and the output paths."""
    start = time.perf_counter()
    result = run_calibration(cfg)
    return f"{result.table}\n\ncsv:    {result.csv_path}\nfigure: {result.figure_path}\nwall time: {time.perf_counter() - start:.0f} s"


def main(argv: list[str] | None = None) -> int:
    """``bmbrl calibrate <recipe> key=value ...``: runs, prints the table and the output paths.

    Returns:
        0 on success; 2 on a config error or an ``output_dir`` in use by another command, 1 when
        a file could not be written (a full disk); the message goes to stderr.

    Example:
        A bad override is a config error (exit status 2), reported before any work:

        >>> main(["calibration_quick", "train_size=0"])
        2

        A run at toy sizes is the example of :func:`run_calibration`.
    """
    parser = argparse.ArgumentParser(prog="bmbrl calibrate", description="AUSE, training/inference time and storage per model.")
    parser.add_argument("recipe", help="calibration_quick, calibration_paper or a YAML file")
    parser.add_argument("overrides", nargs="*", help="key=value, e.g. models.MAX.data=runs/MAX/seed0 device=cuda")
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    try:
        cfg = load_calibration_config(args.recipe, args.overrides)
        report = calibrate(cfg)
    except (ConfigError, RunDirLockedError) as err:
        print(f"bmbrl calibrate: error: {err}", file=sys.stderr)
        return 2
    except RunWriteError as err:
        print(f"bmbrl calibrate: error: {err}", file=sys.stderr)
        return 1
    print(report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
