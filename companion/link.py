"""The MAVLink boundary: bytes through a small :class:`Transport`, typed messages on our side.

pymavlink's generated MAVLink 2 dialect (``ardupilotmega``) does framing, CRCs and signing.  We
use the dialect module directly and not ``mavutil`` (module globals, dialect chosen by
environment variables, prints from library code); the transports below replace its UDP and
serial classes.  Everything else in the project sees only the frozen dataclasses of this module
(:class:`Heartbeat`, :class:`SetpointLocalNed`, ...) wrapped in an :class:`Inbound` envelope.

Hostile input is dropped and counted in :class:`LinkCounters`, never raised:

* bytes that are not a frame (bad prefix, bad CRC, bad length, truncated) -> ``bad_data``;
  over UDP every datagram is parsed on its own, so a truncated frame cannot swallow the next
  datagram's good frame;
* unknown message ids -> ``unknown_id``;
* with a signing key: unsigned frames, wrong signatures and replayed or stale timestamps ->
  ``rejected_unsigned`` / ``rejected_bad_signature`` / ``rejected_replay``.  We check the
  signature *before* the timestamp: pymavlink's own check stores the stream timestamp first, so
  a single forged frame with a future timestamp would lock the genuine sender out;
* frames from systems outside ``accept_system_ids``, frames claiming our own (sysid, compid),
  and messages addressed to another system or component -> ``ignored_foreign``.

Signing keys (:func:`load_signing_key`): a file holding 64 hex characters is the 32-byte key;
any other content is a passphrase, hashed with SHA-256 (as MAVProxy's ``signing setup``).
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import math
import os
import select
import socket
import struct
import time
from collections import deque
from collections.abc import Collection, Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.errors import ConfigError, LinkError

__all__ = [
    "Address",
    "Transport",
    "UdpServerTransport",
    "UdpClientTransport",
    "SerialTransport",
    "MemoryTransport",
    "Endpoint",
    "parse_endpoint",
    "open_transport",
    "load_signing_key",
    "LinkCounters",
    "MavlinkLink",
    "Inbound",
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
    "MAV",
]

#: The dialect module (enums: ``MAV.MAV_TYPE_SUBMARINE``, ``MAV.MAV_RESULT_ACCEPTED``, ...).
MAV = mavlink2

Address = tuple[str, int] | str

_UDP_MAX = 65535
_SIGNATURE_LEN = 13  # link id (1) + timestamp (6) + signature (6)
#: Accept a new signing stream whose timestamp is at most one minute (10 us units) behind ours.
_NEW_STREAM_SLACK = 6000 * 1000


# --------------------------------------------------------------------------- transports


class Transport(Protocol):
    """Raw bytes in and out.  ``datagram`` is True when every ``recv`` item is one packet."""

    datagram: bool

    def recv(self, timeout_s: float) -> list[tuple[bytes, Address]]: ...

    def send(self, data: bytes) -> None: ...

    def close(self) -> None: ...


def _drain(sock: socket.socket, timeout_s: float) -> list[tuple[bytes, Address]]:
    """Wait up to ``timeout_s`` for a datagram, then take every one already queued."""
    out: list[tuple[bytes, Address]] = []
    ready, _, _ = select.select([sock], [], [], max(0.0, timeout_s))
    if not ready:
        return out
    while True:
        try:
            data, addr = sock.recvfrom(_UDP_MAX)
        except (BlockingIOError, InterruptedError):
            return out
        except OSError:  # e.g. ICMP port unreachable reported on the socket: not fatal
            return out
        out.append((data, addr))


class UdpServerTransport:
    """``udpin``: bind ``host:port``; replies go to :attr:`peer`, set by the owner once it has
    accepted a packet from that address (a stranger's datagram never redirects our output)."""

    datagram = True

    def __init__(self, host: str, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((host, port))
        except OSError as exc:
            self.sock.close()
            raise LinkError(f"udpin:{host}:{port}: cannot bind: {exc.strerror or exc}") from None
        self.sock.setblocking(False)
        self.peer: tuple[str, int] | None = None
        self.address = self.sock.getsockname()

    def recv(self, timeout_s: float) -> list[tuple[bytes, Address]]:
        return _drain(self.sock, timeout_s)

    def send(self, data: bytes) -> None:
        if self.peer is None:
            return
        with contextlib.suppress(BlockingIOError, InterruptedError):
            self.sock.sendto(data, self.peer)

    def close(self) -> None:
        self.sock.close()


class UdpClientTransport:
    """``udpout``: one socket on an ephemeral port sending every datagram to each destination;
    answers from any of them are received on the same socket."""

    datagram = True

    def __init__(self, destinations: Iterable[tuple[str, int]]) -> None:
        self.destinations = list(destinations)
        if not self.destinations:
            raise LinkError("udpout: at least one destination is needed")
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        loopback = all(h == "localhost" or h.startswith("127.") for h, _ in self.destinations)
        self.sock.bind(("127.0.0.1" if loopback else "0.0.0.0", 0))  # not on the LAN if not needed
        self.sock.setblocking(False)
        self.address = self.sock.getsockname()

    def recv(self, timeout_s: float) -> list[tuple[bytes, Address]]:
        return _drain(self.sock, timeout_s)

    def send(self, data: bytes) -> None:
        for dest in self.destinations:
            # a destination nobody listens on is normal (the GCS is not started yet)
            with contextlib.suppress(OSError):
                self.sock.sendto(data, dest)

    def close(self) -> None:
        self.sock.close()


class SerialTransport:
    """A serial device (e.g. ``/dev/ttyACM0``) in raw mode via termios; a byte stream."""

    datagram = False

    def __init__(self, device: str, baud: int) -> None:
        import termios
        import tty

        speed = getattr(termios, f"B{baud}", None)
        if speed is None:
            raise LinkError(f"serial {device}: unsupported baud rate {baud}")
        try:
            self.fd = os.open(device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as exc:
            raise LinkError(f"serial {device}: cannot open: {exc.strerror or exc}") from None
        self.device = device
        try:
            tty.setraw(self.fd)
            attrs = termios.tcgetattr(self.fd)
            attrs[4] = attrs[5] = speed
            termios.tcsetattr(self.fd, termios.TCSANOW, attrs)
        except termios.error:
            pass  # a pty or a pipe: no line settings, bytes still flow

    def recv(self, timeout_s: float) -> list[tuple[bytes, Address]]:
        ready, _, _ = select.select([self.fd], [], [], max(0.0, timeout_s))
        if not ready:
            return []
        try:
            data = os.read(self.fd, 4096)
        except (BlockingIOError, InterruptedError):
            return []
        except OSError as exc:
            raise LinkError(f"serial {self.device}: read failed: {exc.strerror or exc}") from None
        return [(data, self.device)] if data else []

    def send(self, data: bytes) -> None:
        view = memoryview(data)
        deadline = time.monotonic() + 0.5
        while view and time.monotonic() < deadline:
            try:
                view = view[os.write(self.fd, view) :]
            except BlockingIOError:
                select.select([], [self.fd], [], 0.05)

    def close(self) -> None:
        with contextlib.suppress(OSError):
            os.close(self.fd)


class MemoryTransport:
    """In-process test double: :meth:`pair` gives two connected ends; :meth:`inject` queues raw
    bytes as if received from ``address``."""

    datagram = True

    def __init__(self, address: Address = "memory") -> None:
        self.address = address
        self.inbox: deque[tuple[bytes, Address]] = deque()
        self.other: MemoryTransport | None = None
        self.sent: list[bytes] = []
        self.closed = False
        self.connected = True  # False: sends are dropped (a cable pulled)

    @classmethod
    def pair(cls) -> tuple[MemoryTransport, MemoryTransport]:
        a, b = cls("memory-a"), cls("memory-b")
        a.other, b.other = b, a
        return a, b

    def inject(self, data: bytes, address: Address = "attacker") -> None:
        self.inbox.append((bytes(data), address))

    def recv(self, timeout_s: float) -> list[tuple[bytes, Address]]:
        out = list(self.inbox)
        self.inbox.clear()
        return out

    def send(self, data: bytes) -> None:
        self.sent.append(bytes(data))
        if self.connected and self.other is not None and not self.other.closed:
            self.other.inbox.append((bytes(data), self.address))

    def close(self) -> None:
        self.closed = True


@dataclass(frozen=True)
class Endpoint:
    """Where a link goes: ``udpin:HOST:PORT``, ``udpout:HOST:PORT`` or ``serial:DEVICE:BAUD``."""

    kind: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 115200

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"serial:{self.device}:{self.baud}"
        return f"{self.kind}:{self.host}:{self.port}"


def parse_endpoint(text: str, *, default_kind: str = "udpout") -> Endpoint:
    """``udpin:H:P``, ``udpout:H:P``, ``serial:DEV[:BAUD]`` or bare ``H:P`` (``default_kind``)."""
    parts = text.split(":")
    if parts[0] == "serial":
        if len(parts) not in (2, 3) or not parts[1]:
            raise ConfigError(f"endpoint {text!r}: expected serial:DEVICE[:BAUD]")
        baud = _int_in(parts[2], 1, 10_000_000, text) if len(parts) == 3 else 115200
        return Endpoint("serial", device=parts[1], baud=baud)
    if parts[0] in ("udpin", "udpout", "udp"):
        kind = "udpin" if parts[0] in ("udpin", "udp") else "udpout"
        parts = parts[1:]
    else:
        kind = default_kind
    if len(parts) != 2 or not parts[0]:
        raise ConfigError(f"endpoint {text!r}: expected [udpin:|udpout:]HOST:PORT")
    return Endpoint(kind, host=parts[0], port=_int_in(parts[1], 1, 65535, text))


def _int_in(text: str, lo: int, hi: int, where: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise ConfigError(f"endpoint {where!r}: {text!r} is not an integer") from None
    if not lo <= value <= hi:
        raise ConfigError(f"endpoint {where!r}: {value} is outside [{lo}, {hi}]")
    return value


def open_transport(endpoints: list[Endpoint]) -> Transport:
    """One transport for the endpoints: a udpin, a serial device, or several udpout targets."""
    kinds = {e.kind for e in endpoints}
    if not endpoints:
        raise ConfigError("no endpoint given")
    if kinds == {"udpout"}:
        return UdpClientTransport((e.host, e.port) for e in endpoints)
    if len(endpoints) != 1:
        raise ConfigError("several endpoints are only supported for udpout")
    e = endpoints[0]
    if e.kind == "udpin":
        return UdpServerTransport(e.host, e.port)
    return SerialTransport(e.device, e.baud)


# --------------------------------------------------------------------------- signing


def load_signing_key(path: str | Path) -> bytes:
    """The 32-byte key in ``path``: 64 hex characters, or a passphrase hashed with SHA-256."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8").strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read the signing key: {exc}") from None
    if not text:
        raise ConfigError(f"{path}: the signing key file is empty")
    if len(text) == 64:
        try:
            return bytes.fromhex(text)
        except ValueError:
            pass
    return hashlib.sha256(text.encode("utf-8")).digest()


def signing_timestamp_now() -> int:
    """MAVLink signing timestamp: 10 us units since 2015-01-01 (as pymavlink's mavutil)."""
    return int(max(time.time() - 1420070400, 0) * 100_000)


class _Mavlink2(mavlink2.MAVLink):
    """The dialect's codec with a signature check that verifies before it updates timestamps."""

    signature_verdict = "unsigned"

    def decode(self, msgbuf: bytearray) -> Any:
        self.signature_verdict = "unsigned"
        return super().decode(msgbuf)

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:  # noqa: N803
        key = self.signing.secret_key
        if key is None:  # pragma: no cover - pymavlink only calls us with a key
            return False
        expected = hashlib.sha256(key + bytes(msgbuf[:-6])).digest()[:6]
        if not hmac.compare_digest(expected, bytes(msgbuf[-6:])):
            self.signature_verdict = "bad"
            return False
        link_id = msgbuf[-_SIGNATURE_LEN]
        tlow, thigh = struct.unpack("<IH", msgbuf[-12:-6])
        timestamp = tlow + (thigh << 32)
        stream = (link_id, srcSystem, srcComponent)
        last = self.signing.stream_timestamps.get(stream)
        if (last is not None and timestamp <= last) or (
            last is None and timestamp + _NEW_STREAM_SLACK < self.signing.timestamp
        ):
            self.signature_verdict = "replay"
            return False
        self.signing.stream_timestamps[stream] = timestamp
        self.signing.timestamp = max(self.signing.timestamp, timestamp)
        self.signature_verdict = "ok"
        return True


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


def _decode(m: Any) -> Message:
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
def _encode(mav: Any, msg: Message) -> Any:  # noqa: C901 - one branch per message type
    """Our dataclass -> the dialect's message object (positional order of the XML)."""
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


# --------------------------------------------------------------------------- the link


@dataclass
class LinkCounters:
    """What a link saw.  ``received`` counts messages handed to the application."""

    datagrams: int = 0
    received: int = 0
    bad_data: int = 0
    unknown_id: int = 0
    rejected_unsigned: int = 0
    rejected_bad_signature: int = 0
    rejected_replay: int = 0
    ignored_foreign: int = 0
    rejected_setpoint: int = 0  # filled in by the vehicle: invalid setpoints it refused
    sent: int = 0

    @property
    def rejected_signature(self) -> int:
        return self.rejected_unsigned + self.rejected_bad_signature + self.rejected_replay

    def as_dict(self) -> dict[str, int]:
        d = asdict(self)
        d["rejected_signature"] = self.rejected_signature
        return d


@dataclass(frozen=True, slots=True)
class Inbound:
    """One accepted message with who sent it, from where and when (``time.monotonic``)."""

    message: Message
    system_id: int
    component_id: int
    address: Address
    signed: bool
    received_s: float


_TARGETED = {
    MAV.MAVLINK_MSG_ID_COMMAND_LONG,
    MAV.MAVLINK_MSG_ID_COMMAND_INT,
    MAV.MAVLINK_MSG_ID_COMMAND_ACK,
    MAV.MAVLINK_MSG_ID_SET_MODE,
    MAV.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
}


@dataclass
class MavlinkLink:
    """MAVLink 2 over a :class:`Transport`: ``recv`` typed messages, ``send`` them, counters.

    ``accept_system_ids`` None accepts every system (a ground station sniffing); a set keeps
    only those.  ``signing_key`` turns on signing of everything we send and rejects anything
    received that is not correctly signed with a fresh timestamp.
    """

    transport: Transport
    system_id: int
    component_id: int
    signing_key: bytes | None = None
    signing_link_id: int = 0
    accept_system_ids: Collection[int] | None = None
    clock: Any = time.monotonic
    counters: LinkCounters = field(default_factory=LinkCounters)

    def __post_init__(self) -> None:
        for name, value in (("system_id", self.system_id), ("component_id", self.component_id)):
            if not 1 <= value <= 255:
                raise ConfigError(f"{name}: expected 1..255, got {value}")
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise ConfigError(f"signing key: expected 32 bytes, got {len(self.signing_key)}")
        self._mav = _Mavlink2(None, srcSystem=self.system_id, srcComponent=self.component_id)
        self._mav.robust_parsing = True
        if self.signing_key is not None:
            sig = self._mav.signing
            sig.secret_key = self.signing_key
            sig.sign_outgoing = True
            sig.link_id = self.signing_link_id
            sig.timestamp = signing_timestamp_now()
            sig.allow_unsigned_callback = None  # reject every unsigned frame

    # ------------------------------------------------------------------ receive

    def recv(self, timeout_s: float = 0.0) -> list[Inbound]:
        """Messages that arrived within ``timeout_s`` (possibly none); never raises on input."""
        out: list[Inbound] = []
        for data, address in self.transport.recv(timeout_s):
            now = self.clock()
            self.counters.datagrams += 1
            self._parse(data, address, now, out)
            if self.transport.datagram and self._mav.buf_len() > 0:
                self.counters.bad_data += 1  # a truncated frame: drop it with its datagram
                self._reset_parser()
        return out

    def _reset_parser(self) -> None:
        mav = self._mav
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
        mav.have_prefix_error = False

    def _parse(self, data: bytes, address: Address, now: float, out: list[Inbound]) -> None:
        mav = self._mav
        try:
            m = mav.parse_char(data)
            while m is not None:
                self._accept(m, address, now, out)
                m = mav.parse_char(b"")
        except Exception:  # noqa: BLE001 - pymavlink may raise anything on hostile bytes
            self.counters.bad_data += 1
            self._reset_parser()

    def _accept(self, m: Any, address: Address, now: float, out: list[Inbound]) -> None:
        c = self.counters
        kind = m.get_type()
        if kind == "BAD_DATA":
            if getattr(m, "reason", "") == "Invalid signature":
                verdict = self._mav.signature_verdict
                if verdict == "bad":
                    c.rejected_bad_signature += 1
                elif verdict == "replay":
                    c.rejected_replay += 1
                else:
                    c.rejected_unsigned += 1
            else:
                c.bad_data += 1
            return
        if kind.startswith("UNKNOWN"):
            c.unknown_id += 1
            return
        header = m.get_header()
        sysid, compid = header.srcSystem, header.srcComponent
        if (sysid, compid) == (self.system_id, self.component_id) or (
            self.accept_system_ids is not None and sysid not in self.accept_system_ids
        ):
            c.ignored_foreign += 1
            return
        if m.get_msgId() in _TARGETED:
            ts, tc = m.target_system, getattr(m, "target_component", 0)  # SET_MODE has none
            if ts not in (0, self.system_id) or tc not in (0, self.component_id):
                c.ignored_foreign += 1
                return
        try:
            message = _decode(m)
        except (UnicodeError, ValueError, TypeError, AttributeError):
            c.bad_data += 1
            return
        c.received += 1
        out.append(Inbound(message, sysid, compid, address, bool(m._signed), now))

    # ------------------------------------------------------------------ send

    def encode(self, *messages: Message) -> bytes:
        """The frames of ``messages`` (signed when signing is on), concatenated."""
        mav = self._mav
        chunks = []
        for msg in messages:
            chunks.append(_encode(mav, msg).pack(mav))
            mav.seq = (mav.seq + 1) % 256
        return b"".join(chunks)

    def send(self, *messages: Message) -> None:
        """Send ``messages`` in one datagram (or one write on a serial line)."""
        if not messages:
            return
        self.transport.send(self.encode(*messages))
        self.counters.sent += len(messages)

    def set_peer(self, address: Address) -> None:
        """Where a ``udpin`` transport replies (ignored by transports with fixed targets)."""
        if isinstance(self.transport, UdpServerTransport) and isinstance(address, tuple):
            self.transport.peer = address

    def close(self) -> None:
        self.transport.close()
