"""ArduSub's rules over UDP: ``simbridge run`` (its default ``--autopilot ardusub``) and
``companion`` as real processes on 127.0.0.1, and a ground station written with pymavlink.
Each test is a row of the README's "where simbridge differs from ArduSub" table; the rule's
ArduSub source file is named in simbridge/vehicle/ardusub.py and docs/ardusub-behaviour.md."""

from __future__ import annotations

import json
import math
import re
import socket
import time

import pytest
from e2e_processes import Procs
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as apm

from simbridge.vehicle.cli import free_udp_port

pytestmark = pytest.mark.e2e

MAV = mavutil.mavlink
GUIDED, POSHOLD, MANUAL = 4, 16, 19
NO_FIELD = """disturbance: {type: none}
initial_state: [3.0, 2.0, 0.0, 0.0]
observation: {noise_std: 0.05}
episode: {reach_radius: 1.0e-6, max_steps: 100000}
"""


class Gcs:
    """A pymavlink ground station on a port the vehicle sends to (``sysid`` as given)."""

    def __init__(self, port: int, sysid: int = 255) -> None:
        self.conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}", source_system=sysid, source_component=190,
            dialect="ardupilotmega",
        )  # fmt: skip
        self.texts: list[str] = []
        self.heartbeat = None
        self.positions: list[tuple[float, float, float, float]] = []  # (vn, ve, x, y)
        self.acks: list = []

    def recv(self, timeout_s: float = 0.05):
        m = self.conn.recv_match(blocking=True, timeout=timeout_s)
        if m is None or m.get_srcSystem() != 1 or m.get_srcComponent() != 1:
            return None
        kind = m.get_type()
        if kind == "STATUSTEXT":
            self.texts.append(m.text)
        elif kind == "HEARTBEAT":
            self.heartbeat = m
        elif kind == "LOCAL_POSITION_NED":
            self.positions.append((m.vx, m.vy, m.x, m.y))
        elif kind == "COMMAND_ACK":
            self.acks.append(m)
        return m

    def wait(self, predicate, timeout_s: float, what: str, procs: Procs) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.recv()
            if predicate():
                return
        raise AssertionError(f"timed out after {timeout_s} s waiting for {what}\n{procs.text()}")

    def pump(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.recv()

    def command(self, command: int, *params: float) -> None:
        p = (list(params) + [0.0] * 7)[:7]
        self.conn.mav.command_long_send(1, 1, command, 0, *p)

    def armed(self) -> bool:
        return bool(self.heartbeat and self.heartbeat.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED)

    def close(self) -> None:
        self.conn.close()


@pytest.fixture
def gcs_port():
    return free_udp_port()


def _vehicle(procs: Procs, *outs: int, scenario: str = "constant", extra=()):
    args = ["run", "--scenario", scenario, "--no-log", "--summary-json", "v.json"]
    for port in outs:
        args += ["--out", f"udpout:127.0.0.1:{port}"]
    return procs.start("vehicle", *args, *extra)


def test_acceleration_setpoints_are_dropped_and_the_companion_says_so_within_2_s(procs, tmp_path):
    (tmp_path / "still.yaml").write_text(NO_FIELD)
    port = free_udp_port()
    comp = procs.start(
        "companion", "--udp", f"127.0.0.1:{port}", "--setpoint", "accel", "--no-log",
        "--lockstep", "--seed", "0", "--summary-json", "c.json",
    )  # fmt: skip
    veh = _vehicle(procs, port, scenario="still.yaml", extra=("--lockstep", "--max-steps", "60"))
    assert veh.wait(60) == 0, procs.text()
    assert procs.stop(comp) == 0
    v = json.loads((tmp_path / "v.json").read_text())
    c = json.loads((tmp_path / "c.json").read_text())
    assert v["setpoints_applied"] == 0 and v["setpoints_ignored"] >= 50  # dropped, no ACK
    assert c["not_following"] >= 1 and c["setpoints_sent"] >= 50
    log = (tmp_path / "companion.log").read_text()
    said = re.search(r"does not follow our accel setpoints after (\S+) s of control", log)
    assert said and float(said.group(1)) <= 2.0 and "acceleration-only" in log, log
    # the vehicle held its GUIDED entry point: no thrust but the position hold's
    assert max(math.hypot(s[0] - v["initial_state"][0], s[1] - v["initial_state"][1])
               for s in v["states"]) < 0.5  # fmt: skip


def test_default_velocity_setpoints_are_followed(procs, tmp_path):
    port = free_udp_port()
    comp = procs.start(
        "companion", "--udp", f"127.0.0.1:{port}", "--no-log", "--lockstep", "--seed", "0",
        "--summary-json", "c.json",
    )  # fmt: skip
    veh = _vehicle(procs, port, extra=("--lockstep", "--max-steps", "60"))
    assert veh.wait(60) == 0, procs.text()
    assert procs.stop(comp) == 0
    v = json.loads((tmp_path / "v.json").read_text())
    c = json.loads((tmp_path / "c.json").read_text())
    assert c["not_following"] == 0 and c["setpoint_mode"] == "velocity"
    assert v["setpoints_ignored"] == 0 and v["setpoints_applied"] == v["steps"] == 60


def test_without_a_position_source_guided_is_refused_nothing_arms_and_the_companion_retries(
    procs, tmp_path, gcs_port
):
    (tmp_path / "blind.yaml").write_text(NO_FIELD + "position_source: none\n")
    port = free_udp_port()
    gcs = Gcs(gcs_port)
    try:
        comp = procs.start(
            "companion", "--udp", f"127.0.0.1:{port}", "--no-log", "--summary-json", "c.json"
        )
        veh = _vehicle(procs, port, gcs_port, scenario="blind.yaml")
        gcs.wait(lambda: "Mode change failed: GUIDED requires position" in gcs.texts, 15,
                 "ArduSub's refusal text", procs)  # fmt: skip
        gcs.pump(11.0)  # the companion tries again every 5 s
        assert not gcs.armed() and gcs.positions == []  # no LOCAL_POSITION_NED at all
        assert gcs.texts.count("Mode change failed: GUIDED requires position") >= 2
    finally:
        gcs.close()
    assert procs.stop(comp) == 0 and procs.stop(veh) == 0
    c = json.loads((tmp_path / "c.json").read_text())
    v = json.loads((tmp_path / "v.json").read_text())
    assert c["handshake_failures"] >= 2 and c["steps"] == 0
    assert v["steps"] == 0 and v["position_source"] == "none"
    log = (tmp_path / "companion.log").read_text()
    assert "MAV_RESULT 4" in log and "position estimate" in log and "DVL" in log, log


def test_any_system_id_commands_it_and_fs_gcs_disarms_after_5_s_without_the_gcs(procs, gcs_port):
    other_port = free_udp_port()
    gcs = Gcs(gcs_port, sysid=255)
    mavsdk_like = Gcs(other_port, sysid=245)  # MAVSDK's default id: no --gcs-sysid needed
    try:
        _vehicle(procs, gcs_port, other_port, scenario="constant")
        gcs.wait(lambda: gcs.heartbeat is not None, 20, "the vehicle", procs)
        mavsdk_like.wait(lambda: mavsdk_like.heartbeat is not None, 5, "the vehicle", procs)
        mavsdk_like.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        arm = MAV.MAV_CMD_COMPONENT_ARM_DISARM
        accepted = MAV.MAV_RESULT_ACCEPTED
        mavsdk_like.wait(
            lambda: any(a.command == arm and a.result == accepted for a in mavsdk_like.acks),
            5,
            "the arm ack",
            procs,
        )
        for _ in range(20):  # the GCS (MAV_GCS_SYSID 255) is there for 2 s, then goes
            gcs.conn.mav.heartbeat_send(MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            gcs.pump(0.1)
        gcs.wait(gcs.armed, 3, "armed", procs)
        t_lost = time.monotonic()
        gcs.wait(lambda: not gcs.armed(), 8, "the FS_GCS disarm", procs)
        assert 4.5 < time.monotonic() - t_lost < 6.5
        assert "MYGCS: 255, heartbeat lost" in gcs.texts
    finally:
        gcs.close()
        mavsdk_like.close()


def test_a_velocity_target_times_out_after_3_s_and_the_vehicle_stops(procs, tmp_path, gcs_port):
    """A sender (here a pymavlink ground station: ArduSub takes setpoints from any system)
    drives GUIDED at 0.5 m/s north for 2 s, then goes silent (a companion that died): the target
    holds for 3 s, then the desired velocity is zero and the vehicle stops; it stays armed."""
    (tmp_path / "still.yaml").write_text(NO_FIELD)
    gcs = Gcs(gcs_port)
    try:
        veh = _vehicle(procs, gcs_port, scenario="still.yaml", extra=("--observation", "total"))
        gcs.wait(lambda: gcs.heartbeat is not None and gcs.positions, 20, "the vehicle", procs)
        gcs.command(MAV.MAV_CMD_DO_SET_MODE, 1, GUIDED)
        gcs.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        gcs.wait(lambda: gcs.armed() and gcs.heartbeat.custom_mode == GUIDED, 5, "GUIDED", procs)
        for _ in range(20):
            gcs.conn.mav.set_position_target_local_ned_send(
                0, 1, 1, MAV.MAV_FRAME_LOCAL_NED, 0x0DC7, 0, 0, 0, 0.5, 0, 0, 0, 0, 0, 0, 0
            )
            gcs.pump(0.1)
        silent = len(gcs.positions)  # at 10 Hz: one observation per 0.1 s of vehicle time
        gcs.pump(2.5)
        north = [vn for vn, _ve, _x, _y in gcs.positions[silent:]]
        assert min(north) > 0.3, north  # the last target still holds
        gcs.wait(lambda: abs(gcs.positions[-1][0]) < 0.02, 15, "the vehicle to stop", procs)
        assert len(gcs.positions) - silent >= 30  # not before 3 s (vehicle time)
        assert gcs.armed()  # no companion-heartbeat failsafe on ArduSub (no GCS heartbeat)
    finally:
        gcs.close()
    assert procs.stop(veh) == 0
    v = json.loads((tmp_path / "v.json").read_text())
    assert v["velocity_timeouts"] >= 1 and v["failsafes"] == 0


def test_poshold_holds_where_it_was_entered(procs, tmp_path, gcs_port):
    (tmp_path / "still.yaml").write_text(NO_FIELD)
    gcs = Gcs(gcs_port)
    try:
        _vehicle(procs, gcs_port, scenario="still.yaml")
        gcs.wait(lambda: gcs.heartbeat is not None and gcs.positions, 20, "the vehicle", procs)
        gcs.command(MAV.MAV_CMD_DO_SET_MODE, 1, POSHOLD)
        gcs.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        gcs.wait(lambda: gcs.armed() and gcs.heartbeat.custom_mode == POSHOLD, 5, "POSHOLD",
                 procs)  # fmt: skip
        gcs.pump(4.0)
        x0, y0 = gcs.positions[0][2:]
        drift = max(math.hypot(x - x0, y - y0) for _vn, _ve, x, y in gcs.positions)
        assert drift < 0.3, drift
    finally:
        gcs.close()


def test_an_offset_frame_position_target_is_relative_to_the_vehicle(procs, tmp_path, gcs_port):
    """GCS_MAVLink_Sub.cpp adds the vehicle's position to a MAV_FRAME_LOCAL_OFFSET_NED (7)
    target: (1, 0) from (3, 2) is (4, 2), not the absolute (1, 0)."""
    (tmp_path / "still.yaml").write_text(NO_FIELD)
    gcs = Gcs(gcs_port)
    try:
        _vehicle(procs, gcs_port, scenario="still.yaml", extra=("--observation", "total"))
        gcs.wait(lambda: gcs.heartbeat is not None and gcs.positions, 20, "the vehicle", procs)
        gcs.command(MAV.MAV_CMD_DO_SET_MODE, 1, GUIDED)
        gcs.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        gcs.wait(lambda: gcs.armed() and gcs.heartbeat.custom_mode == GUIDED, 5, "GUIDED", procs)
        x0, y0 = gcs.positions[-1][2:]
        gcs.conn.mav.set_position_target_local_ned_send(
            0, 1, 1, MAV.MAV_FRAME_LOCAL_OFFSET_NED, 0x0DF8, 1.0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0
        )  # once: a resent offset target would add the position again
        gcs.wait(
            lambda: math.hypot(gcs.positions[-1][2] - x0 - 1.0, gcs.positions[-1][3] - y0) < 0.1,
            20, "the vehicle at the offset target", procs,
        )  # fmt: skip
    finally:
        gcs.close()


def test_do_set_mission_current_to_a_missing_item_fails(procs, gcs_port):
    """GCS_Common.cpp handle_command_do_set_mission_current: set_current_cmd fails (no such
    item), MAV_RESULT_FAILED."""
    gcs = Gcs(gcs_port)
    try:
        _vehicle(procs, gcs_port)
        gcs.wait(lambda: gcs.heartbeat is not None, 20, "the vehicle", procs)
        gcs.command(MAV.MAV_CMD_DO_SET_MISSION_CURRENT, 5)
        gcs.wait(lambda: any(a.command == 224 for a in gcs.acks), 5, "the ack", procs)
        ack = next(a for a in gcs.acks if a.command == 224)
        assert ack.result == MAV.MAV_RESULT_FAILED
    finally:
        gcs.close()


ROV_EAST = """disturbance: {type: none}
initial_state: [0.0, 0.0, 0.0, 0.0]
plant: {model: bluerov2, heading: 1.5707963}
observation: {noise_std: 0.05}
episode: {reach_radius: 1.0e-6, max_steps: 100000}
"""


def test_attitude_is_the_heading_and_servo_output_raw_the_motors(procs, tmp_path, gcs_port):
    """GCS_Common.cpp: ATTITUDE and GLOBAL_POSITION_INT carry the AHRS's yaw, and
    SERVO_OUTPUT_RAW the outputs' PWM (AP_Motors6DOF.cpp: 1500 disarmed, 1500 + 400 * output
    armed). A BlueROV2 heading east, driven north in GUIDED: its yaw stays east while it moves
    north, and the four horizontal motors' PWM, turned back into thrust through the vectored
    frame and rotated by that yaw, pushes north."""
    from simbridge.sim.plants.bluerov2 import (
        BlueROV2Params,
        allocation_matrix,
        rotation_2d,
        thrust_from_motor_output,
    )

    (tmp_path / "east.yaml").write_text(ROV_EAST)
    gcs = Gcs(gcs_port)
    servos, attitudes, headings = [], [], []

    def recv(timeout_s: float = 0.05):
        m = Gcs.recv(gcs, timeout_s)
        kind = m.get_type() if m is not None else None
        if kind == "SERVO_OUTPUT_RAW":
            servos.append((gcs.armed(), [getattr(m, f"servo{i}_raw") for i in range(1, 17)]))
        elif kind == "ATTITUDE":
            attitudes.append(m.yaw)
        elif kind == "GLOBAL_POSITION_INT":
            headings.append(m.hdg)
        return m

    gcs.recv = recv
    try:
        _vehicle(procs, gcs_port, scenario="east.yaml")
        gcs.wait(lambda: gcs.heartbeat is not None and gcs.positions, 20, "the vehicle", procs)
        for msg_id in (36, 30, 33):  # SERVO_OUTPUT_RAW, ATTITUDE, GLOBAL_POSITION_INT at 10 Hz
            gcs.command(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 100000)
        gcs.wait(lambda: servos, 5, "SERVO_OUTPUT_RAW", procs)
        assert all(v[:8] == [1500] * 8 and v[8:] == [0] * 8 for _a, v in servos), servos
        gcs.command(MAV.MAV_CMD_DO_SET_MODE, 1, GUIDED)
        gcs.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        gcs.wait(lambda: gcs.armed() and gcs.heartbeat.custom_mode == GUIDED, 5, "GUIDED", procs)
        first = len(servos)
        deadline = time.monotonic() + 15.0  # 2 s of driving at least, 10 armed frames
        while time.monotonic() < deadline and (
            len(servos) - first < 10 or time.monotonic() < deadline - 13.0
        ):
            gcs.conn.mav.set_position_target_local_ned_send(
                0, 1, 1, MAV.MAV_FRAME_LOCAL_NED, 0x0DC7, 0, 0, 0, 0.5, 0, 0, 0, 0, 0, 0, 0
            )
            gcs.pump(0.1)
    finally:
        gcs.close()
    assert len(attitudes) >= 10 and len(headings) >= 10, (len(attitudes), len(headings))
    assert max(vn for vn, _ve, _x, _y in gcs.positions) > 0.2  # it moved north
    assert min(attitudes[-10:]) > math.pi / 2 - 0.15 and max(attitudes[-10:]) < math.pi / 2 + 0.15
    assert all(abs(h - 9000) < 900 for h in headings[-10:]), headings[-10:]
    params = BlueROV2Params()
    allocation = allocation_matrix(params)[:2]
    armed = [v for a, v in servos[first:] if a]
    assert len(armed) >= 10
    assert all(v[4:8] == [1500] * 4 and v[8:] == [0] * 8 for v in armed)
    assert all(1100 <= p <= 1900 for v in armed for p in v[:4])
    pushes = []
    for v in armed[:10]:  # the first frames: accelerating north
        out = [(p - 1500) / 400 for p in v[:4]]
        body_n = allocation @ thrust_from_motor_output(out, params)
        pushes.append(rotation_2d(math.pi / 2) @ body_n)
    north = sum(p[0] for p in pushes) / len(pushes)
    east = sum(p[1] for p in pushes) / len(pushes)
    assert north > 5.0 and abs(east) < 0.5 * north, pushes


class DatagramGcs:
    """A ground station on a raw UDP socket: each of the vehicle's datagrams is decoded on its
    own (pymavlink, ardupilotmega) and kept; commands go back to where they came from."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.1)
        self.mav = apm.MAVLink(None, srcSystem=255, srcComponent=190)
        self.vehicle: tuple[str, int] | None = None
        self.datagrams: list[list] = []

    def recv(self) -> list | None:
        try:
            data, self.vehicle = self.sock.recvfrom(65536)
        except TimeoutError:
            return None
        messages = apm.MAVLink(None).parse_buffer(data) or []
        self.datagrams.append(messages)
        return messages

    def wait(self, predicate, timeout_s: float, what: str, procs: Procs) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            messages = self.recv()
            if messages and any(predicate(m) for m in messages):
                return
        raise AssertionError(f"timed out after {timeout_s} s waiting for {what}\n{procs.text()}")

    def command(self, command: int, *params: float) -> None:
        assert self.vehicle is not None
        p = (list(params) + [0.0] * 7)[:7]
        self.sock.sendto(self.mav.command_long_encode(1, 1, command, 0, *p).pack(self.mav),
                         self.vehicle)  # fmt: skip

    def close(self) -> None:
        self.sock.close()


def test_lockstep_sends_servo_output_raw_and_attitude_in_every_steps_datagram(
    procs, tmp_path, gcs_port
):
    """Lockstep (``simbridge run --lockstep`` and ``companion --lockstep``): SERVO_OUTPUT_RAW
    and ATTITUDE asked at 100 ms, one dt, go by the vehicle's time, not the wall clock: each
    step's datagram carries one of each, of that step's time, before its LOCAL_POSITION_NED,
    however many steps a wall second holds."""
    (tmp_path / "east.yaml").write_text(ROV_EAST)
    steps = 40
    port = free_udp_port()
    gcs = DatagramGcs(gcs_port)
    try:
        veh = _vehicle(procs, gcs_port, port, scenario="east.yaml",
                       extra=("--lockstep", "--max-steps", str(steps)))  # fmt: skip
        gcs.wait(lambda m: m.get_type() == "HEARTBEAT", 20, "the vehicle", procs)
        for msg_id in (36, 30):  # SERVO_OUTPUT_RAW, ATTITUDE: before the episode starts
            gcs.command(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 100000)
            gcs.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == 511
                     and m.result == MAV.MAV_RESULT_ACCEPTED, 5, "the interval's ack",
                     procs)  # fmt: skip
        comp = procs.start(
            "companion", "--udp", f"127.0.0.1:{port}", "--no-log", "--lockstep", "--seed", "0",
            "--summary-json", "c.json",
        )  # fmt: skip
        deadline = time.monotonic() + 120.0
        while veh.poll() is None and time.monotonic() < deadline:
            gcs.recv()
        while gcs.recv() is not None:  # what is still queued
            pass
    finally:
        gcs.close()
    assert veh.wait(5) == 0, procs.text()
    assert procs.stop(comp) == 0
    assert json.loads((tmp_path / "v.json").read_text())["steps"] == steps
    stepped, last = [], 0  # (time, datagram, index of its LOCAL_POSITION_NED), each step once
    for datagram in gcs.datagrams:
        kinds = [m.get_type() for m in datagram]
        if "LOCAL_POSITION_NED" in kinds:
            i = kinds.index("LOCAL_POSITION_NED")
            t = datagram[i].time_boot_ms
            if t != last:  # a new step (not a resend, nor the observation before the start)
                stepped.append((t, datagram, i))
                last = t
    assert [t for t, _d, _i in stepped] == [100 * n for n in range(1, steps)]
    for t, datagram, i in stepped:
        servos = [j for j, m in enumerate(datagram) if m.get_type() == "SERVO_OUTPUT_RAW"]
        attitudes = [j for j, m in enumerate(datagram) if m.get_type() == "ATTITUDE"]
        assert len(servos) == 1 and len(attitudes) == 1, (t, datagram)
        assert datagram[servos[0]].time_usec == t * 1000, (t, datagram)
        assert datagram[attitudes[0]].time_boot_ms == t, (t, datagram)
        assert servos[0] < i and attitudes[0] < i, (t, datagram)
