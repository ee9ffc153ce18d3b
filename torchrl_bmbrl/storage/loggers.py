"""Metric loggers (TorchRL's) and progress bars for the pipelines."""

from __future__ import annotations

import logging
import pathlib

from tqdm.auto import tqdm

from torchrl_bmbrl.storage.run_files import writing

logger = logging.getLogger(__name__)


class NullLogger:
    """Drops every metric and video (``logger=none``)."""

    def log_scalar(self, name, value, step=None):
        pass

    def log_video(self, name, video, step=None, **kwargs):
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
    return ReportingLogger(metrics, run_dir / "logs" / experiment, csv=backend == "csv", video_dir=run_dir / "videos")


class ReportingLogger:
    """A TorchRL logger whose failed writes (a full disk) are a
    :class:`~torchrl_bmbrl.storage.run_files.RunWriteError` naming the file.

    Videos (``log_video``, e.g. from TorchRL's :class:`~torchrl.record.VideoRecorder`) go to the
    backend's own video log (tensorboard, wandb); with the CSV backend, whose mp4 writer needs
    torchcodec and FFmpeg, to ``<video_dir>/<name>.gif`` (:func:`write_gif`).
    """

    def __init__(self, inner, folder: pathlib.Path, *, csv: bool, video_dir: pathlib.Path | None = None):
        self.inner, self.folder, self.csv = inner, folder, csv
        self.video_dir = video_dir if video_dir is not None else folder / "videos"

    def log_scalar(self, name, value, step=None):
        with writing(self.folder / "scalars" / f"{name}.csv" if self.csv else self.folder):
            self.inner.log_scalar(name, value, step)

    def client(self):
        # What TorchRL's VideoRecorder calls to find the logger it writes to: this one, not the inner.
        return self

    def log_video(self, name, video, step=None, fps: int = 10, **kwargs):
        if not self.csv:
            self.inner.log_video(name, video, step=step, fps=fps, **kwargs)
            return
        path = self.video_dir / f"{name}.gif"
        with writing(path):
            write_gif(path, video, fps=fps)

    def __getattr__(self, name):
        return getattr(self.inner, name)


def progress_bar(*, total: int, initial: int = 0, desc: str = "", enabled: bool = True):
    """A tqdm bar (disabled when ``enabled`` is False or nothing is left to do)."""
    return tqdm(total=total, initial=initial, desc=desc, disable=not enabled, dynamic_ncols=True, leave=False)


def write_gif(path: pathlib.Path, video, *, fps: int = 10) -> pathlib.Path:
    """Writes frames ``[(1,) T, C, H, W]`` or ``[T, H, W, C]`` (uint8) as a looping GIF with Pillow.

    Example:
        >>> import tempfile, torch
        >>> frames = torch.zeros(4, 3, 8, 8, dtype=torch.uint8)
        >>> write_gif(pathlib.Path(tempfile.mkdtemp()) / "clip.gif", frames).suffix
        '.gif'
    """
    from PIL import Image

    frames = video[0] if video.dim() == 5 else video
    if frames.shape[1] in (1, 3) and frames.shape[-1] not in (1, 3):
        frames = frames.permute(0, 2, 3, 1)  # [T, H, W, C]
    frames = frames.to("cpu").numpy()
    if frames.shape[-1] == 1:
        frames = frames.repeat(3, -1)
    images = [Image.fromarray(frame) for frame in frames]
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    images[0].save(path, save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0)
    return path
