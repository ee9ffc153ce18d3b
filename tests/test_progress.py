"""Progress: a live bar on a terminal, a few log lines anywhere else (storage/loggers.py)."""

import io
import logging
import sys

import pytest
from tqdm import tqdm

from torchrl_bmbrl.storage.loggers import LoggedProgress, draws_live, follow_trainer, progress_bar


class Terminal(io.StringIO):
    def isatty(self):
        return True


def _captured(monkeypatch):
    """sys.stderr replaced by a non-terminal buffer that the library's log lines also go to
    (what `bmbrl ... > log 2>&1` gets): everything a loop writes lands in it."""
    stream = io.StringIO()
    monkeypatch.setattr(sys, "stderr", stream)
    handler = logging.StreamHandler(stream)
    log, level = logging.getLogger("torchrl_bmbrl"), logging.getLogger("torchrl_bmbrl").level
    log.setLevel(logging.INFO)  # setLevel, not the attribute: it clears the loggers' cached levels
    log.addHandler(handler)

    def detach():
        log.removeHandler(handler)
        log.setLevel(level)

    return stream, detach


def test_the_stream_decides_a_bar_or_log_lines():
    assert draws_live(Terminal()) and not draws_live(io.StringIO())
    closed = io.StringIO()
    closed.close()
    assert not draws_live(closed) and not draws_live(object())
    assert isinstance(progress_bar(total=5, stream=io.StringIO()), LoggedProgress)
    bar = progress_bar(total=5, stream=Terminal())
    assert isinstance(bar, tqdm) and not bar.disable
    bar.close()
    # progress=false: silent on either stream.
    for stream in (io.StringIO(), Terminal()):
        silent = progress_bar(total=5, enabled=False, stream=stream)
        assert isinstance(silent, tqdm) and silent.disable


def test_logged_progress_writes_a_line_per_tenth_and_one_at_the_end(caplog):
    clock = iter(range(10_000)).__next__  # a second per call: the minute rule never fires first
    progress = LoggedProgress(total=1000, desc="explore", clock=lambda: clock() / 100, every_s=60)
    with caplog.at_level(logging.INFO, logger="torchrl_bmbrl"):
        for _ in range(1000):
            progress.update(1)
        progress.close()  # nothing moved since the last line: no line
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 10
    assert lines[0].startswith("explore: 100/1000 (10%), 00:01 elapsed, ") and lines[-1].startswith("explore: 1000/1000 (100%)")
    assert lines[-1].endswith(", 00:00 left")


def test_logged_progress_shows_a_slow_loop_is_alive_and_where_it_stopped(caplog):
    now = [0.0]
    progress = LoggedProgress(total=1000, initial=200, desc="evaluate", clock=lambda: now[0], every_s=60)
    with caplog.at_level(logging.INFO, logger="torchrl_bmbrl"):
        for _ in range(33):  # 33 items, 10 s each: under a tenth, but a line a minute
            now[0] += 10
            progress.update(1)
        progress.close()  # stopped at 233 of 1000, 30 s after the last line
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 6
    assert lines[0] == "evaluate: 206/1000 (21%), 01:00 elapsed, 2:12:20 left"
    assert lines[-1].startswith("evaluate: 233/1000 (23%), 05:30 elapsed")
    with pytest.raises(ValueError, match="every_fraction=0"):
        LoggedProgress(total=10, every_fraction=0)


def test_a_trainer_into_a_file_writes_a_dozen_lines_not_a_redraw_per_step(monkeypatch):
    # A real TorchRL Trainer of 300 one-frame batches, as the exploration trainer runs: its
    # own bar, into a file, redrew on every batch.
    from torchrl.collectors import Collector
    from torchrl.envs import GymEnv
    from torchrl.trainers import Trainer

    stream, detach = _captured(monkeypatch)
    try:
        env = GymEnv("Pendulum-v1")
        env.set_seed(0)
        collector = Collector(env, None, frames_per_batch=1, total_frames=300)
        trainer = Trainer(collector=collector, total_frames=300, frame_skip=1, optim_steps_per_batch=0, loss_module=None,
                          progress_bar=False, auto_log_optim_steps=False)
        follow_trainer(trainer, desc="explore")
        trainer.train()
    finally:
        detach()
    text = stream.getvalue()
    lines = [line for line in text.splitlines() if line.startswith("explore: ")]
    assert "\r" not in text and len(lines) == 10 and lines[-1].startswith("explore: 300/300 (100%)")
    assert len(text.encode()) < 1000


def test_follow_trainer_with_progress_off_registers_nothing():
    class Toy:
        def register_op(self, dest, op):
            raise AssertionError(dest)

    follow_trainer(Toy(), desc="toy", enabled=False)
