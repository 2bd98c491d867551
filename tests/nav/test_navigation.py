"""Goals and the operating area: the cost of eq. 8 on s - s_ref, the MPC's box in world
coordinates, and the errors that name a goal outside the area."""

from __future__ import annotations

import numpy as np
import pytest

from companion.errors import ConfigError, GoalOutsideArea
from companion.nav.config import (
    ModelKind,
    PilotConfig,
    StateEstimatorKind,
    load_mapping,
)
from companion.nav.model import paper_matrices
from companion.nav.mpc import MpcController, MpcSettings
from companion.nav.navigation import AreaConfig, NavigationConfig, goal_state, parse_goal
from companion.nav.pilot import Pilot


def test_area_limits_are_validated_and_outside_names_the_axis():
    area = AreaConfig(north=(-5.0, 30.0), east=(0.0, 12.0))
    assert area.contains(29.0, 0.0) and area.contains(-5.0, 12.0)
    assert area.outside_axis(31.0, 1.0) == "north"
    assert area.outside_axis(0.0, -0.1) == "east"
    assert area.outside_axis(float("nan"), 1.0) == "north"
    with pytest.raises(ConfigError, match="north"):
        AreaConfig(north=(3.0, 3.0))
    with pytest.raises(ConfigError, match="east"):
        AreaConfig(east=(0.0, float("inf")))


def test_goal_outside_the_area_is_an_error_that_names_it():
    area = AreaConfig()
    with pytest.raises(GoalOutsideArea, match=r"north 12 m, east 0 m.*north \[-10, 10\]"):
        area.check_goal((12.0, 0.0))
    with pytest.raises(ConfigError, match=r"navigation\.goal: goal \(north 0 m, east -11 m\)"):
        load_mapping(PilotConfig, {"navigation": {"goal": [0, -11]}}, source="c.yaml")
    with pytest.raises(ConfigError, match=r"c\.yaml: navigation\.area\.north: unknown|c\.yaml"):
        load_mapping(PilotConfig, {"navigation": {"area": {"up": [0, 1]}}}, source="c.yaml")


def test_navigation_from_yaml_mapping_and_goal_text():
    cfg = load_mapping(
        PilotConfig,
        {"navigation": {"area": {"north": [-20, 40], "east": [-5, 5]}, "goal": [30, 2]}},
        source="c.yaml",
    )
    assert cfg.navigation.goal == (30.0, 2.0)
    assert cfg.navigation.area.north == (-20.0, 40.0)
    assert parse_goal("5,-3.5") == (5.0, -3.5)
    for bad in ("5", "a,b", "1,2,3", "nan,0"):
        with pytest.raises(ConfigError, match="--goal"):
            parse_goal(bad)
    np.testing.assert_array_equal(goal_state((1.0, 2.0)), [1.0, 2.0, 0.0, 0.0])


def test_position_entries_of_state_bound_are_refused_in_favour_of_the_area():
    with pytest.raises(ConfigError, match="navigation.area"):
        PilotConfig(mpc=MpcSettings(state_bound=(20.0, 20.0, 2.0, 2.0)))


def _controller(area=None):
    mpc = MpcController(MpcSettings(), area=area)
    mpc.set_model(*paper_matrices())
    return mpc


def test_the_goal_is_a_translation_of_the_problem():
    """Goal g with area A from state s == goal 0 with area A - g from state s - g."""
    goal = np.array([3.0, -2.0])
    s = np.array([-4.0, 5.0, 0.5, -1.0])
    a = _controller(AreaConfig(north=(-10.0, 10.0), east=(-10.0, 10.0)))
    a.set_goal(goal)
    b = _controller(AreaConfig(north=(-13.0, 7.0), east=(-8.0, 12.0)))
    ra = a.solve(s)
    rb = b.solve(s - goal_state(goal))
    assert ra.found and rb.found
    np.testing.assert_allclose(ra.u0, rb.u0, atol=1e-6)
    np.testing.assert_allclose(ra.plan_s[:, :2] - goal, rb.plan_s[:, :2], atol=1e-5)


def test_changing_the_goal_changes_only_the_cost_vector():
    mpc = _controller()
    solver = mpc._solver
    at_rest = np.array([6.0, -7.0, 0.0, 0.0])
    first = mpc.solve(at_rest)
    assert np.max(np.abs(first.u0)) > 0.5  # the origin is far: full thrust towards it
    mpc.set_goal((6.0, -7.0))
    held = mpc.solve(at_rest)
    assert mpc._solver is solver  # no new solver, no new factorisation of the matrices
    np.testing.assert_allclose(held.u0, 0.0, atol=1e-6)  # already there, at rest
    np.testing.assert_array_equal(mpc.goal_ne_m, [6.0, -7.0])


def test_a_goal_set_between_prepare_and_install_reaches_the_solver():
    mpc = _controller()
    prepared = mpc.prepare_model(*paper_matrices())
    mpc.set_goal((6.0, -7.0))
    mpc.install(prepared)
    np.testing.assert_allclose(mpc.solve(np.array([6.0, -7.0, 0.0, 0.0])).u0, 0.0, atol=1e-6)


def test_export_qp_objective_is_eq8_on_the_error_from_the_goal():
    mpc = _controller(AreaConfig(north=(-2.0, 20.0), east=(-10.0, 10.0)))
    mpc.set_goal((15.0, 1.0))
    s0 = np.array([1.0, 0.0, 0.0, 0.0])
    res = mpc.solve(s0)
    qp = mpc.export_qp()
    z = np.concatenate([res.plan_u.ravel(), np.zeros(qp.n_slack)])
    err = res.plan_s[1:] - goal_state((15.0, 1.0))
    st = mpc.settings
    cost = float(np.sum(np.square(err) * st.q_diag) + np.sum(np.square(res.plan_u) * st.r_diag))
    assert qp.objective(z) == pytest.approx(cost, rel=1e-6)
    assert qp.violation(z) < 1e-6


def test_the_box_is_the_area_in_world_coordinates():
    # area north [0, 20]: from north 1 m heading south at 2 m/s the plan must not go below 0
    mpc = _controller(AreaConfig(north=(0.0, 20.0), east=(-10.0, 10.0)))
    mpc.set_goal((2.0, 0.0))
    res = mpc.solve(np.array([1.0, 0.0, -1.0, 0.0]))
    assert res.found and res.max_slack < 1e-6
    assert np.min(res.plan_s[1:, 0]) >= -1e-6
    with pytest.raises(GoalOutsideArea, match="north -1 m"):
        mpc.set_goal((-1.0, 0.0))


def test_the_pilot_flies_to_its_goal_and_holds_it():
    cfg = PilotConfig(
        model=ModelKind.K,
        state_estimator=StateEstimatorKind.NONE,
        navigation=NavigationConfig(area=AreaConfig(north=(-5.0, 25.0)), goal=(20.0, -4.0)),
    )
    pilot = Pilot(cfg, rng=np.random.default_rng(0))
    a, b = paper_matrices()
    s = np.zeros(4)
    for n in range(320):
        u, rec = pilot.step(s)
        s = a @ s + b @ u
        if n == 160:
            pilot.set_goal((-2.0, 3.0))
    np.testing.assert_allclose(s[:2], [-2.0, 3.0], atol=1e-3)
    np.testing.assert_array_equal(rec.goal, [-2.0, 3.0])
    with pytest.raises(GoalOutsideArea, match="east 30 m"):
        pilot.set_goal((0.0, 30.0))
    np.testing.assert_array_equal(pilot.goal_ne_m, [-2.0, 3.0])  # the old goal stays
