"""An append-only, checksummed log of real transitions: the durable copy of a run's data.

Real-robot steps are the most expensive thing a run has. Every transition is appended to
``transitions.bin`` (fixed-size binary records: the fields, a step index and a CRC32) and
handed to the kernel before the next real step, so killing the process at any moment loses
at most the step in flight; ``fsync=True`` also survives a power cut, at ~1 ms a step.
A torn last record (a kill mid-write) is dropped on opening; an append that fails (a full disk)
is cut back off before the error (:class:`~torchrl_bmbrl.storage.run_files.RunWriteError`), so
the log always ends on a whole record. A corrupt record elsewhere, a missing header or a log of
another shape raises an error naming the file.

Example:
    >>> import tempfile, torch
    >>> from tensordict import TensorDict
    >>> path = tempfile.mkdtemp()
    >>> td = TensorDict({"observation": torch.zeros(3), ("next", "done"): torch.zeros(1, dtype=torch.bool)}, [])
    >>> log = TransitionLog.create(path, td, meta={"env": "toy"})
    >>> log.append(td); log.append(td)
    >>> TransitionLog.open(path).read().shape
    torch.Size([2])
"""

from __future__ import annotations

import json
import logging
import os
import pathlib
import zlib

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase

from torchrl_bmbrl.storage.run_files import register_log_lookup, write_all, write_text, writing

logger = logging.getLogger(__name__)

HEADER, DATA = "transitions.json", "transitions.bin"
_VERSION = 1


class CorruptLogError(ValueError):
    """The log cannot be read as written; the message names the file and the record."""


def _field_name(key) -> str:
    return "/".join(key) if isinstance(key, tuple) else key


def _key(name: str):
    parts = tuple(name.split("/"))
    return parts if len(parts) > 1 else parts[0]


class TransitionLog:
    """Append-only log of transitions with one fixed layout (see the module docstring).

    Build one with :meth:`create` (new run) or :meth:`open` (resume / read).

    Example:
        >>> import tempfile
        >>> path = tempfile.mkdtemp()
        >>> log = TransitionLog.create(path, TensorDict({"observation": torch.zeros(2)}, []), meta={"env": "toy"})
        >>> for k in range(3):
        ...     log.append(TensorDict({"observation": torch.full((2,), float(k))}, []))
        >>> log.close()
        >>> log = TransitionLog.open(path)  # as a resumed run does
        >>> len(log), log.meta, log.read(2)["observation"][:, 0]
        (3, {'env': 'toy'}, tensor([0., 1.]))
    """

    def __init__(self, path: pathlib.Path, fields: list[tuple[str, str, tuple[int, ...]]], meta: dict, *, fsync: bool, count: int):
        self.path = pathlib.Path(path)
        self.meta = meta
        self.fsync = fsync
        self._fields = fields
        self._payload = np.dtype([(name, np.dtype(dtype), shape) for name, dtype, shape in fields])
        self._record = np.dtype([("payload", self._payload), ("step", "<i8"), ("crc", "<u4")])
        self._count = count
        self._file = None

    # --- construction --------------------------------------------------------------
    @classmethod
    def create(cls, path, example: TensorDictBase, *, meta: dict | None = None, fsync: bool = False) -> "TransitionLog":
        """Starts a new log in folder ``path`` with the layout of one transition ``example``.

        Raises:
            FileExistsError: if ``path`` already holds a log.
        """
        path = pathlib.Path(path)
        path.mkdir(parents=True, exist_ok=True)
        if (path / HEADER).exists():
            raise FileExistsError(f"{path / HEADER} already exists: open it to resume instead.")
        log = cls(path, cls.layout(example), meta or {}, fsync=fsync, count=0)
        with writing(path / DATA):
            (path / DATA).touch()
        log.write_header()  # last: a log exists once it has a header
        return log

    @staticmethod
    def layout(example: TensorDictBase) -> list[tuple[str, str, tuple[int, ...]]]:
        """The records' fields for transitions like ``example``: ``(name, numpy dtype, shape)``, sorted by name."""
        fields = []
        for key in sorted(example.keys(include_nested=True, leaves_only=True), key=_field_name):
            value = example.get(key)
            fields.append((_field_name(key), np.dtype(_numpy_dtype(value.dtype)).str, tuple(value.shape)))
        return fields

    def write_header(self) -> None:
        """Writes the header (the records' layout and ``meta``) atomically."""
        header = {"version": _VERSION, "fields": [list(f) for f in self._fields], "meta": self.meta}
        write_text(self.path / HEADER, json.dumps(header, indent=1))

    @classmethod
    def open(cls, path, *, fsync: bool = False, repair: bool = True) -> "TransitionLog":
        """Opens an existing log, dropping a torn last record.

        Args:
            path: the folder holding the log.

        Keyword Args:
            fsync: see the module docstring.
            repair: truncate the file to its whole records (to append after a kill). With
                ``repair=False`` the file is only read, so a log that another process is still
                writing can be opened safely.

        Raises:
            FileNotFoundError: if there is no log in ``path``.
            CorruptLogError: unreadable header, or a record whose checksum or step index is wrong.
        """
        log = cls._from_header(pathlib.Path(path), fsync=fsync)
        data_path = log.path / DATA
        size = data_path.stat().st_size if data_path.exists() else 0
        whole, torn = divmod(size, log._record.itemsize)
        if torn and repair:
            logger.warning("%s: dropping a torn last record (%d stray bytes, a kill mid-write).", data_path, torn)
            with open(data_path, "r+b") as f:
                f.truncate(whole * log._record.itemsize)
        log._count = whole
        log._verify(log._records())
        return log

    @classmethod
    def _from_header(cls, path: pathlib.Path, *, fsync: bool = False) -> "TransitionLog":
        """The log of ``path`` with no records counted yet, from its header."""
        header_path = path / HEADER
        if not header_path.exists():
            raise FileNotFoundError(f"{header_path} does not exist: no transition log in {path}.")
        try:
            header = json.loads(header_path.read_text())
            fields = [(str(n), np.dtype(d).str, tuple(int(k) for k in s)) for n, d, s in header["fields"]]
            meta = header.get("meta", {})
            if not isinstance(meta, dict):
                raise TypeError(f"meta is a {type(meta).__name__}")
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as err:
            raise CorruptLogError(f"{header_path} is not a transition-log header ({err}).") from None
        for name, dtype, shape in fields:
            # Plain numbers only: an object field would make numpy read pickles.
            if np.dtype(dtype).kind not in "biuf" or any(k < 0 for k in shape):
                raise CorruptLogError(f"{header_path}: field {name!r} has dtype {dtype!r} and shape {shape}; "
                                      "a transition log holds booleans and numbers only.")
        return cls(path, fields, meta, fsync=fsync, count=0)

    # --- writing ---------------------------------------------------------------------
    def append(self, transition: TensorDictBase) -> None:
        """Appends one transition (same keys, shapes and dtypes as the example) and flushes it."""
        record = np.zeros((), self._record)
        for name, dtype, shape in self._fields:
            value = transition.get(_key(name))
            if tuple(value.shape) != shape:
                raise ValueError(f"{self.path / DATA}: field {name!r} has shape {tuple(value.shape)}, expected {shape}.")
            record["payload"][name] = value.detach().cpu().numpy()
        record["step"] = self._count
        record["crc"] = zlib.crc32(record["payload"].tobytes() + record["step"].tobytes())
        with writing(self.path / DATA):
            if self._file is None:
                self._file = os.open(self.path / DATA, os.O_WRONLY | os.O_APPEND)
            try:
                write_all(self._file, record.tobytes())
                if self.fsync:
                    os.fsync(self._file)
            except OSError:
                # A full disk may have taken part of the record: cut it off, so the log ends on
                # its last whole record and the next append (after freeing space) follows it.
                os.ftruncate(self._file, self._count * self._record.itemsize)
                raise
        self._count += 1

    def close(self) -> None:
        """Closes the file that appends write to (the next append reopens it)."""
        if self._file is not None:
            os.close(self._file)
            self._file = None

    def __del__(self):
        self.close()

    # --- reading ---------------------------------------------------------------------
    def __len__(self) -> int:
        return self._count

    def _records(self) -> np.ndarray:
        if self._count == 0:
            return np.zeros(0, self._record)
        return np.fromfile(self.path / DATA, dtype=self._record, count=self._count)

    def _verify(self, records: np.ndarray) -> None:
        found = self.first_bad(records)
        if found is not None:
            raise CorruptLogError(f"{self.path / DATA}: {found[1]}. `bmbrl repair {self.path}` says what is damaged, "
                                  "and `bmbrl repair --apply` keeps every record before it (docs/reliability.md).")

    @staticmethod
    def first_bad(records: np.ndarray, *, start: int = 0) -> tuple[int, str] | None:
        """``(index, why)`` of the first record (at position ``start + i``) whose checksum fails
        or whose step index is not its position; ``None`` when all hold."""
        steps = records["step"]
        for i, rec in enumerate(records):
            if zlib.crc32(rec["payload"].tobytes() + rec["step"].tobytes()) != rec["crc"]:
                return start + i, f"record {start + i} fails its checksum (corrupted on disk)"
            if int(steps[i]) != start + i:
                return start + i, f"record {start + i} has step index {int(steps[i])}, expected {start + i}"
        return None

    @property
    def record_size(self) -> int:
        """Bytes per record."""
        return self._record.itemsize

    @classmethod
    def inspect(cls, path) -> tuple["TransitionLog", int, tuple[int, str] | None]:
        """Opens a log read-only without raising on damaged records, for a repair.

        Returns:
            ``(log, torn_bytes, first_bad)``: the log over its whole records, the stray bytes
            of a torn tail, and :meth:`first_bad` of its records.

        Raises:
            FileNotFoundError, CorruptLogError: no log, or an unreadable header (the records'
                layout is in it).
        """
        path = pathlib.Path(path)
        log = cls._from_header(path)
        size = (path / DATA).stat().st_size if (path / DATA).exists() else 0
        whole, torn = divmod(size, log.record_size)
        log._count = whole
        return log, torn, cls.first_bad(log._records())

    def raw_records(self, start: int = 0) -> np.ndarray:
        """The whole records from position ``start`` on, as read (checksum, step and payload)."""
        return self._records()[start:]

    def restamp(self, records: np.ndarray, start: int) -> np.ndarray:
        """A copy of ``records`` numbered from ``start``, with their checksums recomputed."""
        out = records.copy()
        out["step"] = np.arange(start, start + len(out))
        for rec in out:
            rec["crc"] = zlib.crc32(rec["payload"].tobytes() + rec["step"].tobytes())
        return out

    def read(self, upto: int | None = None) -> TensorDict:
        """The first ``upto`` (default: all) transitions as a TensorDict ``[n]``, with ``step``."""
        records = self._records()[: upto if upto is not None else self._count]
        out = TensorDict({}, [len(records)])
        for name, _, _ in self._fields:
            out.set(_key(name), torch.from_numpy(np.ascontiguousarray(records["payload"][name])))
        out.set("step", torch.from_numpy(records["step"].copy()))
        return out


def _numpy_dtype(dtype: torch.dtype):
    return torch.empty((), dtype=dtype).numpy().dtype


def _find_log(path: pathlib.Path) -> tuple[pathlib.Path | None, int | None]:
    """The run dir of ``path`` (its nearest ancestor, up to a snapshot's nested folders, with a
    log) and the log's length (``None`` if unreadable)."""
    for folder in [path.parent, *path.parent.parents][:5]:
        if (folder / HEADER).exists():
            try:
                return folder, len(TransitionLog.open(folder, repair=False))
            except Exception:  # the count is for the message: never mask the write error
                return folder, None
    return None, None


register_log_lookup(_find_log)
