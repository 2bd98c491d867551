"""The orbit's length in velocity-setpoint mode (``exploration.orbit_sweep_deg``): it goes on past
``orbit_steps`` until the bearing round the goal has swept the angle, at most
``orbit_max_steps``; with acceleration setpoints it is ``orbit_steps`` whatever the key."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.errors import ConfigError
from companion.nav.config import ExplorationConfig, ModelKind, PilotConfig
from companion.nav.model import paper_matrices
from companion.nav.pilot import Pilot, bearing_step_rad, orbit_continues


def test_orbit_continues_for_orbit_steps_then_until_the_sweep_or_the_cap():
    rad = math.radians
    assert orbit_continues(0, 0.0, 60, None, 300)
    assert orbit_continues(59, 0.0, 60, None, 300)
    assert not orbit_continues(60, 0.0, 60, None, 300)  # no sweep: orbit_steps, as before
    assert orbit_continues(60, rad(100.0), 60, 180.0, 300)  # short of the sweep
    assert not orbit_continues(60, rad(180.0), 60, 180.0, 300)  # swept
    assert not orbit_continues(61, -rad(200.0), 60, 180.0, 300)  # either way round
    assert orbit_continues(30, rad(400.0), 60, 180.0, 300)  # at least orbit_steps
    assert not orbit_continues(300, rad(10.0), 60, 180.0, 300)  # the cap
    assert not orbit_continues(0, 0.0, 0, 180.0, 300)  # orbit_steps 0: no orbit at all


def test_bearing_step_wraps_and_ignores_the_middle():
    centre = np.array([1.0, 1.0])
    b0, d0 = bearing_step_rad(None, np.array([1.0, 4.0]), centre, 1.5)  # due east of it
    assert b0 == pytest.approx(math.pi / 2) and d0 == 0.0
    b1, d1 = bearing_step_rad(b0, np.array([-2.0, 1.0]), centre, 1.5)  # due south: +90 deg
    assert b1 == pytest.approx(math.pi) and d1 == pytest.approx(math.pi / 2)
    b2, d2 = bearing_step_rad(b1, np.array([-2.0, 0.9]), centre, 1.5)  # across +-pi: small
    assert d2 == pytest.approx(2.0 * math.pi + math.atan2(-0.1, -3.0) - math.pi)
    assert abs(d2) < 0.1 and b2 < 0.0
    b3, d3 = bearing_step_rad(b2, np.array([1.5, 1.0]), centre, 1.5)  # inside: not counted
    assert b3 == b2 and d3 == 0.0


def test_config_rejects_a_bad_sweep():
    with pytest.raises(ConfigError, match="orbit_sweep_deg"):
        ExplorationConfig(orbit_sweep_deg=0.0)
    with pytest.raises(ConfigError, match="orbit_sweep_deg"):
        ExplorationConfig(orbit_sweep_deg=math.inf)
    with pytest.raises(ConfigError, match="orbit_max_steps"):
        ExplorationConfig(orbit_max_steps=-1)


def _fly(cfg: PilotConfig, steps: int, *, velocity_setpoints: bool, gain: float = 1.0):
    """Records of a Pilot flying the paper's kinematics with its input gain times ``gain``
    (a slower vehicle); the Pilot only knows which setpoints it sends."""
    pilot = Pilot(cfg, rng=np.random.default_rng(3), velocity_setpoints=velocity_setpoints)
    a, b = paper_matrices()
    s = np.array([6.0, -4.0, 0.0, 0.0])
    records = []
    for _ in range(steps):
        u, rec = pilot.step(s)
        records.append(rec)
        s = a @ s + gain * b @ u
    return pilot, records


def _distances(pilot: Pilot, records) -> np.ndarray:
    goal = np.asarray(pilot.config.navigation.goal)
    return np.array([np.linalg.norm(r.state_estimate[:2] - goal) for r in records])


def test_acceleration_setpoints_keep_orbit_steps_whatever_the_sweep():
    """The paper plant's path: with acceleration setpoints the key does not act (same
    commands, bit for bit)."""
    base = ExplorationConfig(steps=20, orbit_steps=40, orbit_radius_m=2.0)
    swept = ExplorationConfig(
        steps=20, orbit_steps=40, orbit_radius_m=2.0, orbit_sweep_deg=720.0, orbit_max_steps=300
    )
    _p, r0 = _fly(PilotConfig(model=ModelKind.K, exploration=base), 120, velocity_setpoints=False)
    _p, r1 = _fly(PilotConfig(model=ModelKind.K, exploration=swept), 120, velocity_setpoints=False)
    np.testing.assert_array_equal([r.command for r in r0], [r.command for r in r1])


def test_velocity_setpoints_orbit_until_swept_then_come_in():
    """A slow vehicle (a fifth of the paper's input gain) on velocity setpoints: 40 steps
    of orbit are not a half turn; with a 360 degree sweep it stays on the circle past them,
    goes round once and then reaches the goal."""
    ec = ExplorationConfig(
        steps=20, orbit_steps=40, orbit_radius_m=2.0, orbit_sweep_deg=360.0, orbit_max_steps=400
    )
    cfg = PilotConfig(model=ModelKind.K, exploration=ec)
    short, r_short = _fly(cfg, 400, velocity_setpoints=False, gain=0.2)
    long, r_long = _fly(cfg, 400, velocity_setpoints=True, gain=0.2)
    d_short, d_long = _distances(short, r_short), _distances(long, r_long)
    first_in = int(np.argmax(d_short < 0.3))
    assert 0 < first_in < 200  # orbit_steps only: in soon after step 60
    goal = np.asarray(cfg.navigation.goal)
    rel = np.array([r.state_estimate[:2] - goal for r in r_long])
    on = d_long > 1.0
    turned = np.sum(np.abs(np.diff(np.unwrap(np.arctan2(rel[:, 1], rel[:, 0])))[on[1:]]))
    assert turned > math.radians(330.0)  # round the goal about once before coming in
    assert np.all(d_long[20:first_in + 40] > 1.0)  # still orbiting where the other was in
    assert d_long[-1] < 0.3  # then in
