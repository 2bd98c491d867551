"""The MAVLink link: typed messages over a byte :class:`~companion.mavlink.transport.Transport`.

:class:`MavlinkLink` frames, parses, signs and filters with pymavlink's generated MAVLink 2
dialect (through :mod:`companion.mavlink.messages`, which maps its messages to our frozen
dataclasses); the transports are in :mod:`.transport`.  What the link accepts reaches
the application as an :class:`Inbound` envelope around a typed message.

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

An exception raised by our own code while handling a frame that parsed is not bad input: it is
counted in ``handler_errors`` and logged with its traceback the first time (again at 2, 4, 8,
... errors), so a bug cannot pass for line noise.

Signing keys (:func:`load_signing_key`): a file holding 64 hex characters is the 32-byte key;
any other content is a passphrase, hashed with SHA-256 (as MAVProxy's ``signing setup``).
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import struct
import time
from collections.abc import Collection
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from companion.errors import ConfigError
from companion.mavlink.messages import (
    DIALECT_IDS,
    MAV,
    MODELLED_IDS,
    Message,
    decode,
    frame_id,
    frame_id_and_end,
    pack_frame,
    unpack_frame,
)
from companion.mavlink.transport import (
    Address,
    Transport,
    UdpServerTransport,
)

__all__ = ["load_signing_key", "LinkCounters", "MavlinkLink", "Inbound"]

_log = logging.getLogger(__name__)

_SIGNATURE_LEN = 13  # link id (1) + timestamp (6) + signature (6)
#: Accept a new signing stream whose timestamp is at most one minute (10 us units) behind ours.
_NEW_STREAM_SLACK = 6000 * 1000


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


class _Mavlink2(MAV.MAVLink):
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
    forwarded: int = 0  # frames routed on to the other destinations (the vehicle's routing)
    skipped: int = 0  # frames of an id the application never reads, dropped undecoded
    #: exceptions raised by our own code while handling a frame that parsed (bugs, not input)
    handler_errors: int = 0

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
    raw: bytes = b""  # the frame as received (for routing it on, as ArduPilot does)


_TARGETED = {
    MAV.MAVLINK_MSG_ID_COMMAND_LONG,
    MAV.MAVLINK_MSG_ID_COMMAND_INT,
    MAV.MAVLINK_MSG_ID_COMMAND_ACK,
    MAV.MAVLINK_MSG_ID_SET_MODE,
    MAV.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
    MAV.MAVLINK_MSG_ID_MISSION_COUNT,
    MAV.MAVLINK_MSG_ID_MISSION_REQUEST,
    MAV.MAVLINK_MSG_ID_MISSION_REQUEST_INT,
    MAV.MAVLINK_MSG_ID_MISSION_REQUEST_LIST,
    MAV.MAVLINK_MSG_ID_MISSION_ITEM,
    MAV.MAVLINK_MSG_ID_MISSION_ITEM_INT,
    MAV.MAVLINK_MSG_ID_MISSION_ACK,
    MAV.MAVLINK_MSG_ID_MISSION_CLEAR_ALL,
    MAV.MAVLINK_MSG_ID_MISSION_SET_CURRENT,
}


@dataclass
class MavlinkLink:
    """MAVLink 2 over a :class:`Transport`: ``recv`` typed messages, ``send`` them, counters.

    ``accept_system_ids`` None accepts every system (a ground station sniffing); a set keeps
    only those.  ``signing_key`` turns on signing of everything we send and rejects anything
    received that is not correctly signed with a fresh timestamp.

    ``skip_ids`` are message ids the application never reads, and ``skip_unmodelled`` adds
    every id :mod:`companion.mavlink.messages` has no dataclass for: their frames are dropped
    with their CRC checked but their fields never unpacked, and counted in ``skipped`` (an
    autopilot streams many messages a companion does not use; unpacking one costs about as
    much as the one it does).  A skipped frame is not forwarded: a routing link skips nothing.
    """

    transport: Transport
    system_id: int
    component_id: int
    signing_key: bytes | None = None
    signing_link_id: int = 0
    accept_system_ids: Collection[int] | None = None
    clock: Any = time.monotonic
    counters: LinkCounters = field(default_factory=LinkCounters)
    skip_ids: Collection[int] = ()
    skip_unmodelled: bool = False

    def __post_init__(self) -> None:
        for name, value in (("system_id", self.system_id), ("component_id", self.component_id)):
            if not 1 <= value <= 255:
                raise ConfigError(f"{name}: expected 1..255, got {value}")
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise ConfigError(f"signing key: expected 32 bytes, got {len(self.signing_key)}")
        unmodelled = DIALECT_IDS - MODELLED_IDS if self.skip_unmodelled else frozenset()
        self._skipped = frozenset(int(i) for i in self.skip_ids) | unmodelled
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
        mav.expected_length = MAV.HEADER_LEN_V1 + 2
        mav.have_prefix_error = False

    def _parse(self, data: bytes, address: Address, now: float, out: list[Inbound]) -> None:
        """Frames of ``data``.  What pymavlink's parser raises is bad input (``bad_data``);
        what our own handling of a frame that parsed raises is a bug of ours
        (``handler_errors``, logged with its traceback the first time), never line noise."""
        mav = self._mav
        chunk = data
        if self.transport.datagram and mav.signing.secret_key is None:
            # the usual datagram (unsigned MAVLink 2 frames): unpacked without pymavlink's
            # parser; from the first frame it does not take on, pymavlink parses the rest
            start = 0
            while start < len(data):
                end = self._skippable(data, start)
                if end:
                    self.counters.skipped += 1
                    start = end
                    continue
                got = unpack_frame(data, start)
                if got is None:
                    break
                m, start = got
                try:
                    self._accept(m, address, now, out)
                except Exception:  # noqa: BLE001 - counted and logged: a bug must not stop the link
                    self._handler_error(m)
            if start >= len(data):
                return
            chunk = data[start:]
        while True:
            try:
                m = mav.parse_char(chunk)
            except Exception:  # noqa: BLE001 - pymavlink may raise anything on hostile bytes
                self.counters.bad_data += 1
                self._reset_parser()
                return
            if m is None:
                return
            chunk = b""
            try:
                self._accept(m, address, now, out)
            except Exception:  # noqa: BLE001 - counted and logged: a bug must not stop the link
                self._handler_error(m)

    def _skippable(self, data: bytes, start: int) -> int:
        """The end of the frame at ``data[start:]`` if it is a well-formed unsigned MAVLink 2
        frame of a skipped id (its CRC checked), else 0.  The id is read from the header first:
        a frame we keep has its CRC checked once, when it is unpacked."""
        if not self._skipped or frame_id(data, start) not in self._skipped:
            return 0
        got = frame_id_and_end(data, start)
        return 0 if got is None else got[1]

    def _handler_error(self, m: Any) -> None:
        c = self.counters
        c.handler_errors += 1
        name = m.get_type()
        if c.handler_errors == 1:
            _log.exception(
                "MAVLink link: error handling a valid %s frame (a bug, not bad input)", name
            )
        elif c.handler_errors & (c.handler_errors - 1) == 0:  # 2, 4, 8, ...: say it again
            _log.error(
                "MAVLink link: %d errors handling valid frames so far (last: %s)",
                c.handler_errors,
                name,
            )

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
        if m.get_msgId() in self._skipped:
            c.skipped += 1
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
            message = decode(m)
        except (UnicodeError, ValueError, TypeError, AttributeError):
            c.bad_data += 1
            return
        c.received += 1
        out.append(
            Inbound(message, sysid, compid, address, bool(m._signed), now, bytes(m.get_msgbuf()))
        )

    # ------------------------------------------------------------------ send

    def encode(self, *messages: Message) -> bytes:
        """The frames of ``messages`` (signed when signing is on), concatenated."""
        mav = self._mav
        chunks = []
        for msg in messages:
            chunks.append(pack_frame(mav, msg))
            mav.seq = (mav.seq + 1) % 256
        return b"".join(chunks)

    def send(self, *messages: Message) -> None:
        """Send ``messages`` in one datagram (or one write on a serial line)."""
        if not messages:
            return
        self.transport.send(self.encode(*messages))
        self.counters.sent += len(messages)

    def forward(self, item: Inbound) -> None:
        """Route a received frame unchanged to every destination but the one it came from
        (ArduPilot's MAVLink_routing.cpp forwards between its links); a transport with one
        peer has nowhere else to send it."""
        send_except = getattr(self.transport, "send_except", None)
        if send_except is not None and item.raw:
            send_except(item.raw, item.address)
            self.counters.forwarded += 1

    def set_peer(self, address: Address) -> None:
        """Where a ``udpin`` transport replies (ignored by transports with fixed targets)."""
        if isinstance(self.transport, UdpServerTransport) and isinstance(address, tuple):
            self.transport.peer = address

    def close(self) -> None:
        self.transport.close()
