"""Fault injection into real run dirs: each fault, the documented recovery (``bmbrl repair
--apply``, then the same command), and what was kept against what the clean run had."""

from __future__ import annotations

import csv
import hashlib
import json
import logging
import math
import pathlib
import shutil

import pytest
import torch

from tests.tiny import EXPLORATION
from torchrl_bmbrl.cli import main
from torchrl_bmbrl.configs.recipes import load_config
from torchrl_bmbrl.envs.faults import InjectNonFinite
from torchrl_bmbrl.storage.repair import check_run_dir, repair_run_dir
from torchrl_bmbrl.storage.results import read_rows
from torchrl_bmbrl.storage.snapshot import read_snapshot
from torchrl_bmbrl.storage.transition_log import DATA, HEADER, CorruptLogError, TransitionLog

STEPS = 40


def _config(run_dir: pathlib.Path, *extra: str):
    return load_config("MAX", [f"run_dir={run_dir}", "progress=false", *EXPLORATION, f"exploration.steps={STEPS}", *extra])


def _explore(run_dir: pathlib.Path):
    from torchrl_bmbrl.pipelines.exploration import ExplorationRun

    return ExplorationRun(_config(run_dir)).run()


@pytest.fixture(scope="module")
def clean(tmp_path_factory) -> pathlib.Path:
    """A whole 40-step MAX exploration (refits at 20 and 30, snapshots every 10)."""
    run_dir = tmp_path_factory.mktemp("clean")
    _explore(run_dir)
    return run_dir


@pytest.fixture
def run(clean, tmp_path) -> pathlib.Path:
    """A copy of the clean run dir to damage."""
    copy = tmp_path / "run"
    shutil.copytree(clean, copy)
    return copy


def _hashes(run_dir: pathlib.Path) -> dict[str, str]:
    return {str(p.relative_to(run_dir)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(run_dir.rglob("*")) if p.is_file()}


def _flip(path: pathlib.Path, offset: int) -> None:
    data = bytearray(path.read_bytes())
    data[offset] ^= 0x10
    path.write_bytes(bytes(data))


def _observations(run_dir: pathlib.Path) -> torch.Tensor:
    return TransitionLog.open(run_dir, repair=False).read()["observation"]


def test_a_healthy_run_dir_is_left_as_it_is(clean, run, capsys):
    before = _hashes(run)
    assert main(["repair", str(run), "--apply"]) == 0
    assert "healthy, nothing to repair" in capsys.readouterr().out
    assert _hashes(run) == before
    assert {f.status for f in check_run_dir(run)} == {"ok"}


@pytest.mark.parametrize("record", [17, STEPS - 1], ids=["mid-log", "last record"])
def test_a_flipped_byte_in_the_log_keeps_what_precedes_it_and_the_run_completes(clean, run, record, capsys):
    size = TransitionLog.open(run).record_size
    original = (run / DATA).read_bytes()
    _flip(run / DATA, record * size + 5)
    # Resuming without the repair keeps today's named error, which now names the repair.
    with pytest.raises(CorruptLogError, match=f"record {record} fails its checksum.*bmbrl repair"):
        _explore(run)
    assert main(["repair", str(run)]) == 1  # a check changes nothing
    assert "--apply" in capsys.readouterr().out
    assert main(["repair", str(run), "--apply"]) == 0
    assert len(TransitionLog.open(run)) == record
    quarantine = run / f"transitions.quarantine-{record}.bin"
    assert quarantine.read_bytes()[size:] == original[(record + 1) * size:]  # byte for byte, but the flipped one
    note = json.loads((run / f"transitions.quarantine-{record}.json").read_text())
    assert note["from_record"] == record and "checksum" in note["why"]
    # The buffer snapshot and the CSV rows past the kept steps were set aside, and the run resumes.
    assert not any(int(r.split(",")[0]) > record for r in (run / "exploration_metrics.csv").read_text().splitlines()[1:])
    _explore(run)
    assert len(TransitionLog.open(run)) == STEPS
    assert torch.equal(_observations(run)[:record], _observations(clean)[:record])
    assert {f.status for f in check_run_dir(run)} == {"ok"}


def test_salvage_offers_back_the_whole_records_after_the_damage(clean, run):
    size = TransitionLog.open(run).record_size
    _flip(run / DATA, 12 * size + 3)
    findings = repair_run_dir(run, salvage=True)
    log_finding = next(f for f in findings if f.path == DATA)
    assert "offered back 27 whole records after it, renumbered from 12" in log_finding.action
    log = TransitionLog.open(run)
    assert len(log) == STEPS - 1 and torch.equal(log.read()["step"], torch.arange(STEPS - 1))
    kept = _observations(run)
    assert torch.equal(kept[:12], _observations(clean)[:12]) and torch.equal(kept[12:], _observations(clean)[13:])


def test_a_torn_tail_is_quarantined(run):
    with open(run / DATA, "ab") as f:
        f.write(b"\x01" * 7)
    finding = next(f for f in check_run_dir(run) if f.path == DATA)
    assert finding.status == "damaged" and "torn tail of 7 bytes" in finding.detail
    repair_run_dir(run)
    assert (run / f"transitions.quarantine-{STEPS}.bin").read_bytes() == b"\x01" * 7
    assert len(TransitionLog.open(run)) == STEPS


def test_a_truncated_snapshot_is_rebuilt_from_the_log(run):
    biggest = max((p for p in (run / "buffer").rglob("*") if p.is_file()), key=lambda p: p.stat().st_size)
    biggest.write_bytes(biggest.read_bytes()[: biggest.stat().st_size // 2])
    finding = next(f for f in check_run_dir(run) if f.path == "buffer")
    assert finding.status == "damaged" and "does not load" in finding.detail
    repair_run_dir(run)
    snapshot = read_snapshot(run / "buffer")
    assert torch.equal(snapshot["observation"], _observations(run))


def test_an_unloadable_checkpoint_is_set_aside_and_one_of_the_wrong_shape_refits(clean, run):
    (run / "checkpoint.pt").write_bytes(b"not a checkpoint")
    finding = next(f for f in check_run_dir(run) if f.path == "checkpoint.pt")
    assert finding.status == "damaged" and "does not load as tensors" in finding.detail
    repair_run_dir(run)
    assert (run / "checkpoint.pt.damaged").read_bytes() == b"not a checkpoint" and not (run / "checkpoint.pt").exists()
    # Tensors of the wrong shape load as data; the resume refits from the log instead of using them.
    torch.save({"step": 30, "trainer": {"planning": {"model": {"net.layers.0.weight": torch.zeros(2, 2)}}}}, run / "checkpoint.pt")
    cfg = _config(run)
    cfg.exploration.steps = STEPS + 10
    from torchrl_bmbrl.pipelines.exploration import ExplorationRun

    ExplorationRun(cfg).run()
    assert len(TransitionLog.open(run)) == STEPS + 10
    assert torch.equal(_observations(run)[:STEPS], _observations(clean))


def test_a_csv_with_a_torn_last_row_is_cut_back_and_recomputed(run):
    path = run / "exploration_metrics.csv"
    whole = path.read_text()
    path.write_text(whole + "50,50,1")  # a row cut short by a kill
    finding = next(f for f in check_run_dir(run) if f.path == "exploration_metrics.csv")
    assert finding.status == "damaged" and "a torn last row" in finding.detail
    repair_run_dir(run)
    assert path.read_text() == whole
    assert (run / "exploration_metrics.torn.txt").read_text() == "50,50,1"


def test_a_config_that_does_not_parse_or_names_another_env_is_refused(run, capsys):
    config = run / "config.yaml"
    text = config.read_text()
    config.write_text(text.replace("env: ", "env: [unclosed", 1))
    before = _hashes(run)
    assert main(["repair", str(run), "--apply"]) == 1
    assert "config.yaml: refused, does not parse" in capsys.readouterr().out
    assert _hashes(run) == before
    config.write_text(text.replace("env: ", "env: Pendulum-v1 #", 1))
    finding = next(f for f in check_run_dir(run) if f.path == "config.yaml")
    assert finding.status == "refused" and "env='Pendulum-v1'" in finding.detail and "the keys that differ are env" in finding.action


@pytest.mark.parametrize("damage", ["flipped byte", "torn"])
def test_a_damaged_header_is_rebuilt_from_the_snapshot_and_the_run_completes(clean, run, damage, capsys):
    header = run / HEADER
    original = header.read_text()
    if damage == "torn":
        header.write_text(original[:-5])
    else:
        _flip(header, original.index('"fields"') + 2)  # "fields" -> "vields": the layout is lost
    with pytest.raises(CorruptLogError, match="not a transition-log header"):
        _explore(run)
    assert main(["repair", str(run), "--apply"]) == 0
    assert "rebuilt it from the buffer snapshot's layout" in capsys.readouterr().out
    assert header.read_text() == original  # the same layout and meta, byte for byte
    assert (run / (HEADER + ".damaged")).exists()
    assert len(TransitionLog.open(run)) == STEPS and torch.equal(_observations(run), _observations(clean))
    assert {f.status for f in check_run_dir(run)} == {"ok"}


def test_a_damaged_header_without_a_snapshot_to_match_is_refused_naming_why(run):
    header = run / HEADER
    header.write_text(header.read_text()[:-5])
    shutil.rmtree(run / "buffer")
    before = _hashes(run)
    finding = next(f for f in repair_run_dir(run) if f.path == HEADER)
    assert finding.status == "refused" and "not a transition-log header" in finding.detail
    assert "without a readable buffer snapshot" in finding.detail
    assert _hashes(run) == before


def test_a_snapshot_that_does_not_match_the_records_rebuilds_nothing(run):
    # A snapshot of another run's transitions: the layout would fit, the records are not its.
    header = run / HEADER
    header.write_text(header.read_text()[:-5])
    other = read_snapshot(run / "buffer")
    other["observation"] += 1.0
    from torchrl_bmbrl.storage.buffers import new_buffer, save_buffer

    buffer = new_buffer(len(other))
    buffer.extend(other.exclude("index"))
    shutil.rmtree(run / "buffer")
    save_buffer(buffer, run / "buffer")
    before = _hashes(run)
    finding = next(f for f in repair_run_dir(run) if f.path == HEADER)
    assert finding.status == "refused" and "do not match the buffer snapshot" in finding.detail
    assert _hashes(run) == before


# --- faults from the simulator -------------------------------------------------------------

def _exploration_with_faults(run_dir: pathlib.Path, at_steps, *extra: str):
    """The clean run's exploration, its real env returning a NaN observation at its ``at_steps``-th steps."""
    from torchrl_bmbrl.pipelines.exploration import ExplorationRun

    run = ExplorationRun(_config(run_dir, *extra))
    run.env.append_transform(InjectNonFinite(at_steps))
    return run


def _numbers(value):
    if isinstance(value, dict):
        for v in value.values():
            yield from _numbers(v)
    elif isinstance(value, list):
        for v in value:
            yield from _numbers(v)
    elif isinstance(value, float):
        yield value


def _non_finite_in(run_dir: pathlib.Path) -> set[str]:
    """Every file of a run dir read as the library reads it; the files (a CSV's columns) that hold
    a non-finite number.

    A file of a kind it does not know fails the test: a new file must be checked too.
    """
    import yaml

    def tensors_bad(data) -> bool:
        return any(v.is_floating_point() and not torch.isfinite(v).all() for v in data.values(True, True))

    found = set()
    for path in sorted(p for p in run_dir.rglob("*") if p.is_file()):
        name = str(path.relative_to(run_dir))
        if name == DATA:
            bad = tensors_bad(TransitionLog.open(run_dir, repair=False).read())
        elif name.startswith("buffer/"):
            continue  # read whole below
        elif name == "checkpoint.pt":
            saved = torch.load(path, weights_only=True)
            stack, bad = [saved], False
            while stack:
                item = stack.pop()
                if isinstance(item, dict):
                    stack.extend(item.values())
                elif isinstance(item, torch.Tensor):
                    bad |= item.is_floating_point() and not bool(torch.isfinite(item).all())
        elif name.endswith(".csv"):
            for row in csv.DictReader(path.open(newline="")):
                for column, cell in row.items():
                    try:
                        number = float(cell)
                    except (TypeError, ValueError):
                        continue  # text: a name, or the fault's description ("next.observation[0]=nan")
                    if not math.isfinite(number):
                        found.add(f"{name}:{column}")
            bad = False
        elif name.endswith(".json") or name == "run.lock":
            text = path.read_text()
            bad = bool(text) and not all(math.isfinite(x) for x in _numbers(json.loads(text)))
        elif name == "config.yaml":
            bad = not all(math.isfinite(x) for x in _numbers(yaml.safe_load(path.read_text())))
        else:
            raise AssertionError(f"{name}: a file this check does not read")
        if bad:
            found.add(name)
    if (run_dir / "buffer").exists() and tensors_bad(read_snapshot(run_dir / "buffer")):
        found.add("buffer")
    return found


#: What the clean run writes as NaN itself: the shrinkage of a Laplace posterior, which an ensemble has not.
CLEAN_NAN = {"exploration_metrics.csv:posterior_shrinkage"}


def test_the_non_finite_check_reads_every_file(clean, run):
    assert _non_finite_in(run) == CLEAN_NAN
    path = run / "exploration_metrics.csv"
    path.write_text(path.read_text() + "50,50,inf\n")
    torch.save({"step": 30, "trainer": {"planning": {"model": {"w": torch.tensor([0.0, float("nan")])}}}}, run / "checkpoint.pt")
    assert _non_finite_in(run) == CLEAN_NAN | {"exploration_metrics.csv:cells", "checkpoint.pt"}


FAULT = 25  # past the warm-up (refits at 20 and 30), between two snapshots


def test_an_env_that_returns_nan_loses_nothing_the_step_is_refused_and_the_run_completes(clean, tmp_path, caplog):
    run_dir = tmp_path / "nan"
    run = _exploration_with_faults(run_dir, [FAULT])
    with caplog.at_level(logging.WARNING, logger="torchrl_bmbrl.pipelines.exploration"):
        run.run()
    assert run.env.transform[-1].injected == [FAULT]
    log = TransitionLog.open(run_dir).read()
    # The full step count, with no gap and nothing of the refused step.
    assert torch.equal(log["step"], torch.arange(STEPS))
    assert torch.equal(log["observation"][:FAULT], _observations(clean)[:FAULT])
    # The refused step ended the episode: the next transition starts from a reset, not where the last one ended.
    continues = (log["observation"][1:] == log["next", "observation"][:-1]).all(-1)
    assert continues.tolist() == [k + 1 != FAULT for k in range(STEPS - 1)]
    assert not torch.equal(log["observation"][FAULT], _observations(clean)[FAULT])
    assert _non_finite_in(run_dir) == CLEAN_NAN  # the env's NaN is in no file
    # Counted where the run's health is read: each snapshot counts the faults before it.
    rows = {int(r["step"]): r["env_faults"] for r in read_rows(run_dir / "exploration_metrics.csv")}
    assert rows == {10: "0", 20: "0", 30: "1", 40: "1"}
    faults = read_rows(run_dir / "env_faults.csv")
    assert [(r["step"], r["fault"]) for r in faults] == [(str(FAULT), "1")]
    assert faults[0]["entries"] == "next.observation[:]=nan"  # every element of the 19
    warnings = [r.getMessage() for r in caplog.records if "refused" in r.getMessage()]
    assert len(warnings) == 1
    assert f"step {FAULT}: " in warnings[0] and "next.observation[:]=nan" in warnings[0]
    assert "fault 1 of at most 10" in warnings[0]
    assert {f.status for f in check_run_dir(run_dir)} == {"ok"}


def test_more_env_faults_than_the_maximum_stop_the_run_and_a_larger_maximum_resumes(clean, tmp_path, capsys):
    from torchrl_bmbrl.pipelines.exploration import EnvironmentFaultLimitError

    run_dir = tmp_path / "faults"
    with pytest.raises(ValueError, match=r"exploration.max_env_faults=-1: expected a non-negative number"):
        _config(run_dir, "exploration.max_env_faults=-1")
    # The env's steps 5 and 8 fail: log steps 5 and 7 (its step 5 was refused, so its 8th is the log's 7th).
    with pytest.raises(EnvironmentFaultLimitError, match=r"at 2 real steps \(the last at step 7\), more than "
                       r"exploration.max_env_faults=1.*7 good transitions.*max_env_faults=2 or more to resume"):
        _exploration_with_faults(run_dir, [5, 8], "exploration.max_env_faults=1").run()
    kept = (run_dir / DATA).read_bytes()
    assert len(TransitionLog.open(run_dir)) == 7
    assert torch.equal(_observations(run_dir)[:5], _observations(clean)[:5])
    # The same command stops again at once (exit 1, the data intact), changing nothing.
    command = ["explore", "MAX", f"run_dir={run_dir}", "progress=false", *EXPLORATION, f"exploration.steps={STEPS}"]
    assert main([*command, "exploration.max_env_faults=1"]) == 1
    assert "more than exploration.max_env_faults=1" in capsys.readouterr().err
    assert (run_dir / DATA).read_bytes() == kept
    # A larger maximum resumes from the last good transition and completes the run.
    assert main([*command, "exploration.max_env_faults=2"]) == 0
    log = TransitionLog.open(run_dir)
    assert torch.equal(log.read()["step"], torch.arange(STEPS))
    assert (run_dir / DATA).read_bytes()[: len(kept)] == kept
    assert [r["step"] for r in read_rows(run_dir / "env_faults.csv")] == ["5", "7"]
    assert read_rows(run_dir / "exploration_metrics.csv")[-1]["env_faults"] == "2"
    assert _non_finite_in(run_dir) == CLEAN_NAN  # the env's NaN is in no file
