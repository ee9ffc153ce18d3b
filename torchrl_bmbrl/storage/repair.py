"""Checking a run dir file by file, and repairing it so that the run resumes from what is whole.

:func:`check_run_dir` reads every file a run keeps and names what it finds; it changes
nothing. :func:`repair_run_dir` applies the recoveries (``bmbrl repair RUN_DIR --apply``):

- **the transition log** keeps every record before the first damaged one (a failed checksum, a
  wrong step index, a torn tail); the rest is moved, byte for byte, into
  ``transitions.quarantine-<record>.bin`` beside it, with a JSON note of why, and the log is
  truncated there. With ``salvage=True`` the whole records after the damage whose own step
  numbers run on without a gap are offered back, renumbered to follow the kept ones;
- **the buffer snapshot** is rebuilt from the log (the log is the run's data; the snapshot
  only mirrors it);
- **the checkpoint** that does not load as tensors, or holds more steps than the log, is moved
  aside (``checkpoint.pt.damaged``): the run then refits and re-plans from the log;
- **CSV rows** of steps the log no longer holds (and a torn last row) move into
  ``<name>.stale.csv``: the run recomputes them on resume; ``exploration.json`` past the log
  is removed likewise;
- **``config.yaml``** that does not parse, or names another env than the log's header, is
  refused (a config is never guessed), naming the keys that differ.

Example:
    >>> import tempfile, torch
    >>> from tensordict import TensorDict
    >>> from torchrl_bmbrl.storage.transition_log import TransitionLog
    >>> run = pathlib.Path(tempfile.mkdtemp())
    >>> log = TransitionLog.create(run, TensorDict({"observation": torch.zeros(2)}, []))
    >>> for k in range(3):
    ...     log.append(TensorDict({"observation": torch.full((2,), float(k))}, []))
    >>> [f.status for f in check_run_dir(run)]
    ['ok']
    >>> data = bytearray((run / "transitions.bin").read_bytes()); data[log.record_size + 1] ^= 0xFF
    >>> _ = (run / "transitions.bin").write_bytes(bytes(data))
    >>> [(f.status, f.action) for f in repair_run_dir(run)]
    [('repaired', 'kept the first 1 records; moved 2 records (40 bytes) to transitions.quarantine-1.bin')]
    >>> len(TransitionLog.open(run))
    1
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import pathlib
import shutil

import torch

from torchrl_bmbrl.storage.results import read_rows
from torchrl_bmbrl.storage.run_files import write_csv, write_text
from torchrl_bmbrl.storage.transition_log import DATA, HEADER, CorruptLogError, TransitionLog

logger = logging.getLogger(__name__)

#: The result CSVs whose rows belong to a step of the log.
STEP_CSVS = ("evaluation.csv", "summary.csv", "exploration_metrics.csv", "model_hyperparameters.csv", "env_faults.csv")


@dataclasses.dataclass
class Finding:
    """What :func:`check_run_dir` found in one file, and what a repair does (did) about it.

    Attributes:
        path: the file, relative to the run dir.
        status: ``"ok"``, ``"damaged"`` (a repair recovers it), ``"refused"`` (a repair cannot:
            the detail says what to do), or after :func:`repair_run_dir` ``"repaired"``.
        detail: what was found.
        action: what the repair does (did); empty when nothing.

    Example:
        >>> print(Finding("transitions.bin", "damaged", "record 7: bad checksum", "kept the first 7 records"))
        transitions.bin: damaged, record 7: bad checksum -> kept the first 7 records
    """

    path: str
    status: str
    detail: str = ""
    action: str = ""

    def __str__(self) -> str:
        text = f"{self.path}: {self.status}" + (f", {self.detail}" if self.detail else "")
        return text + (f" -> {self.action}" if self.action else "")


def check_run_dir(run_dir: str | pathlib.Path, *, salvage: bool = False) -> list[Finding]:
    """Reads every file of ``run_dir`` and names what is damaged; changes nothing.

    Keyword Args:
        salvage: describe the salvage of whole records after a damaged one (see the module).

    Raises:
        FileNotFoundError: ``run_dir`` is no directory.

    Example:
        >>> import tempfile, torch
        >>> from tensordict import TensorDict
        >>> run = pathlib.Path(tempfile.mkdtemp())
        >>> log = TransitionLog.create(run, TensorDict({"observation": torch.zeros(2)}, []))
        >>> log.append(TensorDict({"observation": torch.ones(2)}, []))
        >>> [str(finding) for finding in check_run_dir(run)]
        ['transitions.bin: ok, 1 records']
    """
    return _Plan(pathlib.Path(run_dir), salvage=salvage).findings


def repair_run_dir(run_dir: str | pathlib.Path, *, salvage: bool = False) -> list[Finding]:
    """Applies the recoveries of :func:`check_run_dir` (see the module) and returns what it did.

    A healthy run dir is left byte for byte as it was. A refused file (a ``config.yaml`` that
    does not parse or names another env, an unreadable log header) stops nothing else but is
    left as it is.

    Example:
        >>> import tempfile, torch
        >>> from tensordict import TensorDict
        >>> run = pathlib.Path(tempfile.mkdtemp())
        >>> log = TransitionLog.create(run, TensorDict({"observation": torch.zeros(2)}, []))
        >>> log.append(TensorDict({"observation": torch.ones(2)}, []))
        >>> _ = (run / "evaluation.csv").write_text("step,method,task,episode,return\\n500,m,t,0,1.0\\n")
        >>> [(f.path, f.status) for f in repair_run_dir(run)]  # rows of a step the log does not hold
        [('transitions.bin', 'ok'), ('evaluation.csv', 'repaired')]
        >>> sorted(p.name for p in run.glob("*.csv"))
        ['evaluation.csv', 'evaluation.stale.csv']
    """
    from torchrl_bmbrl.storage.run_lock import locked_run_dir

    with locked_run_dir(run_dir, command="repair"):
        plan = _Plan(pathlib.Path(run_dir), salvage=salvage)
        # The log first: the other files are judged against what it keeps.
        for finding in plan.findings:
            if finding.status == "damaged":
                plan.apply(finding)
                finding.status = "repaired"
                logger.info("%s", finding)
    return plan.findings


class _Plan:
    """The findings of one run dir and how to repair each."""

    def __init__(self, run_dir: pathlib.Path, *, salvage: bool):
        if not run_dir.is_dir():
            raise FileNotFoundError(f"{run_dir} is not a run dir (no such directory).")
        self.run_dir, self.salvage = run_dir, salvage
        self.findings: list[Finding] = []
        self._fixes: dict[str, callable] = {}
        self.kept: int | None = None  # records the log keeps after the repair
        self.meta: dict = {}
        if (run_dir / HEADER).exists():
            self._check_log()
        self._check_config()
        if self.kept is not None:
            self._check_snapshot()
            self._check_checkpoint()
            self._check_csvs()
            self._check_state()

    def add(self, path: str, status: str, detail: str = "", action: str = "", fix=None) -> None:
        self.findings.append(Finding(path, status, detail, action))
        if fix is not None:
            self._fixes[path] = fix

    def apply(self, finding: Finding) -> None:
        self._fixes[finding.path]()

    # --- the log ----------------------------------------------------------------------------
    def _check_log(self) -> None:
        try:
            log, torn, bad = TransitionLog.inspect(self.run_dir)
        except CorruptLogError as err:
            rebuilt = self._rebuilt_header(err)
            if rebuilt is None:
                return
            log, torn, bad = rebuilt
        self.meta = log.meta
        size, whole = log.record_size, len(log)
        if bad is None and not torn:
            self.kept = whole
            self.add(DATA, "ok", f"{whole} records")
            return
        first = whole if bad is None else bad[0]
        why = f"a torn tail of {torn} bytes" if bad is None else bad[1]
        later = log.raw_records(first + 1) if bad is not None else log.raw_records(whole)
        salvaged = _contiguous_whole(log, later, first + 1) if self.salvage else later[:0]
        self.kept = first + len(salvaged)
        moved = (whole - first) * size + torn
        quarantine = f"transitions.quarantine-{first}.bin"
        tail = " and the torn tail" if torn else ""
        action = f"kept the first {first} records; moved {whole - first} records{tail} ({moved} bytes) to {quarantine}"
        if len(salvaged):
            action += f"; offered back {len(salvaged)} whole records after it, renumbered from {first}"

        def fix():
            data = self.run_dir / DATA
            with open(data, "rb") as f:
                f.seek(first * size)
                tail = f.read()
            (self.run_dir / quarantine).write_bytes(tail)
            note = {"from_record": first, "bytes": len(tail), "record_size": size, "why": why,
                    "salvaged": len(salvaged)}
            write_text(self.run_dir / (quarantine[:-4] + ".json"), json.dumps(note, indent=1))
            with open(data, "r+b") as f:
                f.truncate(first * size)
                if len(salvaged):
                    f.seek(first * size)
                    f.write(log.restamp(salvaged, first).tobytes())
                f.flush()
                os.fsync(f.fileno())

        self.add(DATA, "damaged", f"{whole} whole records; {why}", action, fix)

    def _rebuilt_header(self, err: CorruptLogError):
        """The log under a header rebuilt from the buffer snapshot (its transitions' keys, dtypes
        and shapes) and ``config.yaml``'s env, if the records check out under it: their checksums
        hold and the first ones are the snapshot's transitions, bit for bit. ``None`` (refused)
        otherwise: a layout is never guessed."""
        from omegaconf import OmegaConf

        from torchrl_bmbrl.storage.buffers import TRANSITION_KEYS
        from torchrl_bmbrl.storage.snapshot import read_snapshot

        refuse = "none: the header holds the records' layout; restore it from a copy"
        try:
            snapshot = read_snapshot(self.run_dir / "buffer").select(*TRANSITION_KEYS)
            env = OmegaConf.load(self.run_dir / "config.yaml").get("env")
        except Exception as why:  # no snapshot, or no config to rebuild from
            self.add(HEADER, "refused", f"{err}; no header can be rebuilt without a readable buffer snapshot and "
                     f"config.yaml ({type(why).__name__})", refuse)
            return None
        meta = {"env": env, "observation_dim": int(snapshot["observation"].shape[-1]),
                "action_dim": int(snapshot["action"].shape[-1])}
        fields = TransitionLog.layout(snapshot[0])
        size = (self.run_dir / DATA).stat().st_size if (self.run_dir / DATA).exists() else 0
        whole, torn = divmod(size, TransitionLog(self.run_dir, fields, meta, fsync=False, count=0).record_size)
        log = TransitionLog(self.run_dir, fields, meta, fsync=False, count=whole)
        records = log.raw_records()
        bad = TransitionLog.first_bad(records)
        agree = len(records) >= len(snapshot) and (bad is None or bad[0] >= len(snapshot))
        if agree:
            logged = log.read(upto=len(snapshot))
            agree = all(torch.equal(logged.get(k), snapshot.get(k)) for k in TRANSITION_KEYS)
        if not agree:
            self.add(HEADER, "refused", f"{err}; the records do not match the buffer snapshot's layout", refuse)
            return None
        damaged = HEADER + ".damaged"

        def fix():
            os.replace(self.run_dir / HEADER, self.run_dir / damaged)
            log.write_header()

        self.add(HEADER, "damaged", f"{err}", f"rebuilt it from the buffer snapshot's layout ({len(snapshot)} records "
                 f"match it bit for bit) and config.yaml's env={env!r}; the damaged header moved to {damaged}", fix)
        return log, torn, bad

    # --- the other files ---------------------------------------------------------------------
    def _check_config(self) -> None:
        path = self.run_dir / "config.yaml"
        if not path.exists():
            return
        from omegaconf import OmegaConf

        try:
            cfg = OmegaConf.load(path)
            env = cfg.get("env")
        except Exception as err:  # a config is never guessed
            self.add("config.yaml", "refused", f"does not parse ({type(err).__name__}: {str(err).splitlines()[0]})",
                     "none: restore it, or write the run's config again with the same command")
            return
        logged = self.meta.get("env")
        if logged is not None and env != logged:
            self.add("config.yaml", "refused", f"env={env!r}, but the log's header records env={logged!r}",
                     "none: the keys that differ are env; restore the config the log was written with")
            return
        self.add("config.yaml", "ok")

    def _check_snapshot(self) -> None:
        path = self.run_dir / "buffer"
        if not path.exists():
            return
        from torchrl_bmbrl.storage.buffers import save_buffer
        from torchrl_bmbrl.storage.snapshot import read_snapshot

        try:
            count = len(read_snapshot(path))
            problem = None if count <= self.kept else f"{count} transitions, the log keeps {self.kept}"
        except Exception as err:
            problem = f"does not load ({type(err).__name__}: {str(err).splitlines()[0][:120]})"
        if problem is None:
            self.add("buffer", "ok")
            return

        def fix():
            from torchrl_bmbrl.storage.buffers import new_buffer

            data = TransitionLog.open(self.run_dir, repair=False).read().exclude("step")
            buffer = new_buffer(len(data))
            if len(data):
                buffer.extend(data)
            shutil.rmtree(path, ignore_errors=True)
            save_buffer(buffer, path)

        self.add("buffer", "damaged", problem, f"rebuilt from the log's {self.kept} records", fix)

    def _check_checkpoint(self) -> None:
        path = self.run_dir / "checkpoint.pt"
        if not path.exists():
            return
        try:
            saved = torch.load(path, map_location="cpu", weights_only=True)
            step = int(saved["step"])
            problem = None if step <= self.kept else f"of step {step}, past the log's {self.kept} records"
        except Exception as err:
            problem = f"does not load as tensors ({type(err).__name__}: {str(err).splitlines()[0][:120]})"
        if problem is None:
            self.add("checkpoint.pt", "ok")
            return
        self.add("checkpoint.pt", "damaged", problem, "moved aside to checkpoint.pt.damaged: the run refits and re-plans",
                 lambda: path.replace(path.with_name("checkpoint.pt.damaged")))

    def _check_csvs(self) -> None:
        for name in STEP_CSVS:
            path = self.run_dir / name
            if not path.exists():
                continue
            text = path.read_text()
            torn = bool(text) and not text.endswith("\n")
            rows = read_rows(path)
            stale = [r for r in rows if _step(r) is None or _step(r) > self.kept]
            if not torn and not stale:
                self.add(name, "ok", f"{len(rows)} rows")
                continue
            detail = ", ".join(p for p in ((f"{len(stale)} rows past the log's {self.kept} steps" if stale else ""),
                                           ("a torn last row" if torn else "")) if p)

            def fix(path=path, rows=rows, stale=stale, torn=torn, text=text):
                header = text.split("\n", 1)[0].split(",")
                if stale:
                    write_csv(path.with_name(path.stem + ".stale.csv"), stale, fields=header)
                if torn:
                    write_text(path.with_name(path.stem + ".torn.txt"), text[text.rfind("\n") + 1:])
                write_csv(path, [r for r in rows if r not in stale], fields=header)

            moved = " and ".join(m for m in ((f"{path.stem}.stale.csv" if stale else ""), (f"{path.stem}.torn.txt" if torn else "")) if m)
            self.add(name, "damaged", detail, f"moved to {moved}: recomputed on resume", fix)

    def _check_state(self) -> None:
        path = self.run_dir / "exploration.json"
        if not path.exists():
            return
        try:
            step = int(json.loads(path.read_text())["step"])
            problem = None if step <= self.kept else f"saved at step {step}, past the log's {self.kept} records"
        except (OSError, ValueError, KeyError, TypeError) as err:
            problem = f"unreadable ({type(err).__name__})"
        if problem is None:
            self.add("exploration.json", "ok")
            return
        self.add("exploration.json", "damaged", problem, "removed: the run saves again on resume", path.unlink)


def _step(row: dict) -> int | None:
    try:
        return int(row["step"])
    except (KeyError, TypeError, ValueError):
        return None


def _contiguous_whole(log: TransitionLog, records, start: int):
    """The leading run of ``records`` (positions ``start`` on) whose checksums hold and whose
    own step numbers run on without a gap."""
    count = 0
    for i in range(len(records)):
        if TransitionLog.first_bad(records[i : i + 1], start=start + i) is not None:
            break
        count += 1
    return records[:count]
