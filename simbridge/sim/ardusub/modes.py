"""ArduSub's mode and setpoint decisions and its failsafe defaults: pure functions, constants.

Every rule names the file and function it transcribes; the facts with quotes are in
``docs/ardusub-behaviour.md``. Files were read in the ``ArduPilot/ardupilot`` repository (mixed
4.x / master copies, see the provenance table in the fact sheet).
"""

from __future__ import annotations

import math
from enum import Enum, IntEnum

from simbridge.errors import SimbridgeError

__all__ = [
    "DO_SET_MODE_REFUSED_RESULT",
    "FS_GCS_ENABLE_DEFAULT",
    "FS_GCS_TIMEOUT_S_DEFAULT",
    "FS_PILOT_INPUT_DEFAULT",
    "FS_PILOT_INPUT_ACTIVE_IN_SITL",
    "FS_PILOT_TIMEOUT_S_DEFAULT",
    "GCS_SYSID_DEFAULT",
    "GUIDED_ATTITUDE_TIMEOUT_S",
    "GUIDED_VELOCITY_TIMEOUT_S",
    "MAV_RESULT_ACCEPTED",
    "MAV_RESULT_DENIED",
    "MAV_RESULT_FAILED",
    "MODE_NAMES",
    "POS_TARGET_FRAMES_LOCAL_NED",
    "POS_TARGET_BODY_FRAMES",
    "POS_TARGET_OFFSET_FRAMES",
    "setpoint_in_local_ned",
    "TYPE_MASK_ACC_IGNORE",
    "TYPE_MASK_FORCE",
    "TYPE_MASK_POS_IGNORE",
    "TYPE_MASK_VEL_IGNORE",
    "TYPE_MASK_YAW_IGNORE",
    "TYPE_MASK_YAW_RATE_IGNORE",
    "FsGcsAction",
    "ModeNumber",
    "SetpointKind",
    "accepts_companion_setpoints",
    "fs_gcs_action_mode",
    "gcs_heartbeat_lost_text",
    "guided_setpoint_kind",
    "is_valid_mode",
    "mode_name",
    "mode_requires_position",
    "mode_refused_text",
    "mission_start_result",
    "set_mode_result",
]


class ModeNumber(IntEnum):
    """``ArduSub/mode.h`` ``enum class Number : uint8_t``."""

    STABILIZE = 0
    ACRO = 1
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    CIRCLE = 7
    SURFACE = 9
    POSHOLD = 16
    MANUAL = 19
    MOTOR_DETECT = 20
    SURFTRAK = 21


_MODE_VALUES = frozenset(int(m) for m in ModeNumber)

# ``name()`` of each Mode subclass, ``ArduSub/mode.h`` (used in the STATUSTEXTs)
MODE_NAMES: dict[ModeNumber, str] = {
    ModeNumber.STABILIZE: "STABILIZE",
    ModeNumber.ACRO: "ACRO",
    ModeNumber.ALT_HOLD: "ALT_HOLD",
    ModeNumber.AUTO: "AUTO",
    ModeNumber.GUIDED: "GUIDED",
    ModeNumber.CIRCLE: "CIRCLE",
    ModeNumber.SURFACE: "SURFACE",
    ModeNumber.POSHOLD: "POSHOLD",
    ModeNumber.MANUAL: "MANUAL",
    ModeNumber.MOTOR_DETECT: "MOTORDETECT",
    ModeNumber.SURFTRAK: "SURFTRAK",
}

# ``requires_GPS()`` of each Mode subclass, ``ArduSub/mode.h`` (SURFTRAK inherits ModeAlthold)
_REQUIRES_POSITION: dict[ModeNumber, bool] = {
    ModeNumber.STABILIZE: False,
    ModeNumber.ACRO: False,
    ModeNumber.ALT_HOLD: False,
    ModeNumber.AUTO: True,
    ModeNumber.GUIDED: True,
    ModeNumber.CIRCLE: True,
    ModeNumber.SURFACE: False,
    ModeNumber.POSHOLD: True,
    ModeNumber.MANUAL: False,
    ModeNumber.MOTOR_DETECT: False,
    ModeNumber.SURFTRAK: False,
}

# MAV_RESULT values (MAVLink common.xml)
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_DENIED = 2
MAV_RESULT_FAILED = 4
# GCS_Common.cpp GCS_MAVLINK::_set_mode_common: set_mode false -> "return MAV_RESULT_FAILED;"
DO_SET_MODE_REFUSED_RESULT = MAV_RESULT_FAILED

# ArduSub/mode_guided.cpp: GUIDED_VEL_TIMEOUT_MS 3000 (4.x: GUIDED_POSVEL_TIMEOUT_MS 3000)
GUIDED_VELOCITY_TIMEOUT_S = 3.0
# ArduSub/mode_guided.cpp: GUIDED_ATTITUDE_TIMEOUT_MS 1000 (SET_ATTITUDE_TARGET)
GUIDED_ATTITUDE_TIMEOUT_S = 1.0

# SET_POSITION_TARGET type_mask bits, ArduSub/defines.h MAVLINK_SET_POS_TYPE_MASK_*
TYPE_MASK_POS_IGNORE = (1 << 0) | (1 << 1) | (1 << 2)
TYPE_MASK_VEL_IGNORE = (1 << 3) | (1 << 4) | (1 << 5)
TYPE_MASK_ACC_IGNORE = (1 << 6) | (1 << 7) | (1 << 8)
TYPE_MASK_FORCE = 1 << 9
TYPE_MASK_YAW_IGNORE = 1 << 10
TYPE_MASK_YAW_RATE_IGNORE = 1 << 11

# GCS_MAVLink_Sub.cpp SET_POSITION_TARGET_LOCAL_NED: MAV_FRAME_LOCAL_NED 1,
# MAV_FRAME_LOCAL_OFFSET_NED 7, MAV_FRAME_BODY_NED 8, MAV_FRAME_BODY_OFFSET_NED 9,
# MAV_FRAME_BODY_FRD 12 (frame 12 is in the master copy; not verified for 4.5)
POS_TARGET_FRAMES_LOCAL_NED = frozenset({1, 7, 8, 9, 12})


#: Frames whose vectors are in the vehicle's body frame (rotated by its yaw), and frames whose
#: position is relative to the vehicle's (``rotate_body_frame_to_NE``, then
#: ``pos_vector += inertial_nav position``, in the same handler).
POS_TARGET_BODY_FRAMES = frozenset({8, 9, 12})
POS_TARGET_OFFSET_FRAMES = frozenset({7, 8, 9, 12})


def setpoint_in_local_ned(
    frame: int,
    position_m: tuple[float, float],
    velocity_m_s: tuple[float, float],
    vehicle_ne_m: tuple[float, float],
    yaw_rad: float,
) -> tuple[tuple[float, float], tuple[float, float]]:
    """A SET_POSITION_TARGET_LOCAL_NED's horizontal position ``(2,)`` m and velocity ``(2,)`` m/s
    in ``frame`` as LOCAL_NED targets, as ArduSub's handler converts them: body frames (8, 9,
    12) rotate both by the vehicle's yaw (body x forward, y right, to north and east); offset
    frames (7, 8, 9, 12) add the vehicle's position ``vehicle_ne_m`` to the position.  Frame
    1 is returned as it is."""
    (px, py), (vx, vy) = position_m, velocity_m_s
    if frame in POS_TARGET_BODY_FRAMES:
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        px, py = c * px - s * py, s * px + c * py
        vx, vy = c * vx - s * vy, s * vx + c * vy
    if frame in POS_TARGET_OFFSET_FRAMES:
        px, py = px + vehicle_ne_m[0], py + vehicle_ne_m[1]
    return (px, py), (vx, vy)


class SetpointKind(Enum):
    """Which guided call a SET_POSITION_TARGET_LOCAL_NED becomes."""

    POSITION = "position"  # guided_set_destination
    VELOCITY = "velocity"  # guided_set_velocity
    POSITION_VELOCITY = "position_velocity"  # guided_set_destination_posvel


def guided_setpoint_kind(type_mask: int, frame: int) -> SetpointKind | None:
    """``GCS_MAVLINK_Sub::handle_message`` case SET_POSITION_TARGET_LOCAL_NED, after the mode
    gate (see :func:`accepts_companion_setpoints`). ``None``: silently dropped (no ack).

    A field group counts as ignored when *any* of its bits is set
    (``bool pos_ignore = packet.type_mask & MAVLINK_SET_POS_TYPE_MASK_POS_IGNORE``); every
    accepted combination needs all acceleration bits set; FORCE and the yaw bits do not change
    the kind.
    """
    if isinstance(type_mask, bool) or not isinstance(type_mask, int) or not (
            0 <= type_mask <= 0xFFFF):
        raise SimbridgeError(f"type_mask must be an int in [0, 65535], got {type_mask!r}")
    if isinstance(frame, bool) or not isinstance(frame, int):
        raise SimbridgeError(f"frame must be an int, got {frame!r}")
    if frame not in POS_TARGET_FRAMES_LOCAL_NED:
        return None
    pos_ignore = bool(type_mask & TYPE_MASK_POS_IGNORE)
    vel_ignore = bool(type_mask & TYPE_MASK_VEL_IGNORE)
    acc_ignore = bool(type_mask & TYPE_MASK_ACC_IGNORE)
    if not pos_ignore and not vel_ignore and acc_ignore:
        return SetpointKind.POSITION_VELOCITY
    if pos_ignore and not vel_ignore and acc_ignore:
        return SetpointKind.VELOCITY
    if not pos_ignore and vel_ignore and acc_ignore:
        return SetpointKind.POSITION
    return None


def _mode(mode: int) -> ModeNumber:
    if isinstance(mode, bool) or not isinstance(mode, int):
        raise SimbridgeError(f"mode must be an int, got {mode!r}")
    try:
        return ModeNumber(mode)
    except ValueError:
        raise SimbridgeError(
            f"mode {mode} is not an ArduSub mode number (ArduSub/mode.h)") from None


def is_valid_mode(mode: int) -> bool:
    """``Sub::mode_from_mode_num`` returns a mode (else set_mode fails, notify_no_such_mode)."""
    return not isinstance(mode, bool) and isinstance(mode, int) and mode in _MODE_VALUES


def mode_name(mode: int) -> str:
    """``Mode::name()`` of an ArduSub mode number."""
    return MODE_NAMES[_mode(mode)]


def mode_requires_position(mode: int) -> bool:
    """``Mode::requires_GPS()`` (``ArduSub/mode.h``); raises for a number that is no mode."""
    return _REQUIRES_POSITION[_mode(mode)]


def mode_refused_text(mode_name: str) -> str:
    """The STATUSTEXT (MAV_SEVERITY_WARNING) of ``Sub::set_mode`` (``ArduSub/mode.cpp``) when
    the mode requires a position and ``position_ok()`` is false::

        gcs().send_text(MAV_SEVERITY_WARNING, "Mode change failed: %s requires position", ...)
    """
    if not isinstance(mode_name, str) or not mode_name:
        raise SimbridgeError(f"mode_name must be a non-empty str, got {mode_name!r}")
    return f"Mode change failed: {mode_name} requires position"


def set_mode_result(mode: int, *, position_ok: bool) -> tuple[int, str | None]:
    """(COMMAND_ACK result, STATUSTEXT or None) of DO_SET_MODE / SET_MODE for ``mode``:
    ``Sub::set_mode`` + ``GCS_MAVLINK::_set_mode_common``. Only the position check is modelled
    (not the altitude check nor each mode's ``init``). Unknown numbers: FAILED, no text here
    (ArduPilot's ``notify_no_such_mode`` text is not modelled)."""
    if not is_valid_mode(mode):
        return MAV_RESULT_FAILED, None
    if mode_requires_position(mode) and not position_ok:
        return MAV_RESULT_FAILED, mode_refused_text(mode_name(mode))
    return MAV_RESULT_ACCEPTED, None


def mission_start_result(*, armed: bool, auto_accepted: bool, first_item: float = 0.0,
                         last_item: float = 0.0) -> int:
    """MAV_CMD_MISSION_START (``GCS_MAVLINK_Sub::handle_command_int_packet`` /
    ``handle_MAV_CMD_MISSION_START``): DENIED for non-zero first/last item, ACCEPTED if armed
    and the switch to AUTO succeeded, else FAILED."""
    if first_item != 0.0 or last_item != 0.0:
        return MAV_RESULT_DENIED
    return MAV_RESULT_ACCEPTED if (armed and auto_accepted) else MAV_RESULT_FAILED


def accepts_companion_setpoints(mode: int, nav_guided_active: bool) -> bool:
    """SET_POSITION_TARGET_LOCAL_NED's mode gate (``GCS_MAVLINK_Sub::handle_message``)::

        if ((sub.control_mode != Mode::Number::GUIDED) &&
            !(sub.control_mode == Mode::Number::AUTO && sub.auto_mode == Auto_NavGuided)) break;

    ``nav_guided_active``: AUTO is running a NAV_GUIDED_ENABLE item with param1 > 0.
    (SET_POSITION_TARGET_GLOBAL_INT additionally takes a depth in ALT_HOLD; not covered here.)
    """
    m = _mode(mode)
    return m == ModeNumber.GUIDED or (m == ModeNumber.AUTO and bool(nav_guided_active))


class FsGcsAction(IntEnum):
    """FS_GCS_ENABLE values, ``ArduSub/defines.h`` FS_GCS_*."""

    DISABLED = 0
    WARN_ONLY = 1
    DISARM = 2
    HOLD = 3  # "Enter depth hold mode": set_mode(ALT_HOLD), disarm if that fails
    SURFACE = 4  # set_mode(SURFACE), disarm if that fails


# ArduSub/Parameters.cpp: GSCALAR(failsafe_gcs, "FS_GCS_ENABLE", FS_GCS_DISARM)
FS_GCS_ENABLE_DEFAULT = FsGcsAction.DISARM
# ArduSub/Parameters.cpp GSCALAR(failsafe_gcs_timeout, "FS_GCS_TIMEOUT", FS_GCS_TIMEOUT_S);
# ArduSub/defines.h: FS_GCS_TIMEOUT_S 5.0
FS_GCS_TIMEOUT_S_DEFAULT = 5.0
# SYSID_MYGCS / MAV_GCS_SYSID: GSCALAR(sysid_my_gcs, "SYSID_MYGCS", 255) (vehicle Parameters.cpp)
GCS_SYSID_DEFAULT = 255
# ArduSub/Parameters.cpp: GSCALAR(failsafe_pilot_input, "FS_PILOT_INPUT", FS_PILOT_INPUT_DISARM)
FS_PILOT_INPUT_DEFAULT = 2
# ArduSub/Parameters.cpp: GSCALAR(failsafe_pilot_input_timeout, "FS_PILOT_TIMEOUT", 3.0f)
FS_PILOT_TIMEOUT_S_DEFAULT = 3.0
# ArduSub/failsafe.cpp failsafe_pilot_input_check: body under
# "#if CONFIG_HAL_BOARD != HAL_BOARD_SITL" -> compiled out in SITL
FS_PILOT_INPUT_ACTIVE_IN_SITL = False


def fs_gcs_action_mode(action: int) -> ModeNumber | None:
    """The mode ``Sub::failsafe_gcs_check`` switches to (``ArduSub/failsafe.cpp``); None for
    DISABLED / WARN_ONLY / DISARM."""
    try:
        a = FsGcsAction(action)
    except ValueError:
        raise SimbridgeError(f"action {action!r} is not an FS_GCS_ENABLE value (0..4)") from None
    return {FsGcsAction.HOLD: ModeNumber.ALT_HOLD,
            FsGcsAction.SURFACE: ModeNumber.SURFACE}.get(a)


def gcs_heartbeat_lost_text(gcs_sysid: int) -> str:
    """``Sub::failsafe_gcs_check``: ``"MYGCS: %u, heartbeat lost"`` (WARNING, every 30 s)."""
    if isinstance(gcs_sysid, bool) or not isinstance(gcs_sysid, int) or gcs_sysid < 0:
        raise SimbridgeError(f"gcs_sysid must be a non-negative int, got {gcs_sysid!r}")
    return f"MYGCS: {gcs_sysid}, heartbeat lost"
