"""The companion as the mission's navigator: the vehicle keeps the mission, we fly it in GUIDED.

The route (docs/architecture.md §4, README "Missions"): a real ArduSub flies AUTO with its own
waypoint navigator and ignores companion setpoints there, so the companion flies the vehicle's
stored mission in GUIDED and sequences the items itself, with messages ArduSub handles:

* the ground station uploads the mission to the vehicle (item 0 home, NAV_WAYPOINT items), and
  starts it by setting the vehicle's current item (MAV_CMD_DO_SET_MISSION_CURRENT or
  MISSION_SET_CURRENT, seq >= 1; MAVSDK ``mission_raw.set_current_mission_item``).  A
  MISSION_CURRENT whose ``seq`` moved to an item we did not ask for is that start;
* a change of the mission's size (MISSION_CURRENT.total) downloads it again
  (:class:`~companion.mavlink.mission.MissionDownload`, exactly as a ground station does);
* GPS_GLOBAL_ORIGIN (HOME_POSITION until it comes) is the local frame's origin: the items'
  latitude, longitude become (north, east) metres;
* the goal is the current item; within its acceptance radius (param2; 0 means
  ``default_radius_m``) of the state estimate for its hold time (param1, on the vehicle's clock
  ``time_boot_ms``) the item is reached: we broadcast MISSION_ITEM_REACHED(seq) (the vehicle
  routes it to the ground station) and move the vehicle's current item on with
  MAV_CMD_DO_SET_MISSION_CURRENT(seq + 1), resent every ``resend_s`` until MISSION_CURRENT
  shows it;
* the last item is closed by ArduSub itself, so that its mission state becomes COMPLETE (a
  stopped mission reports NOT_STARTED, ``GCS_Common.cpp mission_state``, and a ground station
  such as MAVSDK 4.1 waits for COMPLETE): within its radius we switch the vehicle to AUTO
  (DO_SET_MODE 3), which resumes the mission at that item (``AP_Mission::start_or_resume``),
  holds it for its param1, reports MISSION_ITEM_REACHED and completes; on MISSION_CURRENT
  COMPLETE we switch back to GUIDED and hold station there with the MPC;
* in AUTO the vehicle flies the mission itself: the navigator stands by (``passive``).

"Do" items (id > MAV_CMD_NAV_LAST) are never the current item on ArduSub (``AP_Mission`` runs
them on its way to the next navigation item, and ``set_current_cmd`` at one moves to the next
navigation item): after an item we ask for the next navigation item, and the "do" items between
are acted on here: MAV_CMD_DO_CHANGE_SPEED (param2 m/s, from WPNAV_WP_SPEED_MIN 0.2 m/s:
``Sub::do_change_speed``, ``AC_WPNav::set_speed_xy``) is the speed of the legs from then on, as
ArduSub's AUTO flies them (MAVSDK's mission plugin inserts one after each item that sets a
speed); any other is skipped (said once), as ArduSub skips what it cannot use.  A mission the
ground station starts at an item takes the speed of the last DO_CHANGE_SPEED before it.

Navigation items flown besides MAV_CMD_NAV_WAYPOINT (param1 hold s, param2 radius m), as
ArduSub's AUTO flies them: NAV_LOITER_TIME (param1 s at its position), NAV_LOITER_UNLIM (held
for ever: the mission stays there, as ``verify_loiter_unlimited`` is false) and
NAV_RETURN_TO_LAUNCH (to HOME_POSITION), each within ``default_radius_m``.

Pure apart from the ``set_goal`` and ``say`` callables: messages in, messages out, times passed
in.  Other navigation items, items outside a global frame or outside our operating area are not
flown: the navigator says so and holds its current goal.  z (depth) is
not ours: the vehicle's depth hold keeps it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.errors import GoalOutsideArea
from companion.mavlink.messages import (
    GLOBAL_FRAMES,
    MAV,
    MODE_AUTO,
    MODE_GUIDED,
    CommandLong,
    GpsGlobalOrigin,
    Heartbeat,
    HomePosition,
    Message,
    MissionAck,
    MissionCount,
    MissionCurrent,
    MissionItemInt,
    MissionItemReached,
    global_to_local_m,
)
from companion.mavlink.mission import DownloadState, MissionDownload, is_nav_command

__all__ = ["MissionWaypoint", "MissionNavigator", "MODE_AUTO"]

_COMPLETE = MAV.MISSION_STATE_COMPLETE
#: WPNAV_WP_SPEED_MIN (AC_WPNav.h, 20 cm/s): a slower DO_CHANGE_SPEED changes nothing (the
#: vehicle's side is simbridge.sim.ardusub.wpnav.WpNavParams.SPEED_MIN_M_S).
WP_SPEED_MIN_M_S = 0.2


#: The navigation commands flown at an item's position (NAV_RETURN_TO_LAUNCH: to home).
_FLOWN = (MAV.MAV_CMD_NAV_WAYPOINT, MAV.MAV_CMD_NAV_LOITER_TIME, MAV.MAV_CMD_NAV_LOITER_UNLIM)



@dataclass(frozen=True)
class MissionWaypoint:
    """One flown item in the local NED frame."""

    seq: int
    north_m: float
    east_m: float
    acceptance_radius_m: float
    hold_s: float


class MissionNavigator:
    """See the module docstring.  ``set_goal((north, east))`` moves the Pilot's goal."""

    def __init__(
        self,
        *,
        set_goal: Callable[[tuple[float, float]], None],
        target_system: int = 1,
        target_component: int = 1,
        say: Callable[[str, str], None] = lambda level, text: None,
        default_radius_m: float = 1.0,
        resend_s: float = 0.5,
        set_leg: Callable[..., None] | None = None,
    ) -> None:
        self._set_goal = set_goal
        #: ``set_leg(start, end, speed_m_s=None)``: fly the leg to an item along its line at
        #: that speed (None: the Pilot's ``navigation.legs.speed_m_s``; the Pilot's path
        #: following, companion.nav.guidance); without it every item is a goal
        self._set_leg = set_leg
        self._position_ne_m: tuple[float, float] | None = None  # the last estimate seen
        self._say = say
        self.default_radius_m = default_radius_m
        self.resend_s = resend_s
        self.download = MissionDownload(
            target_system=target_system, target_component=target_component
        )
        self._target = (target_system, target_component)
        self.origin_deg: tuple[float, float] | None = None
        self.home_deg: tuple[float, float] | None = None  # HOME_POSITION: where RTL goes
        self._origin_from_home = True
        self._raw: list[MissionItemInt] = []
        self.waypoints: dict[int, MissionWaypoint] = {}
        self.total: int | None = None  # items after home, as downloaded
        self.current: int | None = None  # the vehicle's current item
        self.mission_state = 0
        self.auto = False
        self.flying = False  # we sequence the mission (GUIDED route)
        self.handed_over = False  # the last item is the vehicle's AUTO's to close
        self.complete = False  # the vehicle's mission is complete: holding there in GUIDED
        self.mode: int | None = None  # the vehicle's custom mode (HEARTBEAT)
        # (mode, wall s of the last send; None: sent at a step, timed from the next tick)
        self._mode_request: tuple[int, float | None] | None = None
        self.goal_seq: int | None = None  # the item our goal is on
        self._arrived_t_s: float | None = None
        self._requested: tuple[int, float] | None = None  # (seq, t_s) of our last set-current
        self._refused: set[int] = set()
        self.reached: list[int] = []
        #: the mission's "do" items: seq -> DO_CHANGE_SPEED's speed (m/s), None for the others
        self.do_items: dict[int, float | None] = {}
        #: the legs' speed from the mission's DO_CHANGE_SPEED (None: the Pilot's default)
        self.leg_speed_m_s: float | None = None

    # ------------------------------------------------------------------ inputs

    def on_message(self, msg: Message, now_s: float) -> list[Message]:
        out: list[Message] = []
        if isinstance(msg, Heartbeat):
            auto = msg.custom_mode == MODE_AUTO
            if auto and not self.auto and self.flying and not self.handed_over:
                self._say("info", "the vehicle flies the mission itself in AUTO: standing by")
                self.flying = False
            self.auto = auto
            self.mode = msg.custom_mode
            if self._mode_request is not None and msg.custom_mode == self._mode_request[0]:
                self._mode_request = None
        elif isinstance(msg, MissionCurrent):
            out += self._on_current(msg, now_s)
        elif isinstance(msg, GpsGlobalOrigin | HomePosition):
            from_home = isinstance(msg, HomePosition)
            if from_home and (msg.lat_e7 * 1e-7, msg.lon_e7 * 1e-7) != self.home_deg:
                self.home_deg = (msg.lat_e7 * 1e-7, msg.lon_e7 * 1e-7)
                if any(it.command == MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH for it in self._raw):
                    self._convert()  # RTL flies to home
            if from_home and self.origin_deg is not None and not self._origin_from_home:
                return out  # GPS_GLOBAL_ORIGIN is the local frame's origin; home only until then
            origin = (msg.lat_e7 * 1e-7, msg.lon_e7 * 1e-7)
            if origin != self.origin_deg:
                self.origin_deg = origin
                self._origin_from_home = from_home
                self._convert()
        elif isinstance(msg, MissionCount | MissionItemInt | MissionAck):
            out += self.download.handle(msg, now_s)
            self._after_download()
        return out

    def _on_current(self, msg: MissionCurrent, now_s: float) -> list[Message]:
        out: list[Message] = []
        self.mission_state = msg.mission_state
        has_mission = msg.total not in (0, 65535)  # UINT16_MAX: no mission on the vehicle
        resized = has_mission and msg.total != self.total
        if resized and not self.download.busy:
            if self.flying:
                self._say("info", "the mission on the vehicle changed: standing by")
            self.flying = self.complete = self.handed_over = False
            self.goal_seq = None
            out += self._download(now_s, "new mission on the vehicle")
        moved = msg.seq != self.current
        ours = self._requested is not None and msg.seq == self._requested[0]
        self.current = msg.seq
        if moved and ours:
            self._requested = None  # the vehicle took our set-current
        elif moved and msg.seq >= 1 and has_mission and not self.auto:
            self._say("info", f"the ground station set item {msg.seq}: flying the mission (GUIDED)")
            self.flying, self.complete, self.handed_over = True, False, False
            self._requested = None
            self.leg_speed_m_s = self._speed_before(msg.seq)
        if self.handed_over and not self.complete and msg.mission_state == _COMPLETE:
            self.complete = True
            self._say("info", "the vehicle completed the mission: back to GUIDED, holding there")
            out.append(self._request_mode(MODE_GUIDED, now_s))
            last = self.waypoints.get(self.goal_seq) if self.goal_seq is not None else None
            if last is not None and self._set_leg is not None:  # hold there: a goal, not a leg
                self._set_goal((last.north_m, last.east_m))
        if moved:
            self._arrived_t_s = None
        self._update_goal()
        return out

    def on_estimate(self, position_ne_m: np.ndarray, t_s: float) -> list[Message]:
        """After a Pilot step: the state estimate ``(2,)`` at vehicle time ``t_s``."""
        self._position_ne_m = (float(position_ne_m[0]), float(position_ne_m[1]))
        if not self.flying or self.handed_over:
            return []
        if self._requested is not None:  # waiting for the vehicle to take the next item
            seq, sent = self._requested
            if t_s - sent >= self.resend_s:
                self._requested = (seq, t_s)
                return [self._set_current(seq)]
            return []
        seq = self.goal_seq
        if seq is None or seq != self.current:
            return []
        wp = self.waypoints[seq]
        distance = math.hypot(position_ne_m[0] - wp.north_m, position_ne_m[1] - wp.east_m)
        following = self._next_nav(seq + 1)
        last = following is None
        if self._arrived_t_s is None:
            if distance > wp.acceptance_radius_m:
                return []
            self._arrived_t_s = t_s
            if last:  # ArduSub's AUTO holds it and completes the mission
                self.handed_over = True
                self.reached.append(seq)
                self._say(
                    "info", f"last item {seq} reached ({distance:.2f} m off): the vehicle's AUTO "
                    "holds it and completes the mission",
                )
                return [self._request_mode(MODE_AUTO, None)]
        if t_s - self._arrived_t_s + 1e-9 < wp.hold_s:
            return []
        self.reached.append(seq)
        self._say(
            "info", f"mission item {seq} reached ({distance:.2f} m off), held {wp.hold_s:g} s"
        )
        assert following is not None
        self._pass_do_items(seq + 1, following)
        self._requested = (following, t_s)
        return [MissionItemReached(seq), self._set_current(following)]

    def _request_mode(self, mode: int, now_s: float | None) -> CommandLong:
        """DO_SET_MODE(mode), resent by :meth:`tick` until the vehicle's HEARTBEAT shows it."""
        self._mode_request = (mode, now_s)
        p = (float(MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(mode), 0.0, 0.0, 0.0, 0.0, 0.0)
        return CommandLong(MAV.MAV_CMD_DO_SET_MODE, p, *self._target)

    def _set_current(self, seq: int) -> CommandLong:
        p = (float(seq), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        return CommandLong(MAV.MAV_CMD_DO_SET_MISSION_CURRENT, p, *self._target)

    def tick(self, now_s: float) -> list[Message]:
        out = self.download.tick(now_s)
        req = self._mode_request
        if req is not None and req[1] is None:
            self._mode_request = (req[0], now_s)
        elif req is not None and now_s - req[1] >= self.resend_s:
            out.append(self._request_mode(req[0], now_s))
        if out and self.download.state is DownloadState.FAILED:
            self._say("warning", f"mission download failed: {self.download.failed}")
        return out

    # ------------------------------------------------------------------ state for logs

    def status(self) -> dict[str, Any]:
        """Plain values for the log: the waypoints (seq, north, east, radius), the current item
        and the goal's item."""
        return {
            "waypoints": [
                [w.seq, w.north_m, w.east_m, w.acceptance_radius_m]
                for w in sorted(self.waypoints.values(), key=lambda w: w.seq)
            ],
            "current": self.current,
            "goal_seq": self.goal_seq,
            "state": self.mission_state,
            "flying": self.flying,
            "leg_speed_m_s": self.leg_speed_m_s,
        }

    # ------------------------------------------------------------------ internals

    def _download(self, now_s: float, why: str) -> list[Message]:
        self._say("info", f"{why}: downloading the mission")
        return self.download.start(now_s)

    def _after_download(self) -> None:
        d = self.download
        if d.state is DownloadState.DONE:
            d.state = DownloadState.IDLE
            self._raw = list(d.items)
            self.total = max(len(self._raw) - 1, 0)
            self._refused = set()
            self.leg_speed_m_s = None  # a new mission: its own DO_CHANGE_SPEED items
            self._convert()
            self._say("info", f"mission downloaded: {self.total} items after home")
        elif d.state is DownloadState.FAILED:
            self._say("warning", f"mission download failed: {d.failed}")
            d.state = DownloadState.IDLE

    def _convert(self) -> None:
        if self.origin_deg is None:
            return
        self.waypoints = {}
        self.do_items = {}
        for item in self._raw[1:]:  # item 0 is home
            if not is_nav_command(item.command):
                speed = float(item.params[1])
                ok = (
                    item.command == MAV.MAV_CMD_DO_CHANGE_SPEED
                    and math.isfinite(speed)
                    and speed >= WP_SPEED_MIN_M_S
                )
                self.do_items[item.seq] = speed if ok else None
                continue
            wp = self._waypoint(item)
            if isinstance(wp, str):
                self._refuse(item.seq, wp)
                continue
            self.waypoints[item.seq] = wp
        self.goal_seq = None
        self._update_goal()

    def _waypoint(self, item: MissionItemInt) -> MissionWaypoint | str:
        """The goal of a navigation item we fly, or why we do not (as ArduSub's AUTO flies
        them, ``ArduSub/commands_logic.cpp``): NAV_WAYPOINT held its param1 s within its param2
        m (0: the default radius); NAV_LOITER_TIME held its param1 s and NAV_LOITER_UNLIM for
        ever (``verify_loiter_unlimited`` is false), within the default radius; and
        NAV_RETURN_TO_LAUNCH to home (HOME_POSITION, ``do_RTL``)."""
        command, p = item.command, item.params
        radius = self.default_radius_m
        if command == MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            if self.home_deg is None or self.origin_deg is None:
                return "no HOME_POSITION yet to return to"
            north, east = global_to_local_m(*self.home_deg, self.origin_deg)
            return MissionWaypoint(item.seq, north, east, radius, 0.0)
        if command not in _FLOWN or item.frame not in GLOBAL_FRAMES:
            return f"command {command} in frame {item.frame}"
        assert self.origin_deg is not None
        north, east = global_to_local_m(item.x * 1e-7, item.y * 1e-7, self.origin_deg)
        if command == MAV.MAV_CMD_NAV_WAYPOINT and p[1] > 0:
            radius = float(p[1])
        hold = math.inf if command == MAV.MAV_CMD_NAV_LOITER_UNLIM else max(float(p[0]), 0.0)
        return MissionWaypoint(item.seq, north, east, radius, hold)

    def _update_goal(self) -> None:
        seq = self.current
        if not self.flying or seq is None:
            return
        if seq == self.goal_seq or seq not in self.waypoints:
            return
        wp = self.waypoints[seq]
        start = self._leg_start(seq)
        try:
            if self._set_leg is not None and start is not None:
                self._set_leg(start, (wp.north_m, wp.east_m), speed_m_s=self.leg_speed_m_s)
            else:
                self._set_goal((wp.north_m, wp.east_m))
        except GoalOutsideArea as exc:
            self._refuse(seq, str(exc))
            return
        self.goal_seq = seq
        self._arrived_t_s = None
        self._say(
            "info", f"mission item {seq}: goal north {wp.north_m:.2f} m, east {wp.east_m:.2f} m"
        )

    def _next_nav(self, seq: int) -> int | None:
        """The first navigation item at or after ``seq`` (flown or refused), None if none."""
        end = len(self._raw)
        return next((i for i in range(max(seq, 1), end) if i not in self.do_items), None)

    def _pass_do_items(self, first: int, end: int) -> None:
        """Act on the "do" items ``first .. end - 1`` on the way to the next navigation item."""
        for seq in range(first, end):
            if seq not in self.do_items:
                continue
            speed = self.do_items[seq]
            if speed is not None:
                self.leg_speed_m_s = speed
                self._say("info", f"mission item {seq}: legs at {speed:g} m/s from now on")
            elif seq not in self._refused:
                self._refused.add(seq)
                command = self._raw[seq].command if seq < len(self._raw) else "?"
                self._say("info", f"mission item {seq} (command {command}) skipped: not ours to do")

    def _speed_before(self, seq: int) -> float | None:
        """The speed of the last DO_CHANGE_SPEED before item ``seq`` (a mission started there),
        else the speed in effect."""
        speeds = [v for k, v in self.do_items.items() if k < seq and v is not None]
        return speeds[-1] if speeds else self.leg_speed_m_s

    def _leg_start(self, seq: int) -> tuple[float, float] | None:
        """Where the leg to item ``seq`` starts: the previous item when we have just flown to
        it (as ArduSub's AUTO does: ``libraries/AC_WPNav/AC_WPNav.cpp`` set_wp_destination,
        "use previous destination as origin"), else where the vehicle is now (a mission
        started or jumped to ``seq``; AC_WPNav re-initialises from the stopping point then);
        None before any estimate."""
        before = [i for i in range(1, seq) if i not in self.do_items]  # navigation items
        prev = self.waypoints.get(before[-1]) if before else None
        if prev is not None and self.goal_seq == prev.seq:
            return (prev.north_m, prev.east_m)
        return self._position_ne_m

    def _refuse(self, seq: int, why: str) -> None:
        if seq not in self._refused:
            self._refused.add(seq)
            self._say("warning", f"mission item {seq} not flown ({why}): holding the last goal")
