"""The vehicle's mission store and mission state, as an ArduSub autopilot keeps them.

Pure: :class:`MissionStore` takes typed messages (``handle``), the time (``tick``) and the
vehicle's mission commands (``start``, ``item_reached``, ``set_current``, ``leave_auto``) and
returns the messages to send; no sockets, no clock of its own.  The MAVLink vehicle
(:mod:`simbridge.vehicle.autopilot`) feeds it.

The protocol (https://mavlink.io/en/services/mission.html), for ``mission_type`` MISSION:

* upload: MISSION_COUNT -> MISSION_REQUEST_INT 0..count-1 (each re-requested every
  ``item_timeout_s``, ``retries`` times) -> MISSION_ACK.  Items go to a staging list; the stored
  mission is replaced only when the last item is accepted.  A bad item ends the upload with the
  matching MAV_MISSION_RESULT and the previous mission kept; so does a timeout (the vehicle
  sends MAV_MISSION_OPERATION_CANCELLED) or a MISSION_ACK from the uploader mid-way.  An item
  with the wrong seq is dropped and the expected one re-requested.  MISSION_COUNT 0 clears.
* download: MISSION_REQUEST_LIST -> MISSION_COUNT; MISSION_REQUEST_INT (or MISSION_REQUEST)
  -> MISSION_ITEM_INT.
* MISSION_CLEAR_ALL -> MISSION_ACK ACCEPTED.  Fence and rally lists are empty: their downloads
  get count 0, uploads of more than 0 items MAV_MISSION_UNSUPPORTED.

As ArduPilot: item 0 is home (not validated on upload, returned as the current home on
download, never flown); ``MISSION_CURRENT.total`` is the number of items after it.  Accepted
items: MAV_CMD_NAV_WAYPOINT (and NAV_LOITER_TIME, param1 s, and NAV_LOITER_UNLIM, held for
ever, each within the default radius; any other param non-finite is INVALID_PARAMn) in
MAV_FRAME_GLOBAL(_INT) or GLOBAL_RELATIVE_ALT(_INT), positions
relative to home; param1 hold time (s, >= 0), param2 acceptance radius (m, >= 0; 0 means
``default_radius_m``).  Rejections: another command MAV_MISSION_UNSUPPORTED, another frame
MAV_MISSION_UNSUPPORTED_FRAME, latitude (north) outside the area MAV_MISSION_INVALID_PARAM5_X,
longitude (east) MAV_MISSION_INVALID_PARAM6_Y, a bad hold or radius INVALID_PARAM1 / PARAM2.
The altitude (z) is not checked: the Pilot is 2-D and depth is the vehicle's depth hold.
MAV_CMD_NAV_RETURN_TO_LAUNCH (any frame, finite params) flies to home (``Sub::do_RTL``) and is
reached within the default radius (``verify_RTL``).

MAV_CMD_DO_CHANGE_SPEED items are accepted too (any frame; a non-finite param is
MAV_MISSION_INVALID_PARAMn, ``AP_Mission::sanity_check_params``), as ArduSub takes them and as
MAVSDK's mission plugin inserts one after each item that sets a speed.  They are "do" commands
(id > MAV_CMD_NAV_LAST), never the current item, as in ``AP_Mission``:

* the current item is always a navigation item: setting the current item (MISSION_SET_CURRENT,
  DO_SET_MISSION_CURRENT) or starting the mission at a "do" item moves it to the next
  navigation item at or after it (``AP_Mission::set_current_cmd``, which searches forward for
  one), and MISSION_CURRENT reports that;
* after a navigation item the mission moves on to the next navigation item, starting the "do"
  items between on the way (``advance_current_nav_cmd``); in AUTO each one is then reported
  with MISSION_ITEM_REACHED (``Sub::verify_command_callback``: a "do" command verifies at once);
* DO_CHANGE_SPEED sets the waypoint navigator's speed to param2 when that is at least
  WPNAV_WP_SPEED_MIN, 0.2 m/s (``Sub::do_change_speed``, ``AC_WPNav::set_speed_xy``); it holds
  until the next one, and entering AUTO resets it to WPNAV_SPEED (``wp_and_spline_init``):
  :attr:`MissionStore.speed_m_s` is it (None: WPNAV_SPEED).  MISSION_START runs the "do" items
  before the first navigation item (``advance_current_nav_cmd(1)``); a set-current at a "do"
  item of a stopped mission runs the "do" items from there to the navigation item it lands on
  when the mission next starts or resumes (``set_current_cmd`` loads the first, ``resume``
  starts it).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, replace

from companion.mavlink.messages import (
    GLOBAL_FRAMES,
    MAV,
    Message,
    MissionAck,
    MissionClearAll,
    MissionCount,
    MissionCurrent,
    MissionItemInt,
    MissionItemReached,
    MissionRequestInt,
    MissionRequestList,
    MissionSetCurrent,
    StatusText,
    global_to_local_m,
)
from companion.mavlink.mission import is_nav_command
from companion.nav.navigation import AreaConfig
from simbridge.errors import SimbridgeError
from simbridge.sim.ardusub.wpnav import WpNavParams

__all__ = ["MissionState", "Waypoint", "MissionStore", "MissionSettings"]

_MISSION = MAV.MAV_MISSION_TYPE_MISSION
_FLOWN_COMMANDS = frozenset(
    {MAV.MAV_CMD_NAV_WAYPOINT, MAV.MAV_CMD_NAV_LOITER_TIME, MAV.MAV_CMD_NAV_LOITER_UNLIM}
)
#: Navigation commands without a position of their own (RTL flies to home).
_HOME_COMMANDS = frozenset({MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH})
#: The "do" commands kept (``Sub::start_command``'s); their params are only checked finite.
_DO_COMMANDS = frozenset({MAV.MAV_CMD_DO_CHANGE_SPEED})


def _nonfinite_param(item: MissionItemInt) -> tuple[int, str] | None:
    """``AP_Mission::sanity_check_params`` for a command without NaN-able params: the first
    non-finite param1-4 as ``(MAV_MISSION_INVALID_PARAMn, reason)``, else None."""
    for i, value in enumerate(item.params[:4]):
        if not math.isfinite(value):
            return getattr(MAV, f"MAV_MISSION_INVALID_PARAM{i + 1}"), f"param{i + 1} {value}"
    return None


class MissionState(enum.IntEnum):
    """MISSION_STATE of MISSION_CURRENT."""

    NO_MISSION = MAV.MISSION_STATE_NO_MISSION
    NOT_STARTED = MAV.MISSION_STATE_NOT_STARTED
    ACTIVE = MAV.MISSION_STATE_ACTIVE
    PAUSED = MAV.MISSION_STATE_PAUSED
    COMPLETE = MAV.MISSION_STATE_COMPLETE


@dataclass(frozen=True)
class MissionSettings:
    """Timeouts of the upload (the protocol's recommendations) and the default radius."""

    item_timeout_s: float = 0.25
    retries: int = 5
    default_radius_m: float = 1.0

    def __post_init__(self) -> None:
        for name in ("item_timeout_s", "default_radius_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise SimbridgeError(f"mission {name}: expected a positive number, got {value!r}")
        if self.retries < 1:
            raise SimbridgeError(f"mission retries: expected >= 1, got {self.retries}")


@dataclass(frozen=True)
class Waypoint:
    """A stored MAV_CMD_NAV_WAYPOINT in the local NED frame (metres from home)."""

    seq: int
    north_m: float
    east_m: float
    hold_s: float
    acceptance_radius_m: float


@dataclass
class _Upload:
    partner: tuple[int, int]  # (system, component) of the uploader
    count: int
    items: list[MissionItemInt]
    requested_s: float
    tries: int


class MissionStore:
    """One vehicle's mission (items 0..count-1, 0 = home) and its state; see the module doc."""

    def __init__(
        self,
        *,
        home_deg: tuple[float, float],
        area: AreaConfig,
        settings: MissionSettings | None = None,
        system_id: int = 1,
        component_id: int = 1,
        nav_guided: bool = False,
    ) -> None:
        self.home_deg = home_deg
        #: also take MAV_CMD_NAV_GUIDED_ENABLE items (ArduSub's AUTO hands them to a companion)
        self.nav_guided = nav_guided
        self.area = area
        self.settings = settings or MissionSettings()
        self.system_id = system_id
        self.component_id = component_id
        self.items: tuple[MissionItemInt, ...] = ()  # committed, item 0 = home
        self.waypoints: dict[int, Waypoint] = {}  # seq -> navigation item in the local frame
        #: DO_CHANGE_SPEED's speed in effect (m/s; None: WPNAV_SPEED): see the module doc
        self.speed_m_s: float | None = None
        #: a set-current outside a running mission at a "do" item: the first "do" item to
        #: start on the next start or resume (``set_current_cmd`` loads it)
        self._do_from: int | None = None
        self.current = 0
        self.state = MissionState.NO_MISSION
        self.reached: list[int] = []  # seqs reached in this run of the mission, in order
        self._upload: _Upload | None = None
        self.uploads_accepted = 0
        self.uploads_rejected = 0

    # ------------------------------------------------------------------ what it holds

    @property
    def total(self) -> int:
        """Items after home (MISSION_CURRENT.total)."""
        return max(len(self.items) - 1, 0)

    def waypoint(self, seq: int) -> Waypoint | None:
        return self.waypoints.get(seq)

    def next_nav(self, seq: int) -> int | None:
        """The first navigation item at or after ``seq`` (>= 1), None when there is none."""
        for i in range(max(seq, 1), len(self.items)):
            if is_nav_command(self.items[i].command):
                return i
        return None

    def last_nav(self) -> int | None:
        """The mission's last navigation item (the one that completes it)."""
        for i in range(len(self.items) - 1, 0, -1):
            if is_nav_command(self.items[i].command):
                return i
        return None

    def _run_do_items(self, first: int, end: int) -> list[int]:
        """Start the "do" items ``first .. end - 1`` (DO_CHANGE_SPEED sets :attr:`speed_m_s`);
        returns their seqs."""
        ran = []
        for i in range(max(first, 1), min(end, len(self.items))):
            item = self.items[i]
            if is_nav_command(item.command):
                continue
            speed = item.params[1]  # set_speed_xy ignores one under WPNAV_WP_SPEED_MIN
            if item.command == MAV.MAV_CMD_DO_CHANGE_SPEED and speed >= WpNavParams.SPEED_MIN_M_S:
                self.speed_m_s = float(speed)
            ran.append(i)
        return ran

    def current_message(self, *, auto: bool) -> MissionCurrent:
        total = self.total if self.items else 65535  # UINT16_MAX: no mission on the vehicle
        return MissionCurrent(self.current, total, int(self.state), 1 if auto else 0)

    def summary(self) -> dict[str, object]:
        return {
            "items": self.total,
            "reached_items": len(self.reached),
            "complete": self.state is MissionState.COMPLETE,
        }

    # ------------------------------------------------------------------ protocol

    def handle(
        self, msg: Message, sender: tuple[int, int], now_s: float, *, auto: bool = False
    ) -> list[Message]:
        """React to one mission-protocol message from ``sender`` (system, component)."""
        if isinstance(msg, MissionCount):
            return self._on_count(msg, sender, now_s)
        if isinstance(msg, MissionItemInt):
            return self._on_item(msg, sender, now_s)
        if isinstance(msg, MissionRequestList):
            count = len(self.items) if msg.mission_type == _MISSION else 0
            return [MissionCount(*sender, count, msg.mission_type)]
        if isinstance(msg, MissionRequestInt):
            return self._on_request(msg, sender)
        if isinstance(msg, MissionClearAll):
            if msg.mission_type == _MISSION:
                self._upload = None
                self._replace(())
            return [MissionAck(*sender, MAV.MAV_MISSION_ACCEPTED, msg.mission_type)]
        if isinstance(msg, MissionAck):
            upload = self._upload
            if upload is not None and upload.partner == sender:
                self._upload = None  # the uploader cancelled: keep the previous mission
                self.uploads_rejected += 1
            return []
        if isinstance(msg, MissionSetCurrent):
            return self.set_current(msg.seq, auto=auto)
        if isinstance(msg, MissionItemReached):
            return self.item_reached(msg.seq, auto=auto)
        return []

    def tick(self, now_s: float) -> list[Message]:
        """Re-request the awaited item, or cancel the upload after ``retries`` silent tries."""
        up = self._upload
        if up is None or now_s - up.requested_s < self.settings.item_timeout_s:
            return []
        if up.tries >= self.settings.retries:
            self._upload = None
            self.uploads_rejected += 1
            return [
                MissionAck(*up.partner, MAV.MAV_MISSION_OPERATION_CANCELLED, _MISSION),
                StatusText(MAV.MAV_SEVERITY_WARNING, "Mission upload timed out"),
            ]
        up.tries += 1
        up.requested_s = now_s
        return [MissionRequestInt(*up.partner, len(up.items), _MISSION)]

    def _on_count(self, msg: MissionCount, sender: tuple[int, int], now_s: float) -> list[Message]:
        if msg.mission_type != _MISSION:
            result = MAV.MAV_MISSION_ACCEPTED if msg.count == 0 else MAV.MAV_MISSION_UNSUPPORTED
            return [MissionAck(*sender, result, msg.mission_type)]
        if msg.count == 0:
            self._upload = None
            self._replace(())
            return [MissionAck(*sender, MAV.MAV_MISSION_ACCEPTED, _MISSION)]
        if msg.count > 1000:
            return [MissionAck(*sender, MAV.MAV_MISSION_NO_SPACE, _MISSION)]
        # a new MISSION_COUNT restarts any upload in progress (as ArduPilot does)
        self._upload = _Upload(sender, msg.count, [], now_s, 1)
        return [MissionRequestInt(*sender, 0, _MISSION)]

    def _on_item(
        self, item: MissionItemInt, sender: tuple[int, int], now_s: float
    ) -> list[Message]:
        up = self._upload
        if item.mission_type != _MISSION:
            return []
        if up is None or up.partner != sender:
            return []  # not uploading (e.g. a retransmission after the ack): store nothing
        expected = len(up.items)
        if item.seq != expected:  # out of sequence: drop it, ask again for the one we need
            up.requested_s, up.tries = now_s, up.tries + 1
            return [MissionRequestInt(*sender, expected, _MISSION)]
        result, text = self.check_item(item)
        if result != MAV.MAV_MISSION_ACCEPTED:
            self._upload = None
            self.uploads_rejected += 1
            return [
                MissionAck(*sender, result, _MISSION),
                StatusText(MAV.MAV_SEVERITY_WARNING, f"Mission item {item.seq}: {text}"[:50]),
            ]
        up.items.append(item)
        if len(up.items) < up.count:
            up.requested_s, up.tries = now_s, 1
            return [MissionRequestInt(*sender, len(up.items), _MISSION)]
        self._upload = None
        self.uploads_accepted += 1
        self._replace(tuple(up.items))
        return [MissionAck(*sender, MAV.MAV_MISSION_ACCEPTED, _MISSION)]

    def check_item(self, item: MissionItemInt) -> tuple[int, str]:
        """``(MAV_MISSION_RESULT, reason)`` for one uploaded item (seq 0, home, is not checked)."""
        if item.seq == 0:
            return MAV.MAV_MISSION_ACCEPTED, ""
        if self.nav_guided and item.command == MAV.MAV_CMD_NAV_GUIDED_ENABLE:
            return MAV.MAV_MISSION_ACCEPTED, ""  # no position: nothing to check
        if item.command in _DO_COMMANDS or item.command in _HOME_COMMANDS:
            return _nonfinite_param(item) or (MAV.MAV_MISSION_ACCEPTED, "")
        if item.command not in _FLOWN_COMMANDS:
            return MAV.MAV_MISSION_UNSUPPORTED, f"command {item.command} unsupported"
        if item.frame not in GLOBAL_FRAMES:
            return MAV.MAV_MISSION_UNSUPPORTED_FRAME, f"frame {item.frame} unsupported"
        bad = None if item.command == MAV.MAV_CMD_NAV_WAYPOINT else _nonfinite_param(item)
        if bad is not None:
            return bad
        hold, radius = item.params[0], item.params[1]
        unlimited = item.command == MAV.MAV_CMD_NAV_LOITER_UNLIM  # param1 is not a hold time
        if not unlimited and not (math.isfinite(hold) and hold >= 0):
            return MAV.MAV_MISSION_INVALID_PARAM1, f"hold {hold} s"
        waypoint = item.command == MAV.MAV_CMD_NAV_WAYPOINT  # param2: the acceptance radius
        if waypoint and not (math.isfinite(radius) and radius >= 0):
            return MAV.MAV_MISSION_INVALID_PARAM2, f"radius {radius} m"
        north, east = self._local(item)
        axis = self.area.outside_axis(north, east)
        if axis == "north":
            return MAV.MAV_MISSION_INVALID_PARAM5_X, f"north {north:.1f} m outside area"
        if axis == "east":
            return MAV.MAV_MISSION_INVALID_PARAM6_Y, f"east {east:.1f} m outside area"
        return MAV.MAV_MISSION_ACCEPTED, ""

    def _waypoint(self, item: MissionItemInt, default_radius_m: float) -> Waypoint:
        """Where a navigation item goes and how long it holds there: NAV_WAYPOINT its param1
        (s) within its param2 (m, 0: the default); NAV_LOITER_TIME param1 s, NAV_LOITER_UNLIM
        for ever (``verify_loiter_unlimited`` is false), NAV_RETURN_TO_LAUNCH home
        (``do_RTL``), each within the default radius (``wp_nav.reached_wp_destination``)."""
        command, p = item.command, item.params
        waypoint = command == MAV.MAV_CMD_NAV_WAYPOINT
        positional_radius = waypoint or command == MAV.MAV_CMD_NAV_GUIDED_ENABLE
        radius = float(p[1]) if positional_radius and p[1] > 0 else default_radius_m
        if command in _HOME_COMMANDS:
            return Waypoint(item.seq, 0.0, 0.0, hold_s=0.0, acceptance_radius_m=radius)
        if command == MAV.MAV_CMD_NAV_LOITER_UNLIM:
            hold = math.inf
        elif command in (MAV.MAV_CMD_NAV_WAYPOINT, MAV.MAV_CMD_NAV_LOITER_TIME):
            hold = float(p[0])
        else:
            hold = 0.0  # NAV_GUIDED_ENABLE: the companion's until it ends
        return Waypoint(item.seq, *self._local(item), hold_s=hold, acceptance_radius_m=radius)

    def _local(self, item: MissionItemInt) -> tuple[float, float]:
        return global_to_local_m(item.x * 1e-7, item.y * 1e-7, self.home_deg)

    def _on_request(self, msg: MissionRequestInt, sender: tuple[int, int]) -> list[Message]:
        if msg.mission_type != _MISSION or not 0 <= msg.seq < len(self.items):
            return [MissionAck(*sender, MAV.MAV_MISSION_INVALID_SEQUENCE, msg.mission_type)]
        item = self.items[msg.seq]
        if msg.seq == 0:  # home, as it is now
            lat, lon = self.home_deg
            item = replace(
                item,
                frame=MAV.MAV_FRAME_GLOBAL_INT,
                command=MAV.MAV_CMD_NAV_WAYPOINT,
                x=round(lat * 1e7),
                y=round(lon * 1e7),
                z=0.0,
            )
        return [
            replace(
                item,
                target_system=sender[0],
                target_component=sender[1],
                current=int(msg.seq == self.current),
            )
        ]

    def _replace(self, items: tuple[MissionItemInt, ...]) -> None:
        self.items = items
        default = self.settings.default_radius_m
        self.waypoints = {
            it.seq: self._waypoint(it, default) for it in items[1:] if is_nav_command(it.command)
        }
        self.current = 0
        self.speed_m_s = None
        self._do_from = None
        self.reached = []
        self.state = MissionState.NOT_STARTED if self.total > 0 else MissionState.NO_MISSION

    # ------------------------------------------------------------------ mission commands

    def start(self, first: int = 0) -> tuple[bool, str]:
        """MAV_CMD_MISSION_START (or entering AUTO): fly from ``first`` (0: item 1)."""
        if self.total == 0:
            return False, "no mission to start"
        if not 0 <= first <= self.total:
            return False, f"first item {first} not in 1..{self.total}"
        self.speed_m_s = None  # entering AUTO: wp_and_spline_init, WPNAV_SPEED
        loaded, self._do_from = self._do_from, None
        if self.state in (MissionState.PAUSED,) and first == 0:
            self.state = MissionState.ACTIVE  # resume where it was
            if loaded is not None:
                self._run_do_items(loaded, self.current)
            return True, f"mission resumed at item {self.current}"
        requested = max(first, 1)
        start = self.next_nav(requested)
        if start is None:
            return False, f"no navigation item at or after item {requested}"
        if loaded is not None and start == self.current:
            requested = min(requested, loaded)  # set there by a set-current: its "do" items
        self.current = start
        self.reached = []
        self.state = MissionState.ACTIVE
        self._run_do_items(requested, start)
        return True, f"mission started at item {self.current}"

    def leave_auto(self) -> None:
        """The vehicle left AUTO: an active mission pauses (resumed by entering AUTO)."""
        if self.state is MissionState.ACTIVE:
            self.state = MissionState.PAUSED

    def item_reached(self, seq: int, *, auto: bool) -> list[Message]:
        """The navigator reached item ``seq`` (after its hold): broadcast it and move on.  A
        report for another item than the current one (a retransmission) changes nothing."""
        if self.state is not MissionState.ACTIVE or seq != self.current:
            return []
        self.reached.append(seq)
        out: list[Message] = [MissionItemReached(seq)]
        following = self.next_nav(seq + 1)
        ran = self._run_do_items(seq + 1, len(self.items) if following is None else following)
        if auto:  # each "do" item verifies at once and is reported (verify_command_callback)
            out.extend(MissionItemReached(i) for i in ran)
        if following is None:
            self.state = MissionState.COMPLETE  # hold station at the last item
            out.append(StatusText(MAV.MAV_SEVERITY_INFO, f"Mission complete at item {seq}"))
        else:
            self.current = following
        out.append(self.current_message(auto=auto))
        return out

    def set_current(self, seq: int, *, auto: bool) -> list[Message]:
        """MISSION_SET_CURRENT / MAV_CMD_DO_SET_MISSION_CURRENT: broadcast MISSION_CURRENT on
        success, a STATUSTEXT on failure (the protocol's acknowledgement)."""
        target = self.next_nav(seq) if 1 <= seq <= self.total else None
        if target is None:
            return [StatusText(MAV.MAV_SEVERITY_WARNING, f"Mission item {seq} does not exist")]
        self.current = target
        if auto and self.state is MissionState.ACTIVE:
            self._run_do_items(seq, target)  # advance_current_nav_cmd(seq) starts them
        else:
            self._do_from = seq if seq < target else None  # loaded; started on resume
        if self.state is MissionState.COMPLETE:
            self.state = MissionState.ACTIVE if auto else MissionState.PAUSED
        return [self.current_message(auto=auto)]
