"""MAVLink messages as frozen dataclasses, and their mapping to and from pymavlink's dialect.

The one module that imports pymavlink: its generated MAVLink 2 dialect (``ardupilotmega``), used
directly and not through ``mavutil`` (module globals, dialect chosen by environment variables,
prints from library code).  :class:`.link.MavlinkLink` frames, signs and filters; the
rest of the project sees only these dataclasses (:class:`Heartbeat`, :class:`SetpointLocalNed`,
...), the :data:`Message` union of them, and the dialect's enums as :data:`MAV`.

:func:`decode` turns a parsed dialect message into ours (a message we do not model becomes
:class:`Other`); :func:`encode` does the reverse for every message we send.  SIM_STATE and
GLOBAL_POSITION_INT carry latitude/longitude: :func:`local_to_global_deg` and
:func:`global_to_local_m` map the local (north, east) plane around :data:`SIM_ORIGIN_DEG`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.errors import LinkError

__all__ = [
    "MAV",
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
    "GlobalPositionInt",
    "AutopilotVersion",
    "Other",
    "Message",
    "SIM_ORIGIN_DEG",
    "local_to_global_deg",
    "global_to_local_m",
    "decode",
    "encode",
]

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
    | GlobalPositionInt
    | AutopilotVersion
    | Other
)

#: Where SIM_STATE and GLOBAL_POSITION_INT put the local origin (lat, lon in degrees).
SIM_ORIGIN_DEG = (0.0, 0.0)
_EARTH_RADIUS_M = 6378137.0
_DEG_PER_M = 180.0 / (math.pi * _EARTH_RADIUS_M)


def local_to_global_deg(north_m: float, east_m: float) -> tuple[float, float]:
    lat0, lon0 = SIM_ORIGIN_DEG
    return lat0 + north_m * _DEG_PER_M, lon0 + east_m * _DEG_PER_M / math.cos(math.radians(lat0))


def global_to_local_m(lat_deg: float, lon_deg: float) -> tuple[float, float]:
    lat0, lon0 = SIM_ORIGIN_DEG
    return (lat_deg - lat0) / _DEG_PER_M, (lon_deg - lon0) / _DEG_PER_M * math.cos(
        math.radians(lat0)
    )


def _t3(a: Any, b: Any, c: Any) -> tuple[float, float, float]:
    return (float(a), float(b), float(c))


def decode(m: Any) -> Message:
    """A parsed dialect message -> our dataclass (:class:`Other` when we do not model it)."""
    mid = m.get_msgId()
    if mid == MAV.MAVLINK_MSG_ID_HEARTBEAT:
        return Heartbeat(m.type, m.autopilot, m.base_mode, m.custom_mode, m.system_status)
    if mid == MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
        return LocalPositionNed(m.time_boot_ms, m.x, m.y, m.z, m.vx, m.vy, m.vz)
    if mid == MAV.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED:
        return SetpointLocalNed(
            m.time_boot_ms,
            m.target_system,
            m.target_component,
            m.coordinate_frame,
            m.type_mask,
            _t3(m.x, m.y, m.z),
            _t3(m.vx, m.vy, m.vz),
            _t3(m.afx, m.afy, m.afz),
        )
    if mid == MAV.MAVLINK_MSG_ID_COMMAND_LONG:
        params = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
        return CommandLong(m.command, params, m.target_system, m.target_component, m.confirmation)
    if mid == MAV.MAVLINK_MSG_ID_COMMAND_INT:
        params = (m.param1, m.param2, m.param3, m.param4, float(m.x), float(m.y), m.z)
        return CommandLong(m.command, params, m.target_system, m.target_component, 0)
    if mid == MAV.MAVLINK_MSG_ID_COMMAND_ACK:
        return CommandAck(m.command, m.result, m.target_system, m.target_component)
    if mid == MAV.MAVLINK_MSG_ID_ODOMETRY:
        return Odometry(
            m.time_usec,
            _t3(m.x, m.y, m.z),
            _t3(m.vx, m.vy, m.vz),
            tuple(m.pose_covariance),
            tuple(m.velocity_covariance),
        )
    if mid == MAV.MAVLINK_MSG_ID_SYSTEM_TIME:
        return SystemTime(m.time_unix_usec, m.time_boot_ms)
    if mid == MAV.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED:
        return PositionTargetLocalNed(
            m.time_boot_ms,
            m.coordinate_frame,
            m.type_mask,
            _t3(m.x, m.y, m.z),
            _t3(m.vx, m.vy, m.vz),
            _t3(m.afx, m.afy, m.afz),
        )
    if mid == MAV.MAVLINK_MSG_ID_SET_MODE:
        return SetMode(m.target_system, m.base_mode, m.custom_mode)
    if mid == MAV.MAVLINK_MSG_ID_SIM_STATE:
        north, east = global_to_local_m(m.lat, m.lon)
        return SimState(north, east, m.vn, m.ve, m.xacc, m.yacc)
    if mid == MAV.MAVLINK_MSG_ID_STATUSTEXT:
        text = m.text.decode("utf-8", "replace") if isinstance(m.text, bytes) else str(m.text)
        return StatusText(m.severity, text)
    if mid == MAV.MAVLINK_MSG_ID_SYS_STATUS:
        return SysStatus(
            m.onboard_control_sensors_present,
            m.onboard_control_sensors_enabled,
            m.onboard_control_sensors_health,
            m.load,
            m.voltage_battery,
            m.battery_remaining,
            m.drop_rate_comm,
            m.errors_comm,
        )
    if mid == MAV.MAVLINK_MSG_ID_ATTITUDE:
        return Attitude(m.time_boot_ms, m.roll, m.pitch, m.yaw)
    if mid == MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
        return GlobalPositionInt(
            m.time_boot_ms, m.lat, m.lon, m.alt, m.relative_alt, m.vx, m.vy, m.hdg
        )
    if mid == MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
        return AutopilotVersion(m.capabilities, m.flight_sw_version)
    return Other(m.get_type(), mid)


# fmt: off
def encode(mav: Any, msg: Message) -> Any:  # noqa: C901 - one branch per message type
    """Our dataclass -> the dialect's message object of ``mav`` (positional order of the XML);
    :class:`LinkError` for a message we do not send (:class:`Other`)."""
    zero3 = (0.0, 0.0, 0.0)
    if isinstance(msg, Heartbeat):
        return mav.heartbeat_encode(msg.type, msg.autopilot, msg.base_mode, msg.custom_mode,
                                    msg.system_status)
    if isinstance(msg, LocalPositionNed):
        return mav.local_position_ned_encode(msg.time_boot_ms, msg.x_m, msg.y_m, msg.z_m,
                                             msg.vx_m_s, msg.vy_m_s, msg.vz_m_s)
    if isinstance(msg, SetpointLocalNed):
        return mav.set_position_target_local_ned_encode(
            msg.time_boot_ms, msg.target_system, msg.target_component, msg.frame, msg.type_mask,
            *msg.position_m, *msg.velocity_m_s, *msg.accel_m_s2, 0.0, 0.0)
    if isinstance(msg, PositionTargetLocalNed):
        return mav.position_target_local_ned_encode(
            msg.time_boot_ms, msg.frame, msg.type_mask,
            *msg.position_m, *msg.velocity_m_s, *msg.accel_m_s2, 0.0, 0.0)
    if isinstance(msg, CommandLong):
        return mav.command_long_encode(msg.target_system, msg.target_component, msg.command,
                                       msg.confirmation, *msg.params)
    if isinstance(msg, CommandAck):
        return mav.command_ack_encode(msg.command, msg.result, 0, 0, msg.target_system,
                                      msg.target_component)
    if isinstance(msg, Odometry):
        return mav.odometry_encode(
            msg.time_usec, MAV.MAV_FRAME_LOCAL_NED, MAV.MAV_FRAME_LOCAL_NED, *msg.position_m,
            [1.0, 0.0, 0.0, 0.0], *msg.velocity_m_s, *zero3, list(msg.pose_covariance),
            list(msg.velocity_covariance), 0, MAV.MAV_ESTIMATOR_TYPE_NAIVE, 100)
    if isinstance(msg, SimState):
        lat, lon = local_to_global_deg(msg.x_m, msg.y_m)
        return mav.sim_state_encode(
            1.0, 0.0, 0.0, 0.0,                       # q1..q4: level, heading north
            0.0, 0.0, 0.0,                            # roll, pitch, yaw
            msg.xacc_m_s2, msg.yacc_m_s2, 0.0, *zero3,  # accelerations, gyros
            lat, lon, 0.0, 0.0, 0.0,                  # position, alt, std devs
            msg.vx_m_s, msg.vy_m_s, 0.0,              # vn, ve, vd
            int(round(lat * 1e7)), int(round(lon * 1e7)))
    if isinstance(msg, SystemTime):
        return mav.system_time_encode(msg.time_unix_usec, msg.time_boot_ms)
    if isinstance(msg, SysStatus):
        return mav.sys_status_encode(
            msg.sensors_present, msg.sensors_enabled, msg.sensors_health, msg.load_permille,
            msg.voltage_battery_mv, -1, msg.battery_remaining_pct, msg.drop_rate_comm,
            min(msg.errors_comm, 65535), 0, 0, 0, 0)
    if isinstance(msg, StatusText):
        return mav.statustext_encode(msg.severity, msg.text.encode("utf-8")[:50])
    if isinstance(msg, Attitude):
        return mav.attitude_encode(msg.time_boot_ms, msg.roll_rad, msg.pitch_rad, msg.yaw_rad,
                                   *zero3)
    if isinstance(msg, GlobalPositionInt):
        return mav.global_position_int_encode(
            msg.time_boot_ms, msg.lat_e7, msg.lon_e7, msg.alt_mm, msg.relative_alt_mm,
            msg.vx_cm_s, msg.vy_cm_s, 0, msg.heading_cdeg)
    if isinstance(msg, SetMode):
        return mav.set_mode_encode(msg.target_system, msg.base_mode, msg.custom_mode)
    if isinstance(msg, AutopilotVersion):
        return mav.autopilot_version_encode(msg.capabilities, msg.flight_sw_version, 0, 0, 0,
                                            [0] * 8, [0] * 8, [0] * 8, 0, 0, 0)
    raise LinkError(f"cannot send {type(msg).__name__}: not a message we encode")
# fmt: on
