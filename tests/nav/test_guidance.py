"""Path following for mission legs (companion.nav.guidance) and its use by the MPC and Pilot."""

from __future__ import annotations

import numpy as np
import pytest

from companion.errors import ConfigError, ShapeError
from companion.nav.guidance import (
    Leg,
    LegConfig,
    along_track_m,
    cross_track_m,
    leg_reference,
)
from companion.nav.model import paper_matrices
from companion.nav.mpc import MpcController, MpcSettings

A = np.array([0.0, 0.0])
B = np.array([0.0, 10.0])  # due east, 10 m


def test_cross_and_along_track_of_points_beside_before_and_beyond_the_leg():
    assert cross_track_m(np.array([3.0, 4.0]), A, B) == pytest.approx(3.0)
    assert along_track_m(np.array([3.0, 4.0]), A, B) == pytest.approx(4.0)
    # before the start and beyond the end: the distance to the nearest end point
    assert cross_track_m(np.array([3.0, -4.0]), A, B) == pytest.approx(5.0)
    assert along_track_m(np.array([3.0, -4.0]), A, B) == 0.0
    assert cross_track_m(np.array([0.0, 13.0]), A, B) == pytest.approx(3.0)
    assert along_track_m(np.array([0.0, 13.0]), A, B) == pytest.approx(10.0)
    # a zero-length leg: the distance to its point
    assert cross_track_m(np.array([3.0, 4.0]), B, B) == pytest.approx(np.hypot(3.0, 6.0))


def test_leg_reference_runs_along_the_line_at_the_leg_speed_from_the_projection():
    ref_nev = leg_reference(
        np.array([2.0, 3.0]), A, B, speed_m_s=0.5, dt_s=0.1, horizon=20
    )
    assert ref_nev.shape == (20, 4)
    np.testing.assert_allclose(ref_nev[:, 0], 0.0)  # on the line, whatever the vehicle's offset
    np.testing.assert_allclose(ref_nev[:, 1], 3.0 + 0.05 * np.arange(1, 21))
    np.testing.assert_allclose(ref_nev[:, 2:], np.tile([0.0, 0.5], (20, 1)))


def test_leg_reference_stops_at_the_end_at_rest_and_keeps_the_speed_consistent():
    ref_nev = leg_reference(
        np.array([0.0, 9.5]), A, B, speed_m_s=1.0, dt_s=0.1, horizon=10
    )
    east_m = ref_nev[:, 1]
    np.testing.assert_allclose(east_m[:4], [9.6, 9.7, 9.8, 9.9])
    np.testing.assert_allclose(east_m[4:], 10.0)
    # the velocity is the derivative of the clipped progress: 1 m/s, then 0 on the end point
    np.testing.assert_allclose(ref_nev[:, 3], np.r_[np.ones(5), np.zeros(5)], atol=1e-12)
    np.testing.assert_allclose(np.diff(np.r_[9.5, east_m]) / 0.1, ref_nev[:, 3], atol=1e-12)


def test_leg_reference_lookahead_and_oblique_leg():
    end = np.array([6.0, 8.0])  # length 10, tangent (0.6, 0.8)
    ref_nev = leg_reference(
        np.array([0.0, 0.0]), A, end, speed_m_s=1.0, dt_s=0.1, horizon=3, lookahead_m=2.0
    )
    progress_m = np.array([2.1, 2.2, 2.3])
    np.testing.assert_allclose(ref_nev[:, :2], progress_m[:, None] * [0.6, 0.8])
    np.testing.assert_allclose(ref_nev[:, 2:], np.tile([0.6, 0.8], (3, 1)))


def test_leg_reference_with_convergence_approaches_the_line_exponentially():
    # 1 m north of a leg due east (the leg's left is north... here the normal is (-t_e, t_n))
    ref_nev = leg_reference(
        np.array([1.0, 3.0]), A, B, speed_m_s=0.5, dt_s=0.1, horizon=20, convergence_s=1.0
    )
    k = np.arange(1, 21)
    offset_m = ref_nev[:, 0]  # the cross-track part is north for this leg
    np.testing.assert_allclose(offset_m, np.exp(-0.1 * k / 1.0))
    np.testing.assert_allclose(np.diff(np.r_[1.0, offset_m]) / 0.1, ref_nev[:, 2], atol=1e-12)
    np.testing.assert_allclose(ref_nev[:, 1], 3.0 + 0.05 * k)  # along-track as without it
    np.testing.assert_allclose(ref_nev[:, 3], 0.5)
    on_line = leg_reference(
        np.array([0.0, 3.0]), A, B, speed_m_s=0.5, dt_s=0.1, horizon=20, convergence_s=1.0
    )
    np.testing.assert_allclose(on_line[:, 0], 0.0, atol=1e-15)  # on the line: nothing changes


def test_zero_length_leg_is_the_goal_reference():
    ref_nev = leg_reference(np.array([1.0, 1.0]), B, B, speed_m_s=1.0, dt_s=0.1, horizon=4)
    np.testing.assert_allclose(ref_nev, np.tile([0.0, 10.0, 0.0, 0.0], (4, 1)))


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"speed_m_s": 0.0}, "speed_m_s"),
        ({"speed_m_s": float("nan")}, "speed_m_s"),
        ({"dt_s": -0.1}, "dt_s"),
        ({"horizon": 0}, "horizon"),
        ({"horizon": 2.5}, "horizon"),
        ({"lookahead_m": -1.0}, "lookahead_m"),
        ({"convergence_s": -1.0}, "convergence_s"),
    ],
)
def test_leg_reference_rejects_bad_arguments_by_name(kwargs, needle):
    args = {"speed_m_s": 1.0, "dt_s": 0.1, "horizon": 5, **kwargs}
    with pytest.raises(ConfigError, match=needle):
        leg_reference(np.zeros(2), A, B, **args)


def test_bad_points_are_shape_errors_naming_them():
    with pytest.raises(ShapeError, match="position_ne_m"):
        cross_track_m(np.zeros(3), A, B)
    with pytest.raises(ShapeError, match="end_ne_m"):
        leg_reference(np.zeros(2), A, [np.nan, 0.0], speed_m_s=1, dt_s=0.1, horizon=2)


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"follow": "yes"}, "follow"),
        ({"speed_m_s": -1.0}, "speed_m_s"),
        ({"speed_m_s": "fast"}, "speed_m_s"),
        ({"lookahead_m": -0.5}, "lookahead_m"),
        ({"convergence_s": float("inf")}, "convergence_s"),
        ({"orbit": 1}, "orbit"),
    ],
)
def test_leg_config_rejects_bad_values_by_name(kwargs, needle):
    with pytest.raises(ConfigError, match=needle):
        LegConfig(**kwargs)


def test_config_key_navigation_legs_loads_and_names_bad_values(tmp_path):
    from companion.nav.config import load_pilot_config

    good = tmp_path / "good.yaml"
    good.write_text("navigation: {legs: {follow: false, speed_m_s: 0.6, lookahead_m: 0.5}}\n")
    legs = load_pilot_config(good).navigation.legs
    assert legs == LegConfig(follow=False, speed_m_s=0.6, lookahead_m=0.5)
    bad = tmp_path / "bad.yaml"
    bad.write_text("navigation: {legs: {speed_m_s: 0}}\n")
    with pytest.raises(ConfigError, match="navigation.legs.speed_m_s"):
        load_pilot_config(bad)


def _controller() -> MpcController:
    mpc = MpcController(MpcSettings())
    mpc.set_model(*paper_matrices(0.1, 0.5))
    return mpc


def test_mpc_reference_equal_to_the_goal_gives_the_goal_solution():
    state0 = np.array([3.0, -2.0, 0.5, 0.0])
    goal, plain = _controller(), _controller()
    goal.set_goal((1.0, 2.0))
    plain.set_goal((1.0, 2.0))
    ref = np.tile([1.0, 2.0, 0.0, 0.0], (20, 1))
    a = goal.solve(state0)
    b = plain.solve(state0, reference=ref)
    np.testing.assert_allclose(b.plan_u, a.plan_u, atol=1e-6)
    # and the next plain solve is back on the goal's cost vector
    np.testing.assert_allclose(plain.solve(state0).plan_u, a.plan_u, atol=1e-6)


def test_mpc_with_a_leg_reference_minimises_the_exported_qp_and_holds_the_line():
    mpc = _controller()
    mpc.set_goal(tuple(B))
    state0 = np.array([1.0, 0.0, 0.0, 0.0])  # 1 m north of a leg due east
    ref = leg_reference(state0[:2], A, B, speed_m_s=1.0, dt_s=0.1, horizon=20)
    result = mpc.solve(state0, reference=ref)
    assert result.found
    qp = mpc.export_qp()  # the last solve's reference
    z = np.concatenate([result.plan_u.ravel(), np.zeros(qp.n_slack)])
    rng = np.random.default_rng(1)
    for _ in range(20):  # no feasible perturbation does better (convex QP, so a minimiser)
        dz = np.zeros_like(z)
        dz[: qp.n_u] = rng.normal(scale=1e-2, size=qp.n_u)
        cand = np.clip(z + dz, qp.x_l, qp.x_u)
        assert qp.objective(cand) >= qp.objective(z) - 1e-6
    # the plan heads back to the line (north -> 0) while moving east at about the leg speed
    assert result.plan_s[-1, 0] < 0.5 * state0[0]
    assert result.plan_s[-1, 3] > 0.5


def test_mpc_reference_of_the_wrong_shape_is_a_shape_error():
    mpc = _controller()
    with pytest.raises(ShapeError, match="reference"):
        mpc.solve(np.zeros(4), reference=np.zeros((19, 4)))


def test_leg_validates_and_matches_the_function():
    leg = Leg.make(A, B, 0.8, 0.0)
    np.testing.assert_array_equal(
        leg.reference(np.array([1.0, 2.0]), 0.1, 5),
        leg_reference(np.array([1.0, 2.0]), A, B, speed_m_s=0.8, dt_s=0.1, horizon=5),
    )
    with pytest.raises(ConfigError, match="speed_m_s"):
        Leg.make(A, B, 0.0)


def _k_pilot(**legs):
    from companion.nav.config import ExplorationConfig, ModelKind, PilotConfig
    from companion.nav.navigation import NavigationConfig
    from companion.nav.pilot import Pilot

    config = PilotConfig(
        model=ModelKind.K,
        exploration=ExplorationConfig(steps=0),
        navigation=NavigationConfig(legs=LegConfig(**legs)),
    )
    return Pilot(config, rng=np.random.default_rng(0)), config


def _fly(pilot, config, state, steps):
    a, b = paper_matrices(config.dt_s, config.known_friction_per_s)
    track = []
    for _ in range(steps):
        u, rec = pilot.step(state)
        state = a @ state + b @ u
        track.append(state.copy())
    return np.array(track)


def test_pilot_follows_a_leg_at_its_speed_and_a_goal_alone_is_the_papers_cost():
    start, end = np.array([0.0, -8.0]), np.array([0.0, 8.0])
    state0 = np.array([2.0, -8.0, 0.0, 0.0])  # 2 m off the leg's start
    pilot, config = _k_pilot(speed_m_s=0.5)
    pilot.set_leg(start, end)
    assert pilot.leg is not None and tuple(pilot.goal_ne_m) == (0.0, 8.0)
    track = _fly(pilot, config, state0, 150)
    xt = np.array([cross_track_m(p[:2], start, end) for p in track])
    assert xt[-1] < 0.05 and xt[40:].max() < 0.5  # back on the line, and stays on it
    speed = np.diff(track[60:, 1]) / config.dt_s
    assert np.median(speed) == pytest.approx(0.5, abs=0.05)  # the leg speed along it
    # the same start as a goal: the paper's cost, straight at the goal at its own pace
    goal_pilot, _ = _k_pilot(speed_m_s=0.5)
    goal_pilot.set_goal(end)
    goal_track = _fly(goal_pilot, config, state0, 150)
    assert goal_pilot.leg is None
    assert np.median(np.diff(goal_track[:40, 1])) / config.dt_s > 1.0  # faster than the leg
    pilot.set_goal(end)  # a goal ends the leg
    assert pilot.leg is None


def test_legs_follow_false_flies_each_item_as_a_goal():
    pilot, _ = _k_pilot(follow=False)
    pilot.set_leg((0.0, 0.0), (3.0, 3.0))
    assert pilot.leg is None and tuple(pilot.goal_ne_m) == (3.0, 3.0)
