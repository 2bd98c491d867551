"""End to end: ``simbridge run`` and ``companion --udp`` as real processes on 127.0.0.1.

Every process is started by a test and always stopped (the ``procs`` fixture kills leftovers).
A test socket on a second ``--out`` plays the ground station (and the attacker).
"""

from __future__ import annotations

import importlib.util
import json
import random
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from e2e_processes import Procs

from companion.mavlink.link import MavlinkLink
from companion.mavlink.messages import (
    MAV,
    CommandLong,
    Heartbeat,
    LocalPositionNed,
    PositionTargetLocalNed,
    SetpointLocalNed,
    StatusText,
)
from companion.mavlink.transport import MemoryTransport, UdpServerTransport
from simbridge.vehicle.cli import free_udp_port

pytestmark = pytest.mark.e2e

KEY_HEX = "5a" * 32
NEAR = """disturbance: {type: none}
initial_state: [3.0, 2.0, 0.0, 0.0]
observation: {noise_std: 0.05}
"""
HOLD = NEAR + "episode: {reach_radius: 1.0e-6, max_steps: 100000}\n"
KNOWN_MODEL = "model: K\nstate_estimator: none\nexploration: {steps: 0}\n"


class GroundStation:
    """A listener on a UDP port, as a GCS with ``--master udpin:...`` would be."""

    def __init__(self) -> None:
        self.transport = UdpServerTransport("127.0.0.1", 0)
        self.port = self.transport.address[1]
        self.memory = MemoryTransport()  # raw datagrams are kept (for replays), then parsed
        self.link = MavlinkLink(self.memory, 255, 190)  # no key: reads signed telemetry
        self.heartbeat: Heartbeat | None = None
        self.texts: list[str] = []
        self.positions = 0
        self.echoes = 0
        self.vehicle_address: tuple[str, int] | None = None
        self.frames: list[bytes] = []

    def pump(self, timeout_s: float = 0.05) -> None:
        for data, addr in self.transport.recv(timeout_s):
            self.frames.append(data)
            self.memory.inject(data, addr)
        for item in self.link.recv():
            if item.system_id == 1 and item.component_id == 1:
                self.vehicle_address = item.address  # type: ignore[assignment]
            m = item.message
            if isinstance(m, Heartbeat):
                self.heartbeat = m
            elif isinstance(m, StatusText):
                self.texts.append(m.text)
            elif isinstance(m, LocalPositionNed):
                self.positions += 1
            elif isinstance(m, PositionTargetLocalNed):
                self.echoes += 1

    def wait(self, predicate, timeout_s: float, what: str, procs: Procs) -> float:
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            self.pump()
            if predicate():
                return time.monotonic() - t0
        raise AssertionError(f"timed out after {timeout_s} s waiting for {what}\n{procs.text()}")

    def close(self) -> None:
        self.transport.close()


@pytest.fixture
def gcs():
    g = GroundStation()
    try:
        yield g
    finally:
        g.close()


def _reference(scenario: str, seed: int, autopilot: str = "ideal"):
    from companion.nav.config import load_pilot_config
    from simbridge.sim.episode import run_episode
    from simbridge.sim.scenario import episode_streams, load_scenario

    sc = load_scenario(scenario).resolve(episode_streams(seed))
    return run_episode(
        sc, load_pilot_config(None), seed=seed, wire_float32=True, autopilot=autopilot
    )


#: the paper's vehicle: acceleration setpoints, applied as they are
IDEAL_VEHICLE = ("--autopilot", "ideal")
IDEAL_COMPANION = ("--setpoint", "accel")


def _wait(proc, timeout_s, procs):
    try:
        return proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        raise AssertionError(f"process still running after {timeout_s} s\n{procs.text()}") from None


@pytest.mark.parametrize(
    ("executor", "autopilot"), [("thread", "ardusub"), ("process", "ardusub"), ("thread", "ideal")]
)
def test_lockstep_reaches_the_target_and_equals_the_in_process_episode(
    procs, gcs, tmp_path, executor, autopilot
):
    """Default flags (the ardusub vehicle, velocity setpoints) and the ideal vehicle with
    acceleration setpoints, each against ``run_episode(wire_float32=True)`` with the same
    autopilot.  With either executor: the process one's child loads its kernels before the
    handshake (paid at the first update, the wait outlasted the vehicle's failsafe)."""
    ideal = autopilot == "ideal"
    port = free_udp_port()
    logs = tmp_path / "logs"
    comp = procs.start(
        "companion",
        "--udp",
        f"127.0.0.1:{port}",
        "--seed",
        "0",
        "--log-dir",
        str(logs),
        "--lockstep",  # the identification worker's updates are waited for at their due step
        "--executor",
        executor,
        "--summary-json",
        "c.json",
        *(IDEAL_COMPANION if ideal else ()),
    )
    veh = procs.start(
        "simbridge",
        "run",
        "--scenario",
        "swirl",
        "--seed",
        "0",
        "--lockstep",
        "--out",
        f"udpout:127.0.0.1:{port}",
        "--out",
        f"udpout:127.0.0.1:{gcs.port}",
        "--log-dir",
        str(logs),
        "--summary-json",
        "v.json",
        *(IDEAL_VEHICLE if ideal else ()),
    )
    # the ground station on the second --out sees a submarine with position telemetry
    gcs.wait(lambda: gcs.heartbeat is not None and gcs.positions > 0, 20, "telemetry", procs)
    assert gcs.heartbeat.type == MAV.MAV_TYPE_SUBMARINE
    assert gcs.heartbeat.autopilot == MAV.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert _wait(veh, 60, procs) == 0
    assert procs.stop(comp) == 0
    v = json.loads((tmp_path / "v.json").read_text())
    c = json.loads((tmp_path / "c.json").read_text())
    ref = _reference("swirl", 0, autopilot)
    assert v["reached"] and v["steps"] == ref.steps
    assert c["not_following"] == 0
    np.testing.assert_allclose(np.array(v["states"]), ref.states, rtol=0, atol=1e-6)
    assert v["setpoints_applied"] == ref.steps and v["failsafes"] == 0
    assert c["steps"] == ref.steps and c["latency_us"]["p50"] is not None
    assert c["executor"] == executor and c["lockstep"] is True
    assert c["late_updates"] == 0 and c["failed_updates"] == 0 and c["skipped_updates"] == 0
    assert c["applied_updates"] > 0
    if importlib.util.find_spec("companion.log.recorder") is not None:
        assert c["log_file"] and Path(c["log_file"]).stat().st_size > 0
    if importlib.util.find_spec("simbridge.vehicle.truthlog") is not None:
        assert v["log_file"] and Path(v["log_file"]).stat().st_size > 0


def test_real_time_reaches_the_target(procs, tmp_path):
    (tmp_path / "near.yaml").write_text(NEAR)
    (tmp_path / "k.yaml").write_text(KNOWN_MODEL)
    port = free_udp_port()
    comp = procs.start("companion", "--udp", f"127.0.0.1:{port}", "--config", "k.yaml", "--no-log")
    veh = procs.start(
        "simbridge",
        "run",
        "--scenario",
        "near.yaml",
        "--out",
        f"udpout:127.0.0.1:{port}",
        "--no-log",
        "--summary-json",
        "v.json",
    )
    assert _wait(veh, 45, procs) == 0  # about 9 s of episode; the rest is start-up under load
    procs.stop(comp)
    v = json.loads((tmp_path / "v.json").read_text())
    assert v["mode"] == "realtime" and v["reached"], procs.text()
    assert v["failsafes"] == 0 and v["setpoints_applied"] >= v["steps"] - 2
    assert 1.0 < v["wall_s"] < 0.1 * v["steps"] + 1.0  # it really ran at 10 Hz


def test_killing_the_companion_fails_safe_and_a_restart_resumes(procs, gcs, tmp_path):
    (tmp_path / "hold.yaml").write_text(HOLD)
    (tmp_path / "k.yaml").write_text(KNOWN_MODEL)
    port = free_udp_port()
    companion_args = (
        "--udp", f"127.0.0.1:{port}", "--config", "k.yaml", "--no-log", *IDEAL_COMPANION
    )  # fmt: skip
    comp = procs.start("companion", *companion_args)
    veh = procs.start(
        "simbridge",
        "run",
        "--scenario",
        "hold.yaml",
        "--out",
        f"udpout:127.0.0.1:{port}",
        "--out",
        f"udpout:127.0.0.1:{gcs.port}",
        "--no-log",
        "--summary-json",
        "v.json",
        *IDEAL_VEHICLE,  # simbridge's own failsafes (ArduSub's: test_ardusub_e2e.py)
    )
    gcs.wait(lambda: gcs.echoes >= 5, 20, "setpoints being applied", procs)
    comp.kill()
    comp.wait()
    killed = time.monotonic()
    gcs.wait(lambda: gcs.heartbeat.system_status == MAV.MAV_STATE_CRITICAL, 3, "CRITICAL", procs)
    assert 0.8 < time.monotonic() - killed < 2.5
    assert any("no setpoint" in t for t in gcs.texts)
    gcs.wait(lambda: not gcs.heartbeat.armed, 7, "the heartbeat failsafe disarm", procs)
    assert 3.8 < time.monotonic() - killed < 6.5
    assert any("heartbeat" in t for t in gcs.texts)
    echoes = gcs.echoes
    comp2 = procs.start("companion2", *companion_args)
    gcs.wait(
        lambda: gcs.heartbeat.armed and gcs.echoes >= echoes + 5, 20, "control resuming", procs
    )
    assert gcs.heartbeat.system_status == MAV.MAV_STATE_ACTIVE
    # SIGTERM on the companion disarms the vehicle
    comp2.send_signal(signal.SIGTERM)
    gcs.wait(lambda: not gcs.heartbeat.armed, 2.5, "the disarm on SIGTERM", procs)
    assert _wait(comp2, 5, procs) == 0
    assert procs.stop(veh) == 0  # SIGTERM: the vehicle still writes its summary
    v = json.loads((tmp_path / "v.json").read_text())
    assert v["failsafe_counts"] == {"setpoint": 1, "heartbeat": 1}
    assert v["end_reason"] == "SIGTERM" and v["setpoints_applied"] > 10


def _attack(
    gcs: GroundStation,
    companion_port: int,
    key: bytes,
    stop: threading.Event,
    counts: dict[str, int],
) -> None:
    """Random datagrams, corrupted frames, unsigned setpoints, spoofed telemetry, replays."""
    import socket

    rng = random.Random(7)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    unsigned_companion = MavlinkLink(UdpServerTransport("127.0.0.1", 0), 1, 191)
    unsigned_vehicle = MavlinkLink(UdpServerTransport("127.0.0.1", 0), 1, 1)
    wrong_key = MavlinkLink(UdpServerTransport("127.0.0.1", 0), 1, 191, signing_key=bytes(32))
    foreign = MavlinkLink(UdpServerTransport("127.0.0.1", 0), 7, 1, signing_key=key)
    comp_addr = ("127.0.0.1", companion_port)
    try:
        while not stop.is_set():
            gcs.pump(0.0)
            targets = [comp_addr] + ([gcs.vehicle_address] if gcs.vehicle_address else [])
            for _ in range(10):
                for addr in targets:
                    sock.sendto(rng.randbytes(rng.randint(1, 120)), addr)
                    counts["sent"] += 1
            if gcs.frames:
                frame = bytearray(rng.choice(gcs.frames[-50:]))
                sock.sendto(bytes(frame), comp_addr)  # a replay of a signed vehicle datagram
                frame[rng.randrange(len(frame))] ^= 1 << rng.randrange(8)
                for addr in targets:
                    sock.sendto(bytes(frame), addr)  # a corrupted frame
                counts["sent"] += 1 + len(targets)
            spoof = unsigned_vehicle.encode(LocalPositionNed(10**9, 15.0, 15.0, 0, 2.0, 2.0, 0))
            sock.sendto(spoof, comp_addr)
            sock.sendto(foreign.encode(LocalPositionNed(10**9, 15.0, 15.0)), comp_addr)
            if gcs.vehicle_address:
                sp = SetpointLocalNed(0, 1, 1, 1, 0x0C3F, accel_m_s2=(2.0, 2.0, 0.0))
                sock.sendto(unsigned_companion.encode(sp), gcs.vehicle_address)
                sock.sendto(wrong_key.encode(sp), gcs.vehicle_address)
                arm = CommandLong(400, (0.0,) * 7, 1, 1)
                sock.sendto(unsigned_companion.encode(arm), gcs.vehicle_address)
                sock.sendto(foreign.encode(arm), gcs.vehicle_address)
            counts["sent"] += 6
            time.sleep(0.01)
    finally:
        sock.close()
        for link in (unsigned_companion, unsigned_vehicle, wrong_key, foreign):
            link.close()


def test_with_signing_an_attack_changes_nothing_and_is_counted(procs, gcs, tmp_path):
    (tmp_path / "key").write_text(KEY_HEX)
    port = free_udp_port()
    comp = procs.start(
        "companion",
        "--udp",
        f"127.0.0.1:{port}",
        "--seed",
        "0",
        "--no-log",
        "--signing-key",
        "key",
        "--lockstep",
        "--summary-json",
        "c.json",
        *IDEAL_COMPANION,
    )
    stop = threading.Event()
    counts = {"sent": 0}
    attacker = threading.Thread(
        target=_attack, args=(gcs, port, bytes.fromhex(KEY_HEX), stop, counts), daemon=True
    )
    attacker.start()
    try:
        veh = procs.start(
            "simbridge",
            "run",
            "--scenario",
            "swirl",
            "--seed",
            "0",
            "--lockstep",
            "--out",
            f"udpout:127.0.0.1:{port}",
            "--out",
            f"udpout:127.0.0.1:{gcs.port}",
            "--signing-key",
            "key",
            "--no-log",
            "--summary-json",
            "v.json",
            *IDEAL_VEHICLE,  # the ideal vehicle drops foreign system ids (ArduSub takes all)
        )
        assert _wait(veh, 90, procs) == 0
    finally:
        stop.set()
        attacker.join(5)
    assert procs.stop(comp) == 0
    v = json.loads((tmp_path / "v.json").read_text())
    c = json.loads((tmp_path / "c.json").read_text())
    ref = _reference("swirl", 0)
    np.testing.assert_allclose(np.array(v["states"]), ref.states, rtol=0, atol=1e-6)
    assert v["reached"] and v["failsafes"] == 0 and v["handler_errors"] == 0
    vl, cl = v["link"], c["link"]
    assert counts["sent"] > 500
    assert vl["bad_data"] > 0 and vl["rejected_unsigned"] > 0 and vl["rejected_bad_signature"] > 0
    assert vl["handler_errors"] == 0
    assert vl["ignored_foreign"] > 0 and vl["rejected_setpoint"] == 0
    assert cl["bad_data"] > 0 and cl["rejected_unsigned"] > 0 and cl["rejected_replay"] > 0
    assert cl["handler_errors"] == 0
    assert cl["ignored_foreign"] > 0
    # the vehicle's ODOMETRY and SIM_STATE, signed, dropped undecoded (runner.UNREAD_IDS)
    assert cl["skipped"] >= 2 * ref.steps
    assert c["bad_observations"] == 0 and c["steps"] == ref.steps
