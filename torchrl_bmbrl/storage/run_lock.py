"""One writer per run dir: the exclusive lock that a command holds while it writes the dir.

Every command that writes a run dir (``bmbrl explore``, ``evaluate``, ``run``, ``calibrate``,
each sweep cell, and the recipe scripts) holds ``<run_dir>/run.lock`` from before its first
piece of work until it exits, however it exits. A second command on the same dir stops at once
with :class:`RunDirLockedError` (``bmbrl`` exits with status 2), naming the dir and the holder:
its pid, host, start time and command.

The lock is an ``fcntl.flock`` on the open lock file, which the kernel releases when the holder's
process ends, even by ``SIGKILL``: on a local filesystem a killed run never leaves a stale
lock. The file also holds a JSON record of the holder, for the message; a clean exit empties it.
A record left by a holder that ended without releasing (a kill) is taken over with a warning
naming that holder. On a filesystem without ``flock`` (``ENOLCK``, ``ENOSYS``, ``EOPNOTSUPP``)
the record is the lock, with a warning: a record naming a live process on this host, or any
process on another host (whose liveness cannot be checked from here), is refused; one whose
process on this host is gone is taken over. ``docs/reliability.md`` says what holds on NFS and
Lustre.

Within one process the lock is re-entrant for the thread that holds it (``bmbrl run`` holds its
run dirs while it explores and evaluates each); another thread is refused like another process.

Example:
    >>> import tempfile
    >>> run_dir = tempfile.mkdtemp()
    >>> with locked_run_dir(run_dir, command="explore") as holder:
    ...     with locked_run_dir(run_dir, command="evaluate"):  # the same thread: re-entrant
    ...         pass
    ...     sorted(holder)
    ['command', 'host', 'pid', 'started', 'time']
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import errno
import fcntl
import json
import logging
import os
import pathlib
import socket
import threading
import time
from typing import Iterator

from torchrl_bmbrl.storage.run_files import write_all, writing

logger = logging.getLogger(__name__)

__all__ = ["LOCK_FILE", "RunDirLockedError", "describe_holder", "locked_run_dir"]

LOCK_FILE = "run.lock"
# flock is not available on this filesystem (Lustre mounted without flock, some NFS setups).
_NO_FLOCK = {errno.ENOLCK, errno.ENOSYS, errno.EOPNOTSUPP, errno.ENOTSUP, errno.EINVAL}


class RunDirLockedError(RuntimeError):
    """Another command (another process, or another thread of this one) is writing the run dir.

    Attributes:
        run_dir: the run dir.
        holder: the holder's record (``pid``, ``host``, ``started``, ``command``), or ``None``
            when it could not be read (a holder that is just starting).
    """

    def __init__(self, run_dir: str | pathlib.Path, holder: dict | None, *, note: str = ""):
        self.run_dir, self.holder = pathlib.Path(run_dir), holder
        super().__init__(
            f"{self.run_dir} is in use by {describe_holder(holder)}: one command at a time may write a run dir. "
            f"Wait for it to finish (or stop it), or use another run_dir.{note}"
        )

    def __reduce__(self):  # Ray sends a failed task's exception to the driver pickled
        return (type(self), (self.run_dir, self.holder))


def describe_holder(holder: dict | None) -> str:
    """``"pid 4242 on host node7 since 2026-12-17 10:58:10 UTC (bmbrl explore)"``.

    Example:
        >>> describe_holder({"pid": 4242, "host": "node7", "started": "2026-12-17 10:58:10 UTC", "command": "explore"})
        'pid 4242 on host node7 since 2026-12-17 10:58:10 UTC (bmbrl explore)'
    """
    if not holder:
        return "another process (its record is not written yet)"
    if "unreadable" in holder:
        return f"a holder whose record is unreadable ({holder['unreadable']!r})"
    return f"pid {holder.get('pid')} on host {holder.get('host')} since {holder.get('started')} (bmbrl {holder.get('command')})"


@dataclasses.dataclass
class _Held:
    fd: int
    thread: int
    record: dict


_HELD: dict[str, _Held] = {}
_GUARD = threading.Lock()


@contextlib.contextmanager
def locked_run_dir(run_dir: str | pathlib.Path, *, command: str, wait_s: float = 0.0) -> Iterator[dict]:
    """Holds the exclusive lock of ``run_dir`` (created if missing) for the ``with`` block.

    Args:
        run_dir: the run dir (or a calibration's ``output_dir``).

    Keyword Args:
        command: what the holder runs (``"explore"``, ``"sweep cell"``, ...), for the message
            another command gets.
        wait_s: keep trying this long before refusing (a sweep's retry, whose killed attempt
            may still be exiting); 0: refuse at once.

    Yields:
        The holder record written into the lock file.

    Raises:
        RunDirLockedError: another live process or thread holds it (the message names it).
        RunWriteError: the lock file could not be written (a full disk).

    Example:
        >>> import tempfile
        >>> with locked_run_dir(tempfile.mkdtemp(), command="explore") as holder:
        ...     holder["command"], holder["pid"] == os.getpid()
        ('explore', True)
    """
    run_dir = pathlib.Path(run_dir)
    key = os.path.realpath(run_dir)
    me = threading.get_ident()
    with _GUARD:
        held = _HELD.get(key)
    if held is not None:
        if held.thread != me:
            raise RunDirLockedError(run_dir, held.record, note=" (another thread of this process holds it)")
        yield held.record  # re-entrant: the outer block releases it
        return
    fd, record = _acquire(run_dir, command, wait_s)
    with _GUARD:
        _HELD[key] = _Held(fd, me, record)
    try:
        yield record
    finally:
        with _GUARD:
            _HELD.pop(key, None)
        _release(fd)


def _acquire(run_dir: pathlib.Path, command: str, wait_s: float) -> tuple[int, dict]:
    path = run_dir / LOCK_FILE
    with writing(path):
        run_dir.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)  # not inherited by subprocesses (PEP 446)
    try:
        has_flock = _flock(fd, run_dir, wait_s)
        previous = _read_record(fd)
        if previous:
            if not has_flock and _may_be_alive(previous):
                raise RunDirLockedError(
                    run_dir, previous,
                    note=f" This filesystem has no flock, so the lock is the record in {path}: delete that file "
                         "once you know its holder is gone.",
                )
            logger.warning(
                "%s: taking over the lock of %s, which ended without releasing it (killed?).%s",
                path, describe_holder(previous),
                "" if previous.get("host") in (socket.gethostname(), None) else
                " It ran on another host: this is safe only if flock on this filesystem is shared between hosts "
                "(docs/reliability.md).",
            )
        now = time.time()
        record = {"pid": os.getpid(), "host": socket.gethostname(), "command": command, "time": now,
                  "started": datetime.datetime.fromtimestamp(now, datetime.timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")}
        try:
            with writing(path):
                os.ftruncate(fd, 0)
                os.lseek(fd, 0, os.SEEK_SET)
                write_all(fd, (json.dumps(record) + "\n").encode())
        except BaseException:
            os.ftruncate(fd, 0)  # no half record for the next command to puzzle over
            raise
        if not has_flock:
            time.sleep(0.05)  # two starters at once: the last record written wins, the other refuses
            if _read_record(fd) != record:
                raise RunDirLockedError(run_dir, _read_record(fd))
        return fd, record
    except BaseException:
        os.close(fd)
        raise


def _flock(fd: int, run_dir: pathlib.Path, wait_s: float) -> bool:
    """Takes the flock; False when the filesystem has none. Raises RunDirLockedError when held."""
    deadline = time.monotonic() + wait_s
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return True
        except BlockingIOError:
            if time.monotonic() >= deadline:
                raise RunDirLockedError(run_dir, _read_record(fd)) from None
            time.sleep(0.2)
        except OSError as err:
            if err.errno not in _NO_FLOCK:
                raise
            logger.warning("%s: this filesystem does not support flock (%s); the run dir is locked by its "
                           "holder record only.", run_dir / LOCK_FILE, os.strerror(err.errno))
            return False


def _read_record(fd: int) -> dict | None:
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        raw = os.read(fd, 1 << 16)
    except OSError:
        return None
    if not raw.strip():
        return None
    try:
        record = json.loads(raw)
    except ValueError:
        record = None
    return record if isinstance(record, dict) else {"unreadable": raw[:80].decode(errors="replace")}


def _may_be_alive(record: dict) -> bool:
    """Whether the holder of ``record`` may still run: on this host, its pid exists; elsewhere, unknown (True)."""
    if record.get("host") != socket.gethostname():
        return True
    try:
        os.kill(int(record.get("pid")), 0)
    except ProcessLookupError:
        return False
    except (PermissionError, TypeError, ValueError, OverflowError):  # another user's process, or no pid
        return True
    return True


def _release(fd: int) -> None:
    try:
        os.ftruncate(fd, 0)  # a clean exit leaves no holder record behind
    except OSError:
        pass
    finally:
        os.close(fd)  # releases the flock
