"""Metric loggers (TorchRL's) and progress for the pipelines.

Progress is decided in one place, :func:`progress_bar`: a live tqdm bar when the stream it
would draw on is a terminal (:func:`draws_live`), and otherwise a log line now and then
(:class:`LoggedProgress`), so that ``bmbrl run quickstart > log 2>&1`` holds the run's record,
not thousands of redraws. A TorchRL :class:`~torchrl.trainers.Trainer` reports its collected
frames the same way through :func:`follow_trainer` (its own bar stays off).
"""

from __future__ import annotations

import logging
import pathlib
import sys
import time
from typing import Callable, TextIO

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


# A log line when another tenth of the loop is done, or a minute after the last one (a slow
# loop still shows it is alive): about a dozen lines a loop, whatever its length.
LOG_EVERY_FRACTION = 0.1
LOG_EVERY_S = 60.0


def draws_live(stream: TextIO | None = None) -> bool:
    """Whether progress on ``stream`` (default ``sys.stderr``, where tqdm draws) is a live bar:
    only on a terminal. A file or pipe would keep every redraw.

    Example:
        >>> import io
        >>> draws_live(io.StringIO())
        False
    """
    stream = sys.stderr if stream is None else stream
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        return False


class LoggedProgress:
    """Progress as occasional log lines: the part of tqdm's interface the pipelines use
    (``update``, ``close``, ``n``, ``total``), for output that is not a terminal.

    A line is logged when at least ``every_fraction`` of ``total`` was done since the last
    line, or ``every_s`` seconds passed since it (and something was done), and when the loop
    completes; :meth:`close` logs where an unfinished loop stopped.

    Args:
        total: the loop's length.
        initial: what was done before (a resumed run).
        desc: what the loop is, the start of each line.
        every_fraction: a line per this fraction of ``total``.
        every_s: and at least one per this many seconds of progress.
        clock: seconds, monotonic (a test's fake clock).
        log: the logger the lines go to.

    Example:
        >>> progress = LoggedProgress(total=50, desc="explore")
        >>> for _ in range(50):
        ...     progress.update(1)  # logs at 5, 10, ..., 50 done
        >>> progress.close()
    """

    def __init__(self, *, total: int, initial: int = 0, desc: str = "", every_fraction: float = LOG_EVERY_FRACTION,
                 every_s: float = LOG_EVERY_S, clock: Callable[[], float] = time.monotonic,
                 log: logging.Logger | None = None):
        if not 0 < every_fraction <= 1:
            raise ValueError(f"LoggedProgress: every_fraction={every_fraction!r}, expected in (0, 1].")
        self.total, self.n, self.desc = total, initial, desc
        self.every_fraction, self.every_s, self.clock = every_fraction, every_s, clock
        self.log = logger if log is None else log
        self.started = self.last_time = clock()
        self.initial = self.last_n = initial

    def update(self, n: int = 1) -> None:
        """Adds ``n`` done, and logs a line when one is due."""
        self.n += n
        now = self.clock()
        due = (self.n >= self.total > self.last_n or self.n - self.last_n >= self.every_fraction * self.total
               or (now - self.last_time >= self.every_s and self.n > self.last_n))
        if due:
            self._line(now)

    def close(self) -> None:
        """Logs where the loop stopped, if it moved since the last line."""
        if self.n > self.last_n:
            self._line(self.clock())

    def _line(self, now: float) -> None:
        elapsed = now - self.started
        done = self.n - self.initial
        left = (self.total - self.n) * elapsed / done if done > 0 and self.n < self.total else 0.0
        percent = 100.0 * self.n / self.total if self.total else 100.0
        self.log.info("%s: %d/%d (%.0f%%), %s elapsed, %s left", self.desc or "progress", self.n, self.total, percent,
                      _clock_time(elapsed), _clock_time(left))
        self.last_n, self.last_time = self.n, now


def _clock_time(seconds: float) -> str:
    minutes, secs = divmod(int(round(seconds)), 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours}:{minutes:02d}:{secs:02d}" if hours else f"{minutes:02d}:{secs:02d}"


def progress_bar(*, total: int, initial: int = 0, desc: str = "", enabled: bool = True, stream: TextIO | None = None):
    """The progress of a loop of ``total`` items: a live tqdm bar on a terminal, else a
    :class:`LoggedProgress`; a silent (disabled) bar when ``enabled`` is False (``progress=false``).

    Args:
        total: the loop's length.
        initial: what was done before (a resumed run).
        desc: what the loop is.
        enabled: whether to show progress at all.
        stream: where a bar would draw (default ``sys.stderr``); only its being a terminal matters.

    Example:
        >>> import io
        >>> type(progress_bar(total=10, desc="evaluate", stream=io.StringIO())).__name__
        'LoggedProgress'
    """
    if enabled and not draws_live(stream):
        return LoggedProgress(total=total, initial=initial, desc=desc)
    return tqdm(total=total, initial=initial, desc=desc, disable=not enabled, dynamic_ncols=True, leave=False,
                file=stream)


def follow_trainer(trainer, *, desc: str, enabled: bool = True) -> None:
    """Shows a TorchRL :class:`~torchrl.trainers.Trainer`'s collected frames with
    :func:`progress_bar`: opened when training starts, updated after each batch's steps, closed
    when it ends. Build the trainer with ``progress_bar=False``: its own bar redraws on every
    batch, whatever the stream.

    Example:
        >>> class Toy:  # what follow_trainer needs of a Trainer
        ...     total_frames, collected_frames, ops = 4, 0, {}
        ...     def register_op(self, dest, op): self.ops[dest] = op
        >>> toy = Toy()
        >>> follow_trainer(toy, desc="toy")
        >>> sorted(toy.ops)
        ['post_steps', 'setup', 'shutdown']
    """
    if not enabled:
        return
    state = {}

    def open_bar():
        state["bar"] = progress_bar(total=trainer.total_frames, initial=trainer.collected_frames, desc=desc)

    def update():
        bar = state["bar"]
        bar.update(trainer.collected_frames - bar.n)

    def close():
        state.pop("bar").close()

    trainer.register_op("setup", open_bar)
    trainer.register_op("post_steps", update)
    trainer.register_op("shutdown", close)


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
