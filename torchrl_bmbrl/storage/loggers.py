"""Metric loggers (TorchRL's) and progress bars for the pipelines."""

from __future__ import annotations

import logging
import pathlib

from tqdm.auto import tqdm

from torchrl_bmbrl.storage.run_files import writing

logger = logging.getLogger(__name__)


class NullLogger:
    """Drops every metric (``logger=none``)."""

    def log_scalar(self, name, value, step=None):
        pass


def make_logger(cfg, run_dir: pathlib.Path, experiment: str):
    """A TorchRL logger writing under ``<run_dir>/logs/<experiment>``.

    ``cfg.logger`` picks the backend: ``csv`` (default, no dependency), ``tensorboard`` or
    ``wandb`` (when installed; otherwise a warning and CSV), or ``none``.
    """
    if cfg.logger == "none":
        return NullLogger()
    from torchrl.record.loggers import get_logger

    backend = cfg.logger
    try:
        metrics = get_logger(backend, logger_name=str(run_dir / "logs"), experiment_name=experiment)
    except ImportError as err:
        logger.warning("Logger %r unavailable (%s); logging to CSV instead.", backend, err)
        backend, metrics = "csv", get_logger("csv", logger_name=str(run_dir / "logs"), experiment_name=experiment)
    return ReportingLogger(metrics, run_dir / "logs" / experiment, csv=backend == "csv")


class ReportingLogger:
    """A TorchRL logger whose failed writes (a full disk) are a
    :class:`~torchrl_bmbrl.storage.run_files.RunWriteError` naming the file."""

    def __init__(self, inner, folder: pathlib.Path, *, csv: bool):
        self.inner, self.folder, self.csv = inner, folder, csv

    def log_scalar(self, name, value, step=None):
        with writing(self.folder / "scalars" / f"{name}.csv" if self.csv else self.folder):
            self.inner.log_scalar(name, value, step)

    def __getattr__(self, name):
        return getattr(self.inner, name)


def progress_bar(*, total: int, initial: int = 0, desc: str = "", enabled: bool = True):
    """A tqdm bar (disabled when ``enabled`` is False or nothing is left to do)."""
    return tqdm(total=total, initial=initial, desc=desc, disable=not enabled, dynamic_ncols=True, leave=False)
