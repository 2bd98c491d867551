"""MAVLink frames for the fuzz harness: the link inputs' layout, the CRC / signature fix-up, and
the real frames of the seed corpus.

A link input is one flag byte and then the received bytes, cut into datagrams at :data:`SEP`:

* bit 0 (:data:`FLAG_STREAM`): a byte stream (serial) instead of datagrams (UDP); the chunks are
  then successive reads of one stream;
* bit 1 (:data:`FLAG_FIXUP`): before they are received, every complete frame in a chunk gets a
  correct CRC and, when signed and a key is given, a correct signature (:func:`fix_frames`), so
  the fuzzer also reaches what lies behind the checks (payload decoding, the timestamp and
  stream rules of signing); without it the bytes arrive as they are, CRC and signature included;
* bit 2 (:data:`FLAG_ARMED`, vehicle target only): the vehicle is put in GUIDED and armed first,
  by genuine frames, so that setpoints go as deep as they can.

Frame layouts (MAVLink 2 / 1)::

    FD len incompat compat seq sys comp msgid(3 LE) payload crc(2) [link ts(6 LE) sig(6)]
    FE len seq sys comp msgid payload crc(2)
"""

from __future__ import annotations

import hashlib

from pymavlink.dialects.v20 import ardupilotmega as dialect

__all__ = [
    "SEP",
    "FLAG_STREAM",
    "FLAG_FIXUP",
    "FLAG_ARMED",
    "KEY",
    "SIGNING_TIMESTAMP",
    "pack_input",
    "unpack_input",
    "fix_frames",
]

#: Where a link input is cut into datagrams (reads, in stream mode).
SEP = b"\xa5\x5a\x0f\xf0"
FLAG_STREAM = 0x01
FLAG_FIXUP = 0x02
FLAG_ARMED = 0x04
#: The signing key of the signed targets and their seeds.
KEY = bytes(range(32))
#: The signing clock of the signed links (10 us units since 2015): fixed, so a run repeats.
SIGNING_TIMESTAMP = 20_000_000_000_000  # 2021; must fit in 48 bits

_V2, _V1 = 0xFD, 0xFE
_SIGNED = 0x01  # MAVLINK_IFLAG_SIGNED
_SIG_LEN = 13


def pack_input(flags: int, chunks: list[bytes]) -> bytes:
    """A fuzz input: the flag byte, then ``chunks`` joined by :data:`SEP`."""
    return bytes([flags & 0xFF]) + SEP.join(chunks)


def unpack_input(data: bytes) -> tuple[int, list[bytes]]:
    """(flags, chunks) of a fuzz input; an empty input is no flags and no chunk."""
    if not data:
        return 0, []
    return data[0], data[1:].split(SEP)


def _crc(frame: bytes | bytearray, start: int, end: int, msg_id: int) -> int:
    crc = dialect.x25crc(bytes(frame[start:end]))
    entry = dialect.mavlink_map.get(msg_id)
    crc.accumulate(bytes([entry.crc_extra if entry is not None else 0]))
    return crc.crc


def fix_frames(chunk: bytes, key: bytes | None) -> bytes:
    """``chunk`` with every complete frame's CRC (and signature, with ``key``) made correct;
    bytes between frames and a truncated last frame are left as they are."""
    buf = bytearray(chunk)
    i = 0
    while i < len(buf):
        magic = buf[i]
        if magic == _V2 and i + 10 <= len(buf):
            n, incompat = buf[i + 1], buf[i + 2]
            msg_id = buf[i + 7] | buf[i + 8] << 8 | buf[i + 9] << 16
            crc_at = i + 10 + n
            end = crc_at + 2 + (_SIG_LEN if incompat & _SIGNED else 0)
            if end > len(buf):
                break
            buf[crc_at : crc_at + 2] = _crc(buf, i + 1, crc_at, msg_id).to_bytes(2, "little")
            if incompat & _SIGNED and key is not None:
                digest = hashlib.sha256(key + bytes(buf[i : end - 6])).digest()
                buf[end - 6 : end] = digest[:6]
            i = end
        elif magic == _V1 and i + 6 <= len(buf):
            n, msg_id = buf[i + 1], buf[i + 5]
            crc_at = i + 6 + n
            if crc_at + 2 > len(buf):
                break
            buf[crc_at : crc_at + 2] = _crc(buf, i + 1, crc_at, msg_id).to_bytes(2, "little")
            i = crc_at + 2
        else:
            i += 1
    return bytes(buf)
