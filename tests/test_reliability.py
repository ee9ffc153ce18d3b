"""Reliability: no data lost on SIGKILL, resume without gaps, determinism, injected faults."""

import errno
import fcntl
import json
import logging
import os
import pathlib
import pickle
import random
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time

import corridor  # noqa: F401  (registers "toy-corridor")
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tiny import EVALUATION, EXPLORATION

from torchrl_bmbrl.cli import main
from torchrl_bmbrl.configs.recipes import load_config
from torchrl_bmbrl.envs.real import make_env, register_env
from torchrl_bmbrl.pipelines.exploration import EnvironmentFaultLimitError, EnvironmentStepError, ExplorationRun
from torchrl_bmbrl.seeding import stream_generator
from torchrl_bmbrl.storage import run_files, run_lock, snapshot, transition_log
from torchrl_bmbrl.storage.buffers import TRANSITION_KEYS, load_buffer, new_buffer, save_buffer, transitions
from torchrl_bmbrl.storage.results import read_rows
from torchrl_bmbrl.storage.run_files import RunWriteError
from torchrl_bmbrl.storage.run_lock import LOCK_FILE, RunDirLockedError, locked_run_dir
from torchrl_bmbrl.storage.snapshot import UnsafeSnapshotError
from torchrl_bmbrl.storage.transition_log import DATA, HEADER, CorruptLogError, TransitionLog

TESTS = pathlib.Path(__file__).resolve().parent

TINY = [
    "env=toy-corridor", "progress=false", "logger=none", "exploration.warmup_steps=20", "exploration.replan_every=15",
    "exploration.save_every=25", "exploration.episode_length=30", "exploration.observation_noise=0.01",
    "exploration.model.kind=ensemble", "exploration.model.num_samples=3", "exploration.model.hidden_sizes=[16]",
    "exploration.model.epochs=3", "exploration.model.batch_size=32", "exploration.policy.episodes=1",
    "exploration.policy.horizon=5", "exploration.policy.num_actors=8", "exploration.policy.warmup_episodes=1",
    "exploration.policy.reactive_updates=2", "exploration.policy.sac.hidden_sizes=[16]", "exploration.policy.sac.batch_size=32",
    "evaluation.tasks=[toy-corridor-right]",
]


def config(run_dir, steps=60, *extra):
    return load_config("quickstart", [f"run_dir={run_dir}", f"exploration.steps={steps}", f"evaluation.steps=[{steps}]", *TINY, *extra])


def records(run_dir) -> bytes:
    return (pathlib.Path(run_dir) / DATA).read_bytes()


@pytest.mark.slow  # about 20 subprocess runs killed at random moments
def test_sigkill_at_random_moments_loses_nothing_and_resume_leaves_no_gap(tmp_path):
    steps, rng = 600, random.Random(0)
    overrides = [f"run_dir={tmp_path}", f"exploration.steps={steps}", f"evaluation.steps=[{steps}]", *TINY]
    script = (
        "import sys; sys.path.insert(0, %r); import corridor, torch; torch.set_num_threads(1); "
        "from torchrl_bmbrl.cli import main; sys.exit(main(['explore', 'quickstart', *sys.argv[1:]]))" % str(TESTS)
    )
    before = b""
    for kill in range(3):
        proc = subprocess.Popen([sys.executable, "-c", script, *overrides], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        # Kill once the run has made progress beyond the last kill, at a random moment after that.
        deadline = time.time() + 120
        while time.time() < deadline and proc.poll() is None:
            if (tmp_path / DATA).exists() and (tmp_path / DATA).stat().st_size > len(before) + 200:
                break
            time.sleep(0.02)
        time.sleep(rng.uniform(0.0, 0.3))
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        now = records(tmp_path)
        # Everything written before the kill is still there, bit for bit (a torn tail is allowed).
        assert now[: len(before)] == before, f"kill {kill} changed earlier records"
        log = TransitionLog.open(tmp_path)  # drops a torn tail, verifies CRCs and step indices
        before = records(tmp_path)
        assert len(log) < steps, "the run finished before it could be killed"
    subprocess.run([sys.executable, "-c", script, *overrides], check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    final = TransitionLog.open(tmp_path)
    data = final.read()
    assert len(final) == steps
    assert torch.equal(data["step"], torch.arange(steps))  # strictly consecutive, no gap, no duplicate
    assert records(tmp_path)[: len(before)] == before
    assert len(load_buffer(tmp_path)) == steps


@pytest.mark.slow  # two runs
def test_same_seed_same_buffer_on_cpu(tmp_path):
    ExplorationRun(config(tmp_path / "a")).run()
    ExplorationRun(config(tmp_path / "b")).run()
    assert records(tmp_path / "a") == records(tmp_path / "b")
    ExplorationRun(config(tmp_path / "c", 60, "seed=1")).run()
    assert records(tmp_path / "a") != records(tmp_path / "c")


def test_nan_in_model_weights_is_recovered_by_a_fresh_fit(tmp_path, caplog):
    trainer = ExplorationRun(config(tmp_path, 60, "exploration.model.reinitialize=false"))
    trainer.run()
    data = transitions(trainer.buffer)
    from torchrl_bmbrl.configs.factories import make_model

    model = make_model(trainer.cfg.exploration.model, 1, 1)
    trainer.solver.fit(model, data, seed=trainer.cfg.seed, step=60)
    with torch.no_grad():
        model.net.layers[0].weight[0, 0, 0] = float("nan")
    with caplog.at_level(logging.WARNING):
        losses = trainer.solver.fit(model, data, seed=trainer.cfg.seed, step=75)
    assert "retrying from fresh weights" in caplog.text
    assert losses and all(np.isfinite(losses))
    assert torch.isfinite(model.net.layers[0].weight).all()


def test_a_fit_that_keeps_failing_keeps_the_last_good_model(tmp_path, caplog, monkeypatch):
    trainer = ExplorationRun(config(tmp_path))
    trainer.run()
    data = transitions(trainer.buffer)
    from torchrl_bmbrl.configs.factories import make_model

    model = make_model(trainer.cfg.exploration.model, 1, 1)
    trainer.solver.fit(model, data, seed=trainer.cfg.seed, step=60)
    good = {k: v.clone() for k, v in model.state_dict().items()}

    def broken_fit(*args, **kwargs):
        with torch.no_grad():
            model.net.layers[0].weight.fill_(float("inf"))
        raise FloatingPointError("Non-finite training loss")

    monkeypatch.setattr(model, "fit", broken_fit)
    with caplog.at_level(logging.WARNING):
        assert trainer.solver.fit(model, data, seed=trainer.cfg.seed, step=75) == []
    assert "keeping the last good model" in caplog.text
    for key, value in model.state_dict().items():
        assert torch.equal(value, good[key])


def test_corrupt_checkpoint_is_named_and_the_run_refits(tmp_path, caplog):
    ExplorationRun(config(tmp_path, 40)).run()
    (tmp_path / "checkpoint.pt").write_bytes(b"not a checkpoint")
    with caplog.at_level(logging.WARNING):
        ExplorationRun(config(tmp_path, 60)).run()
    assert "checkpoint.pt is unreadable" in caplog.text
    assert len(TransitionLog.open(tmp_path)) == 60


class _Payload:
    """Unpickling this runs code: it would create the ``marker`` file."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (pathlib.Path.touch, (pathlib.Path(self.marker),))


def test_a_crafted_pickle_in_the_checkpoint_is_refused_without_running(tmp_path, caplog):
    ExplorationRun(config(tmp_path, 40)).run()
    marker = tmp_path.parent / f"{tmp_path.name}_pwned"
    # A full torch.save pickle whose loading (with weights_only=False) would call Path.touch.
    crafted = tmp_path.parent / f"{tmp_path.name}_crafted.pt"
    torch.save({"step": 40, "model": _Payload(marker)}, crafted)
    shutil.copy(crafted, tmp_path / "checkpoint.pt")
    with caplog.at_level(logging.WARNING):
        ExplorationRun(config(tmp_path, 60)).run()
    assert not marker.exists()  # the payload never ran
    assert "checkpoint.pt is unreadable" in caplog.text and "weights_only" in caplog.text.lower()
    assert len(TransitionLog.open(tmp_path)) == 60  # and the run went on, refitting instead
    # The same file does run code under a plain pickle load: the test's payload is real.
    torch.load(crafted, weights_only=False)
    assert marker.exists()


def test_corrupt_or_truncated_log(tmp_path, caplog):
    ExplorationRun(config(tmp_path, 30)).run()
    path = tmp_path / DATA
    raw = bytearray(path.read_bytes())
    record = len(raw) // 30
    # A torn last record (a kill mid-write) is dropped, and the run resumes without a gap.
    path.write_bytes(bytes(raw[: 29 * record + record // 2]))
    # Readers (evaluation, calibration) may open a log that is still being written: no repair.
    assert len(load_buffer(tmp_path)) == 29 and path.stat().st_size == 29 * record + record // 2
    with caplog.at_level(logging.WARNING):
        assert len(TransitionLog.open(tmp_path)) == 29
    assert "torn last record" in caplog.text
    ExplorationRun(config(tmp_path, 40)).run()
    assert torch.equal(TransitionLog.open(tmp_path).read()["step"], torch.arange(40))
    # A flipped byte inside the log is reported with the file and the record.
    raw = bytearray(path.read_bytes())
    raw[5 * record + 3] ^= 0xFF
    path.write_bytes(bytes(raw))
    with pytest.raises(CorruptLogError, match=r"transitions.bin: record 5 fails its checksum"):
        ExplorationRun(config(tmp_path, 50)).run()
    (tmp_path / "transitions.json").write_text("{oops")
    with pytest.raises(CorruptLogError, match="transitions.json is not a transition-log header"):
        TransitionLog.open(tmp_path)


def test_log_from_another_env_or_run_is_refused(tmp_path):
    ExplorationRun(config(tmp_path, 30)).run()
    with pytest.raises(ValueError, match="config.yaml holds a different run"):
        ExplorationRun(config(tmp_path, 30, "exploration.replan_every=5")).run()
    (tmp_path / "config.yaml").unlink()
    cfg = load_config("quickstart", [f"run_dir={tmp_path}", "exploration.steps=300", "evaluation.steps=[300]", "logger=none", "progress=false"])
    with pytest.raises(ValueError, match="transitions.json was written for .*toy-corridor.*observation_dim': 1"):
        ExplorationRun(cfg).run()
    assert len(TransitionLog.open(tmp_path)) == 30  # untouched


class FaultyCorridor(corridor.Corridor):
    """Raises (or returns NaN) at its ``fail_at``-th step."""

    def __init__(self, fail_at, mode):
        super().__init__()
        self.fail_at, self.mode, self.count = fail_at, mode, 0

    def step(self, action):
        self.count += 1
        if self.count == self.fail_at:
            if self.mode == "raise":
                raise RuntimeError("motor driver fault")
            return np.array([np.nan], np.float32), 0.0, False, False, {}
        return super().step(action)


def test_env_failure_mid_run_keeps_the_data(tmp_path):
    register_env("toy-faulty", lambda **kw: FaultyCorridor(13, "raise"), overwrite=True)
    with pytest.raises(EnvironmentStepError, match="raised at step 12: RuntimeError"):
        ExplorationRun(config(tmp_path, 40, "env=toy-faulty", "evaluation.tasks=[]")).run()
    log = TransitionLog.open(tmp_path)
    assert len(log) == 12 and torch.isfinite(log.read()["next", "observation"]).all()
    # The same command resumes after the fault (this env fails again 13 steps later).
    with pytest.raises(EnvironmentStepError, match="at step 24"):
        ExplorationRun(config(tmp_path, 40, "env=toy-faulty", "evaluation.tasks=[]")).run()
    assert len(TransitionLog.open(tmp_path)) == 24


def test_a_nan_from_the_env_is_refused_and_max_env_faults_0_stops_at_the_first(tmp_path):
    # (tests/test_repair.py runs the whole recovery; here the strictest maximum, on a gymnasium env.)
    register_env("toy-faulty", lambda **kw: FaultyCorridor(13, "nan"), overwrite=True)
    with pytest.raises(EnvironmentFaultLimitError, match=r"at 1 real step \(the last at step 12\), more than exploration.max_env_faults=0"):
        ExplorationRun(config(tmp_path, 40, "env=toy-faulty", "evaluation.tasks=[]", "exploration.max_env_faults=0")).run()
    log = TransitionLog.open(tmp_path)
    assert len(log) == 12 and torch.isfinite(log.read()["next", "observation"]).all()
    # With the default maximum the same env's fault is refused and the run completes.
    ExplorationRun(config(tmp_path, 40, "env=toy-faulty", "evaluation.tasks=[]")).run()
    assert torch.equal(TransitionLog.open(tmp_path).read()["step"], torch.arange(40))
    assert read_rows(tmp_path / "exploration_metrics.csv")[-1]["env_faults"] == "2"  # 12, then 12 + 12 = 24




def test_random_actions_are_the_seeds_own_stream_whatever_else_draws(tmp_path):
    # Step k's random action is the seed's "warmup" stream at k (torchrl_bmbrl.seeding): neither
    # the global RNG, nor the collector's construction, nor a resume shifts it.
    torch.manual_seed(123)
    ExplorationRun(config(tmp_path / "whole", 40, "exploration.mode=random", "seed=3")).run()
    torch.manual_seed(456)
    ExplorationRun(config(tmp_path / "resumed", 25, "exploration.mode=random", "seed=3")).run()
    torch.rand(1000)
    ExplorationRun(config(tmp_path / "resumed", 40, "exploration.mode=random", "seed=3")).run()
    spec = make_env("toy-corridor").action_spec
    low, high = spec.space.low, spec.space.high
    expected = torch.stack([
        low + (high - low) * torch.rand(low.shape, generator=stream_generator(3, "warmup", step=k)) for k in range(40)
    ])
    for run in ("whole", "resumed"):
        torch.testing.assert_close(TransitionLog.open(tmp_path / run).read()["action"], expected, rtol=0, atol=0)


def test_resume_after_a_kill_between_two_snapshots_on_disk(tmp_path):
    # A kill after a snapshot's rename but before its clean-up leaves buffer.old beside buffer/
    # (the likely cause of one failed retry of tests/test_sweep.py, whose kill comes at a snapshot
    # step): the resumed run must still save its snapshots.
    ExplorationRun(config(tmp_path, 60)).run()
    shutil.copytree(tmp_path / "buffer", tmp_path / "buffer.old")
    ExplorationRun(config(tmp_path, 80)).run()
    assert len(load_buffer(tmp_path)) == 80 and not (tmp_path / "buffer.old").exists()
    assert torch.equal(TransitionLog.open(tmp_path).read()["step"], torch.arange(80))


# --- one writer per run dir ---------------------------------------------------------------------
# A real CLI process on the corridor whose env holds still at its 10th step until GATE exists, so
# a second process can be started while the first is mid-run.
GATED = """
import os, sys, time
sys.path.insert(0, %r)
import corridor, torch
from torchrl_bmbrl.envs.real import register_env
torch.set_num_threads(1)

class Gated(corridor.Corridor):
    def step(self, action):
        self.n = getattr(self, "n", 0) + 1
        deadline = time.time() + 120
        while self.n == 10 and not os.path.exists(os.environ["GATE"]) and time.time() < deadline:
            time.sleep(0.02)
        return super().step(action)

register_env("toy-gated", lambda **kw: Gated(), overwrite=True)
from torchrl_bmbrl.cli import main
import torchrl_bmbrl.configs.recipes  # the imports take seconds: done before waiting for GO
while "GO" in os.environ and not os.path.exists(os.environ["GO"]):
    time.sleep(0.02)
sys.exit(main(["explore", "quickstart", *sys.argv[1:]]))
""" % str(TESTS)


@pytest.mark.slow  # two CLI subprocesses
def test_a_second_process_on_the_run_dir_exits_2_naming_the_holder(tmp_path):
    run_dir, gate = tmp_path / "run", tmp_path / "gate"
    overrides = [f"run_dir={run_dir}", "exploration.steps=30", "evaluation.steps=[30]", *TINY, "env=toy-gated", "evaluation.tasks=[]",
                 "exploration.mode=random"]
    env = {**os.environ, "GATE": str(gate)}
    first = subprocess.Popen([sys.executable, "-c", GATED, *overrides], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    # The second process imports meanwhile, and starts its command once the first is mid-run.
    second = subprocess.Popen([sys.executable, "-c", GATED, *overrides], env={**env, "GO": str(tmp_path / "go")},
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 120
        while time.time() < deadline and first.poll() is None:
            # The log exists once its header does (written after the data file is created).
            if (run_dir / HEADER).exists() and len(TransitionLog.open(run_dir, repair=False)) >= 9:
                break
            time.sleep(0.05)
        assert first.poll() is None, first.stderr.read().decode()[-2000:]
        holder = json.loads((run_dir / LOCK_FILE).read_text())
        assert holder["pid"] == first.pid and holder["command"] == "explore"
        logged, config = records(run_dir), (run_dir / "config.yaml").stat().st_mtime_ns
        (tmp_path / "go").touch()
        assert second.wait(timeout=120) == 2
        stderr = second.stderr.read()
        message = stderr.strip().splitlines()[-1]
        assert message.startswith(f"bmbrl: error: {run_dir} is in use by pid {first.pid} on host {socket.gethostname()} since ")
        assert "(bmbrl explore)" in message and "Traceback" not in stderr
        # It stopped before any work: nothing of the run dir changed.
        assert records(run_dir) == logged and (run_dir / "config.yaml").stat().st_mtime_ns == config
        gate.touch()
        assert first.wait(timeout=120) == 0, first.stderr.read().decode()[-2000:]
    finally:
        gate.touch()
        for proc in (first, second):
            if proc.poll() is None:
                proc.kill()
    assert torch.equal(TransitionLog.open(run_dir).read()["step"], torch.arange(30))  # whole, each step once
    assert (run_dir / LOCK_FILE).read_text() == ""  # released on exit


def dead_pid() -> int:
    proc = subprocess.Popen(["true"])
    proc.wait()
    return proc.pid


def holder_record(pid, host=None):
    return json.dumps({"pid": pid, "host": host or socket.gethostname(), "command": "explore", "time": 0.0,
                       "started": "2026-01-01 00:00:00 UTC"})


def test_a_lock_left_by_a_dead_holder_is_taken_over_with_a_warning(tmp_path, caplog):
    pid = dead_pid()
    (tmp_path / LOCK_FILE).write_text(holder_record(pid))  # a SIGKILLed holder's record; its flock went with it
    with caplog.at_level(logging.WARNING):
        with locked_run_dir(tmp_path, command="evaluate") as holder:
            assert holder["pid"] == os.getpid()
            assert json.loads((tmp_path / LOCK_FILE).read_text())["command"] == "evaluate"
    assert f"taking over the lock of pid {pid} on host {socket.gethostname()}" in caplog.text
    assert (tmp_path / LOCK_FILE).read_text() == ""


def test_a_held_lock_is_never_shared(tmp_path):
    with locked_run_dir(tmp_path, command="explore") as holder:
        # Another open file description (what another process has): flock refuses it.
        fd = os.open(tmp_path / LOCK_FILE, os.O_RDWR)
        try:
            with pytest.raises(BlockingIOError):
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        finally:
            os.close(fd)
        # Another thread of this process is refused too; the holding thread re-enters.
        errors = []
        thread = threading.Thread(target=lambda: errors.append(_try_lock(tmp_path)))
        thread.start()
        thread.join()
        assert "another thread of this process" in str(errors[0])
        with locked_run_dir(tmp_path, command="evaluate") as inner:
            assert inner is holder
    # Another holder's flock: refused at once, naming it.
    fd = os.open(tmp_path / LOCK_FILE, os.O_RDWR)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        os.write(fd, holder_record(4242, "node7").encode())
        with pytest.raises(RunDirLockedError, match=rf"{tmp_path} is in use by pid 4242 on host node7 since 2026-01-01"):
            with locked_run_dir(tmp_path, command="explore"):
                pass
    finally:
        os.close(fd)


def _try_lock(run_dir):
    try:
        with locked_run_dir(run_dir, command="explore"):
            return None
    except RunDirLockedError as err:
        return err


def test_without_flock_the_holder_record_is_the_lock(tmp_path, monkeypatch, caplog):
    def no_flock(fd, op):
        raise OSError(errno.ENOLCK, "No locks available")

    monkeypatch.setattr(run_lock.fcntl, "flock", no_flock)
    lock = tmp_path / LOCK_FILE
    for record in (holder_record(os.getppid()), holder_record(dead_pid(), "node7")):  # alive here; elsewhere: unknown
        lock.write_text(record)
        with pytest.raises(RunDirLockedError, match="no flock, so the lock is the record"):
            with locked_run_dir(tmp_path, command="explore"):
                pass
        assert lock.read_text() == record  # untouched
    pid = dead_pid()
    lock.write_text(holder_record(pid))
    with caplog.at_level(logging.WARNING):
        with locked_run_dir(tmp_path, command="explore") as holder:
            assert json.loads(lock.read_text()) == holder
    assert "does not support flock" in caplog.text and f"taking over the lock of pid {pid}" in caplog.text
    assert lock.read_text() == ""


# --- snapshots are data, never code ---------------------------------------------------------------
def shared_snapshot(folder, n=40):
    """A standalone buffer snapshot (no run dir around it), as a user would pass it with data=."""
    g = torch.Generator().manual_seed(0)
    data = TensorDict({"observation": torch.randn(n, 3, generator=g), "action": torch.rand(n, 2, generator=g),
                       ("next", "observation"): torch.randn(n, 3, generator=g),
                       ("next", "done"): torch.zeros(n, 1, dtype=torch.bool)}, [n])
    buffer = new_buffer(n)
    buffer.extend(data)
    save_buffer(buffer, folder)
    return data


def test_a_snapshot_whose_pickle_would_run_code_is_refused_by_calibrate_data(tmp_path, capsys):
    snapshot, marker = tmp_path / "shared" / "buffer", tmp_path / "pwned"
    shared_snapshot(snapshot)
    payload = pickle.dumps(_Payload(marker))  # unpickling it calls Path.touch(marker)
    (snapshot / "prefetch.pkl").write_bytes(payload)
    rc = main(["calibrate", "calibration_quick", f"data={snapshot}", f"output_dir={tmp_path / 'out'}"])
    err = capsys.readouterr().err
    assert rc == 2 and not marker.exists()  # refused, and the payload never ran
    assert f"{snapshot / 'prefetch.pkl'}: a pickle that would import or call code" in err
    assert not (tmp_path / "out").exists()  # before any work
    pickle.loads(payload)  # the payload is real: a plain unpickling runs it
    assert marker.exists()


def _set_json(path, change):
    meta = json.loads(path.read_text())
    change(meta)
    path.write_text(json.dumps(meta))


CRAFTED = {
    "storage/meta.json names a class": (
        lambda s: _set_json(s / "storage" / "meta.json", lambda m: m.update(_class="os:system")),
        "storage/meta.json: describes a 'os:system'"),
    "storage/meta.json names an object dtype": (
        lambda s: _set_json(s / "storage" / "meta.json", lambda m: m["observation"].update(dtype="object")),
        "storage/meta.json: entry 'observation' has dtype 'object'"),
    "storage/meta.json names a path outside": (
        lambda s: _set_json(s / "storage" / "meta.json", lambda m: m.update({"../../../etc/passwd": m["observation"]})),
        "storage/meta.json: entry '../../../etc/passwd' is not a plain entry name"),
    "storage/next/meta.json is not JSON": (
        lambda s: (s / "storage" / "next" / "meta.json").write_text("{'oops'"), "storage/next/meta.json: not JSON"),
    "storage_metadata.json has a bad len": (
        lambda s: _set_json(s / "storage" / "storage_metadata.json", lambda m: m.update(len="40; import os")),
        "storage/storage_metadata.json: 'len' is '40; import os'"),
    "a memmap of the wrong size": (
        lambda s: (s / "storage" / "observation.memmap").write_bytes(b"\0" * 12),
        "storage/observation.memmap: 12 bytes, but meta.json describes torch.float32 [40, 3]: 480 bytes"),
    "a memmap that is a symlink": (
        lambda s: ((s / "storage" / "action.memmap").unlink(), (s / "storage" / "action.memmap").symlink_to("/dev/zero")),
        "storage/action.memmap: not a regular file"),
    "a pickle elsewhere in the snapshot": (
        lambda s: ((s / "sampler").mkdir(), (s / "sampler" / "state.pkl").write_bytes(pickle.dumps(os.system))),
        "sampler/state.pkl: a pickle that would import or call code (STACK_GLOBAL"),
}


@pytest.mark.parametrize("case", list(CRAFTED))
def test_a_crafted_snapshot_file_is_refused_naming_it(tmp_path, case):
    craft, message = CRAFTED[case]
    snapshot = tmp_path / "buffer"
    data = shared_snapshot(snapshot)
    assert torch.equal(load_buffer(snapshot).storage[:40]["observation"], data["observation"])  # untouched: read back
    craft(snapshot)
    with pytest.raises(UnsafeSnapshotError, match=re.escape(f"{snapshot}/{message}")):
        load_buffer(snapshot)


def test_snapshots_are_torchrl_dumps_layout_both_ways(tmp_path):
    data = shared_snapshot(tmp_path / "ours")
    # TorchRL reads ours (no prefetch.pkl)...
    theirs = new_buffer(40)
    theirs.loads(str(tmp_path / "ours"))
    assert not (tmp_path / "ours" / "prefetch.pkl").exists()
    assert (theirs.storage[:40].exclude("index") == data).all()
    # ... and we read a snapshot TorchRL's dumps wrote (older run dirs), without its pickle.
    dumped = new_buffer(40)
    dumped.extend(data)
    dumped.dumps(str(tmp_path / "dumped"))
    assert (tmp_path / "dumped" / "prefetch.pkl").exists()
    assert (load_buffer(tmp_path / "dumped").storage[:40].exclude("index") == data).all()


# --- a full disk ----------------------------------------------------------------------------------
class DiskFull:
    """Writes of the run file ``name`` fail as on a full disk, from its ``after``-th write on.

    A failing write first puts part of its bytes on disk, as a real one does; ``torch.save``
    raises the RuntimeError it raises on a full disk. Every way the package writes a run file goes
    through one of the functions patched here (``write_all``, ``Path.write_text``, ``torch.save``,
    the snapshot's ``open``).
    """

    def __init__(self, monkeypatch, name, after=0):
        self.name, self.after, self.hits = name, after, 0
        real_write_all, real_write_text, real_save = run_files.write_all, pathlib.Path.write_text, torch.save
        real_open = open

        def write_all(fd, data):
            if self.full(os.readlink(f"/proc/self/fd/{fd}")):
                os.write(fd, bytes(data)[: len(data) // 2])
                raise OSError(errno.ENOSPC, "No space left on device")
            real_write_all(fd, data)

        def write_text(path, text, *args, **kwargs):
            if self.full(path):
                real_write_text(path, text[: len(text) // 2])
                raise OSError(errno.ENOSPC, "No space left on device")
            return real_write_text(path, text, *args, **kwargs)

        def save(obj, f, *args, **kwargs):
            if self.full(f):
                pathlib.Path(f).write_bytes(b"PK\x03\x04 torn")
                raise RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos 5824 vs 5712")
            return real_save(obj, f, *args, **kwargs)

        def snapshot_open(path, *args, **kwargs):
            if self.full(path):
                raise OSError(errno.ENOSPC, "No space left on device")
            return real_open(path, *args, **kwargs)

        for module in (run_files, transition_log, run_lock):
            monkeypatch.setattr(module, "write_all", write_all)
        monkeypatch.setattr(pathlib.Path, "write_text", write_text)
        monkeypatch.setattr(torch, "save", save)
        monkeypatch.setattr(snapshot, "open", snapshot_open, raising=False)

    def full(self, path) -> bool:
        # The file a write is for: its temporary copy (x.tmp) and a snapshot's files count as it.
        parts = pathlib.Path(path).parts
        if not any(p.removesuffix(".tmp") == self.name for p in parts[-4:]):
            return False
        self.hits += 1
        return self.hits > self.after


FULL_DISK_SITES = [  # (file, command, writes of it that succeed first), in the order a run meets them
    ("transitions.bin", "explore", 12), ("checkpoint.pt", "explore", 0), ("buffer", "explore", 0),
    ("exploration_metrics.csv", "explore", 0), ("exploration.json", "explore", 0), ("config.yaml", "explore", 0),
    ("run.lock", "explore", 0), ("evaluation_model_30.pt", "evaluate", 0), ("evaluation.csv", "evaluate", 1),
    ("summary.csv", "evaluate", 0),
]


@pytest.mark.slow  # a run per write site
def test_a_full_disk_at_each_write_site_is_one_clear_error_and_the_rerun_resumes(tmp_path, monkeypatch, capsys):
    from torchrl_bmbrl.pipelines.commands import evaluate, explore

    # HalfCheetah at the tiny sizes of tests/tiny.py, evaluated twice at step 30.
    args = [*EXPLORATION, *EVALUATION, "evaluation.episodes=2", "exploration.save_every=10", "progress=false",
            f"run_dir={tmp_path}"]
    cfg, commands = load_config("quickstart", args), {"explore": explore, "evaluate": evaluate}
    for name, command, after in FULL_DISK_SITES:
        with monkeypatch.context() as patch:
            disk = DiskFull(patch, name, after)
            if name == "checkpoint.pt":  # the reported failure, through the command line: exit 1, no traceback
                assert main([command, "quickstart", *args]) == 1
                err = capsys.readouterr().err.strip().splitlines()[-1]
                assert err.startswith("bmbrl: error: cannot write ")
                err = err.removeprefix("bmbrl: error: ")
            else:
                with pytest.raises(RunWriteError) as failure:
                    commands[command](cfg)
                err = str(failure.value)
        assert disk.hits > after, f"{name} was not written"
        logged = len(TransitionLog.open(tmp_path, repair=False))
        assert err.startswith(f"cannot write {tmp_path / name} (")
        assert ("No space left on device" in err) != ("unexpected pos 5824 vs 5712" in err)
        assert f"{tmp_path / DATA} holds {logged} transitions safely" in err and "rerun the same command" in err
        # Nothing half-written is left where a resume reads: no torn record, no temporary copy.
        log = TransitionLog.open(tmp_path, repair=False)
        assert (tmp_path / DATA).stat().st_size == len(log) * log._record.itemsize, name
        assert not list(tmp_path.glob("*.tmp")) and (tmp_path / LOCK_FILE).read_text() == "", name
        if (tmp_path / "evaluation.csv").exists():
            assert (tmp_path / "evaluation.csv").read_text().endswith("\n")  # a failed append is cut back off
        if (tmp_path / "checkpoint.pt").exists():
            torch.load(tmp_path / "checkpoint.pt", weights_only=True)
        if (tmp_path / "buffer").exists():
            saved = load_buffer(tmp_path / "buffer").storage[:]["observation"]
            assert torch.equal(saved, log.read()["observation"][: len(saved)])
    # Space freed: the same commands resume and complete.
    explore(cfg)
    evaluate(cfg)
    assert torch.equal(TransitionLog.open(tmp_path).read()["step"], torch.arange(30))
    # The final save, cut short three times, was completed by a rerun: the snapshot holds every step.
    assert json.loads((tmp_path / "exploration.json").read_text())["step"] == 30
    assert torch.equal(load_buffer(tmp_path / "buffer").storage[:]["observation"], TransitionLog.open(tmp_path).read()["observation"])
    assert [int(r["step"]) for r in read_rows(tmp_path / "exploration_metrics.csv")] == [10, 20, 30]
    rows = [(r["step"], r["task"], r["episode"]) for r in read_rows(tmp_path / "evaluation.csv")]
    assert sorted(rows) == [("30", "halfcheetah-running", "0"), ("30", "halfcheetah-running", "1")]


# A real full disk: a 1 MiB tmpfs in a private mount namespace (unshare -Urm: no root needed where
# user namespaces are allowed), filled up by the env at its 30th step while the run goes on; then the
# filler is deleted (space freed) and the same command reruns.
FILLING = """
import contextlib, io, json, os, pathlib, shutil, subprocess, sys
tests, mount, out = sys.argv[1:4]
sys.path.insert(0, tests)
subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "none", mount], check=True)
import corridor, torch
from torchrl_bmbrl.envs.real import register_env
torch.set_num_threads(1)
filler, filled = pathlib.Path(mount) / "filler", []

class Filling(corridor.Corridor):
    def step(self, action):
        self.n = getattr(self, "n", 0) + 1
        if self.n == 30 and not filled:  # once, in the first run
            filled.append(True)
            with open(filler, "wb", buffering=0) as f:
                with contextlib.suppress(OSError):
                    while True:
                        f.write(bytes(4096))
        return super().step(action)

register_env("toy-filling", lambda **kw: Filling(), overwrite=True)
from torchrl_bmbrl.cli import main
err = io.StringIO()
with contextlib.redirect_stderr(err):
    first = main(["explore", "quickstart", *sys.argv[4:]])
shutil.copytree(pathlib.Path(mount) / "run", pathlib.Path(out) / "full")
filler.unlink()
second = main(["explore", "quickstart", *sys.argv[4:]])
shutil.copytree(pathlib.Path(mount) / "run", pathlib.Path(out) / "resumed")
(pathlib.Path(out) / "result.json").write_text(json.dumps({"first": first, "second": second, "stderr": err.getvalue()}))
"""


@pytest.mark.slow
def test_a_run_on_a_filesystem_that_fills_up_says_so_and_resumes(tmp_path):
    if shutil.which("unshare") is None or subprocess.run(["unshare", "-Urm", "true"], capture_output=True).returncode:
        pytest.skip("no user namespaces here: test_a_full_disk_at_each_write_site_... injects the failures instead")
    mount, out = tmp_path / "mnt", tmp_path / "out"
    mount.mkdir()
    out.mkdir()
    overrides = [f"run_dir={mount / 'run'}", "exploration.steps=60", "evaluation.steps=[60]", *TINY, "env=toy-filling", "evaluation.tasks=[]"]
    proc = subprocess.run(["unshare", "-Urm", sys.executable, "-c", FILLING, str(TESTS), str(mount), str(out), *overrides],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads((out / "result.json").read_text())
    full, resumed = out / "full", out / "resumed"
    logged = len(TransitionLog.open(full, repair=False))
    message = next(line for line in result["stderr"].splitlines() if line.startswith("bmbrl: error:"))
    assert result["first"] == 1 and 30 <= logged < 60, message
    assert message.startswith(f"bmbrl: error: cannot write {mount / 'run'}/")
    assert f"{mount / 'run' / DATA} holds {logged} transitions safely" in message and "Free space" in message
    assert not list(full.glob("*.tmp"))
    print(message)  # which file the full disk hit first (checkpoint.pt here: torch.save's 'unexpected pos')
    assert result["second"] == 0
    data = TransitionLog.open(resumed).read()
    assert torch.equal(data["step"], torch.arange(60))
    assert records(resumed)[: len(records(full))] == records(full)  # the logged steps, bit for bit


# --- the kill soak ----------------------------------------------------------------------------------
SOAK = """
import sys
import torch
torch.set_num_threads(1)
from torchrl_bmbrl.cli import main
sys.exit(main(["explore", "quickstart", *sys.argv[1:]]) or main(["evaluate", "quickstart", *sys.argv[1:]]))
"""


def soak_progress(run_dir):
    """What a run has durably done: logged steps, evaluation models, evaluation rows."""
    try:
        logged = len(TransitionLog.open(run_dir, repair=False))
    except (FileNotFoundError, CorruptLogError):
        logged = 0
    return logged, len(list(run_dir.glob("evaluation_model_*.pt"))), len(read_rows(run_dir / "evaluation.csv"))


def soak_phase(run_dir, pid):
    try:
        holder = json.loads((run_dir / LOCK_FILE).read_text())
    except (FileNotFoundError, ValueError):
        return None
    return holder["command"] if holder.get("pid") == pid else None


@pytest.mark.slow
def test_kill_soak_20_sigkills_across_exploration_and_evaluation(tmp_path):
    # 400 steps: an exploration long enough to take its 12 kills (at 200 steps it no longer was,
    # once the episode collector made each re-plan about twice as fast).
    steps, episodes, kills_wanted, explore_kills = 400, 4, 20, 12
    eval_steps = [100, 200, 300, 400]
    args = [*EXPLORATION, *EVALUATION, f"exploration.steps={steps}", "exploration.save_every=25",
            f"evaluation.steps=[{','.join(map(str, eval_steps))}]", f"evaluation.episodes={episodes}", "progress=false",
            "threads=1"]
    run_dir, rng, started = tmp_path / "soak", random.Random(0), time.time()
    command = [sys.executable, "-c", SOAK, *args, f"run_dir={run_dir}"]
    kills, log_before, rows_before = [], b"", {}
    while len(kills) < kills_wanted:
        before = soak_progress(run_dir)
        proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        want = "explore" if len(kills) < explore_kills else "evaluate"
        # Kill once this attempt made durable progress (so the soak always ends) in the phase wanted
        # (evaluation, once the exploration had its share), at a random moment after that.
        deadline = time.time() + 300
        while proc.poll() is None and time.time() < deadline:
            phase = soak_phase(run_dir, proc.pid)
            if phase is not None and soak_progress(run_dir) != before and (phase == want or want == "explore"):
                break
            time.sleep(0.01)
        assert proc.poll() is None, f"the run ended after {len(kills)} kills, nothing left to kill: {kills}"
        time.sleep(rng.uniform(0.0, 0.5))
        phase = soak_phase(run_dir, proc.pid) or "exiting"
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        kills.append((phase, soak_progress(run_dir)))
        # Every record and row written before this kill is still there, unchanged.
        assert records(run_dir)[: len(log_before)] == log_before, f"kill {len(kills)} changed logged steps"
        TransitionLog.open(run_dir)  # whole records, checksums and step indices (a torn tail is dropped)
        log_before = records(run_dir)
        rows = [r for r in read_rows(run_dir / "evaluation.csv")]
        keyed = {(r["step"], r["task"], r["episode"]): r["return"] for r in rows}
        assert len(keyed) == len(rows), f"kill {len(kills)}: an evaluation row twice"
        assert all(keyed[k] == v for k, v in rows_before.items()), f"kill {len(kills)} changed a written row"
        rows_before = keyed
    final = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert final.returncode == 0, final.stderr[-3000:]
    wall = time.time() - started

    log = TransitionLog.open(run_dir).read()
    assert torch.equal(log["step"], torch.arange(steps))  # every step exactly once
    rows = read_rows(run_dir / "evaluation.csv")
    keys = [(int(r["step"]), r["task"], int(r["episode"])) for r in rows]
    assert sorted(keys) == [(s, "halfcheetah-running", k) for s in eval_steps for k in range(episodes)]  # each once
    assert all(rows_before[k] == r["return"] for r in rows for k in [(r["step"], r["task"], r["episode"])] if k in rows_before)
    snapshot = load_buffer(run_dir / "buffer").storage[:]
    for key in TRANSITION_KEYS:  # the final snapshot is the log
        assert torch.equal(snapshot[key], log[key]), key
    assert (run_dir / LOCK_FILE).read_text() == ""

    # Against uninterrupted runs. The exploration: the same transitions up to the first kill in it;
    # after that a resumed run starts a new real episode, re-seeded from (seed, step), with a fresh
    # agent, so it is another trajectory. The evaluation of the same buffer: the same evaluation
    # models (fitted from a seed of the step); an episode redone after a kill may score otherwise
    # (its agent's training draws from the global RNG, whose state depends on the episodes that
    # process ran before it).
    cli = [sys.executable, "-m", "torchrl_bmbrl.cli"]
    reference, evaluated = tmp_path / "reference", tmp_path / "evaluated"
    assert subprocess.run([*cli, "explore", "quickstart", *args, f"run_dir={reference}"], capture_output=True,
                          timeout=600).returncode == 0
    evaluated.mkdir()
    for name in ("config.yaml", "transitions.json", DATA):
        shutil.copy(run_dir / name, evaluated / name)
    assert subprocess.run([*cli, "evaluate", "quickstart", *args, f"run_dir={evaluated}"], capture_output=True,
                          timeout=600).returncode == 0
    first_kill = next(progress[0] for phase, progress in kills if phase == "explore")
    ref = TransitionLog.open(reference).read()
    assert first_kill > 0 and (ref[:first_kill] == log[:first_kill]).all()
    same = int((ref["observation"] == log["observation"]).all(-1).long().cumprod(0).sum())
    for s in eval_steps:
        ours = torch.load(run_dir / f"evaluation_model_{s}.pt", weights_only=True)["model"]
        theirs = torch.load(evaluated / f"evaluation_model_{s}.pt", weights_only=True)["model"]
        assert ours.keys() == theirs.keys() and all(torch.equal(ours[k], theirs[k]) for k in ours), s
    uninterrupted = {(r["step"], r["task"], r["episode"]): r["return"] for r in read_rows(evaluated / "evaluation.csv")}
    rows_equal = sum(uninterrupted[(r["step"], r["task"], r["episode"])] == r["return"] for r in rows)
    in_explore = sum(phase == "explore" for phase, _ in kills)
    print(f"\nsoak: {len(kills)} SIGKILLs ({in_explore} in exploration, {len(kills) - in_explore} in evaluation or "
          f"between), {steps} steps logged once each, {len(rows)} evaluation rows once each, wall {wall:.0f} s "
          f"(kills and resumes); first exploration kill at step {first_kill}, same transitions as the uninterrupted "
          f"run for the first {same} steps; evaluation models equal to an uninterrupted evaluation of the same "
          f"buffer; {rows_equal}/{len(rows)} rows equal to its rows")
    print("kills (phase, (logged, models, rows)):", kills)
    assert in_explore >= explore_kills - 2 and len(kills) - in_explore >= kills_wanted - explore_kills


def test_a_direct_exploration_call_is_not_a_second_writer(tmp_path):
    # Studies and scripts call ExplorationRun.run() without a recipe's lock: it takes the
    # run dir's lock itself (re-entrant for a recipe that already holds it).
    cfg = load_config("quickstart", [*EXPLORATION, f"run_dir={tmp_path}", "progress=false", "compare={}"])
    errors = []
    with locked_run_dir(tmp_path, command="explore"):
        thread = threading.Thread(target=lambda: errors.append(_try(lambda: ExplorationRun(cfg).run())))
        thread.start()
        thread.join()
        assert isinstance(errors[0], RunDirLockedError) and "another thread of this process" in str(errors[0])
        assert not (tmp_path / "transitions.bin").exists()  # refused before writing anything
        ExplorationRun(cfg).run()  # the holder itself re-enters
    assert len(load_buffer(tmp_path)) == 30


def _try(fn):
    try:
        fn()
    except Exception as err:  # noqa: BLE001  (the test inspects what was raised)
        return err


def test_append_rows_writes_other_columns_as_one_whole_row_per_call(tmp_path):
    """The studies' CSVs go through the same appender as the evaluation's, with their own columns."""
    from torchrl_bmbrl.storage.results import append_rows

    path = tmp_path / "study.csv"
    append_rows(path, [{"task": "a", "seed": 0}], fields=["task", "seed"])
    append_rows(path, [{"task": "b", "seed": 1}, {"task": "c", "seed": 2}], fields=["task", "seed"])
    assert path.read_text().splitlines() == ["task,seed", "a,0", "b,1", "c,2"]
    assert [r["task"] for r in read_rows(path)] == ["a", "b", "c"]
    with pytest.raises(ValueError, match="other"):  # a column the header does not name
        append_rows(path, [{"task": "d", "other": 3}], fields=["task", "seed"])
    assert len(path.read_text().splitlines()) == 4  # nothing of the refused row was written
