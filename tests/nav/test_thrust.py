"""companion.nav.thrust: the thrusters' force, the drag equation's fit, the selection."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.errors import ConfigError
from companion.nav import filters
from companion.nav.model import DisturbanceKind as K
from companion.nav.model import field_accel
from companion.nav.thrust import (
    ThrusterSpec,
    ThrustOptions,
    body_force_n,
    lagged_force,
    motor_outputs,
    select_kind,
    thrust_statistics,
)

FAMILIES = (K.SWIRL, K.HCURRENT, K.VCURRENT, K.CONSTANT)


def _water_reference(kind: K, theta: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """The family's water velocity ``(M, 2)``: model.field_accel's shapes (the constant
    family's parameters are north and east m/s)."""
    if kind is K.NONE:
        return np.zeros_like(pos)
    if kind is K.CONSTANT:
        return np.broadcast_to(theta[:2], pos.shape)
    return field_accel(kind, theta, pos)


def _rss_reference(kind, theta, pos, vel, psi, accel_body, force_body) -> float:
    """Least squares of ``accel_i = beta_i F_i - d1_i r_i - d2_i |r_i| r_i`` per body axis."""
    rel_ned = vel - _water_reference(kind, theta, pos)
    c, s = np.cos(psi), np.sin(psi)
    rel = np.column_stack([c * rel_ned[:, 0] + s * rel_ned[:, 1],
                           -s * rel_ned[:, 0] + c * rel_ned[:, 1]])  # fmt: skip
    total = 0.0
    for i in range(2):
        r = rel[:, i]
        x = np.column_stack([force_body[:, i], -r, -np.abs(r) * r])
        coef, *_ = np.linalg.lstsq(x, accel_body[:, i], rcond=None)
        total += float(np.sum((accel_body[:, i] - x @ coef) ** 2))
    return total


def _simulate(water_kind=K.NONE, theta=(), m=250, noise=0.002, seed=0, lag_s=0.1):
    """A vehicle that obeys the module's equation: per body axis beta F - d1 r - d2 |r| r
    with a first-order thruster lag, a slowly turning heading, piecewise-constant thrust."""
    rng = np.random.default_rng(seed)
    dt = 0.1
    beta, d1, d2 = np.array([1 / 20.0, 1 / 21.0]), np.array([0.7, 0.3]), np.array([7.0, 10.0])
    theta = np.asarray(theta, dtype=float)
    pos, vel = np.array([3.0, -2.0]), np.zeros(2)
    cmd = np.zeros(2)
    force_applied = np.zeros(2)
    phi = math.exp(-dt / lag_s)
    states, nexts, forces, headings = [], [], [], []
    for n in range(m):
        if n % 15 == 0:
            cmd = rng.uniform(-60.0, 60.0, 2)
        psi = 0.3 + 0.4 * math.sin(0.02 * n)
        force_applied = phi * force_applied + (1 - phi) * cmd
        rel_ned = vel - _water_reference(water_kind, theta, pos[None])[0]
        c, s = math.cos(psi), math.sin(psi)
        rel = np.array([c * rel_ned[0] + s * rel_ned[1], -s * rel_ned[0] + c * rel_ned[1]])
        acc_body = beta * force_applied - d1 * rel - d2 * np.abs(rel) * rel
        acc = np.array([c * acc_body[0] - s * acc_body[1], s * acc_body[0] + c * acc_body[1]])
        state = np.r_[pos, vel]
        vel = vel + dt * acc + rng.normal(0.0, noise, 2)
        pos = pos + dt * vel
        states.append(state)
        nexts.append(np.r_[pos, vel])
        forces.append(cmd.copy())
        headings.append(psi)
    return np.array(states), np.array(nexts), np.array(forces), np.array(headings), dt


# --------------------------------------------------------------------------- the thrust


def test_motor_outputs_invert_calc_thrust_to_pwm():
    assert motor_outputs(np.array([1500, 1900, 1100, 1700])).tolist() == [0.0, 1.0, -1.0, 0.5]
    assert motor_outputs(np.array([2000, 1000, 1500, 1500])).tolist() == [1.0, -1.0, 0.0, 0.0]


def test_body_force_is_the_vectored_frames_allocation_in_the_simulator():
    """Against simbridge's own transcription of AP_Motors6DOF's vectored frame and its T200
    limits: equal up to the pulse width's 1 µs step (2.5e-3 of full thrust per motor)."""
    from simbridge.sim.ardusub.motors import motor_pwm_us
    from simbridge.sim.plants.bluerov2 import (
        BlueROV2Params,
        allocation_matrix,
        thrust_from_motor_output,
    )

    params = BlueROV2Params()
    rng = np.random.default_rng(3)
    for out in rng.uniform(-1.0, 1.0, (20, 4)):
        pwm = np.array([motor_pwm_us(float(v)) for v in out], dtype=float)
        want = allocation_matrix(params)[:2] @ thrust_from_motor_output(out, params)
        got = body_force_n(pwm, ThrusterSpec())
        assert np.allclose(got, want, atol=4 * 2.5e-3 * params.thrust_forward_max_n)


def test_one_motor_pushes_along_its_45_degree_direction():
    spec = ThrusterSpec()
    f = body_force_n(np.array([1900.0, 1500.0, 1500.0, 1500.0]), spec)
    # motor 1 (front right): forward factor -1, lateral +1 (AP_Motors6DOF SUB_FRAME_VECTORED)
    assert f == pytest.approx(spec.forward_max_n * np.array([-1.0, 1.0]) / math.sqrt(2))
    r = body_force_n(np.array([1100.0, 1500.0, 1500.0, 1500.0]), spec)
    assert r == pytest.approx(-spec.reverse_max_n * np.array([-1.0, 1.0]) / math.sqrt(2))


def test_lagged_force_is_the_first_order_recursion():
    f = np.array([[1.0, 0.0], [1.0, 2.0], [0.0, 2.0]])
    assert np.array_equal(lagged_force(f, 0.1, 0.0), f)
    phi = math.exp(-0.1 / 0.2)
    w, want = f[0].copy(), []
    for row in f:
        w = phi * w + (1 - phi) * row
        want.append(w.copy())
    assert np.allclose(lagged_force(f, 0.1, 0.2), want)


# --------------------------------------------------------------------------- the fit


@pytest.mark.parametrize("kind", [K.NONE, K.CONSTANT, K.HCURRENT, K.VCURRENT, K.SWIRL])
def test_compiled_rss_is_the_least_squares_of_the_drag_equation(kind):
    rng = np.random.default_rng(11)
    m = 40
    pos = rng.uniform(-5.0, 5.0, (m, 2))
    vel = rng.uniform(-0.8, 0.8, (m, 2))
    psi = rng.uniform(-math.pi, math.pi, m)
    accel = rng.normal(0.0, 0.3, (m, 2))
    force = rng.normal(0.0, 30.0, (m, 2))
    n_theta = {K.NONE: 0, K.CONSTANT: 2}.get(kind, 3)
    thetas = np.column_stack([rng.uniform(-0.5, 0.5, 4), rng.uniform(-3, 3, (4, 2))])
    thetas = thetas[:, :n_theta].copy()
    if kind in (K.HCURRENT, K.VCURRENT):
        thetas[:, 2] = rng.uniform(1.0, 4.0, 4)  # widths
    got = filters.thrust_projected_rss(
        filters.KIND_CODE[kind], np.ascontiguousarray(thetas), pos, vel, np.cos(psi),
        np.sin(psi), accel, force, 1e-12,
    )  # fmt: skip
    want = [_rss_reference(kind, th, pos, vel, psi, accel, force) for th in thetas]
    assert np.allclose(got, want, rtol=1e-6)


def test_a_constant_current_in_data_from_the_model_is_found():
    s, s1, f, psi, dt = _simulate(K.CONSTANT, (0.3, -0.2), seed=1)
    stats, _lag = thrust_statistics(s, s1, f, psi, dt, FAMILIES, ThrustOptions())
    assert stats[K.CONSTANT] > 200
    assert select_kind(stats, ThrustOptions()) is K.CONSTANT


def test_a_swirl_in_data_from_the_model_is_found():
    s, s1, f, psi, dt = _simulate(K.SWIRL, (0.4, 1.0, 0.5), seed=2)
    stats, _lag = thrust_statistics(s, s1, f, psi, dt, FAMILIES, ThrustOptions())
    assert select_kind(stats, ThrustOptions()) is K.SWIRL


@pytest.mark.parametrize("seed", range(4))
def test_still_water_stays_below_the_threshold(seed):
    s, s1, f, psi, dt = _simulate(K.NONE, seed=10 + seed)
    stats, lag = thrust_statistics(s, s1, f, psi, dt, FAMILIES, ThrustOptions())
    assert lag == pytest.approx(0.1)  # the simulated thrusters' lag, chosen from the grid
    assert all(v >= -1e-6 for v in stats.values())  # nested models: never worse than none
    assert max(stats.values()) < ThrustOptions().threshold
    assert select_kind(stats, ThrustOptions()) is K.NONE


def test_statistics_name_bad_shapes_and_non_finite_values():
    s, s1, f, psi, dt = _simulate(m=20)
    with pytest.raises(ValueError, match=r"force \(M, 2\).*\(20, 4\), \(20, 4\), \(19, 2\)"):
        thrust_statistics(s, s1, f[1:], psi, dt, FAMILIES, ThrustOptions())
    f = f.copy()
    f[3, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        thrust_statistics(s, s1, f, psi, dt, FAMILIES, ThrustOptions())


# --------------------------------------------------------------------------- the selection


def test_selection_needs_the_threshold_and_the_margin_over_the_constant():
    opts = ThrustOptions(threshold=30.0, simpler_margin=4.0)
    assert select_kind({K.SWIRL: 29.0, K.CONSTANT: 10.0}, opts) is K.NONE
    assert select_kind({K.SWIRL: 40.0, K.CONSTANT: 37.0}, opts) is K.CONSTANT
    assert select_kind({K.SWIRL: 42.0, K.CONSTANT: 37.0}, opts) is K.SWIRL
    assert select_kind({K.HCURRENT: 31.0}, opts) is K.HCURRENT  # no constant family given


@pytest.mark.parametrize(
    ("cls", "kwargs", "message"),
    [
        (ThrustOptions, {"threshold": -1.0}, "threshold: expected a number >= 0"),
        (ThrustOptions, {"lags_s": (0.1, -0.2)}, "lags_s: expected numbers >= 0"),
        (ThrustOptions, {"lags_s": ()}, "lags_s: expected numbers >= 0"),
        (ThrustOptions, {"min_samples": 5}, "min_samples: expected an integer >= 10"),
        (ThrusterSpec, {"forward_max_n": 0.0}, "forward_max_n: expected a number > 0"),
        (ThrusterSpec, {"angle_deg": 90.0}, r"angle_deg: expected a number in \(0, 90\)"),
    ],
)
def test_settings_name_what_is_wrong(cls, kwargs, message):
    with pytest.raises(ConfigError, match=message):
        cls(**kwargs)


def test_the_config_file_reaches_the_settings(tmp_path):
    from companion.nav.config import load_pilot_config

    path = tmp_path / "c.yaml"
    path.write_text("trajectory:\n  thrust: {enabled: false, threshold: 50}\n"
                    "thrusters: {forward_max_n: 40}\n")  # fmt: skip
    cfg = load_pilot_config(path)
    assert cfg.trajectory.thrust.enabled is False and cfg.trajectory.thrust.threshold == 50.0
    assert cfg.thrusters.forward_max_n == 40.0
    path.write_text("trajectory:\n  thrust: {treshold: 50}\n")
    with pytest.raises(ConfigError, match=r"trajectory\.thrust\.treshold: unknown key"):
        load_pilot_config(path)
