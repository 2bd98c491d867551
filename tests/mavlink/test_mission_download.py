"""The companion's mission download (pure state machine), against the vehicle's store."""

from __future__ import annotations

from companion.mavlink.messages import MAV, MissionAck, MissionCount, MissionRequestList
from companion.mavlink.mission import DownloadState, MissionDownload


def _item(seq):
    from companion.mavlink.messages import MissionItemInt

    return MissionItemInt(1, 191, seq, 6, MAV.MAV_CMD_NAV_WAYPOINT, x=seq * 100, y=-seq)


def test_download_requests_every_item_and_acks():
    d = MissionDownload(target_system=1, target_component=1)
    assert d.start(0.0) == [MissionRequestList(1, 1, 0)]
    out = d.handle(MissionCount(1, 191, 3), 0.1)
    assert out[0].seq == 0
    assert d.handle(_item(1), 0.1) == []  # out of sequence: dropped
    assert d.handle(_item(0), 0.1)[0].seq == 1
    d.handle(_item(1), 0.2)
    out = d.handle(_item(2), 0.2)
    assert out == [MissionAck(1, 1, MAV.MAV_MISSION_ACCEPTED, 0)]
    assert d.state is DownloadState.DONE and [i.seq for i in d.items] == [0, 1, 2]


def test_download_retries_then_fails_and_an_error_ack_ends_it():
    d = MissionDownload(target_system=1, target_component=1, list_timeout_s=1.0, retries=2)
    d.start(0.0)
    assert d.tick(0.5) == []
    assert d.tick(1.0) == [MissionRequestList(1, 1, 0)]
    out = d.tick(2.0)
    assert out[0].type == MAV.MAV_MISSION_OPERATION_CANCELLED
    assert d.state is DownloadState.FAILED and "MISSION_COUNT" in d.failed
    d.start(3.0)
    d.handle(MissionAck(1, 191, MAV.MAV_MISSION_ERROR), 3.1)
    assert d.state is DownloadState.FAILED and "RESULT 1" in d.failed
    d.start(4.0)
    assert d.handle(MissionCount(1, 191, 0), 4.1)[0].type == MAV.MAV_MISSION_ACCEPTED
    assert d.state is DownloadState.DONE and d.items == []
