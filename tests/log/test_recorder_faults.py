"""The MCAP recording path under a full disk, a killed writer and a bad ``--log-dir``.

A full disk is the real ENOSPC of the Linux device /dev/full: :data:`FILL_DISK` points every
descriptor open on the log at /dev/full, so from that moment each write to it fails as on a
full disk while what was written stays in the file.  In-process for the thread writer; in the
writer child through a ``sitecustomize`` (on the child's PYTHONPATH) that does it on SIGUSR1.
"""

from __future__ import annotations

import gc
import json
import logging
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from companion.errors import RecorderError
from companion.log.inspect import main as inspect_main
from companion.log.inspect import read_log, summarize
from companion.log.recorder import McapRecorder, companion_log_path
from companion.mavlink.link import MavlinkLink
from companion.mavlink.transport import MemoryTransport
from companion.nav.config import load_pilot_config
from companion.nav.pilot import Pilot
from companion.runner import LinkSettings, Runner, SetpointMode, exploration_rng
from simbridge.sim.episode import run_episode
from simbridge.sim.scenario import episode_streams, load_scenario
from simbridge.vehicle.autopilot import EpisodeStepper, Vehicle, VehicleSettings
from simbridge.vehicle.truthlog import TruthRecorder, truth_log_path

EPOCH_NS = 1_750_000_000_000_000_000
DT_NS = 100_000_000
SEED = 3
ROOT = Path(__file__).resolve().parents[2]
#: a record or a close taking this long has hung (not a speed target)
_HANG_S = 0.5
_CLOSE_HANG_S = 15.0

FILL_DISK = '''
import os
import signal


def fill_disk(target):
    """Point every descriptor open on ``target`` at /dev/full; returns how many."""
    full = os.open("/dev/full", os.O_WRONLY)
    hits = 0
    try:
        for name in os.listdir("/proc/self/fd"):
            try:
                if os.readlink(f"/proc/self/fd/{name}") == target:
                    os.dup2(full, int(name))
                    hits += 1
            except OSError:
                pass
    finally:
        os.close(full)
    return hits


if os.environ.get("FAULT_FILL_DISK"):
    signal.signal(signal.SIGUSR1, lambda *_: fill_disk(os.environ["FAULT_FILL_DISK"]))
'''


def fill_disk_here(path: Path) -> None:
    namespace: dict = {}
    exec(FILL_DISK, namespace)  # the same code the writer child runs on SIGUSR1
    assert namespace["fill_disk"](str(path.resolve())) == 1


def arm_fill_disk_in_children(monkeypatch, tmp_path: Path, log: Path) -> None:
    """Writer children started from now on fill their disk when they get SIGUSR1."""
    folder = tmp_path / "fault-inject"
    folder.mkdir()
    (folder / "sitecustomize.py").write_text(FILL_DISK)
    monkeypatch.setenv(
        "PYTHONPATH", os.pathsep.join(filter(None, [str(folder), os.environ.get("PYTHONPATH")]))
    )
    monkeypatch.setenv("FAULT_FILL_DISK", str(log.resolve()))


def wait_until(predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.01)


@pytest.fixture(scope="module")
def episode():
    scenario = load_scenario("swirl").resolve(episode_streams(SEED))
    return run_episode(scenario, load_pilot_config(None), seed=SEED, keep_records=True)


class Subject:
    """A companion log or a truth log, recorded one step at a time (each call timed)."""

    def __init__(self, kind: str, path: Path, episode, writer: str) -> None:
        self.kind, self.path, self.episode = kind, path, episode
        self.durations_s: list[float] = []
        self.submitted = 0
        common = dict(metadata={"scenario": "swirl"}, attachments={}, writer=writer)
        if kind == "companion":
            self.rec = McapRecorder(path, flush_interval_s=0.05, **common)
        else:
            self.rec = TruthRecorder(path, flush_interval_s=0.05, **common)

    def record(self, n: int) -> None:
        k = n % len(self.episode.records)
        t_ns = EPOCH_NS + n * DT_NS
        t0 = time.perf_counter()
        if self.kind == "companion":
            self.rec.record_step(replace(self.episode.records[k], step=n), log_time_ns=t_ns)
        else:
            s = self.episode.states[k]
            self.rec.record(
                n,
                log_time_ns=t_ns,
                state=s,
                field_accel=np.zeros(2),
                command=self.episode.commands[k],
                noise=np.zeros(4),
            )
        self.durations_s.append(time.perf_counter() - t0)
        self.submitted += 1

    def steps_in_file(self) -> int:
        log = read_log(self.path)
        if self.kind == "companion":
            s = summarize(log)
            assert s["missing_steps"] == 0 and s["first_step"] in (0, None)
            return int(s["steps"])
        steps = [m["step"] for _, m in log.topic("/simbridge/truth")]
        assert steps == list(range(len(steps)))
        return len(steps)


def errors_logged(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.levelno >= logging.ERROR]


# ------------------------------------------------------------------------------ full disk


@pytest.mark.parametrize("kind", ["companion", "truth"])
@pytest.mark.parametrize("writer", ["thread", "process"])
def test_a_full_disk_mid_run_is_reported_once_and_every_record_is_accounted_for(
    kind, writer, episode, tmp_path, monkeypatch, caplog, capfd
):
    path = tmp_path / f"{kind}.mcap"
    if writer == "process":
        arm_fill_disk_in_children(monkeypatch, tmp_path, path)
    sub = Subject(kind, path, episode, writer)
    rec = sub.rec
    with caplog.at_level(logging.WARNING, logger="companion"):
        for n in range(20):
            sub.record(n)
        wait_until(lambda: rec.stats["written"] == 20, 10, "the first 20 steps to be flushed")
        if writer == "thread":
            fill_disk_here(path)
        else:
            os.kill(rec.writer_pid, signal.SIGUSR1)
        n = 20
        deadline = time.monotonic() + 10
        while rec.stats["write_errors"] == 0:  # the loop goes on at ~200 Hz meanwhile
            assert time.monotonic() < deadline, "the failure was never reported"
            sub.record(n)
            n += 1
            time.sleep(0.005)
        accepted_when_noticed = rec.stats["records"] if kind == "companion" else None
        for _ in range(50):
            sub.record(n)
            n += 1
        rec.log_event("error", "after the failure", log_time_ns=EPOCH_NS + n * DT_NS)
        t0 = time.monotonic()
        rec.close()
        close_s = time.monotonic() - t0
        rec.close()  # idempotent, still quiet
    stats = rec.stats

    # the control loop: never blocked, never raised at; close returns and is quiet.  The
    # bounds detect a hang (a blocking write, a close that waits for a dead child), not a
    # speed: they are far above the loaded machine's scheduling delays (close took 2.9 s with
    # the load average at 10).  Speed is benchmarks/recorder_timing.py's.
    assert max(sub.durations_s) < _HANG_S, max(sub.durations_s)
    assert close_s < _CLOSE_HANG_S, close_s
    # reported once, naming the file and the errno, in the log and in .stats / .error
    errors = errors_logged(caplog)
    assert len(errors) == 1, errors
    assert str(path.resolve()) in errors[0]
    assert "No space left on device (ENOSPC, errno 28)" in errors[0]
    assert rec.error is not None and "ENOSPC" in rec.error and str(path.resolve()) in rec.error
    assert stats["write_errors"] == 1
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "closed after the recording failed" in warnings[0], warnings
    assert "ENOSPC" not in capfd.readouterr().err  # the writer child did not report it again
    # nothing silently lost: every step is in the file, dropped or lost
    assert stats["written"] == 20 and sub.steps_in_file() == 20
    assert stats["records"] + stats["dropped"] == sub.submitted + 1  # + the event (dropped)
    assert stats["dropped"] >= 51
    assert stats["records"] - stats["lost"] == 20
    if accepted_when_noticed is not None:
        assert stats["records"] == accepted_when_noticed  # later steps: dropped, not accepted
    # the file written so far is readable (linear scan), unfinished
    log = read_log(path)
    assert not log.finished and log.recovered


@pytest.mark.parametrize("writer", ["thread", "process"])
def test_a_full_disk_at_the_start_raises_a_clear_error_and_leaks_nothing(writer):
    with pytest.raises(RecorderError) as err:
        McapRecorder("/dev/full", metadata={}, attachments={}, writer=writer)
    message = str(err.value)
    del err  # its traceback holds the half-built recorder: collect it now, inside this test,
    gc.collect()  # so an unclosed file or pipe fails here (ResourceWarning is an error)
    assert message == "/dev/full: cannot write the log: No space left on device (ENOSPC, errno 28)"


# ------------------------------------------------------------------------------ killed writer


@pytest.mark.parametrize("kind", ["companion", "truth"])
def test_a_killed_writer_is_noticed_reported_once_and_its_file_is_recoverable(
    kind, episode, tmp_path, caplog, capsys
):
    path = tmp_path / f"{kind}.mcap"
    sub = Subject(kind, path, episode, "process")
    rec = sub.rec
    with caplog.at_level(logging.WARNING, logger="companion"):
        for n in range(20):
            sub.record(n)
        wait_until(lambda: rec.stats["written"] == 20, 10, "the first 20 steps to be flushed")
        pid = rec.writer_pid
        os.kill(pid, signal.SIGKILL)
        # noticed without a further record (the writer's pipe closes)
        wait_until(lambda: rec.stats["write_errors"] == 1, 5, "the death to be noticed")
        for n in range(20, 50):
            sub.record(n)
        t0 = time.monotonic()
        rec.close()
        close_s = time.monotonic() - t0
    stats = rec.stats
    assert max(sub.durations_s) < _HANG_S and close_s < _CLOSE_HANG_S  # hangs, not speed
    errors = errors_logged(caplog)
    assert len(errors) == 1, errors
    assert f"(pid {pid}) was killed by SIGKILL" in errors[0] and str(path) in errors[0]
    assert rec.error == errors[0].split("; recording stopped")[0]
    assert stats["records"] == 20 and stats["dropped"] == 30 and stats["lost"] == 0
    assert stats["written"] == 20 and sub.steps_in_file() == 20
    log = read_log(path)
    assert not log.finished and log.recovered
    if kind == "companion":  # `companion inspect` reads it
        assert inspect_main([str(path), "--json"]) == 0
        out = json.loads(capsys.readouterr().out)
        assert out["steps"] == 20 and out["recovered_by_linear_scan"] is True


# ------------------------------------------------------------------------------ the companion


class FakeClock:
    def __init__(self) -> None:
        self.t = 1000.0
        self.auto_s = 0.0

    def __call__(self) -> float:
        self.t += self.auto_s
        return self.t


@pytest.mark.parametrize("fault", ["writer killed", "disk full"])
def test_the_companion_keeps_flying_when_its_recording_fails(fault, tmp_path, monkeypatch, caplog):
    """The real Runner and Pilot against the lockstep vehicle (memory link, fake clock): the
    episode with a recording that fails after 40 steps is exactly the one without a log."""
    scenario = load_scenario("swirl").resolve(episode_streams(SEED))
    config = load_pilot_config(None)
    reference = run_episode(scenario, config, seed=SEED, wire_float32=True)
    path = tmp_path / "companion.mcap"
    if fault == "disk full":
        arm_fill_disk_in_children(monkeypatch, tmp_path, path)
    rec = McapRecorder(path, metadata={}, attachments={}, flush_interval_s=0.05)
    clock, said = FakeClock(), []
    va, ca = MemoryTransport.pair()
    vehicle = Vehicle(
        MavlinkLink(va, 1, 1, clock=clock),
        EpisodeStepper(scenario, noise_rng=episode_streams(SEED).noise),
        settings=VehicleSettings(lockstep=True),
        clock=clock,
        say=lambda level, text: said.append(text),
    )
    runner = Runner(
        MavlinkLink(ca, 1, 191, clock=clock),
        Pilot(config, rng=exploration_rng(SEED)),
        dt_s=scenario.dt_s,
        settings=LinkSettings(setpoint_mode=SetpointMode.ACCEL),  # the ideal base Vehicle
        recorder=rec,
        clock=clock,
        say=lambda level, text: said.append(text),
    )

    def fly(until) -> None:
        for _ in range(100_000):
            vehicle.poll(0.0)
            runner.poll(0.0)
            if until():
                return
            clock.t += 0.001
        raise AssertionError("the episode did not get there")

    with caplog.at_level(logging.WARNING, logger="companion"):
        fly(lambda: runner.steps >= 40)
        wait_until(lambda: summarize(read_log(path))["steps"] == 40, 10, "40 steps on disk")
        os.kill(rec.writer_pid, signal.SIGKILL if fault == "writer killed" else signal.SIGUSR1)
        fly(lambda: vehicle.stepper.done)
        wait_until(lambda: rec.stats["write_errors"] == 1, 5, "the failure to be noticed")
        clock.auto_s = 0.01  # the disarm waits for its ack on this clock
        t0 = time.monotonic()
        runner.shutdown()
        shutdown_s = time.monotonic() - t0
    s = vehicle.summary()
    np.testing.assert_array_equal(np.array(s["states"]), reference.states)
    assert s["reached"] == reference.reached and runner.steps == reference.steps
    assert s["late_setpoints"] == s["missing_setpoints"] == s["failsafes"] == 0
    assert shutdown_s < 3.0 and rec.closed
    assert not [t for t in said if "recording stopped" in t or "closing the log" in t], said
    errors = errors_logged(caplog)
    assert len(errors) == 1, errors
    assert ("SIGKILL" if fault == "writer killed" else "ENOSPC") in errors[0]
    stats = rec.stats
    assert stats["dropped"] > 0 and stats["write_errors"] == 1
    log = read_log(path)
    assert not log.finished and log.recovered
    steps = summarize(log)
    assert steps["first_step"] == 0 and steps["missing_steps"] == 0
    assert 40 <= steps["steps"] < reference.steps


# ------------------------------------------------------------------------------ --log-dir


def test_a_log_dir_that_cannot_be_a_directory_raises_naming_it(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("not a directory\n")
    with pytest.raises(RecorderError, match=r"log directory .*afile: exists and is not a dir"):
        companion_log_path(afile)
    with pytest.raises(
        RecorderError,
        match=r"log directory .*afile/logs: cannot create it: "
        r"Not a directory \(ENOTDIR, errno 20\)",
    ):
        truth_log_path(afile / "logs")
    with pytest.raises(RecorderError, match=r"afile/x: cannot create it"):
        McapRecorder(afile / "x" / "run.mcap", metadata={}, attachments={}, writer="thread")


def _cli(*args: str, cwd: Path) -> subprocess.Popen[str]:
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    return subprocess.Popen(
        [sys.executable, "-m", *args],
        cwd=cwd,
        env=env,
        text=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )


def test_both_programs_fail_fast_with_exit_2_on_a_bad_log_dir(tmp_path):
    """``companion --udp`` and ``simbridge run``: exit 2 and one line naming the directory,
    before the link is used: the companion's port is held by this test (binding it first would
    fail differently) and a socket on the vehicle's --out port receives nothing."""
    (tmp_path / "afile").write_text("not a directory\n")
    busy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    heard = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        busy.bind(("127.0.0.1", 0))
        heard.bind(("127.0.0.1", 0))
        heard.setblocking(False)
        udp_in, udp_out = busy.getsockname()[1], heard.getsockname()[1]
        runs = {}
        for bad in ("afile", "afile/logs"):
            runs["companion", bad] = _cli(
                "companion.cli", "--udp", f"127.0.0.1:{udp_in}", "--log-dir", bad, cwd=tmp_path
            )
            runs["simbridge", bad] = _cli(
                "simbridge.cli",
                "run",
                "--out",
                f"udpout:127.0.0.1:{udp_out}",
                "--log-dir",
                bad,
                cwd=tmp_path,
            )
        try:
            results = {
                key: (proc.communicate(timeout=30), proc.returncode) for key, proc in runs.items()
            }
        finally:
            for proc in runs.values():
                if proc.poll() is None:
                    proc.kill()
                    proc.communicate()
        with pytest.raises(BlockingIOError):
            heard.recv(2048)
    finally:
        busy.close()
        heard.close()
    for (program, bad), ((out, err), code) in results.items():
        lines = err.strip().splitlines()
        assert code == 2, (program, bad, err)
        assert out == "" and len(lines) == 1, (program, bad, out, err)
        prefix = "companion: error:" if program == "companion" else "simbridge run: error:"
        reason = (
            "exists and is not a directory"
            if bad == "afile"
            else "cannot create it: Not a directory (ENOTDIR, errno 20)"
        )
        assert lines[0] == f"{prefix} log directory {bad}: {reason}", lines
