"""Fault injection into real run dirs: each fault, the documented recovery (``bmbrl repair
--apply``, then the same command), and what was kept against what the clean run had."""

from __future__ import annotations

import hashlib
import json
import pathlib
import shutil

import pytest
import torch

from tests.tiny import EXPLORATION
from torchrl_bmbrl.cli import main
from torchrl_bmbrl.configs.recipes import load_config
from torchrl_bmbrl.storage.repair import check_run_dir, repair_run_dir
from torchrl_bmbrl.storage.snapshot import read_snapshot
from torchrl_bmbrl.storage.transition_log import DATA, HEADER, CorruptLogError, TransitionLog

STEPS = 40


def _config(run_dir: pathlib.Path):
    return load_config("MAX", [f"run_dir={run_dir}", "progress=false", *EXPLORATION, f"exploration.steps={STEPS}"])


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


def test_a_damaged_header_is_refused_naming_why(run):
    header = run / HEADER
    header.write_text(header.read_text()[:-5])
    before = _hashes(run)
    finding = next(f for f in repair_run_dir(run) if f.path == HEADER)
    assert finding.status == "refused" and "not a transition-log header" in finding.detail
    assert _hashes(run) == before
