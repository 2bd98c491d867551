"""The vehicle's mission store (pure): upload, download, clear, rejections, timeouts and the
MISSION_CURRENT state machine."""

from __future__ import annotations

import pytest

from companion.mavlink.messages import (
    MAV,
    MissionAck,
    MissionClearAll,
    MissionCount,
    MissionCurrent,
    MissionItemInt,
    MissionItemReached,
    MissionRequestInt,
    MissionRequestList,
    StatusText,
    local_to_global_deg,
)
from companion.nav.navigation import AreaConfig
from simbridge.errors import SimbridgeError
from simbridge.vehicle.mission import MissionSettings, MissionState, MissionStore

GCS = (255, 190)


def _item(seq, north=0.0, east=0.0, *, command=MAV.MAV_CMD_NAV_WAYPOINT, frame=6, hold=0.0,
          radius=0.0, z=-3.0):  # fmt: skip
    lat, lon = local_to_global_deg(north, east)
    return MissionItemInt(1, 1, seq, frame, command, 0, 1, (hold, radius, 0.0, 0.0),
                          round(lat * 1e7), round(lon * 1e7), z)  # fmt: skip


def _store(**kw):
    return MissionStore(home_deg=(0.0, 0.0), area=AreaConfig(), **kw)


def _upload(store, items, t=0.0):
    out = store.handle(MissionCount(1, 1, len(items)), GCS, t)
    for item in items:
        assert out[-1] == MissionRequestInt(*GCS, item.seq, 0)
        out = store.handle(item, GCS, t)
    return out


MISSION = [_item(0), _item(1, 5, 5, hold=2, radius=0.5), _item(2, -5, 6), _item(3, -4, -6)]


def test_upload_then_download_round_trips_and_home_is_item_zero():
    store = _store()
    assert _upload(store, MISSION) == [MissionAck(*GCS, MAV.MAV_MISSION_ACCEPTED, 0)]
    assert store.total == 3 and store.state is MissionState.NOT_STARTED
    wp = store.waypoint(1)
    assert wp.north_m == pytest.approx(5.0, abs=0.02) and wp.east_m == pytest.approx(5, abs=0.02)
    assert (wp.hold_s, wp.acceptance_radius_m) == (2.0, 0.5)
    assert store.waypoint(2).acceptance_radius_m == 1.0  # radius 0: the default
    assert store.handle(MissionRequestList(1, 1), GCS, 0) == [MissionCount(*GCS, 4, 0)]
    (home,) = store.handle(MissionRequestInt(1, 1, 0), GCS, 0)
    assert (home.x, home.y, home.frame) == (0, 0, MAV.MAV_FRAME_GLOBAL_INT)
    (item,) = store.handle(MissionRequestInt(1, 1, 3), GCS, 0)
    assert (item.x, item.y, item.target_system) == (MISSION[3].x, MISSION[3].y, 255)
    (bad,) = store.handle(MissionRequestInt(1, 1, 4), GCS, 0)
    assert bad.type == MAV.MAV_MISSION_INVALID_SEQUENCE
    # fence and rally lists are empty
    assert store.handle(MissionRequestList(1, 1, 1), GCS, 0) == [MissionCount(*GCS, 0, 1)]


@pytest.mark.parametrize(
    ("item", "result"),
    [
        (_item(2, 10.5, 0), MAV.MAV_MISSION_INVALID_PARAM5_X),
        (_item(2, 0, -11), MAV.MAV_MISSION_INVALID_PARAM6_Y),
        (_item(2, 1, 1, command=MAV.MAV_CMD_NAV_LOITER_TURNS), MAV.MAV_MISSION_UNSUPPORTED),
        (_item(2, 1, 1, frame=MAV.MAV_FRAME_LOCAL_NED), MAV.MAV_MISSION_UNSUPPORTED_FRAME),
        (_item(2, 1, 1, hold=-1), MAV.MAV_MISSION_INVALID_PARAM1),
        (_item(2, 1, 1, radius=float("nan")), MAV.MAV_MISSION_INVALID_PARAM2),
    ],
)
def test_a_bad_item_ends_the_upload_and_keeps_the_previous_mission(item, result):
    store = _store()
    _upload(store, MISSION)
    out = _upload(store, [MISSION[0], MISSION[1], item, MISSION[3]][:3])
    assert out[0] == MissionAck(*GCS, result, 0) and isinstance(out[1], StatusText)
    assert store.total == 3 and store.waypoint(2).north_m == pytest.approx(-5, abs=0.02)
    assert store.uploads_rejected == 1


def test_depth_is_not_a_reason_to_reject():
    store = _store()
    assert _upload(store, [_item(0), _item(1, 1, 1, z=-500.0)])[0].type == 0


def test_an_interrupted_upload_times_out_and_nothing_half_uploaded_is_kept():
    store = _store(settings=MissionSettings(item_timeout_s=0.25, retries=3))
    _upload(store, MISSION)
    store.handle(MissionCount(1, 1, 3), GCS, 10.0)
    store.handle(_item(0), GCS, 10.0)  # then silence
    assert store.tick(10.1) == []
    assert store.tick(10.3) == [MissionRequestInt(*GCS, 1, 0)]  # re-requested
    assert store.tick(10.6) == [MissionRequestInt(*GCS, 1, 0)]
    out = store.tick(10.9)
    assert out[0] == MissionAck(*GCS, MAV.MAV_MISSION_OPERATION_CANCELLED, 0)
    assert store.total == 3 and store.waypoint(3) is not None  # the old mission, whole
    assert store.handle(_item(1, 1, 1), GCS, 11.0) == []  # a late item changes nothing
    assert store.total == 3


def test_the_uploader_can_cancel_and_a_stranger_cannot_interleave():
    store = _store()
    _upload(store, MISSION)
    store.handle(MissionCount(1, 1, 2), GCS, 0.0)
    assert store.handle(_item(0), (255, 1), 0.0) == []  # another component: ignored
    store.handle(MissionAck(1, 1, MAV.MAV_MISSION_OPERATION_CANCELLED), GCS, 0.0)
    assert store.handle(_item(0), GCS, 0.0) == [] and store.total == 3


def test_out_of_sequence_items_are_dropped_and_re_requested():
    store = _store()
    store.handle(MissionCount(1, 1, 2), GCS, 0.0)
    assert store.handle(_item(1, 1, 1), GCS, 0.0) == [MissionRequestInt(*GCS, 0, 0)]
    store.handle(_item(0), GCS, 0.0)
    assert store.handle(_item(1, 1, 1), GCS, 0.0)[0].type == MAV.MAV_MISSION_ACCEPTED


def test_clear_and_count_zero_empty_the_mission():
    store = _store()
    _upload(store, MISSION)
    assert store.handle(MissionClearAll(1, 1), GCS, 0)[0].type == MAV.MAV_MISSION_ACCEPTED
    assert store.total == 0 and store.state is MissionState.NO_MISSION
    assert store.current_message(auto=False).total == 65535
    _upload(store, MISSION)
    assert store.handle(MissionCount(1, 1, 0), GCS, 0)[0].type == MAV.MAV_MISSION_ACCEPTED
    assert store.total == 0


def test_mission_current_follows_the_navigator_and_completes_at_the_last_item():
    store = _store()
    assert store.start() == (False, "no mission to start")
    _upload(store, MISSION)
    assert store.item_reached(1, auto=True) == []  # not started
    ok, _ = store.start()
    assert ok and store.current == 1 and store.state is MissionState.ACTIVE
    assert store.current_message(auto=True) == MissionCurrent(1, 3, MAV.MISSION_STATE_ACTIVE, 1)
    assert store.item_reached(2, auto=True) == []  # not the current item
    out = store.item_reached(1, auto=True)
    assert out[0] == MissionItemReached(1) and out[-1].seq == 2
    store.leave_auto()
    assert store.state is MissionState.PAUSED and store.item_reached(2, auto=False) == []
    assert store.start() == (True, "mission resumed at item 2")
    store.item_reached(2, auto=True)
    out = store.item_reached(3, auto=True)
    assert store.state is MissionState.COMPLETE and out[-1].mission_state == 5
    assert store.summary() == {"items": 3, "reached_items": 3, "complete": True}
    assert store.set_current(2, auto=True)[0].seq == 2 and store.state is MissionState.ACTIVE
    assert isinstance(store.set_current(9, auto=True)[0], StatusText)


def test_settings_are_validated():
    with pytest.raises(SimbridgeError, match="item_timeout_s"):
        MissionSettings(item_timeout_s=0)


def _do(seq, command, *params):
    p = tuple(params) + (0.0,) * (4 - len(params))
    return MissionItemInt(1, 1, seq, 2, command, 0, 1, p, 0, 0, 0.0)  # fmt: skip


SPEED_MISSION = [
    _item(0),
    _item(1, 5, 5),
    _do(2, MAV.MAV_CMD_DO_CHANGE_SPEED, 1.0, 0.5, -1.0),
    _item(3, -5, 6),
    _do(4, MAV.MAV_CMD_DO_CHANGE_SPEED, 1.0, 0.8, -1.0),
]


def test_change_speed_items_are_accepted_and_a_bad_param_is_named():
    store = _store()
    assert _upload(store, SPEED_MISSION) == [MissionAck(*GCS, MAV.MAV_MISSION_ACCEPTED, 0)]
    assert store.total == 4 and sorted(store.waypoints) == [1, 3]
    assert store.next_nav(2) == 3 and store.last_nav() == 3 and store.next_nav(4) is None
    bad = _do(2, MAV.MAV_CMD_DO_CHANGE_SPEED, 1.0, float("inf"))
    out = _upload(_store(), [SPEED_MISSION[0], SPEED_MISSION[1], bad])
    assert out[0] == MissionAck(*GCS, MAV.MAV_MISSION_INVALID_PARAM2, 0)


def test_in_auto_the_mission_moves_between_navigation_items_running_the_do_items():
    """AP_Mission: item 1 done -> the DO_CHANGE_SPEED at 2 runs (reported in AUTO: a "do"
    command verifies at once), item 3 is current; after 3 the trailing one runs and the
    mission completes."""
    store = _store()
    _upload(store, SPEED_MISSION)
    assert store.start() == (True, "mission started at item 1") and store.speed_m_s is None
    out = store.item_reached(1, auto=True)
    assert out[:2] == [MissionItemReached(1), MissionItemReached(2)]
    assert out[-1] == MissionCurrent(3, 4, MAV.MISSION_STATE_ACTIVE, 1) and store.speed_m_s == 0.5
    out = store.item_reached(3, auto=True)
    assert out[:2] == [MissionItemReached(3), MissionItemReached(4)]
    assert store.state is MissionState.COMPLETE and store.speed_m_s == 0.8
    assert store.start() == (True, "mission started at item 1") and store.speed_m_s is None


def test_setting_a_do_item_current_moves_to_the_next_navigation_item():
    """set_current_cmd on a "do" item of a stopped mission: MISSION_CURRENT shows the next
    navigation item; the "do" item runs when the mission is resumed there (AUTO)."""
    store = _store()
    _upload(store, SPEED_MISSION)
    out = store.set_current(2, auto=False)
    assert out == [MissionCurrent(3, 4, MAV.MISSION_STATE_NOT_STARTED, 0)]
    assert store.speed_m_s is None
    assert store.start(store.current) == (True, "mission started at item 3")
    assert store.speed_m_s == 0.5
    (warning,) = store.set_current(4, auto=False)  # no navigation item at or after it
    assert isinstance(warning, StatusText) and store.current == 3


def test_loiter_and_rtl_items_are_kept_as_ardusub_flies_them():
    """NAV_LOITER_TIME holds param1 s, NAV_LOITER_UNLIM for ever, both at their position within
    the default radius; NAV_RETURN_TO_LAUNCH (any frame) goes home; a non-finite param of
    either is INVALID_PARAMn (sanity_check_params), as a LOITER_TURNS is still UNSUPPORTED."""
    store = _store()
    items = [
        _item(0),
        _item(1, 5, 5, hold=3.0, radius=7.0, command=MAV.MAV_CMD_NAV_LOITER_TIME),
        _item(2, -5, 6, command=MAV.MAV_CMD_NAV_LOITER_UNLIM),
        _do(3, MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH),
    ]
    assert _upload(store, items) == [MissionAck(*GCS, MAV.MAV_MISSION_ACCEPTED, 0)]
    loiter, forever, rtl = store.waypoint(1), store.waypoint(2), store.waypoint(3)
    assert (loiter.hold_s, loiter.acceptance_radius_m) == (3.0, 1.0)  # param2 is not a radius
    assert forever.hold_s == float("inf")
    assert (rtl.north_m, rtl.east_m, rtl.hold_s) == (0.0, 0.0, 0.0)
    assert store.last_nav() == 3
    bad = _do(1, MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH, float("nan"))
    assert _upload(_store(), [items[0], bad])[0] == MissionAck(
        *GCS, MAV.MAV_MISSION_INVALID_PARAM1, 0
    )
