"""Replay-buffer snapshots as plain data: written with plain writes, read without unpickling.

A snapshot is a folder in TorchRL's ``ReplayBuffer.dumps`` layout, so TorchRL reads it too
(``TensorDictReplayBuffer(storage=LazyTensorStorage(n)).loads(path)``)::

    buffer_metadata.json          sample counters (TorchRL's)
    writer/metadata.json          the writer's cursor
    storage/storage_metadata.json {"len": n, "is_pytree": false, "metadata": {}}
    storage/meta.json             per entry: dtype and shape (tensordict's memmap layout)
    storage/<key>.memmap          the entry's raw bytes (nested entries in sub-folders)

:func:`write_snapshot` writes it with ordinary ``write`` calls: TorchRL's ``dumps`` writes its
files through memory maps, and a process that fills a memory-mapped page on a full disk dies of
``SIGBUS`` instead of getting an error (seen on a full tmpfs).

:func:`read_snapshot` reads the memmaps and the JSON files only, checked against each other
(dtypes of numbers and booleans, shapes, exact file sizes, plain entry names, regular files, no
symlinks). It never unpickles: TorchRL's ``loads`` unpickles ``prefetch.pkl`` and its
checkpointers load memmaps with ``allow_pickle=True``, so a shared snapshot could run code. A
pickle found in a snapshot is inspected without loading it (:mod:`pickletools`), and one that
would import or call anything is refused. Every refusal is an :class:`UnsafeSnapshotError`
naming the file.

Example:
    >>> import pathlib, tempfile, torch
    >>> from tensordict import TensorDict
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "buffer"
    >>> data = TensorDict({"observation": torch.arange(6.0).reshape(3, 2), ("next", "done"): torch.ones(3, 1, dtype=torch.bool)}, [3])
    >>> write_snapshot(data, path)
    >>> read_snapshot(path)["observation"][:, 0]
    tensor([0., 2., 4.])
"""

from __future__ import annotations

import json
import math
import os
import pathlib
import pickletools
import re
import stat

import torch
from tensordict import TensorDict, TensorDictBase

__all__ = ["UnsafeSnapshotError", "read_snapshot", "write_snapshot"]

STORAGE = "storage"
STORAGE_META = "storage_metadata.json"
META = "meta.json"
_TENSORDICT_CLASS, _TENSORDICT_TYPE = "tensordict:TensorDict", "<class 'tensordict._td.TensorDict'>"
_DTYPES = {str(d): d for d in (torch.bool, torch.uint8, torch.int8, torch.int16, torch.int32, torch.int64,
                               torch.float16, torch.bfloat16, torch.float32, torch.float64)}
_FORMAT_ENTRIES = {"shape", "device", "_type", "_format_version", "_class", "_names"}
_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.\-]*")
_MAX_JSON, _MAX_PICKLE, _MAX_DEPTH = 1 << 20, 1 << 20, 8
# Pickle opcodes that only build numbers, strings, bytes and containers of them. Anything else
# (GLOBAL, STACK_GLOBAL, REDUCE, BUILD, INST, OBJ, NEWOBJ, EXT*, PERSID, ...) imports or calls.
_PLAIN_OPCODES = frozenset(
    "PROTO FRAME STOP MARK POP POP_MARK DUP MEMOIZE PUT BINPUT LONG_BINPUT GET BINGET LONG_BINGET "
    "NONE NEWTRUE NEWFALSE INT BININT BININT1 BININT2 LONG LONG1 LONG4 FLOAT BINFLOAT "
    "STRING BINSTRING SHORT_BINSTRING UNICODE BINUNICODE SHORT_BINUNICODE BINUNICODE8 "
    "BINBYTES SHORT_BINBYTES BINBYTES8 EMPTY_LIST APPEND APPENDS LIST EMPTY_TUPLE TUPLE TUPLE1 "
    "TUPLE2 TUPLE3 EMPTY_DICT DICT SETITEM SETITEMS EMPTY_SET ADDITEMS FROZENSET".split()
)


class UnsafeSnapshotError(ValueError):
    """A buffer snapshot holds something other than plain data (or is malformed); the message
    names the file."""


def _refuse(path: pathlib.Path, why: str):
    raise UnsafeSnapshotError(f"{path}: {why}. A replay-buffer snapshot is read as data only; this one is refused.")


# --- writing -------------------------------------------------------------------------------
def write_snapshot(data: TensorDictBase, path: str | pathlib.Path) -> None:
    """Writes the transitions ``data`` (a TensorDict ``[n]``) as a snapshot in the new folder ``path``.

    Plain ``write`` calls only (no memory map), so a full disk raises ``OSError`` here; the caller
    writes to a temporary folder and renames it (:func:`~torchrl_bmbrl.storage.buffers.save_buffer`).

    Raises:
        FileExistsError: if ``path`` exists.
        ValueError: an entry that is not a tensor of numbers or booleans, or a batch that is not 1-D.

    Example:
        >>> import tempfile
        >>> from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
        >>> path = pathlib.Path(tempfile.mkdtemp()) / "buffer"
        >>> write_snapshot(TensorDict({"observation": torch.arange(3.0).unsqueeze(-1)}, [3]), path)
        >>> buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(3))
        >>> buffer.loads(path)  # TorchRL reads the same layout
        >>> len(buffer), buffer.storage[:3]["observation"].squeeze(-1)
        (3, tensor([0., 1., 2.]))
    """
    path = pathlib.Path(path)
    if data.batch_dims != 1:
        raise ValueError(f"A snapshot holds a TensorDict [n] of transitions; got batch size {tuple(data.batch_size)}.")
    n = data.shape[0]
    path.mkdir(parents=True)
    _write_tensordict(data, path / STORAGE)
    _write_json(path / STORAGE / STORAGE_META, {"metadata": {}, "is_pytree": False, "len": n})
    (path / "writer").mkdir()
    _write_json(path / "writer" / "metadata.json", {"cursor": n, "write_count": n})
    _write_json(path / "buffer_metadata.json",
                {"batch_size": None, "consume_after_n_samples": None, "sample_calls": 0, "sampled_items": 0})


def _write_tensordict(td: TensorDictBase, folder: pathlib.Path) -> None:
    folder.mkdir()
    meta = {}
    for key in td.keys():
        if not _NAME.fullmatch(key) or key in _FORMAT_ENTRIES:
            raise ValueError(f"Entry {key!r}: a snapshot's entry names are letters, digits, '_', '.' and '-'.")
        value = td.get(key)
        if isinstance(value, TensorDictBase):
            meta[key] = {"type": "TensorDict"}
            _write_tensordict(value, folder / key)
            continue
        if not isinstance(value, torch.Tensor) or str(value.dtype) not in _DTYPES:
            raise ValueError(f"Entry {key!r}: a snapshot holds tensors of numbers or booleans, got {type(value).__name__}.")
        value = value.detach().cpu().contiguous()
        with open(folder / f"{key}.memmap", "wb") as f:
            f.write(value.view(-1).view(torch.uint8).numpy().tobytes() if value.numel() else b"")
        meta[key] = {"device": "cpu", "shape": list(value.shape), "dtype": str(value.dtype), "is_nested": False}
    meta.update({"shape": list(td.shape), "device": "cpu", "_type": _TENSORDICT_TYPE, "_format_version": 1,
                 "_class": _TENSORDICT_CLASS})
    _write_json(folder / META, meta)


def _write_json(path: pathlib.Path, value) -> None:
    with open(path, "w") as f:
        f.write(json.dumps(value))


# --- reading -------------------------------------------------------------------------------
def read_snapshot(path: str | pathlib.Path) -> TensorDict:
    """The transitions of the snapshot in folder ``path``, as a TensorDict ``[len]`` (no pickle loaded).

    Raises:
        FileNotFoundError: ``path`` has no ``storage/storage_metadata.json``.
        UnsafeSnapshotError: naming the file: a pickle that would import or call code, a JSON
            file that is not the layout's, a memmap whose size is not its entry's, a symlink or
            special file, an entry that is not a tensor of numbers or booleans.

    Example:
        >>> import pathlib, pickle, tempfile, torch
        >>> from tensordict import TensorDict
        >>> path = pathlib.Path(tempfile.mkdtemp()) / "buffer"
        >>> write_snapshot(TensorDict({"observation": torch.zeros(2, 1)}, [2]), path)
        >>> _ = (path / "prefetch.pkl").write_bytes(pickle.dumps(print))  # would import builtins.print
        >>> try:
        ...     read_snapshot(path)
        ... except UnsafeSnapshotError as err:
        ...     print(str(err).replace(str(path), "<snapshot>")[:90])
        <snapshot>/prefetch.pkl: a pickle that would import or call code (STACK_GLOBAL at byte ...)
    """
    root = pathlib.Path(path)
    storage_meta = root / STORAGE / STORAGE_META
    if not storage_meta.exists():
        raise FileNotFoundError(f"{storage_meta} does not exist: {root} is not a replay-buffer snapshot.")
    _check_pickles(root)
    meta = _read_json(storage_meta)
    length = meta.get("len") if isinstance(meta, dict) else None
    if type(length) is not int or length < 0:
        _refuse(storage_meta, f"'len' is {length!r}, expected a number of transitions >= 0")
    if meta.get("is_pytree", False) is not False:
        _refuse(storage_meta, "a pytree storage; only TensorDict storages are read")
    data = _read_tensordict(root / STORAGE, depth=0)
    if data.batch_dims != 1 or length > data.shape[0]:
        _refuse(storage_meta, f"'len' is {length}, but the storage holds {tuple(data.shape)} transitions")
    return data[:length]


def _check_regular(path: pathlib.Path, *, limit: int | None = None) -> int:
    try:
        info = os.lstat(path)
    except FileNotFoundError:
        _refuse(path, "missing")
    if not stat.S_ISREG(info.st_mode):
        _refuse(path, "not a regular file (a symlink, folder or device)")
    if limit is not None and info.st_size > limit:
        _refuse(path, f"{info.st_size} bytes, more than this layout's metadata ever holds")
    return info.st_size


def _read_json(path: pathlib.Path):
    _check_regular(path, limit=_MAX_JSON)
    try:
        return json.loads(path.read_bytes())
    except (ValueError, UnicodeDecodeError) as err:
        _refuse(path, f"not JSON ({err})")


def _check_pickles(root: pathlib.Path) -> None:
    for folder, dirs, files in os.walk(root):
        for name in sorted(files):
            if name.endswith((".pkl", ".pickle")):
                _check_pickle(pathlib.Path(folder, name))


def _check_pickle(path: pathlib.Path) -> None:
    """Refuses a pickle that would do more than build plain values, without loading it."""
    _check_regular(path, limit=_MAX_PICKLE)
    try:
        for opcode, arg, pos in pickletools.genops(path.read_bytes()):
            if opcode.name not in _PLAIN_OPCODES:
                shown = f" {arg!r}" if arg is not None else ""
                _refuse(path, f"a pickle that would import or call code ({opcode.name}{shown} at byte {pos})")
    except UnsafeSnapshotError:
        raise
    except Exception as err:  # pickletools raises ValueError and others on a malformed stream
        _refuse(path, f"not a pickle of plain values ({type(err).__name__}: {err})")


def _shape(value, path: pathlib.Path, key: str) -> list[int]:
    if not isinstance(value, list) or not all(type(k) is int and k >= 0 for k in value):
        _refuse(path, f"entry {key!r} has shape {value!r}, expected a list of sizes >= 0")
    return value


def _read_tensordict(folder: pathlib.Path, *, depth: int) -> TensorDict:
    meta_path = folder / META
    if depth > _MAX_DEPTH:
        _refuse(meta_path, f"nested more than {_MAX_DEPTH} levels deep")
    if folder.is_symlink() or not folder.is_dir():
        _refuse(folder, "not a folder of the snapshot (a symlink or a file)")
    meta = _read_json(meta_path)
    if not isinstance(meta, dict):
        _refuse(meta_path, f"a JSON {type(meta).__name__}, expected an object of entries")
    cls, kind = meta.get("_class"), meta.get("_type")
    if cls != _TENSORDICT_CLASS and not (cls is None and kind == _TENSORDICT_TYPE):
        _refuse(meta_path, f"describes a {cls or kind!r}; only plain TensorDicts are read (nothing is imported)")
    if meta.get("_format_version", 1) != 1:
        _refuse(meta_path, f"format version {meta.get('_format_version')!r}, expected 1")
    batch = _shape(meta.get("shape"), meta_path, "shape")
    out = TensorDict({}, batch)
    for key, entry in meta.items():
        if key in _FORMAT_ENTRIES:
            continue
        if not _NAME.fullmatch(key) or ".." in key or not isinstance(entry, dict):
            _refuse(meta_path, f"entry {key!r} is not a plain entry name with its description")
        if "type" in entry:
            if entry["type"] != "TensorDict":
                _refuse(meta_path, f"entry {key!r} is a {entry['type']!r}; only tensors and TensorDicts are read")
            out.set(key, _read_tensordict(folder / key, depth=depth + 1))
            continue
        dtype = _DTYPES.get(entry.get("dtype"))
        if dtype is None:
            _refuse(meta_path, f"entry {key!r} has dtype {entry.get('dtype')!r}, expected one of {sorted(_DTYPES)}")
        if entry.get("is_nested", False) is not False:
            _refuse(meta_path, f"entry {key!r} is a nested (jagged) tensor; only dense tensors are read")
        shape = _shape(entry.get("shape"), meta_path, key)
        if shape[: len(batch)] != batch:
            _refuse(meta_path, f"entry {key!r} has shape {shape}, which does not start with the batch {batch}")
        file = folder / f"{key}.memmap"
        expected = math.prod(shape) * torch.empty((), dtype=dtype).element_size()
        size = _check_regular(file)
        if size != expected:
            _refuse(file, f"{size} bytes, but {META} describes {dtype} {shape}: {expected} bytes")
        raw = bytearray(file.read_bytes())
        if len(raw) != expected:  # changed while being read
            _refuse(file, f"{len(raw)} bytes read, expected {expected}")
        tensor = torch.frombuffer(raw, dtype=dtype) if expected else torch.empty(0, dtype=dtype)
        out.set(key, tensor.reshape(shape))
    return out
