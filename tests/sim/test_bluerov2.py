"""The BlueROV2 Heavy plant: passivity, relative-velocity current, thrusters, allocation, speed."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from simbridge.errors import ScenarioError
from simbridge.sim.plants.bluerov2 import (
    ARDUSUB_VECTORED_FACTORS,
    BlueROV2Params,
    BlueROV2Plant,
    allocate_force,
    allocation_matrix,
    body_derivatives,
    ideal_force_from_accel,
    mix_throttle,
    rotation_2d,
)

P = BlueROV2Params()
ZERO2 = np.zeros(2)


def _run(plant: BlueROV2Plant, throttle, water=ZERO2, seconds=60.0, dt=0.1) -> None:
    for _ in range(round(seconds / dt)):
        plant.step(np.asarray(throttle, dtype=float), np.asarray(water, dtype=float), dt)


@settings(max_examples=15, deadline=None)
@given(
    st.floats(-2.0, 2.0),
    st.floats(-2.0, 2.0),
    st.floats(-3.0, 3.0),
    st.floats(-math.pi, math.pi),
)
def test_kinetic_energy_never_grows_without_thrust_or_current(u, v, r, psi):
    vel = rotation_2d(psi) @ np.array([u, v])
    plant = BlueROV2Plant(P, state_ned=np.array([0.0, 0.0, *vel]), psi_rad=psi, r_rad_s=r)
    energy = plant.kinetic_energy_j()
    for _ in range(60):
        plant.step(np.zeros(3), ZERO2, 0.1)
        new = plant.kinetic_energy_j()
        assert new <= energy * (1 + 1e-12) + 1e-15
        energy = new


def test_energy_balance_matches_the_dissipation():
    """d/dt (1/2 nu^T M nu) = -nu^T D(nu) nu: the Coriolis terms do no work."""
    nu = np.array([0.7, -0.4, 1.3])
    nu_dot = body_derivatives(nu, ZERO2, np.zeros(3), P)
    power = nu @ P.mass_matrix @ nu_dot
    u, v, r = nu
    dissipation = (
        (P.x_u_n_s_m + P.x_uu_n_s2_m2 * abs(u)) * u * u
        + (P.y_v_n_s_m + P.y_vv_n_s2_m2 * abs(v)) * v * v
        + (P.n_r_n_m_s + P.n_rr_n_m_s2 * abs(r)) * r * r
    )
    assert power == pytest.approx(-dissipation, rel=1e-12)


def test_vehicle_at_rest_drifts_towards_the_current():
    water = np.array([0.3, -0.2])
    plant = BlueROV2Plant(P, state_ned=np.zeros(4), psi_rad=0.4)
    speeds = []
    for _ in range(100):
        plant.step(np.zeros(3), water, 0.1)
        speeds.append(float(np.hypot(*plant.state_ned[2:])))
    assert all(b >= a - 1e-12 for a, b in zip(speeds, speeds[1:], strict=False))
    _run(plant, np.zeros(3), water, seconds=50.0)
    assert np.allclose(plant.state_ned[2:], water, atol=0.01)


def test_drifting_with_the_water_is_an_equilibrium_even_when_turning():
    water = np.array([0.5, 0.2])
    plant = BlueROV2Plant(P, state_ned=np.array([0.0, 0.0, *water]), r_rad_s=0.8)
    plant.step(np.zeros(3), water, 0.1)
    assert np.allclose(plant.state_ned[2:], water, atol=1e-9)


def test_thrust_never_exceeds_t200_limits_and_reaches_them():
    plant = BlueROV2Plant(P, state_ned=np.zeros(4))
    for _ in range(30):
        plant.step(np.array([1.0, 0.0, 0.0]), ZERO2, 0.1)
        t = plant.thrust_n
        assert np.all(t <= P.thrust_forward_max_n + 1e-9)
        assert np.all(t >= -P.thrust_reverse_max_n - 1e-9)
    fwd, rev = P.thrust_forward_max_n, P.thrust_reverse_max_n
    assert np.allclose(plant.thrust_n, [-rev, -rev, fwd, fwd], rtol=1e-6)


def test_thruster_lag_is_first_order_with_its_time_constant():
    plant = BlueROV2Plant(P, state_ned=np.zeros(4))
    plant.step(np.array([1.0, 0.0, 0.0]), ZERO2, P.thruster_time_constant_s)
    expected = (1 - math.exp(-1.0)) * plant.thrust_command_n
    assert np.allclose(plant.thrust_n, expected, rtol=1e-6)


def test_mixing_follows_ardusub_factors_and_normalises():
    assert np.array_equal(mix_throttle(np.array([1.0, 0.0, 0.0])), ARDUSUB_VECTORED_FACTORS[:, 0])
    out = mix_throttle(np.array([1.0, 1.0, 1.0]))
    assert np.max(np.abs(out)) == pytest.approx(1.0)
    assert np.allclose(out, ARDUSUB_VECTORED_FACTORS.sum(axis=1) / 3.0)
    # each axis's throttle produces force on that axis only
    b = allocation_matrix(P)
    for axis in range(3):
        thr = np.zeros(3)
        thr[axis] = 0.5
        tau = b @ (mix_throttle(thr) * P.thrust_reverse_max_n)
        assert np.allclose(np.delete(tau, axis), 0.0, atol=1e-12) and tau[axis] > 0


def test_allocation_reproduces_a_feasible_demand():
    tau = np.array([40.0, -25.0, 3.0])
    thrust = allocate_force(tau, P)
    assert np.allclose(allocation_matrix(P) @ thrust, tau, atol=1e-9)
    assert np.all(thrust <= P.thrust_forward_max_n) and np.all(thrust >= -P.thrust_reverse_max_n)


def test_allocation_scales_an_infeasible_demand_keeping_its_direction():
    tau = np.array([500.0, 200.0, 10.0])
    thrust = allocate_force(tau, P)
    got = allocation_matrix(P) @ thrust
    assert np.allclose(got / np.linalg.norm(got), tau / np.linalg.norm(tau), atol=1e-9)
    limit = np.where(thrust >= 0, P.thrust_forward_max_n, P.thrust_reverse_max_n)
    assert np.max(np.abs(thrust) / limit) == pytest.approx(1.0)


def _terminal_speed(total_force_n: float, lin: float, quad: float) -> float:
    return (-lin + math.sqrt(lin * lin + 4 * quad * total_force_n)) / (2 * quad)


def test_top_speed_at_full_surge_and_sway_throttle():
    per_axis = 2 * (P.thrust_forward_max_n + P.thrust_reverse_max_n) * math.sqrt(0.5)
    surge = BlueROV2Plant(P, state_ned=np.zeros(4))
    _run(surge, [1.0, 0.0, 0.0], seconds=40.0)
    u_max = _terminal_speed(per_axis, P.x_u_n_s_m, P.x_uu_n_s2_m2)
    assert surge.nu[0] == pytest.approx(u_max, rel=1e-4)
    assert abs(surge.nu[1]) < 1e-9 and abs(surge.nu[2]) < 1e-9
    sway = BlueROV2Plant(P, state_ned=np.zeros(4))
    _run(sway, [0.0, 1.0, 0.0], seconds=40.0)
    v_max = _terminal_speed(per_axis, P.y_v_n_s_m, P.y_vv_n_s2_m2)
    assert sway.nu[1] == pytest.approx(v_max, rel=1e-3)
    assert 0.85 < u_max < 0.95 and 0.72 < v_max < 0.82  # the figures docs/ quotes


def test_ned_velocity_is_body_velocity_rotated():
    plant = BlueROV2Plant(P, state_ned=np.array([1.0, 2.0, 0.3, 0.4]), psi_rad=1.0)
    assert np.allclose(plant.state_ned, [1.0, 2.0, 0.3, 0.4])
    assert np.allclose(rotation_2d(1.0) @ plant.nu[:2], [0.3, 0.4])


def test_substeps_make_dt_accurate():
    a = BlueROV2Plant(P, state_ned=np.array([0.0, 0.0, 0.5, 0.0]), r_rad_s=0.5)
    b = BlueROV2Plant(P, state_ned=np.array([0.0, 0.0, 0.5, 0.0]), r_rad_s=0.5)
    a.step(np.array([0.3, -0.2, 0.1]), np.array([0.2, 0.0]), 0.1)
    for _ in range(10):
        b.step(np.array([0.3, -0.2, 0.1]), np.array([0.2, 0.0]), 0.01)
    assert np.allclose(a.state_ned, b.state_ned, atol=1e-12)


def test_ideal_force_rotates_the_acceleration_into_body_axes():
    tau = ideal_force_from_accel(np.array([1.0, 0.0]), math.pi / 2, 0.0, P, math.pi / 2)
    assert tau[0] == pytest.approx(0.0, abs=1e-12)
    assert tau[1] == pytest.approx(-(P.mass_kg + P.y_vdot_kg))
    assert tau[2] == pytest.approx(0.0)
    turn = ideal_force_from_accel(ZERO2, 0.0, 0.0, P, 0.5)
    assert turn[2] > 0  # turn towards a target to starboard (clockwise, NED)


def test_ideal_autopilot_holds_heading_and_accelerates():
    plant = BlueROV2Plant(P, state_ned=np.zeros(4), psi_rad=0.6)
    for _ in range(150):
        tau = ideal_force_from_accel(np.array([0.1, 0.0]), plant.psi_rad, plant.nu[2], P, 0.0)
        plant.step_force(tau, ZERO2, 0.1)
    assert abs(plant.psi_rad) < 0.02
    # drag is not compensated: the vehicle settles where M a = (X_u + X_uu |u|) u
    force = (P.mass_kg + P.x_udot_kg) * 0.1
    assert plant.state_ned[2] == pytest.approx(
        _terminal_speed(force, P.x_u_n_s_m, P.x_uu_n_s2_m2), rel=0.01
    )
    assert abs(plant.state_ned[3]) < 0.02  # what is left of the turn from 0.6 rad


@pytest.mark.parametrize(
    "field, value",
    [("mass_kg", -1.0), ("iz_kg_m2", 0.0), ("x_uu_n_s2_m2", -5.0), ("thruster_angle_rad", 2.0)],
)
def test_params_are_validated_naming_the_field(field, value):
    with pytest.raises(ScenarioError, match=field):
        BlueROV2Params(**{field: value})


def test_bad_inputs_are_rejected():
    plant = BlueROV2Plant(P, state_ned=np.zeros(4))
    with pytest.raises(ValueError, match="throttle"):
        plant.step(np.zeros(2), ZERO2, 0.1)
    with pytest.raises(ValueError, match="dt_s"):
        plant.step(np.zeros(3), ZERO2, 0.0)
    with pytest.raises(ValueError, match="water"):
        plant.step(np.zeros(3), np.array([np.nan, 0.0]), 0.1)


def test_motor_output_is_the_command_as_ardusub_outputs_it():
    # the plant's thrust command read back as the [-1, 1] motor outputs it came from
    from simbridge.sim.plants.bluerov2 import thrust_from_motor_output

    plant = BlueROV2Plant(P, state_ned=np.zeros(4))
    np.testing.assert_array_equal(plant.motor_output, np.zeros(4))
    throttle = np.array([0.6, -0.3, 0.2])
    plant.step(throttle, ZERO2, 0.1)
    np.testing.assert_allclose(plant.motor_output, mix_throttle(throttle), atol=1e-12)
    np.testing.assert_allclose(
        thrust_from_motor_output(plant.motor_output, P), plant.thrust_command_n, atol=1e-12
    )
