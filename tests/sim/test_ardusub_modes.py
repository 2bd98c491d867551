"""ArduSub's mode numbers, position requirements, refusal text, the GUIDED type_mask rule, the
mode gate for companion setpoints and the failsafe defaults, each as read in the source."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from simbridge.errors import SimbridgeError
from simbridge.sim.ardusub import modes
from simbridge.sim.ardusub.modes import (
    DO_SET_MODE_REFUSED_RESULT,
    FS_GCS_ENABLE_DEFAULT,
    FS_GCS_TIMEOUT_S_DEFAULT,
    FS_PILOT_INPUT_ACTIVE_IN_SITL,
    FS_PILOT_INPUT_DEFAULT,
    FS_PILOT_TIMEOUT_S_DEFAULT,
    GCS_SYSID_DEFAULT,
    GUIDED_ATTITUDE_TIMEOUT_S,
    GUIDED_VELOCITY_TIMEOUT_S,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_FAILED,
    FsGcsAction,
    ModeNumber,
    SetpointKind,
    accepts_companion_setpoints,
    fs_gcs_action_mode,
    gcs_heartbeat_lost_text,
    guided_setpoint_kind,
    is_valid_mode,
    mission_start_result,
    mode_name,
    mode_refused_text,
    mode_requires_position,
    set_mode_result,
)

PACKAGE = Path(modes.__file__).resolve().parent

# common type_mask values (bits: 0-2 pos, 3-5 vel, 6-8 acc, 9 force, 10 yaw, 11 yaw rate)
POS_ONLY = 0x0DF8  # 3576: vel, acc, yaw, yaw-rate ignored
VEL_ONLY = 0x0DC7  # 3527: pos, acc, yaw, yaw-rate ignored
POS_VEL = 0x0DC0  # 3520: acc, yaw, yaw-rate ignored
ACC_ONLY = 0x0C3F  # 3135: pos and vel ignored, acc used
LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED, BODY_FRD = 1, 7, 8, 9, 12


def test_mode_numbers_are_ardusubs():
    assert {m.name: m.value for m in ModeNumber} == {
        "STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "CIRCLE": 7,
        "SURFACE": 9, "POSHOLD": 16, "MANUAL": 19, "MOTOR_DETECT": 20, "SURFTRAK": 21}


@pytest.mark.parametrize("mode,needs", [
    (ModeNumber.STABILIZE, False), (ModeNumber.ACRO, False), (ModeNumber.ALT_HOLD, False),
    (ModeNumber.AUTO, True), (ModeNumber.GUIDED, True), (ModeNumber.CIRCLE, True),
    (ModeNumber.SURFACE, False), (ModeNumber.POSHOLD, True), (ModeNumber.MANUAL, False),
    (ModeNumber.MOTOR_DETECT, False), (ModeNumber.SURFTRAK, False),
])
def test_each_modes_position_requirement(mode, needs):
    assert mode_requires_position(int(mode)) is needs


@pytest.mark.parametrize("bad", [5, 6, 8, 17, 30, -1, 256])
def test_numbers_that_are_no_mode(bad):
    assert not is_valid_mode(bad)
    with pytest.raises(SimbridgeError, match="mode"):
        mode_requires_position(bad)


def test_mode_names_and_refusal_text():
    assert mode_name(4) == "GUIDED" and mode_name(20) == "MOTORDETECT"
    assert mode_refused_text("GUIDED") == "Mode change failed: GUIDED requires position"
    with pytest.raises(SimbridgeError, match="mode_name"):
        mode_refused_text("")


def test_set_mode_result():
    assert set_mode_result(4, position_ok=False) == (
        MAV_RESULT_FAILED, "Mode change failed: GUIDED requires position")
    assert set_mode_result(16, position_ok=False)[1] == (
        "Mode change failed: POSHOLD requires position")
    assert set_mode_result(4, position_ok=True) == (MAV_RESULT_ACCEPTED, None)
    assert set_mode_result(19, position_ok=False) == (MAV_RESULT_ACCEPTED, None)
    assert set_mode_result(5, position_ok=True) == (MAV_RESULT_FAILED, None)
    assert DO_SET_MODE_REFUSED_RESULT == MAV_RESULT_FAILED == 4


def test_mission_start_result():
    assert mission_start_result(armed=True, auto_accepted=True) == MAV_RESULT_ACCEPTED
    assert mission_start_result(armed=False, auto_accepted=True) == MAV_RESULT_FAILED
    assert mission_start_result(armed=True, auto_accepted=False) == MAV_RESULT_FAILED
    assert mission_start_result(armed=True, auto_accepted=True, first_item=1) == (
        MAV_RESULT_DENIED)


# -- the type_mask rule ------------------------------------------------------------------------

@pytest.mark.parametrize("mask,kind", [
    (POS_ONLY, SetpointKind.POSITION),
    (VEL_ONLY, SetpointKind.VELOCITY),
    (POS_VEL, SetpointKind.POSITION_VELOCITY),
    (ACC_ONLY, None),  # acceleration setpoints are dropped
    (0, None),  # everything used, including acceleration
    (0x0FFF, None),  # everything ignored
    (0x01F8 & ~(1 << 8), SetpointKind.POSITION),  # accel bit 8 clear: still 'ignored'
    (0b1_1100_0111 | (1 << 9), SetpointKind.VELOCITY),  # FORCE is not looked at
    (POS_VEL & ~(1 << 10) & ~(1 << 11), SetpointKind.POSITION_VELOCITY),  # yaw bits neither
    ((1 << 0) | (7 << 3) | (7 << 6), None),  # x ignored alone = all position ignored
    ((1 << 2) | (7 << 6), SetpointKind.VELOCITY),  # z ignored -> position ignored
    ((1 << 6), SetpointKind.POSITION_VELOCITY),  # one accel bit set counts as ignored
    ((1 << 4) | (7 << 6), SetpointKind.POSITION),  # vy ignored -> velocity ignored
])
def test_type_mask_decisions(mask, kind):
    assert guided_setpoint_kind(mask, LOCAL_NED) is kind


@pytest.mark.parametrize("frame", [LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED,
                                   BODY_FRD])
def test_accepted_frames(frame):
    assert guided_setpoint_kind(VEL_ONLY, frame) is SetpointKind.VELOCITY


@pytest.mark.parametrize("frame", [0, 2, 3, 5, 6, 10, 11, 20, 21])
def test_other_frames_are_dropped(frame):
    assert guided_setpoint_kind(VEL_ONLY, frame) is None


@given(st.integers(0, 0xFFFF))
@settings(max_examples=150, deadline=None, derandomize=True)
def test_mask_rule_matches_the_three_accepted_combinations(mask):
    pos_used = mask & 0b111 == 0
    vel_used = mask & (0b111 << 3) == 0
    acc_used = mask & (0b111 << 6) == 0
    expected = None
    if not acc_used:
        expected = {(True, True): SetpointKind.POSITION_VELOCITY,
                    (False, True): SetpointKind.VELOCITY,
                    (True, False): SetpointKind.POSITION}.get((pos_used, vel_used))
    assert guided_setpoint_kind(mask, LOCAL_NED) is expected


@pytest.mark.parametrize("mask,frame,name", [(-1, 1, "type_mask"), (1 << 16, 1, "type_mask"),
                                             (1.0, 1, "type_mask"), (0, "1", "frame")])
def test_bad_mask_arguments_are_named(mask, frame, name):
    with pytest.raises(SimbridgeError, match=name):
        guided_setpoint_kind(mask, frame)


# -- the mode gate -----------------------------------------------------------------------------

def test_companion_setpoints_only_in_guided_or_auto_nav_guided():
    for m in ModeNumber:
        assert accepts_companion_setpoints(int(m), False) is (m == ModeNumber.GUIDED)
        assert accepts_companion_setpoints(int(m), True) is (
            m in (ModeNumber.GUIDED, ModeNumber.AUTO))
    with pytest.raises(SimbridgeError, match="mode"):
        accepts_companion_setpoints(5, True)


# -- timeouts and failsafes --------------------------------------------------------------------

def test_timeouts_and_failsafe_defaults():
    assert GUIDED_VELOCITY_TIMEOUT_S == 3.0 and GUIDED_ATTITUDE_TIMEOUT_S == 1.0
    assert FS_GCS_ENABLE_DEFAULT == FsGcsAction.DISARM == 2
    assert FS_GCS_TIMEOUT_S_DEFAULT == 5.0
    assert GCS_SYSID_DEFAULT == 255
    assert FS_PILOT_INPUT_DEFAULT == 2 and FS_PILOT_TIMEOUT_S_DEFAULT == 3.0
    assert FS_PILOT_INPUT_ACTIVE_IN_SITL is False


def test_fs_gcs_actions():
    assert [a.value for a in FsGcsAction] == [0, 1, 2, 3, 4]
    assert fs_gcs_action_mode(FsGcsAction.HOLD) is ModeNumber.ALT_HOLD
    assert fs_gcs_action_mode(FsGcsAction.SURFACE) is ModeNumber.SURFACE
    for a in (FsGcsAction.DISABLED, FsGcsAction.WARN_ONLY, FsGcsAction.DISARM):
        assert fs_gcs_action_mode(a) is None
    with pytest.raises(SimbridgeError, match="action"):
        fs_gcs_action_mode(7)
    assert gcs_heartbeat_lost_text(255) == "MYGCS: 255, heartbeat lost"
    with pytest.raises(SimbridgeError, match="gcs_sysid"):
        gcs_heartbeat_lost_text(-1)


# -- package hygiene ---------------------------------------------------------------------------

def test_package_imports_no_io_no_mavlink_no_vehicle():
    forbidden = ("simbridge.vehicle", "simbridge.experiments", "companion", "pymavlink",
                 "socket", "simbridge.sim.physics", "simbridge.sim.episode")
    for path in PACKAGE.glob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            for n in names:
                assert not n.startswith(forbidden), f"{path.name} imports {n}"
                assert n.split(".")[0] in {"__future__", "math", "dataclasses", "enum",
                                           "numpy", "simbridge"}, f"{path.name} imports {n}"


def test_body_and_offset_frames_become_local_ned_targets():
    """GCS_MAVLink_Sub.cpp: body frames (8, 9, 12) rotate position and velocity by the
    vehicle's yaw; offset frames (7, 8, 9, 12) add its position; LOCAL_NED (1) is as given."""
    import math

    from simbridge.sim.ardusub.modes import setpoint_in_local_ned

    here, east = (5.5, 7.1), math.pi / 2  # heading east: body forward is east
    assert setpoint_in_local_ned(1, (1.0, 0.0), (0.5, 0.0), here, east) == ((1.0, 0.0), (0.5, 0.0))
    assert setpoint_in_local_ned(7, (1.0, 0.0), (0.5, 0.0), here, east) == ((6.5, 7.1), (0.5, 0.0))
    for frame in (8, 9, 12):
        (pn, pe), (vn, ve) = setpoint_in_local_ned(frame, (1.0, 0.0), (0.5, 0.0), here, east)
        assert (pn, pe) == pytest.approx((5.5, 8.1)) and (vn, ve) == pytest.approx((0.0, 0.5))
    # body y is right: heading north, a step right is a step east
    (pn, pe), _ = setpoint_in_local_ned(9, (0.0, 1.0), (0.0, 0.0), (0.0, 0.0), 0.0)
    assert (pn, pe) == pytest.approx((0.0, 1.0))
