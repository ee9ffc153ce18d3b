"""Writing the files of a run dir: a file is written whole or not at all, and a failed write is one
clear error.

A resume reads what a run wrote (the transition log, ``checkpoint.pt``, ``config.yaml``,
``evaluation.csv``, the buffer snapshot), so a half-written file must never be the one it reads:

- whole files go to a temporary name beside them and are renamed over the old one
  (:func:`write_text`, :func:`write_csv`, :func:`save_tensors`; the snapshot folder of
  :func:`~torchrl_bmbrl.storage.buffers.save_buffer` likewise), so a failed write leaves the
  previous version and removes its partial copy;
- appended files (``evaluation.csv``, ``sweep_attempts.jsonl``, and the transition log itself) are
  cut back to their size before the append when it fails (:func:`append_text`).

Any ``OSError`` while writing (``ENOSPC``: the disk is full; ``EDQUOT``: a quota; ``EROFS``,
``EIO``: a lost mount), and the ``RuntimeError`` that ``torch.save`` raises instead of one
(``[enforce fail at inline_container.cc:672] . unexpected pos ...``), becomes a
:class:`RunWriteError` that names the file, says how many transitions the run's log holds
safely, and that freeing space and rerunning the command resumes.

Example:
    >>> import pathlib, tempfile
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "exploration.json"
    >>> write_text(path, '{"step": 3}')
    >>> path.read_text(), sorted(p.name for p in path.parent.iterdir())
    ('{"step": 3}', ['exploration.json'])
"""

from __future__ import annotations

import contextlib
import csv
import errno
import io
import logging
import os
import pathlib
import shutil
from typing import Callable, Iterable

logger = logging.getLogger(__name__)

__all__ = ["RunWriteError", "append_text", "replace_atomically", "save_tensors", "write_csv", "write_text", "writing"]

# What torch.save's C++ writer says when the file could not be written (a full disk among others):
# it checks its own file position after each record rather than the result of each write.
_TORCH_WRITE_FAILURES = ("inline_container", "PytorchStreamWriter", "file write failed", "unexpected pos")


class RunWriteError(OSError):
    """A file of a run could not be written; the message names it and says how to resume.

    Attributes:
        path: the file (or snapshot folder) being written.
        cause: the underlying ``OSError`` (or ``torch.save``'s ``RuntimeError``).
        logged: how many transitions the run's log holds (``None``: the dir has no log).
    """

    def __init__(self, path: str | pathlib.Path, cause: BaseException):
        self.path = pathlib.Path(path)
        self.cause = cause
        log_dir, self.logged = _find_log(self.path) if _find_log is not None else (None, None)
        if isinstance(cause, OSError) and cause.errno is not None:
            reason = os.strerror(cause.errno)
        else:
            first = (str(cause).strip().splitlines() or [""])[0]
            reason = f"{type(cause).__name__}: {first}: how torch.save reports a failed write, e.g. a full disk"
        if log_dir is None:
            safe = "No transition log is at risk"
        elif self.logged is None:
            safe = f"{log_dir / 'transitions.bin'} is unreadable; it was not changed by this failure"
        else:
            safe = f"{log_dir / 'transitions.bin'} holds {self.logged} transitions safely"
        message = (
            f"cannot write {self.path} ({reason}). {safe}, and no file a resume reads is half-written. "
            "Free space on that filesystem (or raise the quota) and rerun the same command: it resumes from there."
        )
        super().__init__(getattr(cause, "errno", None) or errno.EIO, message)
        self.message = message

    def __str__(self) -> str:
        return self.message

    def __reduce__(self):  # Ray sends a failed task's exception to the driver pickled
        return (_restore_write_error, (str(self.path), self.message, self.errno, self.logged))


def _restore_write_error(path: str, message: str, code: int, logged: int | None) -> RunWriteError:
    err = RunWriteError.__new__(RunWriteError)
    OSError.__init__(err, code, message)
    err.path, err.cause, err.logged, err.message = pathlib.Path(path), None, logged, message
    return err


#: ``find(path) -> (log_dir, count)``: the run dir of ``path`` holding a transition log and how
#: many transitions it holds (``(None, None)``: no log). The log's module builds on this one, so
#: it registers the lookup (:func:`register_log_lookup`) instead of being imported here.
_find_log: Callable[[pathlib.Path], tuple] | None = None


def register_log_lookup(find: Callable[[pathlib.Path], tuple]) -> None:
    """Sets how a :class:`RunWriteError` finds the run's log, to say how much of the run is safe."""
    global _find_log
    _find_log = find


def _is_write_failure(err: BaseException) -> bool:
    if isinstance(err, OSError):
        return True
    return isinstance(err, RuntimeError) and any(s in str(err) for s in _TORCH_WRITE_FAILURES)


@contextlib.contextmanager
def writing(path: str | pathlib.Path):
    """Turns a failure to write ``path`` inside the block into a :class:`RunWriteError` naming it.

    Example:
        >>> import errno
        >>> try:
        ...     with writing("/tmp/run/checkpoint.pt"):
        ...         raise OSError(errno.ENOSPC, "No space left on device")
        ... except RunWriteError as err:
        ...     print(str(err)[:65])
        cannot write /tmp/run/checkpoint.pt (No space left on device). No
    """
    try:
        yield
    except RunWriteError:
        raise
    except (OSError, RuntimeError) as err:
        if not _is_write_failure(err):
            raise
        raise RunWriteError(path, err) from err


def _tmp_of(path: pathlib.Path) -> pathlib.Path:
    return path.with_name(path.name + ".tmp")


def _remove(path: pathlib.Path) -> None:
    try:
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)
    except OSError:
        pass


def replace_atomically(path: str | pathlib.Path, write: Callable[[pathlib.Path], None]) -> None:
    """Writes ``path`` whole: ``write(tmp)`` fills a temporary file beside it, renamed over ``path``.

    A failure (of ``write`` or of the rename) removes the temporary file, leaves ``path`` as it
    was, and raises :class:`RunWriteError`. ``write`` may raise other errors (they pass through).

    Example:
        >>> import pathlib, tempfile
        >>> path = pathlib.Path(tempfile.mkdtemp()) / "table.txt"
        >>> replace_atomically(path, lambda tmp: tmp.write_text("ok\\n"))
        >>> path.read_text()
        'ok\\n'
    """
    path = pathlib.Path(path)
    tmp = _tmp_of(path)
    try:
        with writing(path):
            _remove(tmp)  # a leftover of a kill
            write(tmp)
            os.replace(tmp, path)
    except BaseException:
        _remove(tmp)
        raise


def write_text(path: str | pathlib.Path, text: str) -> None:
    """Writes ``text`` to ``path`` whole (see :func:`replace_atomically`)."""
    replace_atomically(path, lambda tmp: tmp.write_text(text))


def write_csv(path: str | pathlib.Path, rows: Iterable[dict], *, fields: Iterable[str], extrasaction: str = "raise") -> None:
    """Writes ``rows`` under a header of ``fields`` to the CSV at ``path``, whole.

    Example:
        >>> import pathlib, tempfile
        >>> path = pathlib.Path(tempfile.mkdtemp()) / "summary.csv"
        >>> write_csv(path, [{"step": 10, "mean": 1.5}], fields=["step", "mean"])
        >>> path.read_text().splitlines()
        ['step,mean', '10,1.5']
    """
    buffer = io.StringIO(newline="")
    writer = csv.DictWriter(buffer, fieldnames=list(fields), extrasaction=extrasaction)
    writer.writeheader()
    writer.writerows(rows)
    data = buffer.getvalue()
    replace_atomically(path, lambda tmp: tmp.write_text(data, newline=""))


def save_tensors(obj, path: str | pathlib.Path) -> None:
    """``torch.save(obj)`` to ``path``, whole; its write failures become a :class:`RunWriteError`.

    Example:
        >>> import pathlib, tempfile, torch
        >>> path = pathlib.Path(tempfile.mkdtemp()) / "checkpoint.pt"
        >>> save_tensors({"step": 3, "w": torch.ones(2)}, path)
        >>> torch.load(path, weights_only=True)["step"]
        3
    """
    import torch

    replace_atomically(path, lambda tmp: torch.save(obj, tmp))


def append_text(path: str | pathlib.Path, text: str) -> None:
    """Appends ``text`` (whole lines) to ``path`` in one write; a failed append is cut back off.

    Example:
        >>> import pathlib, tempfile
        >>> path = pathlib.Path(tempfile.mkdtemp()) / "evaluation.csv"
        >>> append_text(path, "step,return\\n"); append_text(path, "10,1.5\\n")
        >>> path.read_text().splitlines()
        ['step,return', '10,1.5']
    """
    path = pathlib.Path(path)
    with writing(path):
        fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            size = os.fstat(fd).st_size
            try:
                write_all(fd, text.encode())
            except OSError:
                os.ftruncate(fd, size)  # a full disk may have taken part of it
                raise
        finally:
            os.close(fd)


def write_all(fd: int, data: bytes) -> None:
    """``os.write`` until all of ``data`` is written (a write may take only part of it)."""
    view = memoryview(data)
    while view:
        written = os.write(fd, view)
        if written <= 0:  # pragma: no cover  (the kernel raises instead)
            raise OSError(errno.EIO, "write returned 0")
        view = view[written:]
