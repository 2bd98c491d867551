"""Missions end to end: a ground station written with pymavlink (here, not our link code)
uploads a mission to a real ``simbridge run`` process over loopback UDP, and a real companion
process flies it.  Also the rejections over the wire: an item outside the area, an unsupported
command, an upload interrupted halfway."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import pytest
from e2e_processes import Procs
from pymavlink import mavutil

from companion.mavlink.messages import local_to_global_deg
from simbridge.vehicle.cli import free_udp_port

pytestmark = pytest.mark.e2e

MAV = mavutil.mavlink
#: home + 3 waypoints (north, east, acceptance radius m, hold s), in a constant current
WAYPOINTS = [(5.0, 5.0, 1.0, 1.0), (-5.0, 6.0, 0.8, 1.0), (-4.0, -6.0, 1.0, 2.0)]


class PymavlinkGcs:
    """A ground station on pymavlink's ``mavutil`` (sysid 255, compid 190) bound to a port
    the vehicle sends to; it answers the vehicle's address."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}",
            source_system=255,
            source_component=190,
            dialect="ardupilotmega",
        )
        self.seen: list = []
        self.positions: list[tuple[float, float, float]] = []  # (time s, north, east)
        self.reached: list[int] = []  # from the vehicle (its own AUTO)
        self.companion_reached: list[int] = []  # from the companion flying it in GUIDED
        self.current: list[int] = []
        #: (seq, the vehicle time of the last LOCAL_POSITION_NED) at each change of current item
        self.current_t: list[tuple[int, float]] = []
        self.texts: list[str] = []

    def recv(self, timeout_s: float = 0.1):
        m = self.conn.recv_match(blocking=True, timeout=timeout_s)
        if m is None or m.get_srcSystem() != 1:
            return None
        kind = m.get_type()
        if m.get_srcComponent() != 1:  # the companion's broadcasts, routed by the vehicle
            if kind == "MISSION_ITEM_REACHED":
                self.companion_reached.append(m.seq)
            return None
        if kind == "LOCAL_POSITION_NED":
            self.positions.append((m.time_boot_ms / 1000, m.x, m.y))
        elif kind == "MISSION_ITEM_REACHED":
            self.reached.append(m.seq)
        elif kind == "MISSION_CURRENT":
            if not self.current or self.current[-1] != m.seq:
                self.current.append(m.seq)
                self.current_t.append((m.seq, self.positions[-1][0] if self.positions else 0.0))
        elif kind == "STATUSTEXT":
            self.texts.append(m.text)
        return m

    def wait_for(self, predicate, timeout_s: float, what: str, procs: Procs):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            m = self.recv(0.05)
            if m is not None and predicate(m):
                return m
        raise AssertionError(f"timed out waiting for {what}\n{procs.text()}")

    def item(self, seq: int, north: float, east: float, *, radius=1.0, hold=0.0, command=None):
        lat, lon = local_to_global_deg(north, east)
        return self.conn.mav.mission_item_int_encode(
            1, 1, seq, MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            command or MAV.MAV_CMD_NAV_WAYPOINT, 0, 1, hold, radius, 0.0, 0.0,
            round(lat * 1e7), round(lon * 1e7), -2.0,
        )  # fmt: skip

    def upload(self, items, procs: Procs, *, stop_after: int | None = None) -> int | None:
        """The mission protocol's upload; returns the MISSION_ACK type (None when we stopped
        answering after ``stop_after`` items and no ack came)."""
        self.conn.mav.mission_count_send(1, 1, len(items), MAV.MAV_MISSION_TYPE_MISSION)
        sent = 0
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            m = self.recv(0.1)
            if m is None:
                continue
            kind = m.get_type()
            if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST") and m.target_system == 255:
                if stop_after is not None and m.seq >= stop_after:
                    continue  # the link "drops": the vehicle must time out
                self.conn.mav.send(items[m.seq])
                sent = max(sent, m.seq + 1)
            elif kind == "MISSION_ACK" and m.target_system == 255:
                return m.type
        raise AssertionError(f"no MISSION_ACK to the upload\n{procs.text()}")

    def download(self, procs: Procs) -> list:
        self.conn.mav.mission_request_list_send(1, 1, MAV.MAV_MISSION_TYPE_MISSION)
        count = self.wait_for(
            lambda m: m.get_type() == "MISSION_COUNT" and m.target_system == 255, 5, "COUNT", procs
        ).count
        items = []
        for seq in range(count):
            self.conn.mav.mission_request_int_send(1, 1, seq, MAV.MAV_MISSION_TYPE_MISSION)
            items.append(
                self.wait_for(
                    lambda m, s=seq: m.get_type() == "MISSION_ITEM_INT" and m.seq == s,
                    5,
                    f"item {seq}",
                    procs,
                )
            )
        self.conn.mav.mission_ack_send(1, 1, MAV.MAV_MISSION_ACCEPTED, MAV.MAV_MISSION_TYPE_MISSION)
        return items

    def close(self) -> None:
        self.conn.close()


def _mission(gcs: PymavlinkGcs):
    home = gcs.item(0, 0.0, 0.0)
    return [home] + [
        gcs.item(i + 1, n, e, radius=r, hold=h) for i, (n, e, r, h) in enumerate(WAYPOINTS)
    ]


#: AUTO's legs (and the last item's hold) are timed by the vehicle itself, in real time even in
#: lockstep; --speedup runs them this many times faster (time_boot_ms, which the speeds and
#: the loiter's 2 s below are measured in, is vehicle time and unchanged)
SPEEDUP = 5


def _vehicle(procs: Procs, companion_port: int, gcs_port: int, tmp: Path, *extra: str):
    return procs.start(
        "vehicle",
        "run", "--scenario", "constant", "--observation", "total", "--lockstep",
        "--out", f"udpout:127.0.0.1:{gcs_port}", "--out", f"udpout:127.0.0.1:{companion_port}",
        "--no-log", "--summary-json", str(tmp / "vehicle.json"), *extra,
    )  # fmt: skip


def _start_pair(procs: Procs, gcs_port: int, tmp: Path, max_steps: int):
    """The companion (lockstep) and the vehicle (``--until mission``) on loopback."""
    companion_port = free_udp_port()
    comp = procs.start(
        "companion",
        "--udp", f"127.0.0.1:{companion_port}", "--lockstep", "--seed", "0", "--no-log",
        "--summary-json", str(tmp / "companion.json"),
    )  # fmt: skip
    vehicle = _vehicle(
        procs, companion_port, gcs_port, tmp, "--until", "mission", "--max-steps", str(max_steps),
        "--speedup", str(SPEEDUP),
    )  # fmt: skip
    return comp, vehicle


def _fly(gcs: PymavlinkGcs, procs: Procs, vehicle, route: str) -> None:
    """Once the companion has armed the vehicle, start the mission by ``route`` (guided: set
    item 1 current; auto: MISSION_START) and wait for the vehicle's episode to end."""
    gcs.wait_for(  # the companion armed it: the episode runs
        lambda m: m.get_type() == "HEARTBEAT" and m.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED,
        30,
        "the companion to arm the vehicle",
        procs,
    )
    command = (
        MAV.MAV_CMD_DO_SET_MISSION_CURRENT if route == "guided" else MAV.MAV_CMD_MISSION_START
    )
    first = 1 if route == "guided" else 0
    gcs.conn.mav.command_long_send(1, 1, command, 0, first, 0, 0, 0, 0, 0, 0)
    ack = gcs.wait_for(
        lambda m: m.get_type() == "COMMAND_ACK" and m.command == command, 5, "the ack", procs
    )
    assert ack.result == MAV.MAV_RESULT_ACCEPTED
    deadline = time.monotonic() + 240
    while vehicle.poll() is None and time.monotonic() < deadline:
        gcs.recv(0.05)
    assert vehicle.poll() == 0, procs.text()


def _drain_and_close(gcs: PymavlinkGcs) -> None:
    """Read what the vehicle sent last (its positions, reports), then close the port."""
    while gcs.recv(0.05) is not None:
        pass
    gcs.close()


def _completed(procs: Procs, comp, tmp: Path) -> dict:
    """The vehicle's summary, its mission complete; the companion stopped cleanly."""
    summary = json.loads((tmp / "vehicle.json").read_text())
    assert summary["end_reason"] == "mission_complete", procs.text()
    assert procs.stop(comp) == 0
    return summary


@pytest.mark.parametrize("route", ["guided", "auto"])
def test_a_pymavlink_ground_station_uploads_and_the_mission_is_flown_in_a_current(
    procs, tmp_path, route
):
    """guided (the companion's route): the ground station sets item 1 current and the companion
    flies the items, moving the current item on with DO_SET_MISSION_CURRENT, and hands the
    last one to the vehicle's AUTO, which holds it and completes the mission; auto: a plain
    MISSION_START puts the vehicle in AUTO and its own navigator flies it, the companion
    stands by and sends no setpoints (as on ArduSub)."""
    gcs_port = free_udp_port()
    gcs = PymavlinkGcs(gcs_port)
    try:
        comp, vehicle = _start_pair(procs, gcs_port, tmp_path, 4000)
        gcs.wait_for(lambda m: m.get_type() == "HEARTBEAT", 20, "the vehicle", procs)
        home = gcs.wait_for(lambda m: m.get_type() == "HOME_POSITION", 10, "HOME_POSITION", procs)
        assert (home.latitude, home.longitude) == (0, 0)
        gcs.wait_for(lambda m: m.get_type() == "GPS_GLOBAL_ORIGIN", 10, "the origin", procs)
        assert gcs.upload(_mission(gcs), procs) == MAV.MAV_MISSION_ACCEPTED
        back = gcs.download(procs)
        assert [m.seq for m in back] == [0, 1, 2, 3]
        got = [v for m in back[1:] for v in (m.param1, m.param2)]
        assert got == pytest.approx([v for _n, _e, r, h in WAYPOINTS for v in (h, r)])
        _fly(gcs, procs, vehicle, route)
    finally:
        _drain_and_close(gcs)

    summary = _completed(procs, comp, tmp_path)
    companion = json.loads((tmp_path / "companion.json").read_text())
    if route == "guided":  # items 1, 2 by the companion; the last one closed by AUTO
        assert gcs.companion_reached == [1, 2], procs.text()
        assert summary["companion_reached"] == [1, 2]
        assert companion["mission_reached"] == [1, 2, 3]
        assert gcs.reached == [3]
        assert summary["mission"] == {"items": 3, "reached_items": 1, "complete": True}
    else:
        assert summary["mission"] == {"items": 3, "reached_items": 3, "complete": True}
        assert gcs.reached == [1, 2, 3], procs.text()
        assert companion["mission_reached"] == []
        # passive in AUTO: no setpoint after the mode change (at most the ones in flight)
        assert companion["setpoints_sent"] <= summary["steps"]
    assert [s for s in gcs.current if s > 0] == [1, 2, 3]
    # every waypoint passed within its acceptance radius, in order (LOCAL_POSITION_NED)
    t_prev = -math.inf
    for n, e, radius, _hold in WAYPOINTS:
        inside = [
            t for t, x, y in gcs.positions if t > t_prev and math.hypot(x - n, y - e) <= radius
        ]
        assert inside, f"waypoint ({n}, {e}) never within {radius} m after t={t_prev}"
        t_prev = inside[0]
    # the truth too: the vehicle's own record of every state
    states = summary["states"]
    for n, e, radius, _hold in WAYPOINTS:
        assert min(math.hypot(s[0] - n, s[1] - e) for s in states) <= radius


def _leg_speed_m_s(gcs: PymavlinkGcs, a: tuple[float, float], b: tuple[float, float]) -> float:
    """The mean ground speed from the last time the vehicle was within 1 m of ``a`` to the
    first time after it within 1 m of ``b`` (LOCAL_POSITION_NED)."""
    near = [t for t, x, y in gcs.positions if math.hypot(x - a[0], y - a[1]) <= 1.0]
    later = [
        t for t, x, y in gcs.positions
        if near and t > near[0] and math.hypot(x - b[0], y - b[1]) <= 1.0
    ]  # fmt: skip
    left = max(t for t in near if t < later[0])
    return (math.dist(a, b) - 2.0) / (later[0] - left)


@pytest.mark.parametrize("route", ["guided", "auto"])
def test_change_speed_loiter_and_rtl_items_on_either_route(procs, tmp_path, route):
    """home, item 1, DO_CHANGE_SPEED 0.6 m/s (param2, ground speed), NAV_LOITER_TIME 2 s,
    NAV_RETURN_TO_LAUNCH: as on ArduSub the "do" item is never current (MISSION_CURRENT 1, 3,
    4), the loiter holds 2 s, RTL ends at home and completes the mission, and the legs after
    the speed item are flown at about 0.6 m/s, by the companion (guided) or by the vehicle's
    waypoint navigator (auto); without it both default to 1 m/s (WPNAV_SPEED, the
    companion's ``navigation.legs.speed_m_s``)."""
    gcs_port = free_udp_port()
    gcs = PymavlinkGcs(gcs_port)
    wps = [(4.0, 4.0), (-2.0, 5.0), (0.0, 0.0)]  # the last is home: RTL
    try:
        comp, vehicle = _start_pair(procs, gcs_port, tmp_path, 6000)
        gcs.wait_for(lambda m: m.get_type() == "HEARTBEAT", 20, "the vehicle", procs)
        gcs.wait_for(lambda m: m.get_type() == "GPS_GLOBAL_ORIGIN", 10, "the origin", procs)
        speed = gcs.conn.mav.mission_item_int_encode(
            1, 1, 2, MAV.MAV_FRAME_MISSION, MAV.MAV_CMD_DO_CHANGE_SPEED, 0, 1,
            1.0, 0.6, -1.0, 0.0, 0, 0, 0.0,
        )  # fmt: skip
        loiter = gcs.item(3, *wps[1], hold=2.0, command=MAV.MAV_CMD_NAV_LOITER_TIME)
        rtl = gcs.conn.mav.mission_item_int_encode(
            1, 1, 4, MAV.MAV_FRAME_MISSION, MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 1,
            0.0, 0.0, 0.0, 0.0, 0, 0, 0.0,
        )  # fmt: skip
        items = [gcs.item(0, 0.0, 0.0), gcs.item(1, *wps[0]), speed, loiter, rtl]
        assert gcs.upload(items, procs) == MAV.MAV_MISSION_ACCEPTED
        _fly(gcs, procs, vehicle, route)
    finally:
        _drain_and_close(gcs)
    _completed(procs, comp, tmp_path)
    assert [s for s in gcs.current if s > 0] == [1, 3, 4], procs.text()
    if route == "guided":
        assert gcs.companion_reached == [1, 3], procs.text()
        assert gcs.reached == [4]
    else:
        assert gcs.reached == [1, 2, 3, 4], procs.text()  # the "do" item reported too
    # both legs after it: the speed holds until the next DO_CHANGE_SPEED (measured 0.61 / 0.55
    # m/s by the companion, 0.57 / 0.63 by the vehicle's AUTO)
    for a, b in ((wps[0], wps[1]), (wps[1], wps[2])):
        slow = _leg_speed_m_s(gcs, a, b)
        assert 0.45 < slow < 0.75, (a, b, slow, procs.text())
    # NAV_LOITER_TIME's 2 s: from its radius to the next item (measured 2.1 s by the
    # companion, 4.3 s by AUTO, which stops on the point first)
    arrived = next(t for t, x, y in gcs.positions if math.dist((x, y), wps[1]) <= 1.0)
    left = next(t for seq, t in gcs.current_t if seq == 4)
    assert left - arrived >= 1.9, (left, arrived, procs.text())
    _t, x, y = gcs.positions[-1]
    assert math.hypot(x, y) <= 1.0, procs.text()  # RTL: home


@pytest.fixture
def idle_vehicle(procs, tmp_path):
    """A vehicle nobody flies: uploads only (it waits disarmed at n = 0)."""
    gcs_port = free_udp_port()
    gcs = PymavlinkGcs(gcs_port)
    _vehicle(procs, free_udp_port(), gcs_port, tmp_path)
    gcs.wait_for(lambda m: m.get_type() == "HEARTBEAT", 20, "the vehicle", procs)
    try:
        yield gcs
    finally:
        gcs.close()


def _count(gcs: PymavlinkGcs, procs: Procs) -> int:
    gcs.conn.mav.mission_request_list_send(1, 1, MAV.MAV_MISSION_TYPE_MISSION)
    return gcs.wait_for(
        lambda m: m.get_type() == "MISSION_COUNT" and m.target_system == 255, 5, "COUNT", procs
    ).count


def test_rejections_over_the_wire_keep_the_previous_mission(idle_vehicle, procs):
    gcs = idle_vehicle
    good = _mission(gcs)
    assert gcs.upload(good, procs) == MAV.MAV_MISSION_ACCEPTED
    assert _count(gcs, procs) == 4

    outside = good[:2] + [gcs.item(2, 12.0, 0.0), gcs.item(3, 0.0, 0.0)]
    assert gcs.upload(outside, procs) == MAV.MAV_MISSION_INVALID_PARAM5_X
    east = good[:2] + [gcs.item(2, 0.0, -10.5)]
    assert gcs.upload(east, procs) == MAV.MAV_MISSION_INVALID_PARAM6_Y
    unsupported = good[:2] + [gcs.item(2, 1.0, 1.0, command=MAV.MAV_CMD_NAV_LOITER_TURNS)]
    assert gcs.upload(unsupported, procs) == MAV.MAV_MISSION_UNSUPPORTED
    # sanity_check_params: a "do" or loiter item's non-finite param names itself
    speed = gcs.conn.mav.mission_item_int_encode(
        1, 1, 2, MAV.MAV_FRAME_MISSION, MAV.MAV_CMD_DO_CHANGE_SPEED, 0, 1,
        1.0, float("inf"), -1.0, 0.0, 0, 0, 0.0,
    )  # fmt: skip
    assert gcs.upload(good[:2] + [speed], procs) == MAV.MAV_MISSION_INVALID_PARAM2
    loiter = gcs.item(2, 1.0, 1.0, hold=float("nan"), command=MAV.MAV_CMD_NAV_LOITER_TIME)
    assert gcs.upload(good[:2] + [loiter], procs) == MAV.MAV_MISSION_INVALID_PARAM1
    assert _count(gcs, procs) == 4  # nothing of those was kept

    t0 = time.monotonic()
    result = gcs.upload(good[:3] + [gcs.item(3, 2.0, 2.0)], procs, stop_after=2)
    assert result == MAV.MAV_MISSION_OPERATION_CANCELLED  # the vehicle timed out the upload
    assert time.monotonic() - t0 < 5.0
    back = gcs.download(procs)
    assert len(back) == 4 and back[3].x == good[3].x  # the previous mission, intact
    assert any("timed out" in t for t in gcs.texts)

    gcs.conn.mav.mission_clear_all_send(1, 1, MAV.MAV_MISSION_TYPE_MISSION)
    ack = gcs.wait_for(lambda m: m.get_type() == "MISSION_ACK", 5, "the clear ack", procs)
    assert ack.type == MAV.MAV_MISSION_ACCEPTED and _count(gcs, procs) == 0
    gcs.conn.mav.command_long_send(1, 1, MAV.MAV_CMD_MISSION_START, 0, 0, 0, 0, 0, 0, 0, 0)
    ack = gcs.wait_for(lambda m: m.get_type() == "COMMAND_ACK", 5, "the start ack", procs)
    # ArduSub's handle_MAV_CMD_MISSION_START: not armed (and no mission for AUTO): FAILED
    assert ack.result == MAV.MAV_RESULT_FAILED
