"""companion.mavlink: framing, typed messages, counters, signing and transports, no processes."""

from __future__ import annotations

import logging
import math
import os
import socket
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.errors import ConfigError, LinkError
from companion.mavlink.link import MavlinkLink, load_signing_key, signing_timestamp_now
from companion.mavlink.messages import (
    MAV,
    Attitude,
    CommandAck,
    CommandLong,
    GlobalPositionInt,
    Heartbeat,
    LocalPositionNed,
    Odometry,
    Other,
    PositionTargetLocalNed,
    SetMode,
    SetpointLocalNed,
    SimState,
    StatusText,
    SysStatus,
    SystemTime,
)
from companion.mavlink.transport import (
    MemoryTransport,
    SerialTransport,
    UdpClientTransport,
    UdpServerTransport,
    parse_endpoint,
)

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))


def pair(*, key: bytes | None = KEY, peer_key: bytes | None = None, accept=None):
    """A vehicle-side and a companion-side link over memory transports."""
    a, b = MemoryTransport.pair()
    vehicle = MavlinkLink(a, 1, 1, signing_key=key)
    companion = MavlinkLink(
        b, 1, 191, signing_key=peer_key if peer_key is not None else key, accept_system_ids=accept
    )
    return vehicle, companion, a, b


def setpoint(ax: float = 0.5, ay: float = -0.25, t_ms: int = 100) -> SetpointLocalNed:
    """A setpoint (sent the 'wrong' way, vehicle -> companion, to test the codec only)."""
    return SetpointLocalNed(t_ms, 1, 0, MAV.MAV_FRAME_LOCAL_NED, 0x0C3F, accel_m_s2=(ax, ay, 0.0))


def f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


MESSAGES = [
    Heartbeat(MAV.MAV_TYPE_SUBMARINE, MAV.MAV_AUTOPILOT_ARDUPILOTMEGA, 129, 4, 4),
    CommandLong(400, (1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), 1, 0, 2),
    CommandAck(400, 0, 1, 191),
    SetMode(1, 1, 4),
    SetpointLocalNed(1200, 1, 191, 1, 0x0DC7, velocity_m_s=(0.5, -0.5, 0.0)),
    PositionTargetLocalNed(1200, 1, 0x0C3F, accel_m_s2=(1.5, -2.0, 0.0)),
    SystemTime(1_700_000_000_000_000, 4200),
    SysStatus(errors_comm=7),
    StatusText(MAV.MAV_SEVERITY_CRITICAL, "Failsafe: no setpoint"),
    Attitude(100, 0.0, 0.0, 0.5),
    GlobalPositionInt(100, 123, -456, 0, 0, 10, -20, 9000),
]


@pytest.mark.parametrize("msg", MESSAGES, ids=lambda m: type(m).__name__)
def test_round_trip_every_message_type(msg):
    vehicle, companion, *_ = pair()
    vehicle.send(msg)
    (got,) = companion.recv()
    assert got.system_id == 1 and got.component_id == 1 and got.signed
    if isinstance(msg, Attitude | PositionTargetLocalNed):
        assert type(got.message) is type(msg)
    else:
        assert got.message == msg


def test_floats_travel_as_float32_and_several_frames_share_a_datagram():
    vehicle, companion, a, _ = pair(key=None)
    vehicle.send(
        LocalPositionNed(300, 1.1, -2.2, 0.0, 0.3, -0.4, 0.0),
        Odometry(300_000, (1.1, -2.2, 0.0), (0.3, -0.4, 0.0)),
        SimState(1.0, 2.0, 0.1, 0.2),
    )
    assert len(a.sent) == 1  # one datagram
    lpn, odo, sim = (i.message for i in companion.recv())
    assert (lpn.x_m, lpn.y_m, lpn.vx_m_s, lpn.vy_m_s) == (f32(1.1), f32(-2.2), f32(0.3), f32(-0.4))
    assert odo.position_m[:2] == (f32(1.1), f32(-2.2))
    assert sim.x_m == pytest.approx(1.0, abs=1e-6) and sim.vy_m_s == f32(0.2)
    assert companion.counters.received == 3 and companion.counters.datagrams == 1


def test_bad_crc_is_dropped_and_counted():
    vehicle, companion, a, b = pair(key=None)
    vehicle.send(setpoint())
    b.inbox.clear()
    frame = bytearray(a.sent[-1])
    frame[12] ^= 0xFF  # inside the payload
    b.inject(bytes(frame))
    assert companion.recv() == []
    assert companion.counters.bad_data == 1 and companion.counters.received == 0
    assert companion.counters.handler_errors == 0


def test_an_exception_in_our_frame_handler_is_a_handler_error_not_bad_data(monkeypatch, caplog):
    """A bug in our handling of a frame that parsed is counted apart, logged with its
    traceback, and leaves the bad-input counters alone; the next frame still gets through."""
    import companion.mavlink.link as link_mod

    vehicle, companion, _a, _b = pair(key=None)
    real_decode = link_mod.decode
    calls = {"n": 0}

    def broken_once(m):
        calls["n"] += 1
        if calls["n"] == 1:
            raise RuntimeError("injected bug in decode")
        return real_decode(m)

    monkeypatch.setattr(link_mod, "decode", broken_once)
    with caplog.at_level(logging.ERROR, logger="companion.mavlink.link"):
        vehicle.send(setpoint(t_ms=100))
        assert companion.recv() == []
        vehicle.send(setpoint(t_ms=200))
        got = companion.recv()
    assert [g.message.time_boot_ms for g in got] == [200]
    c = companion.counters
    assert c.handler_errors == 1 and c.bad_data == 0 and c.received == 1
    (entry,) = [r for r in caplog.records if "a bug, not bad input" in r.getMessage()]
    assert entry.exc_info is not None and "injected bug in decode" in caplog.text
    assert companion.counters.as_dict()["handler_errors"] == 1


def test_truncated_datagram_does_not_swallow_the_next_one():
    vehicle, companion, a, b = pair(key=None)
    vehicle.send(setpoint(t_ms=100))
    first = a.sent[-1]
    b.inbox.clear()
    b.inject(first[: len(first) // 2])
    vehicle.send(setpoint(t_ms=200))  # arrives right after the truncated one
    got = companion.recv()
    assert [g.message.time_boot_ms for g in got] == [200]
    assert companion.counters.bad_data == 1
    assert companion.counters.handler_errors == 0


def test_unknown_message_id_is_counted():
    _, companion, _, b = pair(key=None)
    payload = b"\x01\x02\x03\x04"
    msgid = 55555
    header = struct.pack(
        "<BBBBBBBHB", 0xFD, len(payload), 0, 0, 7, 1, 1, msgid & 0xFFFF, msgid >> 16
    )
    b.inject(header + payload + b"\x00\x00")
    assert companion.recv() == []
    assert companion.counters.unknown_id == 1


def test_foreign_systems_and_other_targets_are_ignored():
    _, companion, _, b = pair(key=None, accept={1})
    stranger = MavlinkLink(MemoryTransport(), 7, 1)
    b.inject(stranger.encode(LocalPositionNed(0, 1.0, 1.0)))
    me = MavlinkLink(MemoryTransport(), 1, 191)  # somebody claiming to be us
    b.inject(me.encode(Heartbeat(18, 8)))
    ours = MavlinkLink(MemoryTransport(), 1, 1)
    b.inject(ours.encode(CommandAck(400, 0, target_system=9, target_component=191)))
    b.inject(ours.encode(CommandAck(400, 0, target_system=1, target_component=55)))
    b.inject(ours.encode(CommandAck(400, 0, target_system=1, target_component=191)))
    got = companion.recv()
    assert [type(g.message) for g in got] == [CommandAck]
    assert companion.counters.ignored_foreign == 4


def test_unmodelled_messages_become_other():
    _, companion, _, b = pair(key=None)
    gcs = MavlinkLink(MemoryTransport(), 255, 190)
    mav = gcs._mav
    frame = mav.param_request_list_encode(1, 1).pack(mav)
    b.inject(frame)
    (got,) = companion.recv()
    assert got.message == Other("PARAM_REQUEST_LIST", 21)


def _skipping_pair(**kw):
    a, b = MemoryTransport.pair()
    vehicle = MavlinkLink(a, 1, 1)
    companion = MavlinkLink(b, 1, 191, **kw)
    return vehicle, companion, a, b


def test_skipped_ids_and_unmodelled_frames_are_dropped_undecoded_and_counted(monkeypatch):
    """The companion's link: ODOMETRY and SIM_STATE (ids it never reads) and PARAM_REQUEST_LIST
    (no dataclass) are dropped without unpacking their fields; what follows them in the same
    datagram still arrives, and the pymavlink path (a MAVLink 1 frame) skips the same way."""
    import companion.mavlink.link as link_mod

    vehicle, companion, a, b = _skipping_pair(
        skip_ids={MAV.MAVLINK_MSG_ID_ODOMETRY, MAV.MAVLINK_MSG_ID_SIM_STATE}, skip_unmodelled=True
    )
    unpacked: list[int] = []
    real = link_mod.unpack_frame

    def counting(data, start):
        got = real(data, start)
        if got is not None:
            unpacked.append(got[0].get_msgId())
        return got

    monkeypatch.setattr(link_mod, "unpack_frame", counting)
    vehicle.send(
        Odometry(300_000, (1.1, -2.2, 0.0), (0.3, -0.4, 0.0)),
        LocalPositionNed(300, 1.1, -2.2, 0.0, 0.3, -0.4, 0.0),
        SimState(1.0, 2.0, 0.1, 0.2),
        PositionTargetLocalNed(300, 1, 0x0C3F, accel_m_s2=(1.5, -2.0, 0.0)),
    )
    got = [i.message for i in companion.recv()]
    assert [type(m) for m in got] == [LocalPositionNed, PositionTargetLocalNed]
    assert unpacked == [MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                        MAV.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED]  # fmt: skip
    assert companion.counters.skipped == 2 and companion.counters.received == 2

    gcs = MavlinkLink(MemoryTransport(), 255, 190)
    mav = gcs._mav
    b.inject(bytes(mav.param_request_list_encode(1, 1).pack(mav)))
    v1 = mavlink1_frame(mav, mav.sim_state_encode(*([0.0] * 21)))
    b.inject(v1)
    assert companion.recv() == []
    assert companion.counters.skipped == 4 and companion.counters.bad_data == 0


def test_a_skipped_frame_with_a_bad_crc_is_bad_data_not_skipped():
    vehicle, companion, a, b = _skipping_pair(skip_ids={MAV.MAVLINK_MSG_ID_ODOMETRY})
    vehicle.send(Odometry(300_000, (1.1, -2.2, 0.0), (0.3, -0.4, 0.0)))
    b.inbox.clear()
    frame = bytearray(a.sent[-1])
    frame[12] ^= 0xFF
    b.inject(bytes(frame))
    assert companion.recv() == []
    assert companion.counters.bad_data == 1 and companion.counters.skipped == 0


def test_without_skips_every_modelled_frame_is_decoded():
    vehicle, companion, _, _ = _skipping_pair()
    vehicle.send(
        Odometry(300_000, (1.1, -2.2, 0.0), (0.3, -0.4, 0.0)), SimState(1.0, 2.0, 0.1, 0.2)
    )
    assert [type(i.message) for i in companion.recv()] == [Odometry, SimState]
    assert companion.counters.skipped == 0


def mavlink1_frame(mav, msg) -> bytes:
    """``msg`` packed as a MAVLink 1 frame (pymavlink's parser path, not the fast one)."""
    from pymavlink.dialects.v20 import ardupilotmega as dialect

    v1 = dialect.MAVLink(None, srcSystem=mav.srcSystem, srcComponent=mav.srcComponent)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    return bytes(msg.pack(v1, force_mavlink1=True))


# --------------------------------------------------------------------------- signing


def test_unsigned_frames_are_rejected_when_signing_is_on():
    _, companion, _, b = pair()
    plain = MavlinkLink(MemoryTransport(), 1, 1)
    b.inject(plain.encode(setpoint(), Heartbeat(12, 3)))
    assert companion.recv() == []
    assert companion.counters.rejected_unsigned == 2
    assert companion.counters.rejected_signature == 2


def test_wrong_key_is_rejected():
    _, companion, _, b = pair()
    intruder = MavlinkLink(MemoryTransport(), 1, 1, signing_key=OTHER_KEY)
    b.inject(intruder.encode(LocalPositionNed(0, 9.0, 9.0)))
    assert companion.recv() == []
    assert companion.counters.rejected_bad_signature == 1


def test_replayed_frames_are_rejected():
    vehicle, companion, a, b = pair()
    vehicle.send(setpoint())
    assert len(companion.recv()) == 1
    b.inject(a.sent[-1])  # the same bytes again
    assert companion.recv() == []
    assert companion.counters.rejected_replay == 1


def test_stale_new_stream_is_rejected():
    _, companion, _, b = pair()
    old = MavlinkLink(MemoryTransport(), 1, 1, signing_key=KEY, signing_link_id=9)
    old._mav.signing.timestamp = signing_timestamp_now() - 10 * 60 * 100_000  # 10 min ago
    b.inject(old.encode(Heartbeat(12, 3)))
    assert companion.recv() == []
    assert companion.counters.rejected_replay == 1


def test_forged_future_timestamp_cannot_lock_out_the_genuine_sender():
    """pymavlink stores a stream's timestamp before checking the signature; we do not."""
    vehicle, companion, a, b = pair()
    vehicle.send(Heartbeat(12, 3))
    genuine = bytearray(a.sent[-1])
    companion.recv()
    forged = bytearray(genuine)
    forged[-12:-6] = (2**48 - 1).to_bytes(6, "little")  # timestamp far in the future
    b.inject(bytes(forged))
    assert companion.recv() == []
    assert companion.counters.rejected_bad_signature == 1
    vehicle.send(setpoint())
    assert [type(g.message) for g in companion.recv()] == [SetpointLocalNed]


def test_signed_frames_are_readable_without_a_key():
    """A ground station without the key still sees the (signed) telemetry."""
    a, b = MemoryTransport.pair()
    signed = MavlinkLink(a, 1, 1, signing_key=KEY)
    keyless = MavlinkLink(b, 255, 190)
    signed.send(Heartbeat(12, 3))
    (got,) = keyless.recv()
    assert got.signed is False and got.message.type == 12


def test_load_signing_key(tmp_path):
    hexfile = tmp_path / "k.hex"
    hexfile.write_text(KEY.hex() + "\n")
    assert load_signing_key(hexfile) == KEY
    phrase = tmp_path / "k.txt"
    phrase.write_text("correct horse battery staple\n")
    import hashlib

    assert load_signing_key(phrase) == hashlib.sha256(b"correct horse battery staple").digest()
    empty = tmp_path / "empty"
    empty.write_text("  \n")
    with pytest.raises(ConfigError, match="empty"):
        load_signing_key(empty)
    with pytest.raises(ConfigError, match="cannot read"):
        load_signing_key(tmp_path / "missing")
    with pytest.raises(ConfigError, match="32 bytes"):
        MavlinkLink(MemoryTransport(), 1, 1, signing_key=b"short")


# --------------------------------------------------------------------------- robustness


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(min_size=0, max_size=300), min_size=1, max_size=5))
def test_random_datagrams_never_raise_and_never_pass_signing(datagrams):
    _, companion, _, b = pair()
    for d in datagrams:
        b.inject(d)
    assert companion.recv() == []
    c = companion.counters
    assert c.received == 0 and c.datagrams == len(datagrams)


@settings(max_examples=200, deadline=None)
@given(st.integers(min_value=0, max_value=60), st.integers(min_value=0, max_value=255))
def test_every_single_byte_corruption_is_caught(position, value):
    vehicle, companion, a, b = pair()
    vehicle.send(setpoint())
    companion.recv()
    vehicle.send(setpoint(t_ms=200))
    b.inbox.clear()
    frame = bytearray(a.sent[-1])
    position %= len(frame)
    if frame[position] == value:
        return
    frame[position] = value
    b.inject(bytes(frame))
    assert companion.recv() == []  # CRC or signature catches every changed byte


@settings(max_examples=100, deadline=None)
@given(st.floats(allow_nan=True, allow_infinity=True, width=32))
def test_nan_and_inf_setpoints_decode_without_raising(value):
    vehicle, companion, *_ = pair(key=None)
    vehicle.send(setpoint(ax=value))
    (got,) = companion.recv()
    ax = got.message.accel_m_s2[0]
    assert (math.isnan(ax) and math.isnan(value)) or ax == value


# --------------------------------------------------------------------------- endpoints, sockets


def test_parse_endpoint():
    e = parse_endpoint("udpout:127.0.0.1:14551")
    assert (e.kind, e.host, e.port) == ("udpout", "127.0.0.1", 14551)
    assert parse_endpoint("127.0.0.1:14550", default_kind="udpin").kind == "udpin"
    s = parse_endpoint("serial:/dev/ttyACM0:57600")
    assert (s.device, s.baud) == ("/dev/ttyACM0", 57600)
    for bad in ("udpout:host", "udpout:host:99999", "udpout:host:x", "serial:", ":14550"):
        with pytest.raises(ConfigError):
            parse_endpoint(bad)


def test_udp_server_replies_only_to_the_peer_it_was_given():
    server = UdpServerTransport("127.0.0.1", 0)
    client = UdpClientTransport([server.address])
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger.bind(("127.0.0.1", 0))
    stranger.settimeout(0.2)
    try:
        srv = MavlinkLink(server, 1, 191)
        cli = MavlinkLink(client, 1, 1)
        stranger.sendto(b"hello", server.address)
        cli.send(Heartbeat(12, 3))
        got = srv.recv(1.0)
        assert [type(g.message) for g in got] == [Heartbeat]
        assert srv.counters.bad_data == 1
        assert srv.counters.handler_errors == 0
        srv.set_peer(got[0].address)
        srv.send(CommandAck(400, 0, 1, 1))
        assert [type(g.message) for g in cli.recv(1.0)] == [CommandAck]
        with pytest.raises(TimeoutError):
            stranger.recvfrom(100)
    finally:
        server.close()
        client.close()
        stranger.close()


def test_udp_bind_failure_is_a_link_error():
    server = UdpServerTransport("127.0.0.1", 0)
    try:
        with pytest.raises(LinkError, match="cannot bind"):
            UdpServerTransport("127.0.0.1", server.address[1])
    finally:
        server.close()


def test_serial_transport_parses_a_stream_split_anywhere():
    master, slave = os.openpty()
    try:
        port = SerialTransport(os.ttyname(slave), 115200)
        link = MavlinkLink(port, 1, 191)
        sender = MavlinkLink(MemoryTransport(), 1, 1)
        data = sender.encode(Heartbeat(12, 3), setpoint())
        os.write(master, data[:7])
        got = link.recv(0.2)
        os.write(master, data[7:])
        got += link.recv(0.2)
        while len(got) < 2:
            more = link.recv(0.2)
            if not more:
                break
            got += more
        assert [type(g.message) for g in got] == [Heartbeat, SetpointLocalNed]
        link.send(CommandAck(400, 0))
        assert os.read(master, 100)[0] == 0xFD
        port.close()
    finally:
        os.close(master)
        os.close(slave)


def test_serial_open_failure_is_a_link_error(tmp_path):
    with pytest.raises(LinkError, match="cannot open"):
        SerialTransport(str(tmp_path / "nope"), 115200)
    with pytest.raises(LinkError, match="baud"):
        SerialTransport("/dev/null", 12345)


def test_udpout_to_a_host_that_does_not_resolve_is_refused_at_open():
    """Its sends ignore errors (a GCS not started yet is normal), so a misspelt host would
    have run silently sending nothing: it is resolved when the transport opens."""
    from companion.mavlink.transport import UdpClientTransport

    with pytest.raises(LinkError, match=r"udpout:nosuch\.invalid:14550: cannot resolve"):
        UdpClientTransport([("nosuch.invalid", 14550)])
    # a numeric address: "localhost" needs the machine's hosts file (a bare chroot has none)
    UdpClientTransport([("127.0.0.1", 14550)]).close()
