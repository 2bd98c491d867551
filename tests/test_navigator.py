"""The companion's mission navigator (pure): the GUIDED route. Download when a mission is on the
vehicle, fly from the item a ground station sets current, reached after the acceptance radius and
the hold time, the next item set current (resent until the vehicle takes it); in AUTO stand by."""

from __future__ import annotations

import numpy as np
import pytest

from companion.errors import GoalOutsideArea
from companion.mavlink.messages import (
    MAV,
    CommandLong,
    GpsGlobalOrigin,
    Heartbeat,
    HomePosition,
    MissionCount,
    MissionCurrent,
    MissionItemInt,
    MissionItemReached,
    MissionRequestList,
    local_to_global_deg,
)
from companion.navigator import MissionNavigator

ACTIVE, NOT_STARTED = MAV.MISSION_STATE_ACTIVE, MAV.MISSION_STATE_NOT_STARTED
COMPLETE = MAV.MISSION_STATE_COMPLETE
GUIDED, AUTO = 4, 3


def _item(seq, north, east, *, hold=0.0, radius=0.0, command=MAV.MAV_CMD_NAV_WAYPOINT):
    lat, lon = local_to_global_deg(north, east)
    return MissionItemInt(1, 191, seq, 6, command, 0, 1, (hold, radius, 0, 0),
                          round(lat * 1e7), round(lon * 1e7), -2.0)  # fmt: skip


ITEMS = [_item(0, 0, 0), _item(1, 5, 5, hold=1.0, radius=0.5), _item(2, -5, 6)]


def _navigator():
    goals = []

    def set_goal(goal):
        if abs(goal[1]) > 10:
            raise GoalOutsideArea("east out of range")
        goals.append(goal)

    nav = MissionNavigator(set_goal=set_goal)
    nav.on_message(GpsGlobalOrigin(0, 0), 0.0)
    nav.on_message(Heartbeat(12, 3, 0, GUIDED), 0.0)
    out = nav.on_message(MissionCurrent(0, 2, NOT_STARTED, 0), 0.0)  # a mission: download
    assert out == [MissionRequestList(1, 1, 0)]
    nav.on_message(MissionCount(1, 191, len(ITEMS)), 0.0)
    for item in ITEMS:
        nav.on_message(item, 0.0)
    return nav, goals


def _set_current(seq):
    return CommandLong(MAV.MAV_CMD_DO_SET_MISSION_CURRENT, (float(seq),) + (0.0,) * 6, 1, 1)


def test_the_ground_station_starts_it_and_we_sequence_the_items_in_guided():
    nav, goals = _navigator()
    assert nav.total == 2 and goals == [] and not nav.flying  # uploaded, not started
    nav.on_message(MissionCurrent(1, 2, NOT_STARTED, 0), 0.0)  # the GCS set item 1 current
    assert nav.flying and goals == [pytest.approx((5.0, 5.0), abs=0.02)]
    assert nav.on_estimate(np.array([4.0, 5.0]), 1.0) == []  # 1 m off, radius 0.5
    assert nav.on_estimate(np.array([4.7, 5.0]), 2.0) == []  # inside: the hold starts
    assert nav.on_estimate(np.array([4.9, 5.2]), 2.5) == []
    assert nav.on_estimate(np.array([5.0, 5.0]), 3.0) == [MissionItemReached(1), _set_current(2)]
    assert nav.on_estimate(np.array([5.0, 5.0]), 3.1) == []
    assert nav.on_estimate(np.array([5.0, 5.0]), 3.5) == [_set_current(2)]  # resent
    nav.on_message(MissionCurrent(2, 2, NOT_STARTED, 0), 3.6)  # the vehicle took it
    assert nav.flying and goals[-1] == pytest.approx((-5.0, 6.0), abs=0.02)
    # the last item (radius 1): the vehicle's AUTO holds it and completes the mission
    assert nav.on_estimate(np.array([-5.0, 6.5]), 4.0) == [_set_mode(AUTO)]
    assert nav.handed_over and nav.on_estimate(np.array([-5.0, 6.0]), 4.1) == []
    assert nav.tick(10.0) == [] and nav.tick(10.6) == [_set_mode(AUTO)]  # resent until AUTO
    nav.on_message(Heartbeat(12, 3, 0, AUTO), 10.7)
    assert nav.flying and nav.tick(20.0) == []  # handed over: not "someone else's AUTO"
    out = nav.on_message(MissionCurrent(2, 2, COMPLETE, 1), 21.0)
    assert out == [_set_mode(GUIDED)] and nav.complete
    nav.on_message(Heartbeat(12, 3, 0, GUIDED), 21.2)
    assert nav.tick(30.0) == [] and nav.on_estimate(np.array([-5.0, 6.0]), 30.0) == []
    assert nav.reached == [1, 2] and len(goals) == 2
    assert nav.status()["waypoints"][0][0] == 1


def _set_mode(mode):
    return CommandLong(MAV.MAV_CMD_DO_SET_MODE, (1.0, float(mode)) + (0.0,) * 5, 1, 1)


def test_in_auto_the_vehicle_flies_itself_and_the_navigator_stands_by():
    nav, goals = _navigator()
    nav.on_message(Heartbeat(12, 3, 0, AUTO), 0.0)
    nav.on_message(MissionCurrent(1, 2, ACTIVE, 1), 0.0)  # MISSION_START: ArduSub's own nav
    assert not nav.flying and goals == []
    assert nav.on_estimate(np.array([5.0, 5.0]), 9.0) == []


def test_items_it_cannot_fly_are_refused_and_the_goal_held():
    said = []
    nav = MissionNavigator(
        set_goal=lambda g: (_ for _ in ()).throw(GoalOutsideArea("outside")),
        say=lambda level, text: said.append(text),
    )
    nav.on_message(GpsGlobalOrigin(0, 0), 0.0)
    nav.on_message(MissionCurrent(0, 2, NOT_STARTED, 0), 0.0)
    nav.on_message(MissionCount(1, 191, 3), 0.0)
    for item in (ITEMS[0], ITEMS[1], _item(2, 1, 1, command=MAV.MAV_CMD_NAV_LOITER_TURNS)):
        nav.on_message(item, 0.0)
    nav.on_message(MissionCurrent(1, 2, NOT_STARTED, 0), 0.0)
    assert nav.goal_seq is None and any("not flown" in t for t in said)
    assert 2 not in nav.waypoints


def test_a_new_upload_is_downloaded_again_and_stops_the_flight():
    nav, _goals = _navigator()
    nav.on_message(MissionCurrent(1, 2, NOT_STARTED, 0), 0.0)
    assert nav.flying
    out = nav.on_message(MissionCurrent(0, 3, NOT_STARTED, 0), 1.0)  # 3 items now
    assert out == [MissionRequestList(1, 1, 0)] and not nav.flying


def _download(nav, items):
    """A GUIDED vehicle at origin (0, 0) with ``items`` (home first) on it: downloaded."""
    nav.on_message(GpsGlobalOrigin(0, 0), 0.0)
    nav.on_message(Heartbeat(12, 3, 0, GUIDED), 0.0)
    nav.on_message(MissionCurrent(0, len(items) - 1, NOT_STARTED, 0), 0.0)
    nav.on_message(MissionCount(1, 191, len(items)), 0.0)
    for item in items:
        nav.on_message(item, 0.0)


def test_with_set_leg_each_item_is_a_leg_from_the_previous_one_and_the_end_a_goal():
    legs, goals = [], []
    nav = MissionNavigator(
        set_goal=goals.append, set_leg=lambda a, b, speed_m_s=None: legs.append((a, b))
    )
    _download(nav, ITEMS)
    nav.on_estimate(np.array([1.0, -2.0]), 0.5)  # where the vehicle is when the mission starts
    nav.on_message(MissionCurrent(1, 2, NOT_STARTED, 0), 1.0)
    assert legs == [((1.0, -2.0), pytest.approx((5.0, 5.0), abs=0.02))] and goals == []
    nav.on_estimate(np.array([5.0, 5.0]), 2.0)
    nav.on_estimate(np.array([5.0, 5.0]), 3.0)  # held 1 s: item 2 is asked for
    nav.on_message(MissionCurrent(2, 2, NOT_STARTED, 0), 3.1)
    (start, end) = legs[-1]
    assert start == pytest.approx((5.0, 5.0), abs=0.02)  # from the previous item, as AC_WPNav
    assert end == pytest.approx((-5.0, 6.0), abs=0.02)
    assert nav.on_estimate(np.array([-5.0, 6.0]), 4.0) == [_set_mode(AUTO)]
    nav.on_message(Heartbeat(12, 3, 0, AUTO), 4.1)
    nav.on_message(MissionCurrent(2, 2, COMPLETE, 1), 6.0)
    assert goals == [pytest.approx((-5.0, 6.0), abs=0.02)]  # station keeping: a goal again


def _do(seq, command, *params):
    p = tuple(params) + (0.0,) * (4 - len(params))
    return MissionItemInt(1, 191, seq, 2, command, 0, 1, p, 0, 0, 0.0)  # fmt: skip


def _navigator_with_do_items():
    legs, said = [], []
    nav = MissionNavigator(
        set_goal=lambda g: None,
        set_leg=lambda a, b, speed_m_s=None: legs.append((a, b, speed_m_s)),
        say=lambda level, text: said.append(text),
    )
    items = [
        _item(0, 0, 0),
        _item(1, 5, 5, radius=0.5),
        _do(2, MAV.MAV_CMD_DO_CHANGE_SPEED, 1.0, 0.5, -1.0),  # ground speed 0.5 m/s
        _do(3, MAV.MAV_CMD_DO_SET_ROI, 0.0),
        _item(4, -5, 6),
    ]
    _download(nav, items)
    nav.on_estimate(np.array([0.0, 0.0]), 0.5)
    return nav, legs, said


def test_do_items_are_passed_on_the_way_and_change_speed_sets_the_legs_speed():
    """As ArduSub's AP_Mission: after item 1 the next navigation item (4) is asked for, the
    "do" items between run on the way: DO_CHANGE_SPEED's param2 is the next legs' speed, the
    ROI is skipped (said once); item 4 is the last, closed by the vehicle's AUTO."""
    nav, legs, said = _navigator_with_do_items()
    assert nav.total == 4 and sorted(nav.waypoints) == [1, 4] and nav.do_items == {2: 0.5, 3: None}
    nav.on_message(MissionCurrent(1, 4, NOT_STARTED, 0), 1.0)
    assert legs[-1][2] is None  # no speed item before item 1: the Pilot's default
    assert nav.on_estimate(np.array([5.0, 5.0]), 2.0) == [MissionItemReached(1), _set_current(4)]
    assert any("0.5 m/s" in t for t in said) and any("item 3" in t and "skipped" in t for t in said)
    nav.on_message(MissionCurrent(4, 4, NOT_STARTED, 0), 2.1)  # the vehicle took item 4
    start, end, speed = legs[-1]
    assert start == pytest.approx((5.0, 5.0), abs=0.02) and speed == 0.5
    assert end == pytest.approx((-5.0, 6.0), abs=0.02)
    assert nav.on_estimate(np.array([-5.0, 6.0]), 3.0) == [_set_mode(AUTO)]  # the last item


def test_a_mission_started_after_a_change_speed_item_flies_at_its_speed():
    nav, legs, _said = _navigator_with_do_items()
    nav.on_message(MissionCurrent(4, 4, NOT_STARTED, 0), 1.0)  # the GCS set item 4 current
    assert nav.flying and legs[-1][2] == 0.5


def test_a_change_speed_below_the_navigators_minimum_changes_nothing():
    nav = MissionNavigator(set_goal=lambda g: None)
    nav.on_message(GpsGlobalOrigin(0, 0), 0.0)
    nav.on_message(MissionCurrent(0, 4, NOT_STARTED, 0), 0.0)
    items = [_item(0, 0, 0), _do(1, MAV.MAV_CMD_DO_CHANGE_SPEED, 1.0, 0.1), _item(2, 1, 1),
             _do(3, MAV.MAV_CMD_DO_CHANGE_SPEED, 1.0, -1.0),
             _do(4, MAV.MAV_CMD_DO_CHANGE_SPEED, 1.0, float("inf"))]  # fmt: skip
    nav.on_message(MissionCount(1, 191, len(items)), 0.0)
    for item in items:
        nav.on_message(item, 0.0)
    # 0.1 < 0.2 m/s (WPNAV_WP_SPEED_MIN), -1: no change, inf: not a speed (ArduSub's
    # sanity_check_params refuses it on upload)
    assert nav.do_items == {1: None, 3: None, 4: None}


def test_loiter_items_hold_and_rtl_flies_home():
    """NAV_LOITER_TIME holds its param1 s, NAV_RETURN_TO_LAUNCH goes to HOME_POSITION (refused
    until the vehicle has sent one), NAV_LOITER_UNLIM holds for ever (ArduSub's
    verify_loiter_unlimited is false): the mission stays there."""
    said, goals = [], []
    nav = MissionNavigator(set_goal=goals.append, say=lambda level, text: said.append(text))
    home_n, home_e = 2.0, -3.0
    lat, lon = local_to_global_deg(home_n, home_e)
    items = [
        _item(0, 0, 0),
        _item(1, 5, 5, hold=2.0, command=MAV.MAV_CMD_NAV_LOITER_TIME),
        _do(2, MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH),
        _item(3, -5, 6, command=MAV.MAV_CMD_NAV_LOITER_UNLIM),
        _item(4, -4, -6),
    ]
    _download(nav, items)
    assert 2 not in nav.waypoints and any("HOME_POSITION" in t for t in said)
    nav.on_message(HomePosition(round(lat * 1e7), round(lon * 1e7)), 0.1)
    rtl = nav.waypoints[2]
    assert (rtl.north_m, rtl.east_m) == pytest.approx((home_n, home_e), abs=0.02)
    assert nav.waypoints[1].hold_s == 2.0 and nav.waypoints[3].hold_s == float("inf")
    nav.on_message(MissionCurrent(1, 4, NOT_STARTED, 0), 1.0)
    assert nav.on_estimate(np.array([5.0, 5.0]), 2.0) == []  # arrived: the 2 s hold starts
    assert nav.on_estimate(np.array([5.0, 5.0]), 3.9) == []
    assert nav.on_estimate(np.array([5.0, 5.0]), 4.0) == [MissionItemReached(1), _set_current(2)]
    nav.on_message(MissionCurrent(2, 4, NOT_STARTED, 0), 4.1)
    assert goals[-1] == pytest.approx((home_n, home_e), abs=0.02)
    out = nav.on_estimate(np.array([home_n, home_e]), 5.0)
    assert out == [MissionItemReached(2), _set_current(3)]
    nav.on_message(MissionCurrent(3, 4, NOT_STARTED, 0), 5.1)
    assert nav.on_estimate(np.array([-5.0, 6.0]), 6.0) == []
    assert nav.on_estimate(np.array([-5.0, 6.0]), 1e6) == []  # held for ever
    assert nav.reached == [1, 2]
