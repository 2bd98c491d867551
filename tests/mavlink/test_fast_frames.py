"""The link's own MAVLink 2 packing and unpacking against pymavlink's, message by message."""

from __future__ import annotations

import math

import pytest

from companion.mavlink import messages as M
from companion.mavlink.link import _Mavlink2
from companion.mavlink.messages import (
    Attitude,
    AutopilotVersion,
    CommandAck,
    CommandLong,
    GlobalPositionInt,
    GpsGlobalOrigin,
    Heartbeat,
    HomePosition,
    LocalPositionNed,
    MissionAck,
    MissionClearAll,
    MissionCount,
    MissionCurrent,
    MissionItemInt,
    MissionItemReached,
    MissionRequestInt,
    MissionRequestList,
    MissionSetCurrent,
    Odometry,
    PositionTargetLocalNed,
    ServoOutputRaw,
    SetMode,
    SetpointLocalNed,
    SimState,
    StatusText,
    SysStatus,
    SystemTime,
)

_COV = (0.01, 0.0, 0.0, 0.0, 0.0, 0.0, 0.01) + (0.0,) * 14
SAMPLES = [
    Heartbeat(12, 3, 209, 4, 4),
    LocalPositionNed(100, 1.5, -2.25, 0.0, 0.1, 0.2, 0.0),
    LocalPositionNed(0, 0.0, 0.0),  # an all-zero payload keeps one byte
    Odometry(100_000, (1.0, 2.0, 0.0), (0.1, 0.2, 0.0), _COV, _COV),
    Odometry(5, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
    SetpointLocalNed(100, 1, 1, 1, 0x0DC7, velocity_m_s=(0.1, 0.2, 0.0)),
    PositionTargetLocalNed(100, 1, 0x0C3F, accel_m_s2=(0.3, -0.2, 0.0)),
    CommandLong(511, (32.0, 100000.0, 0, 0, 0, 0, 0), 1, 1, 2),
    CommandAck(400, 0, 255, 190),
    SystemTime(1_700_000_000_000_000, 1234),
    SysStatus(1, 2, 3, errors_comm=70000),
    SimState(1.0, 2.0, 0.1, 0.2, 0.3, 0.4),
    StatusText(6, "hello world"),
    StatusText(2, "x" * 60),
    Attitude(10, 0.0, 0.0, 1.2),
    Attitude(11, 0.01, -0.02, -3.0, 0.1, 0.2, -0.3),
    ServoOutputRaw(123456789, (1100, 1900, 1500, 1733) + (1500,) * 4 + (0,) * 8),
    GlobalPositionInt(10, 123, -456, 0, 0, 5, -6, 35999),
    SetMode(1, 1, 4),
    AutopilotVersion(0xFFFF, 3),
    MissionCount(1, 1, 4, 0),
    MissionRequestInt(255, 190, 2),
    MissionRequestList(1, 1),
    MissionItemInt(255, 190, 1, 6, 16, 0, 1, (1.0, 0.5, 0.0, math.nan), 123456, -654321, -2.0),
    MissionAck(255, 190, 0),
    MissionClearAll(1, 1),
    MissionCurrent(2, 3, 2, 1),
    MissionItemReached(3),
    MissionSetCurrent(1, 1, 2),
    HomePosition(1, 2, 3, 0.0, 0.0, 0.0),
    GpsGlobalOrigin(1, 2, 3),
]


def test_every_message_we_send_is_covered() -> None:
    sent = {c.kind for c in M._CODECS if c.kind is not None}
    assert sent == {type(m) for m in SAMPLES}


@pytest.mark.parametrize("seq", [0, 255])
@pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: type(m).__name__)
def test_frames_are_pymavlinks_and_parse_the_same(msg: M.Message, seq: int) -> None:
    ours, theirs = (_Mavlink2(None, srcSystem=1, srcComponent=1) for _ in range(2))
    ours.seq = theirs.seq = seq
    frame = M.pack_frame(ours, msg)
    assert frame == bytes(M.encode(theirs, msg).pack(theirs))
    ref = _Mavlink2(None, srcSystem=9, srcComponent=9).parse_char(frame)
    got, end = M.unpack_frame(frame + b"\xfd", 0)
    assert end == len(frame)
    assert got.get_type() == ref.get_type()
    assert repr(got.to_dict()) == repr(ref.to_dict())  # repr: NaN equals itself
    assert vars(got.get_header()) == vars(ref.get_header())
    assert bytes(got.get_msgbuf()) == bytes(ref.get_msgbuf())
    assert repr(M.decode(got)) == repr(M.decode(ref))


def test_what_it_does_not_take_is_left_to_pymavlink() -> None:
    mav = _Mavlink2(None, srcSystem=1, srcComponent=1)
    frame = M.pack_frame(mav, LocalPositionNed(100, 1.0, 2.0))
    bad_crc = frame[:-1] + bytes([frame[-1] ^ 0xFF])
    signed = frame[:2] + b"\x01" + frame[3:]
    unknown = frame[:7] + b"\xff\xff\x00" + frame[10:]
    for data in (bad_crc, signed, unknown, frame[:-1], b"\xfe" + frame[1:], b"junk" + frame):
        assert M.unpack_frame(data, 0) is None


def test_the_link_receives_what_pymavlink_alone_would(monkeypatch: pytest.MonkeyPatch) -> None:
    """Mutated datagrams of good frames (bytes changed, inserted, dropped, cut): the same
    messages, envelopes and counters with the fast frames as with pymavlink's parser alone."""
    import random

    from companion.mavlink import link as link_module
    from companion.mavlink.transport import MemoryTransport

    rng = random.Random(7)
    source = link_module.MavlinkLink(MemoryTransport(), system_id=1, component_id=1)
    frames = [source.encode(m) for m in SAMPLES]
    datagrams = []
    for _ in range(2000):
        d = bytearray(b"".join(rng.choice(frames) for _ in range(rng.randint(1, 5))))
        for _ in range(rng.choice([0, 0, 1, 2, 5])):
            i, op = rng.randrange(len(d) or 1), rng.random()
            if op < 0.5 and d:
                d[i] = rng.randrange(256)
            elif op < 0.7:
                d[i:i] = bytes([rng.randrange(256)])
            elif op < 0.85 and d:
                del d[i]
            else:
                d = d[: rng.randrange(len(d) + 1)]
        datagrams.append(bytes(d))

    def receive() -> tuple[list[tuple[object, ...]], dict[str, int]]:
        end = MemoryTransport()
        link = link_module.MavlinkLink(
            end, system_id=1, component_id=191, accept_system_ids={1, 255}
        )
        got = []
        for d in datagrams:
            end.inject(d, "vehicle")
            got += [(repr(i.message), i.system_id, i.component_id, i.raw) for i in link.recv(0)]
        return got, link.counters.as_dict()

    fast = receive()
    monkeypatch.setattr(link_module, "unpack_frame", lambda data, start: None)
    assert fast == receive()
    assert fast[1]["received"] > 1000 and fast[1]["bad_data"] > 1000
