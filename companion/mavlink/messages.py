"""MAVLink messages as frozen dataclasses, and their mapping to and from pymavlink's dialect.

The one module that imports pymavlink: its generated MAVLink 2 dialect (``ardupilotmega``), used
directly and not through ``mavutil`` (module globals, dialect chosen by environment variables,
prints from library code).  :class:`.link.MavlinkLink` frames, signs and filters; the
rest of the project sees only these dataclasses (:class:`Heartbeat`, :class:`SetpointLocalNed`,
...), the :data:`Message` union of them, and the dialect's enums as :data:`MAV`.

:func:`decode` turns a parsed dialect message into ours (a message we do not model becomes
:class:`Other`); :func:`encode` does the reverse for every message we send.  SIM_STATE and
GLOBAL_POSITION_INT carry latitude/longitude: :func:`local_to_global_deg` and
:func:`global_to_local_m` map the local (north, east) plane around :data:`SIM_ORIGIN_DEG`
(or another origin, e.g. a vehicle's GPS_GLOBAL_ORIGIN).

Size: one module on purpose. It is the one pymavlink importer (a lint-imports contract), and
each message's dataclass and its codec line are kept in the same file so that they change
together.
"""

from __future__ import annotations

import inspect
import math
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.errors import LinkError

__all__ = [
    "MAV",
    "MODE_AUTO",
    "MODE_GUIDED",
    "MODE_MANUAL",
    "Heartbeat",
    "CommandLong",
    "CommandAck",
    "SetMode",
    "LocalPositionNed",
    "Odometry",
    "SetpointLocalNed",
    "PositionTargetLocalNed",
    "SystemTime",
    "SysStatus",
    "SimState",
    "StatusText",
    "Attitude",
    "ServoOutputRaw",
    "GlobalPositionInt",
    "AutopilotVersion",
    "MissionCount",
    "MissionRequestInt",
    "MissionRequestList",
    "MissionItemInt",
    "MissionAck",
    "MissionClearAll",
    "MissionCurrent",
    "MissionItemReached",
    "MissionSetCurrent",
    "HomePosition",
    "GpsGlobalOrigin",
    "GLOBAL_FRAMES",
    "Other",
    "Message",
    "SIM_ORIGIN_DEG",
    "local_to_global_deg",
    "global_to_local_m",
    "decode",
    "encode",
    "pack_frame",
    "unpack_frame",
    "frame_id",
    "frame_id_and_end",
    "MODELLED_IDS",
    "DIALECT_IDS",
]

#: ArduSub's custom modes (HEARTBEAT.custom_mode, DO_SET_MODE param2).
MODE_AUTO = 3
MODE_GUIDED = 4
MODE_MANUAL = 19

#: The dialect module (enums: ``MAV.MAV_TYPE_SUBMARINE``, ``MAV.MAV_RESULT_ACCEPTED``, ...).
MAV = mavlink2


# --------------------------------------------------------------------------- messages


@dataclass(frozen=True, slots=True)
class Heartbeat:
    type: int
    autopilot: int
    base_mode: int = 0
    custom_mode: int = 0
    system_status: int = 0

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED)


@dataclass(frozen=True, slots=True)
class CommandLong:
    """COMMAND_LONG (COMMAND_INT is decoded into this too, x/y/z as params 5-7)."""

    command: int
    params: tuple[float, float, float, float, float, float, float] = (0.0,) * 7
    target_system: int = 0
    target_component: int = 0
    confirmation: int = 0


@dataclass(frozen=True, slots=True)
class CommandAck:
    command: int
    result: int
    target_system: int = 0
    target_component: int = 0


@dataclass(frozen=True, slots=True)
class SetMode:
    target_system: int
    base_mode: int
    custom_mode: int


@dataclass(frozen=True, slots=True)
class LocalPositionNed:
    time_boot_ms: int
    x_m: float
    y_m: float
    z_m: float = 0.0
    vx_m_s: float = 0.0
    vy_m_s: float = 0.0
    vz_m_s: float = 0.0


@dataclass(frozen=True, slots=True)
class Odometry:
    time_usec: int
    position_m: tuple[float, float, float]
    velocity_m_s: tuple[float, float, float]
    pose_covariance: tuple[float, ...] = (math.nan,) + (0.0,) * 20
    velocity_covariance: tuple[float, ...] = (math.nan,) + (0.0,) * 20


@dataclass(frozen=True, slots=True)
class SetpointLocalNed:
    """SET_POSITION_TARGET_LOCAL_NED (what the companion sends)."""

    time_boot_ms: int
    target_system: int
    target_component: int
    frame: int
    type_mask: int
    position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    velocity_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    accel_m_s2: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class PositionTargetLocalNed:
    """POSITION_TARGET_LOCAL_NED (the vehicle's echo of an accepted setpoint)."""

    time_boot_ms: int
    frame: int
    type_mask: int
    position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    velocity_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    accel_m_s2: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class SystemTime:
    time_unix_usec: int
    time_boot_ms: int


@dataclass(frozen=True, slots=True)
class SysStatus:
    sensors_present: int = 0  # MAV_SYS_STATUS_* bits
    sensors_enabled: int = 0
    sensors_health: int = 0
    load_permille: int = 0
    voltage_battery_mv: int = 16000
    battery_remaining_pct: int = -1
    drop_rate_comm: int = 0
    errors_comm: int = 0


@dataclass(frozen=True, slots=True)
class SimState:
    """SIM_STATE carrying the truth; lat/lon from the local (north, east) position around
    :data:`SIM_ORIGIN_DEG` on a flat earth, velocities exact as vn/ve."""

    x_m: float
    y_m: float
    vx_m_s: float
    vy_m_s: float
    xacc_m_s2: float = 0.0
    yacc_m_s2: float = 0.0


@dataclass(frozen=True, slots=True)
class StatusText:
    severity: int
    text: str


@dataclass(frozen=True, slots=True)
class Attitude:
    time_boot_ms: int
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    rollspeed_rad_s: float = 0.0
    pitchspeed_rad_s: float = 0.0
    yawspeed_rad_s: float = 0.0


@dataclass(frozen=True, slots=True)
class ServoOutputRaw:
    """SERVO_OUTPUT_RAW: the outputs' pulse widths, servo1..servo16 (µs; 0: not in use)."""

    time_usec: int
    servo_raw_us: tuple[int, ...]  # 16 values
    port: int = 0


@dataclass(frozen=True, slots=True)
class GlobalPositionInt:
    time_boot_ms: int
    lat_e7: int
    lon_e7: int
    alt_mm: int = 0
    relative_alt_mm: int = 0
    vx_cm_s: int = 0
    vy_cm_s: int = 0
    heading_cdeg: int = 65535


@dataclass(frozen=True, slots=True)
class AutopilotVersion:
    capabilities: int
    flight_sw_version: int = 0


# --- the mission protocol (https://mavlink.io/en/services/mission.html); every request carries
# its mission_type (MAV_MISSION_TYPE_MISSION 0, FENCE 1, RALLY 2).


@dataclass(frozen=True, slots=True)
class MissionCount:
    target_system: int
    target_component: int
    count: int
    mission_type: int = 0


@dataclass(frozen=True, slots=True)
class MissionRequestInt:
    """MISSION_REQUEST_INT; the deprecated MISSION_REQUEST is decoded into this too (the
    protocol answers both with MISSION_ITEM_INT)."""

    target_system: int
    target_component: int
    seq: int
    mission_type: int = 0


@dataclass(frozen=True, slots=True)
class MissionRequestList:
    target_system: int
    target_component: int
    mission_type: int = 0


#: Frames whose x, y are latitude, longitude (degrees x 1e7 in MISSION_ITEM_INT).
GLOBAL_FRAMES = frozenset({0, 3, 5, 6})  # GLOBAL, GLOBAL_RELATIVE_ALT, and their _INT forms


@dataclass(frozen=True, slots=True)
class MissionItemInt:
    """MISSION_ITEM_INT: ``x``, ``y`` are latitude, longitude in degrees x 1e7 for the global
    frames (local frames: metres x 1e4), ``z`` the altitude in metres (up).  The deprecated
    MISSION_ITEM (float x, y) is decoded into this with the same scaling."""

    target_system: int
    target_component: int
    seq: int
    frame: int
    command: int
    current: int = 0
    autocontinue: int = 1
    params: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    x: int = 0
    y: int = 0
    z: float = 0.0
    mission_type: int = 0


@dataclass(frozen=True, slots=True)
class MissionAck:
    target_system: int
    target_component: int
    type: int  # MAV_MISSION_RESULT
    mission_type: int = 0


@dataclass(frozen=True, slots=True)
class MissionClearAll:
    target_system: int
    target_component: int
    mission_type: int = 0


@dataclass(frozen=True, slots=True)
class MissionCurrent:
    """MISSION_CURRENT: ``total`` excludes the home item (``seq == total`` on the last item);
    ``mission_state`` is a MISSION_STATE, ``mission_mode`` 1 when in mission mode (AUTO)."""

    seq: int
    total: int = 0
    mission_state: int = 0
    mission_mode: int = 0


@dataclass(frozen=True, slots=True)
class MissionItemReached:
    seq: int


@dataclass(frozen=True, slots=True)
class MissionSetCurrent:
    target_system: int
    target_component: int
    seq: int


@dataclass(frozen=True, slots=True)
class HomePosition:
    lat_e7: int
    lon_e7: int
    alt_mm: int = 0
    x_m: float = 0.0  # home in the local NED frame
    y_m: float = 0.0
    z_m: float = 0.0


@dataclass(frozen=True, slots=True)
class GpsGlobalOrigin:
    """GPS_GLOBAL_ORIGIN: the latitude, longitude of the local NED frame's origin."""

    lat_e7: int
    lon_e7: int
    alt_mm: int = 0


@dataclass(frozen=True, slots=True)
class Other:
    """A valid message we do not model (e.g. PARAM_REQUEST_LIST); kept by name only."""

    name: str
    msg_id: int


Message = (
    Heartbeat
    | CommandLong
    | CommandAck
    | SetMode
    | LocalPositionNed
    | Odometry
    | SetpointLocalNed
    | PositionTargetLocalNed
    | SystemTime
    | SysStatus
    | SimState
    | StatusText
    | Attitude
    | ServoOutputRaw
    | GlobalPositionInt
    | AutopilotVersion
    | MissionCount
    | MissionRequestInt
    | MissionRequestList
    | MissionItemInt
    | MissionAck
    | MissionClearAll
    | MissionCurrent
    | MissionItemReached
    | MissionSetCurrent
    | HomePosition
    | GpsGlobalOrigin
    | Other
)

#: Where SIM_STATE and GLOBAL_POSITION_INT put the local origin (lat, lon in degrees).
SIM_ORIGIN_DEG = (0.0, 0.0)
_EARTH_RADIUS_M = 6378137.0
_DEG_PER_M = 180.0 / (math.pi * _EARTH_RADIUS_M)


def local_to_global_deg(
    north_m: float, east_m: float, origin_deg: tuple[float, float] = SIM_ORIGIN_DEG
) -> tuple[float, float]:
    """(north, east) metres around ``origin_deg`` -> (lat, lon) degrees (flat earth)."""
    lat0, lon0 = origin_deg
    return lat0 + north_m * _DEG_PER_M, lon0 + east_m * _DEG_PER_M / math.cos(math.radians(lat0))


def global_to_local_m(
    lat_deg: float, lon_deg: float, origin_deg: tuple[float, float] = SIM_ORIGIN_DEG
) -> tuple[float, float]:
    """(lat, lon) degrees -> (north, east) metres around ``origin_deg`` (flat earth)."""
    lat0, lon0 = origin_deg
    return (lat_deg - lat0) / _DEG_PER_M, (lon_deg - lon0) / _DEG_PER_M * math.cos(
        math.radians(lat0)
    )


def _legacy_item(w: Any) -> MissionItemInt:
    """MISSION_ITEM (float x, y) -> MissionItemInt with the _INT scaling of its frame."""
    scale = 1e7 if w.frame in GLOBAL_FRAMES else 1e4
    x, y = (round(v * scale) if math.isfinite(v) else 2**31 - 1 for v in (w.x, w.y))
    return MissionItemInt(w.target_system, w.target_component, w.seq, w.frame, w.command,
                          w.current, w.autocontinue, (w.param1, w.param2, w.param3, w.param4),
                          x, y, w.z, w.mission_type)  # fmt: skip


def _t3(a: Any, b: Any, c: Any) -> tuple[float, float, float]:
    return (float(a), float(b), float(c))


def _text(raw: Any) -> str:
    return raw.decode("utf-8", "replace") if isinstance(raw, bytes) else str(raw)


def _sim_state_args(msg: SimState) -> tuple[Any, ...]:
    lat, lon = local_to_global_deg(msg.x_m, msg.y_m)
    return (
        1.0,
        0.0,
        0.0,
        0.0,  # q1..q4: level, heading north
        0.0,
        0.0,
        0.0,  # roll, pitch, yaw
        msg.xacc_m_s2,
        msg.yacc_m_s2,
        0.0,
        *_ZERO3,  # accelerations, gyros
        lat,
        lon,
        0.0,
        0.0,
        0.0,  # position, alt, std devs
        msg.vx_m_s,
        msg.vy_m_s,
        0.0,  # vn, ve, vd
        int(round(lat * 1e7)),
        int(round(lon * 1e7)),
    )


def _sim_state(w: Any) -> SimState:
    north, east = global_to_local_m(w.lat, w.lon)
    return SimState(north, east, w.vn, w.ve, w.xacc, w.yacc)


@dataclass(frozen=True, slots=True)
class _Codec:
    """One message type: its dialect name (``heartbeat`` -> ``mav.heartbeat_encode`` and
    ``MAVLINK_MSG_ID_HEARTBEAT``), our dataclass -> the encoder's positional arguments (the
    XML's field order), and the parsed dialect message -> our dataclass."""

    wire: str
    kind: type | None  # None: decoded into another type and never sent (COMMAND_INT)
    args: Callable[[Any], tuple[Any, ...]] | None
    decode: Callable[[Any], Message]


_ZERO3 = (0.0, 0.0, 0.0)

# fmt: off
_CODECS: tuple[_Codec, ...] = (
    _Codec("heartbeat", Heartbeat,
           lambda m: (m.type, m.autopilot, m.base_mode, m.custom_mode, m.system_status),
           lambda w: Heartbeat(w.type, w.autopilot, w.base_mode, w.custom_mode,
                               w.system_status)),
    _Codec("local_position_ned", LocalPositionNed,
           lambda m: (m.time_boot_ms, m.x_m, m.y_m, m.z_m, m.vx_m_s, m.vy_m_s, m.vz_m_s),
           lambda w: LocalPositionNed(w.time_boot_ms, w.x, w.y, w.z, w.vx, w.vy, w.vz)),
    _Codec("set_position_target_local_ned", SetpointLocalNed,
           lambda m: (m.time_boot_ms, m.target_system, m.target_component, m.frame, m.type_mask,
                      *m.position_m, *m.velocity_m_s, *m.accel_m_s2, 0.0, 0.0),
           lambda w: SetpointLocalNed(w.time_boot_ms, w.target_system, w.target_component,
                                      w.coordinate_frame, w.type_mask, _t3(w.x, w.y, w.z),
                                      _t3(w.vx, w.vy, w.vz), _t3(w.afx, w.afy, w.afz))),
    _Codec("position_target_local_ned", PositionTargetLocalNed,
           lambda m: (m.time_boot_ms, m.frame, m.type_mask,
                      *m.position_m, *m.velocity_m_s, *m.accel_m_s2, 0.0, 0.0),
           lambda w: PositionTargetLocalNed(w.time_boot_ms, w.coordinate_frame, w.type_mask,
                                            _t3(w.x, w.y, w.z), _t3(w.vx, w.vy, w.vz),
                                            _t3(w.afx, w.afy, w.afz))),
    _Codec("command_long", CommandLong,
           lambda m: (m.target_system, m.target_component, m.command, m.confirmation, *m.params),
           lambda w: CommandLong(w.command, (w.param1, w.param2, w.param3, w.param4, w.param5,
                                             w.param6, w.param7),
                                 w.target_system, w.target_component, w.confirmation)),
    _Codec("command_int", None, None,
           lambda w: CommandLong(w.command, (w.param1, w.param2, w.param3, w.param4,
                                             float(w.x), float(w.y), w.z),
                                 w.target_system, w.target_component, 0)),
    _Codec("command_ack", CommandAck,
           lambda m: (m.command, m.result, 0, 0, m.target_system, m.target_component),
           lambda w: CommandAck(w.command, w.result, w.target_system, w.target_component)),
    _Codec("odometry", Odometry,
           lambda m: (m.time_usec, MAV.MAV_FRAME_LOCAL_NED, MAV.MAV_FRAME_LOCAL_NED,
                      *m.position_m, [1.0, 0.0, 0.0, 0.0], *m.velocity_m_s, *_ZERO3,
                      list(m.pose_covariance), list(m.velocity_covariance), 0,
                      MAV.MAV_ESTIMATOR_TYPE_NAIVE, 100),
           lambda w: Odometry(w.time_usec, _t3(w.x, w.y, w.z), _t3(w.vx, w.vy, w.vz),
                              tuple(w.pose_covariance), tuple(w.velocity_covariance))),
    _Codec("sim_state", SimState, _sim_state_args, _sim_state),
    _Codec("system_time", SystemTime,
           lambda m: (m.time_unix_usec, m.time_boot_ms),
           lambda w: SystemTime(w.time_unix_usec, w.time_boot_ms)),
    _Codec("sys_status", SysStatus,
           lambda m: (m.sensors_present, m.sensors_enabled, m.sensors_health, m.load_permille,
                      m.voltage_battery_mv, -1, m.battery_remaining_pct, m.drop_rate_comm,
                      min(m.errors_comm, 65535), 0, 0, 0, 0),
           lambda w: SysStatus(w.onboard_control_sensors_present,
                               w.onboard_control_sensors_enabled,
                               w.onboard_control_sensors_health, w.load, w.voltage_battery,
                               w.battery_remaining, w.drop_rate_comm, w.errors_comm)),
    _Codec("statustext", StatusText,
           lambda m: (m.severity, m.text.encode("utf-8")[:50]),
           lambda w: StatusText(w.severity, _text(w.text))),
    _Codec("attitude", Attitude,
           lambda m: (m.time_boot_ms, m.roll_rad, m.pitch_rad, m.yaw_rad, m.rollspeed_rad_s,
                      m.pitchspeed_rad_s, m.yawspeed_rad_s),
           lambda w: Attitude(w.time_boot_ms, w.roll, w.pitch, w.yaw, w.rollspeed, w.pitchspeed,
                              w.yawspeed)),
    _Codec("servo_output_raw", ServoOutputRaw,
           lambda m: (m.time_usec, m.port, *(tuple(m.servo_raw_us) + (0,) * 16)[:16]),
           lambda w: ServoOutputRaw(w.time_usec, tuple(getattr(w, f"servo{i}_raw")
                                                        for i in range(1, 17)), w.port)),
    _Codec("global_position_int", GlobalPositionInt,
           lambda m: (m.time_boot_ms, m.lat_e7, m.lon_e7, m.alt_mm, m.relative_alt_mm,
                      m.vx_cm_s, m.vy_cm_s, 0, m.heading_cdeg),
           lambda w: GlobalPositionInt(w.time_boot_ms, w.lat, w.lon, w.alt, w.relative_alt,
                                       w.vx, w.vy, w.hdg)),
    _Codec("set_mode", SetMode,
           lambda m: (m.target_system, m.base_mode, m.custom_mode),
           lambda w: SetMode(w.target_system, w.base_mode, w.custom_mode)),
    _Codec("autopilot_version", AutopilotVersion,
           lambda m: (m.capabilities, m.flight_sw_version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                      0, 0, 0),
           lambda w: AutopilotVersion(w.capabilities, w.flight_sw_version)),
    _Codec("mission_count", MissionCount,
           lambda m: (m.target_system, m.target_component, m.count, m.mission_type),
           lambda w: MissionCount(w.target_system, w.target_component, w.count, w.mission_type)),
    _Codec("mission_request_int", MissionRequestInt,
           lambda m: (m.target_system, m.target_component, m.seq, m.mission_type),
           lambda w: MissionRequestInt(w.target_system, w.target_component, w.seq,
                                       w.mission_type)),
    _Codec("mission_request", None, None,
           lambda w: MissionRequestInt(w.target_system, w.target_component, w.seq,
                                       w.mission_type)),
    _Codec("mission_request_list", MissionRequestList,
           lambda m: (m.target_system, m.target_component, m.mission_type),
           lambda w: MissionRequestList(w.target_system, w.target_component, w.mission_type)),
    _Codec("mission_item_int", MissionItemInt,
           lambda m: (m.target_system, m.target_component, m.seq, m.frame, m.command, m.current,
                      m.autocontinue, *m.params, m.x, m.y, m.z, m.mission_type),
           lambda w: MissionItemInt(w.target_system, w.target_component, w.seq, w.frame,
                                    w.command, w.current, w.autocontinue,
                                    (w.param1, w.param2, w.param3, w.param4), w.x, w.y, w.z,
                                    w.mission_type)),
    _Codec("mission_item", None, None, _legacy_item),
    _Codec("mission_ack", MissionAck,
           lambda m: (m.target_system, m.target_component, m.type, m.mission_type),
           lambda w: MissionAck(w.target_system, w.target_component, w.type, w.mission_type)),
    _Codec("mission_clear_all", MissionClearAll,
           lambda m: (m.target_system, m.target_component, m.mission_type),
           lambda w: MissionClearAll(w.target_system, w.target_component, w.mission_type)),
    _Codec("mission_current", MissionCurrent,
           lambda m: (m.seq, m.total, m.mission_state, m.mission_mode),
           lambda w: MissionCurrent(w.seq, w.total, w.mission_state, w.mission_mode)),
    _Codec("mission_item_reached", MissionItemReached,
           lambda m: (m.seq,),
           lambda w: MissionItemReached(w.seq)),
    _Codec("mission_set_current", MissionSetCurrent,
           lambda m: (m.target_system, m.target_component, m.seq),
           lambda w: MissionSetCurrent(w.target_system, w.target_component, w.seq)),
    _Codec("home_position", HomePosition,
           lambda m: (m.lat_e7, m.lon_e7, m.alt_mm, m.x_m, m.y_m, m.z_m, [1.0, 0.0, 0.0, 0.0],
                      0.0, 0.0, 0.0),
           lambda w: HomePosition(w.latitude, w.longitude, w.altitude, w.x, w.y, w.z)),
    _Codec("gps_global_origin", GpsGlobalOrigin,
           lambda m: (m.lat_e7, m.lon_e7, m.alt_mm),
           lambda w: GpsGlobalOrigin(w.latitude, w.longitude, w.altitude)),
)
# fmt: on

_DECODERS: dict[int, Callable[[Any], Message]] = {
    getattr(MAV, f"MAVLINK_MSG_ID_{c.wire.upper()}"): c.decode for c in _CODECS
}
_ENCODERS: dict[type, _Codec] = {c.kind: c for c in _CODECS if c.kind is not None}
#: The message ids :func:`decode` turns into one of our dataclasses (any other is :class:`Other`).
MODELLED_IDS: frozenset[int] = frozenset(_DECODERS)
#: Every message id of the dialect (the ids pymavlink's parser knows).
DIALECT_IDS: frozenset[int] = frozenset(mavlink2.mavlink_map)


def decode(m: Any) -> Message:
    """A parsed dialect message -> our dataclass (:class:`Other` when we do not model it)."""
    mid = m.get_msgId()
    decoder = _DECODERS.get(mid)
    return Other(m.get_type(), mid) if decoder is None else decoder(m)


def encode(mav: Any, msg: Message) -> Any:
    """Our dataclass -> the dialect's message object of ``mav`` (positional order of the XML);
    :class:`LinkError` for a message we do not send (:class:`Other`)."""
    codec = _ENCODERS.get(type(msg))
    if codec is None or codec.args is None:
        raise LinkError(f"cannot send {type(msg).__name__}: not a message we encode")
    return getattr(mav, f"{codec.wire}_encode")(*codec.args(msg))


# --------------------------------------------------------------------------- the wire, fast
#
# pymavlink builds a message object, packs it through per-call header objects and strips the
# payload's trailing zeros byte by byte in Python; its parser copies the frame three times and
# rebuilds the header.  For the loop's messages that is most of the link's cost (about 30 us a
# message on this machine), so unsigned MAVLink 2 frames are packed and unpacked here with the
# dialect's own tables (field order, struct, CRC extra): the same bytes, the same fields.  Signed
# frames, MAVLink 1 and anything unusual still go through pymavlink.

_HEADER = struct.Struct("<BBBBBBBHB")
_MCRF4XX = getattr(mavlink2, "mcrf4xx", None)


def _crc16(buf: bytes) -> int:
    if _MCRF4XX is not None:
        return int(_MCRF4XX(buf, 0xFFFF))
    return int(mavlink2.x25crc(buf).crc)


class _WireType:
    """One dialect message type: its payload struct and field order (wire <-> XML)."""

    __slots__ = ("msg_id", "cls", "crc_extra", "packer", "size", "wire_of_xml", "xml_of_wire",
                 "lengths", "flat", "spans", "defaults", "chars", "crc_tail")  # fmt: skip

    def __init__(self, msg_id: int) -> None:
        cls = mavlink2.mavlink_map[msg_id]
        self.msg_id = msg_id
        self.cls = cls
        self.crc_extra = cls.crc_extra
        self.crc_tail = bytes((cls.crc_extra,))
        self.packer = cls.unpacker
        self.size = cls.unpacker.size
        self.wire_of_xml = tuple(cls.orders)
        xml_of_wire = [0] * len(cls.orders)
        for xml, wire in enumerate(cls.orders):
            xml_of_wire[wire] = xml
        self.xml_of_wire = tuple(xml_of_wire)
        self.lengths = tuple(cls.lengths)  # per wire field; 1 for scalars and char arrays
        self.flat = all(n == 1 for n in cls.lengths)
        starts = [sum(cls.lengths[:w]) for w in range(len(cls.lengths))]
        # each XML field's slice of the unpacked tuple (a char array is one bytes item)
        self.spans = tuple((starts[w], starts[w] + cls.lengths[w]) for w in self.wire_of_xml)
        # the fields we do not pass take the dialect's defaults (mavlink_version, extensions)
        encoder = getattr(mavlink2.MAVLink, f"{cls.msgname.lower()}_encode", cls.__init__)
        params = inspect.signature(encoder).parameters
        defaults: list[Any] = []
        for name in cls.fieldnames:
            default = params[name].default if name in params else inspect.Parameter.empty
            defaults.append(None if default is inspect.Parameter.empty else default)
        self.defaults = tuple(defaults)
        self.chars = tuple(i for i, kind in enumerate(cls.fieldtypes) if kind == "char")

    def payload(self, args: tuple[Any, ...]) -> bytes:
        """The packed payload of the XML-ordered ``args`` (missing extensions: zero)."""
        if len(args) < len(self.defaults):
            args = args + self.defaults[len(args) :]
        if self.flat:
            return self.packer.pack(*[args[x] for x in self.xml_of_wire])
        values: list[Any] = []
        for wire, xml in enumerate(self.xml_of_wire):
            if self.lengths[wire] == 1:
                values.append(args[xml])
            else:
                values.extend(args[xml])
        return self.packer.pack(*values)

    def fields(self, payload: bytes | memoryview) -> list[Any]:
        """The XML-ordered field values of a payload, as pymavlink's decode gives them."""
        if len(payload) < self.size:
            payload = bytes(payload) + bytes(self.size - len(payload))
        elif len(payload) > self.size:
            payload = payload[: self.size]
        t = self.packer.unpack(payload)
        if self.flat:
            out = [t[w] for w in self.wire_of_xml]
        else:
            out = [t[a] if a + 1 == b else list(t[a:b]) for a, b in self.spans]
        for i in self.chars:
            out[i] = out[i].rstrip(b"\x00")
        return out


_WIRE: dict[int, _WireType] = {}


def _wire(msg_id: int) -> _WireType | None:
    wt = _WIRE.get(msg_id)
    if wt is None and msg_id in mavlink2.mavlink_map:
        wt = _WIRE[msg_id] = _WireType(msg_id)
    return wt


def pack_frame(mav: Any, msg: Message) -> bytes:
    """The MAVLink 2 frame of ``msg`` with ``mav``'s sequence number and ids, byte for byte what
    ``encode(mav, msg).pack(mav)`` gives; signed links go through pymavlink."""
    codec = _ENCODERS.get(type(msg))
    if codec is None or codec.args is None:
        raise LinkError(f"cannot send {type(msg).__name__}: not a message we encode")
    if mav.signing.sign_outgoing:
        return bytes(encode(mav, msg).pack(mav))
    wt = _CODEC_WIRE.get(type(msg))
    if wt is None:
        wt = _CODEC_WIRE[type(msg)] = _wire(getattr(MAV, f"MAVLINK_MSG_ID_{codec.wire.upper()}"))
    assert wt is not None
    payload = wt.payload(codec.args(msg))
    body = payload.rstrip(b"\x00") or payload[:1]  # MAVLink 2 drops trailing zeros (keeps 1)
    mid = wt.msg_id
    header = _HEADER.pack(253, len(body), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent,
                          mid & 0xFFFF, mid >> 16)  # fmt: skip
    frame = header + body
    return frame + _crc16(frame[1:] + wt.crc_tail).to_bytes(2, "little")


_CODEC_WIRE: dict[type, _WireType | None] = {}


def frame_id(data: bytes, start: int) -> int | None:
    """The message id that the MAVLink 2 frame at ``data[start:]`` claims in its header,
    nothing checked (None when fewer than a header's bytes are left)."""
    if len(data) - start < 12:
        return None
    return data[start + 7] | data[start + 8] << 8 | data[start + 9] << 16


def frame_id_and_end(data: bytes, start: int) -> tuple[int, int] | None:
    """``(msg id, offset after the frame)`` of the unsigned MAVLink 2 frame at ``data[start:]``
    when its CRC is right, without unpacking its fields; None as :func:`unpack_frame` would."""
    if len(data) - start < 12:
        return None
    magic, plen, incompat, _, _, _, _, low, high = _HEADER.unpack_from(data, start)
    end = start + 12 + plen
    if magic != 253 or incompat or end > len(data):
        return None
    mid = low | high << 16
    wt = _WIRE.get(mid) or _wire(mid)
    if wt is None:
        return None
    if _crc16(data[start + 1 : end - 2] + wt.crc_tail) != data[end - 2] | data[end - 1] << 8:
        return None
    return mid, end


def unpack_frame(data: bytes, start: int) -> tuple[Any, int] | None:
    """The unsigned MAVLink 2 frame at ``data[start:]`` as the dialect's message object (what
    pymavlink's parser returns for it) and the offset after it; None when the bytes there are
    anything else (another prefix, flags, a short or bad frame, an unknown id): pymavlink's
    parser then says what they are."""
    got = frame_id_and_end(data, start)
    if got is None:
        return None
    mid, end = got
    _, plen, _, compat, seq, sysid, compid, _, _ = _HEADER.unpack_from(data, start)
    wt = _WIRE[mid]
    crc = data[end - 2] | data[end - 1] << 8
    try:
        m = wt.cls(*wt.fields(data[start + 10 : end - 2]))
    except Exception:  # noqa: BLE001 - pymavlink's parser reports it
        return None
    msgbuf = bytearray(data[start:end])
    m._msgbuf = msgbuf
    m._payload = msgbuf[6:-2]
    m._crc = crc
    m._header = mavlink2.MAVLink_header(mid, 0, compat, plen, seq, sysid, compid)
    return m, end
