"""The real transitions of a run as TorchRL replay buffers: build, snapshot, load, slice.

A run dir holds its real transitions twice: the durable append-only log
(:class:`~torchrl_bmbrl.storage.transition_log.TransitionLog`, ``transitions.bin``), written
before every next step, and a replay-buffer snapshot (``buffer/``, in TorchRL's ``dumps``
layout, :mod:`~torchrl_bmbrl.storage.snapshot`) saved every ``save_every`` steps.
:func:`load_buffer` reads either, without unpickling anything.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> buffer = new_buffer(10)
    >>> _ = buffer.extend(TensorDict({"observation": torch.arange(4.0).unsqueeze(-1)}, [4]))
    >>> transitions(buffer, 2)["observation"].squeeze(-1)
    tensor([0., 1.])
"""

from __future__ import annotations

import pathlib
import shutil

from tensordict import TensorDictBase
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from torchrl_bmbrl.storage.run_files import writing
from torchrl_bmbrl.storage.snapshot import read_snapshot, write_snapshot
from torchrl_bmbrl.storage.transition_log import HEADER, TransitionLog

__all__ = ["TRANSITION_KEYS", "load_buffer", "new_buffer", "save_buffer", "transitions"]

#: The entries of a real transition that a run keeps.
TRANSITION_KEYS = (
    "observation",
    "action",
    ("next", "observation"),
    ("next", "reward"),
    ("next", "done"),
    ("next", "terminated"),
    ("next", "truncated"),
)


def new_buffer(capacity: int) -> TensorDictReplayBuffer:
    """An empty replay buffer of ``capacity`` transitions (at least 1), in collection order.

    Example:
        >>> buffer = new_buffer(100)
        >>> len(buffer), buffer.storage.max_size
        (0, 100)
    """
    return TensorDictReplayBuffer(storage=LazyTensorStorage(max(int(capacity), 1)))


def load_buffer(path: str | pathlib.Path, capacity: int | None = None) -> TensorDictReplayBuffer:
    """The real transitions of a run as a TorchRL replay buffer, in collection order.

    Args:
        path: a run dir (its durable ``transitions.bin`` log is read), a folder holding a
            transition log, or a buffer snapshot (:func:`save_buffer`'s, or TorchRL's
            ``ReplayBuffer.dumps`` of a tensor storage), read as data only
            (:func:`~torchrl_bmbrl.storage.snapshot.read_snapshot`).
        capacity: the buffer's capacity (default: the number of transitions).

    Raises:
        FileNotFoundError: if ``path`` holds neither a log nor a snapshot.
        UnsafeSnapshotError: a snapshot holding a pickle that would run code, or files that
            are not its layout's (the message names the file).

    Example:
        >>> import tempfile, torch
        >>> from tensordict import TensorDict
        >>> run = pathlib.Path(tempfile.mkdtemp())
        >>> log = TransitionLog.create(run, TensorDict({"observation": torch.zeros(2)}, []))
        >>> for k in range(3):
        ...     log.append(TensorDict({"observation": torch.full((2,), float(k))}, []))
        >>> buffer = load_buffer(run, capacity=10)  # a run dir: its transition log
        >>> len(buffer), buffer.storage.max_size, transitions(buffer)["observation"][:, 0]
        (3, 10, tensor([0., 1., 2.]))
    """
    path = pathlib.Path(path)
    for folder in (path, path.parent):
        if (folder / HEADER).exists():
            data = TransitionLog.open(folder, repair=False).read()
            break
    else:
        if not (path / "storage" / "storage_metadata.json").exists():
            raise FileNotFoundError(f"{path} holds no transition log ({HEADER}) and no replay-buffer snapshot.")
        data = read_snapshot(path)
    buffer = new_buffer(max(capacity or 0, len(data)))
    if len(data):
        buffer.extend(data)
    return buffer


def save_buffer(buffer: TensorDictReplayBuffer, path: pathlib.Path) -> None:
    """Snapshots the transitions of ``buffer`` to the folder ``path`` (TorchRL's ``dumps`` layout,
    :func:`~torchrl_bmbrl.storage.snapshot.write_snapshot`); the previous snapshot survives a
    failed save.

    Raises:
        RunWriteError: the snapshot could not be written (a full disk): its partial copy is
            removed, the previous snapshot is kept.

    Example:
        >>> import tempfile, torch
        >>> from tensordict import TensorDict
        >>> buffer = new_buffer(10)
        >>> _ = buffer.extend(TensorDict({"observation": torch.arange(4.0).unsqueeze(-1)}, [4]))
        >>> path = pathlib.Path(tempfile.mkdtemp()) / "buffer"
        >>> save_buffer(buffer, path)
        >>> save_buffer(buffer, path)  # replaces the previous snapshot
        >>> load_buffer(path).storage[:4]["observation"].squeeze(-1)
        tensor([0., 1., 2., 3.])
    """
    path = pathlib.Path(path)
    tmp = path.with_name(path.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    with writing(path):
        try:
            write_snapshot(transitions(buffer), tmp)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)  # frees what the partial copy took
            raise
        old = path.with_name(path.name + ".old")
        if path.exists():
            # A save killed before its clean-up leaves a stale ``.old`` beside the newer ``path``;
            # renaming onto it would fail on every resume after such a kill. (Without ``path``, a
            # save killed between its renames, ``.old`` is the only snapshot: kept until replaced.)
            shutil.rmtree(old, ignore_errors=True)
            path.rename(old)
        tmp.rename(path)
        shutil.rmtree(old, ignore_errors=True)


def transitions(buffer: TensorDictReplayBuffer, upto: int | None = None) -> TensorDictBase:
    """The first ``upto`` real transitions, in the order they were collected."""
    n = len(buffer) if upto is None else min(upto, len(buffer))
    return buffer.storage[:n]
