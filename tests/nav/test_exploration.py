"""The Pilot's exploration (companion.nav.config.ExplorationConfig): open-loop draws, held
draws and the dither on the MPC's command, all from the Pilot's rng."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from companion.nav.config import ExplorationConfig, ModelKind, PilotConfig
from companion.nav.model import paper_matrices
from companion.nav.pilot import Phase, Pilot, command_is_valid, held_draw, lead_point, orbit_point

BOUND = np.array([2.0, 2.0])


def _drive(cfg: PilotConfig, steps: int, seed: int = 0):
    """Records of a Pilot (rng seed ``seed``) flying the disturbance-free paper model."""
    cfg = cfg.replace(identification=replace(cfg.identification, apply_delay_steps=0))
    pilot = Pilot(cfg, rng=np.random.default_rng(seed))
    a, b = paper_matrices()
    s = np.array([6.0, -4.0, 0.5, 0.0])
    records = []
    for _ in range(steps):
        u, rec = pilot.step(s)
        records.append(rec)
        s = a @ s + b @ u
    return records


def _commands(records) -> np.ndarray:
    return np.array([r.command for r in records])


def test_held_draw_draws_on_period_and_holds_between():
    rng, ref = np.random.default_rng(5), np.random.default_rng(5)
    first = held_draw(rng, BOUND, None, 0, 3)
    np.testing.assert_array_equal(first, ref.uniform(-BOUND, BOUND))
    np.testing.assert_array_equal(held_draw(rng, BOUND, first, 1, 3), first)
    np.testing.assert_array_equal(held_draw(rng, BOUND, first, 2, 3), first)
    np.testing.assert_array_equal(held_draw(rng, BOUND, first, 3, 3), ref.uniform(-BOUND, BOUND))
    # no previous draw (a late start): draw whatever the phase
    np.testing.assert_array_equal(held_draw(rng, BOUND, None, 2, 3), ref.uniform(-BOUND, BOUND))


def test_the_default_is_twenty_uniform_draws_then_the_lead_orbit():
    """The companion's default: 20 uniform draws, then 60 steps of the 3 m lead orbit (no rng
    draw), the calibrated choice of docs/identification.md."""
    assert PilotConfig().exploration == ExplorationConfig(
        steps=20, hold_steps=1, dither_steps=0, orbit_steps=60, orbit_radius_m=3.0,
        orbit_lead_deg=45.0,
    )


def test_twenty_uniform_draws_per_step_as_before():
    """steps 20, hold 1, no dither, no orbit (the paper's protocol, paper.yaml): command n is
    the n-th uniform(-bound, bound) of the rng."""
    paper = PilotConfig(model=ModelKind.K, exploration=ExplorationConfig(steps=20, orbit_steps=0))
    records = _drive(paper, 30, seed=7)
    ref = np.random.default_rng(7)
    expected = np.array([ref.uniform(-BOUND, BOUND) for _ in range(20)])
    np.testing.assert_array_equal(_commands(records[:20]), expected)
    assert [r.phase for r in records] == [Phase.EXPLORATION] * 20 + [Phase.MPC] * 10
    for r in records[20:]:  # the MPC's own command, no dither
        np.testing.assert_array_equal(r.command, np.clip(r.mpc.u0, -BOUND, BOUND))


@pytest.mark.parametrize("hold", [2, 5])
def test_hold_is_piecewise_constant_in_the_box_and_deterministic(hold):
    ec = ExplorationConfig(steps=20, hold_steps=hold, orbit_steps=0)
    cfg = PilotConfig(model=ModelKind.K, exploration=ec)
    records = _drive(cfg, 25, seed=3)
    u = _commands(records[:20])
    assert u.shape == (20, 2) and all(command_is_valid(c, BOUND) for c in u)
    ref = np.random.default_rng(3)
    draws = np.array([ref.uniform(-BOUND, BOUND) for _ in range(-(-20 // hold))])
    np.testing.assert_array_equal(u, np.repeat(draws, hold, axis=0)[:20])
    np.testing.assert_array_equal(_commands(_drive(cfg, 25, seed=3)), _commands(records))


@pytest.mark.parametrize(("amplitude", "hold"), [(0.5, 1), (1.0, 4)])
def test_dither_is_added_to_the_mpc_command_for_its_steps_only(amplitude, hold):
    ec = ExplorationConfig(
        steps=20, dither_steps=12, dither_amplitude=amplitude, dither_hold_steps=hold,
        orbit_steps=0,
    )
    records = _drive(PilotConfig(model=ModelKind.K, exploration=ec), 40, seed=11)
    ref = np.random.default_rng(11)
    for _ in range(20):  # the open-loop draws come first
        ref.uniform(-BOUND, BOUND)
    draws = np.array([ref.uniform(-BOUND, BOUND) for _ in range(-(-12 // hold))])
    dither = amplitude * np.repeat(draws, hold, axis=0)[:12]
    dithered = records[20:32]
    assert all(r.phase == Phase.MPC for r in records[20:])
    expected = np.clip(np.array([r.mpc.u0 for r in dithered]) + dither, -BOUND, BOUND)
    np.testing.assert_allclose(_commands(dithered), expected, rtol=0, atol=1e-12)
    assert all(command_is_valid(r.command, BOUND) for r in records)
    for r in records[32:]:
        np.testing.assert_array_equal(r.command, np.clip(r.mpc.u0, -BOUND, BOUND))


def test_dither_draws_are_common_to_the_models():
    """K and T draw the same open-loop controls and the same dither (common random numbers),
    whatever their MPC commands."""
    ec = ExplorationConfig(steps=20, dither_steps=10, orbit_steps=0)
    k = _drive(PilotConfig(model=ModelKind.K, exploration=ec), 30, seed=2)
    t = _drive(PilotConfig(model=ModelKind.T, exploration=ec), 30, seed=2)
    np.testing.assert_array_equal(_commands(k[:20]), _commands(t[:20]))
    # the dither is the command minus the MPC's u0 wherever the sum was not clipped
    for rk, rt in zip(k[20:30], t[20:30], strict=True):
        uk, ut = rk.command - rk.mpc.u0, rt.command - rt.mpc.u0
        free = (np.abs(rk.command) < 2.0 - 1e-9) & (np.abs(rt.command) < 2.0 - 1e-9)
        np.testing.assert_allclose(uk[free], ut[free], atol=1e-9)


def test_orbit_point_circles_the_centre():
    centre = np.array([1.0, -2.0])
    p0 = orbit_point(centre, 2.0, 8.0, 0.0, 0.0)
    np.testing.assert_allclose(p0, [3.0, -2.0])
    np.testing.assert_allclose(orbit_point(centre, 2.0, 8.0, 0.0, 2.0), [1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(orbit_point(centre, 2.0, 8.0, 0.0, 8.0), p0, atol=1e-12)
    assert np.linalg.norm(orbit_point(centre, 3.0, 5.0, 1.3, 0.7) - centre) == pytest.approx(3.0)


def _fly(cfg: PilotConfig, steps: int, seed: int = 0, start=(6.0, -4.0)):
    pilot = Pilot(cfg, rng=np.random.default_rng(seed))
    a, b = paper_matrices()
    s = np.array([*start, 0.0, 0.0])
    records = []
    for _ in range(steps):
        u, rec = pilot.step(s)
        records.append(rec)
        s = a @ s + b @ u
    return pilot, records


def test_orbit_keeps_the_vehicle_round_the_goal_then_lets_it_in():
    ec = ExplorationConfig(
        steps=20, orbit_steps=130, orbit_radius_m=2.0, orbit_period_s=8.0, orbit_lead_deg=None
    )
    pilot, records = _fly(PilotConfig(model=ModelKind.K, exploration=ec), 220, seed=4)
    goal = np.asarray(pilot.config.navigation.goal)
    dist = np.array([np.linalg.norm(r.state_estimate[:2] - goal) for r in records])
    assert np.all((dist[100:150] > 1.2) & (dist[100:150] < 2.8))  # on the circle
    assert dist[-1] < 0.3  # the goal again once the orbit is over
    assert all(np.array_equal(r.goal, goal) for r in records)  # the goal itself never moved
    np.testing.assert_array_equal(pilot.goal_ne_m, goal)
    # the rng gave the 20 open-loop draws, then one phase
    ref = np.random.default_rng(4)
    for _ in range(20):
        ref.uniform(-BOUND, BOUND)
    ref.uniform(0.0, 2.0 * np.pi)
    assert pilot.rng.bit_generator.state == ref.bit_generator.state


def test_orbit_point_outside_the_area_is_clipped_not_refused():
    ec = ExplorationConfig(steps=0, orbit_steps=40, orbit_radius_m=3.0)
    cfg = PilotConfig(model=ModelKind.K, exploration=ec)
    cfg = cfg.replace(navigation=replace(cfg.navigation, goal=(10.0, 10.0)))
    _pilot, records = _fly(cfg, 40, start=(8.0, 8.0))
    assert all(command_is_valid(r.command, BOUND) for r in records)


def test_lead_point_is_on_the_circle_ahead_of_the_bearing():
    centre = np.array([1.0, 1.0])
    p = lead_point(centre, 2.0, 45.0, np.array([8.0, 1.0]))  # bearing 0 (north of the centre)
    np.testing.assert_allclose(p, centre + 2.0 * np.array([np.sqrt(0.5), np.sqrt(0.5)]))
    q = lead_point(centre, 2.0, -30.0, np.array([1.0, -5.0]))  # bearing -90 deg, lead -30
    np.testing.assert_allclose(
        q, centre + 2.0 * np.array([np.cos(-2.0944), np.sin(-2.0944)]), atol=1e-4
    )


def test_lead_orbit_goes_round_the_goal_without_crossing_it_and_draws_nothing():
    ec = ExplorationConfig(steps=20, orbit_steps=100, orbit_radius_m=2.0, orbit_lead_deg=45.0)
    pilot, records = _fly(PilotConfig(model=ModelKind.K, exploration=ec), 200, seed=6)
    goal = np.asarray(pilot.config.navigation.goal)
    rel = np.array([r.state_estimate[:2] - goal for r in records])
    dist = np.linalg.norm(rel, axis=1)
    assert np.all(dist[20:120] > 1.2)  # the approach and the orbit keep off the goal
    assert np.all(dist[70:120] < 2.8)  # on the circle
    bearing = np.unwrap(np.arctan2(rel[70:120, 1], rel[70:120, 0]))
    assert bearing[-1] - bearing[0] > np.pi / 2  # going round it, counter-clockwise
    assert dist[-1] < 0.3
    ref = np.random.default_rng(6)
    for _ in range(20):
        ref.uniform(-BOUND, BOUND)
    assert pilot.rng.bit_generator.state == ref.bit_generator.state
