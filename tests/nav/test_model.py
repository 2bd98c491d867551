"""Tests of companion.nav.model: field Jacobians, eq. 32-34, the swirl regulariser."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.errors import ConfigError, ShapeError
from companion.nav.model import (
    FDE_FAMILIES,
    PARAM_NAMES,
    SWIRL_CORE_RADIUS_M,
    Disturbance,
    DisturbanceKind,
    disturbance_state,
    field_accel,
    field_jacobian,
    paper_matrices,
    step_state,
)

K = DisturbanceKind


def random_params(kind: DisturbanceKind, rng: np.random.Generator) -> np.ndarray:
    """Parameters drawn as in the paper (Section 4.1.1)."""
    k = rng.uniform(-1.5, 1.5)
    if kind is K.CONSTANT:
        return np.array([k, rng.uniform(0, 2 * np.pi)])
    if kind is K.SWIRL:
        return np.array([k, rng.normal(0, 3), rng.normal(0, 3)])
    return np.array([k, rng.normal(0, 3), rng.normal(5, 1)])


def numeric_jacobian(kind: DisturbanceKind, p: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """Central differences ``(M, 2, P)``."""
    jac = np.empty((pos.shape[0], 2, p.size))
    for j in range(p.size):
        h = 1e-6 * max(1.0, abs(p[j]))
        up, dn = p.copy(), p.copy()
        up[j] += h
        dn[j] -= h
        jac[:, :, j] = (field_accel(kind, up, pos) - field_accel(kind, dn, pos)) / (2 * h)
    return jac


@pytest.mark.parametrize("kind", FDE_FAMILIES, ids=lambda k: k.value)
@pytest.mark.parametrize("seed", range(5))
def test_field_jacobian_matches_finite_differences(kind: DisturbanceKind, seed: int) -> None:
    rng = np.random.default_rng(seed)
    p = random_params(kind, rng)
    pos = rng.uniform(-10, 10, (50, 2))
    if kind is K.SWIRL:  # keep away from the core, where the field varies on the 1 mm scale
        pos = pos[np.hypot(pos[:, 0] - p[1], pos[:, 1] - p[2]) > 0.5]
    jac = field_jacobian(kind, p, pos)
    assert jac.shape == (pos.shape[0], 2, len(PARAM_NAMES[kind]))
    np.testing.assert_allclose(jac, numeric_jacobian(kind, p, pos), rtol=1e-6, atol=1e-8)


def test_field_jacobian_none_is_empty() -> None:
    pos = np.zeros((3, 2))
    assert field_jacobian(K.NONE, np.array([]), pos).shape == (3, 2, 0)
    np.testing.assert_array_equal(field_accel(K.NONE, np.array([]), pos), 0.0)


def test_fields_match_eq_2_to_4() -> None:
    x, y = 1.5, -2.0
    pos = np.array([[x, y]])
    k, alpha = 0.7, 2.1
    np.testing.assert_allclose(
        field_accel(K.CONSTANT, np.array([k, alpha]), pos),
        [[k * math.cos(alpha), k * math.sin(alpha)]],
    )
    y0, x0, w = 0.5, -1.0, 4.0
    np.testing.assert_allclose(
        field_accel(K.HCURRENT, np.array([k, y0, w]), pos),
        [[k * math.exp(-((y - y0) ** 2) / w**2), 0.0]],
    )
    np.testing.assert_allclose(
        field_accel(K.VCURRENT, np.array([k, x0, w]), pos),
        [[0.0, k * math.exp(-((x - x0) ** 2) / w**2)]],
    )
    r = math.hypot(x - x0, y - y0)
    np.testing.assert_allclose(
        field_accel(K.SWIRL, np.array([k, x0, y0]), pos),
        [[k * (y - y0) / r, -k * (x - x0) / r]],
        rtol=1e-6,
    )


def test_kind_may_be_given_by_name() -> None:
    # Regression: a plain string used to fall through to an all-zero Jacobian.
    rng = np.random.default_rng(3)
    pos = rng.uniform(-5, 5, (10, 2))
    p = np.array([1.0, 0.5, -0.5])
    np.testing.assert_array_equal(field_jacobian("swirl", p, pos), field_jacobian(K.SWIRL, p, pos))
    np.testing.assert_array_equal(field_accel("swirl", p, pos), field_accel(K.SWIRL, p, pos))
    with pytest.raises(ConfigError, match="unknown disturbance kind"):
        field_jacobian("vortex", p, pos)


def test_positions_must_be_m_by_2() -> None:
    with pytest.raises(ShapeError):
        field_accel(K.SWIRL, np.array([1.0, 0.0, 0.0]), np.zeros(2))
    with pytest.raises(ShapeError):
        field_jacobian(K.SWIRL, np.array([1.0, 0.0, 0.0]), np.zeros((3, 3)))


@pytest.mark.parametrize(("dt", "kf"), [(0.1, 0.5), (0.05, 1.3)])
def test_paper_matrices_equal_eq_34(dt: float, kf: float) -> None:
    a, b = paper_matrices(dt, kf)
    expected_a = np.array(
        [
            [1, 0, dt, 0],
            [0, 1, 0, dt],
            [0, 0, 1 - kf * dt, 0],
            [0, 0, 0, 1 - kf * dt],
        ]
    )
    expected_b = np.array([[0, 0], [0, 0], [dt, 0], [0, dt]])
    np.testing.assert_array_equal(a, expected_a)
    np.testing.assert_array_equal(b, expected_b)


def test_paper_matrices_defaults_are_the_papers() -> None:
    a, b = paper_matrices()
    np.testing.assert_array_equal(a, paper_matrices(0.1, 0.5)[0])
    np.testing.assert_array_equal(b, paper_matrices(0.1, 0.5)[1])


@pytest.mark.parametrize("dt", [0.0, -0.1, math.nan, math.inf])
def test_paper_matrices_reject_bad_dt(dt: float) -> None:
    with pytest.raises(ConfigError):
        paper_matrices(dt)


@pytest.mark.parametrize("seed", range(5))
def test_step_state_matches_eq_32(seed: int) -> None:
    rng = np.random.default_rng(seed)
    dt, kf = 0.1, 0.5
    a, b = paper_matrices(dt, kf)
    x, y, vx, vy = rng.uniform(-10, 10, 4)
    ax, ay = rng.uniform(-2, 2, 2)
    dx, dy = rng.uniform(-1.5, 1.5, 2)
    nxt = step_state(a, b, np.array([x, y, vx, vy]), np.array([ax, ay]), np.array([dx, dy]), dt)
    expected = [
        x + dt * vx,
        y + dt * vy,
        vx + dt * (ax + dx - kf * vx),
        vy + dt * (ay + dy - kf * vy),
    ]
    np.testing.assert_allclose(nxt, expected, rtol=1e-14, atol=1e-14)


def test_disturbance_state_is_eq_33() -> None:
    acc = np.array([[0.3, -0.2], [1.0, 2.0]])
    np.testing.assert_allclose(disturbance_state(acc, 0.1), [[0, 0, 0.03, -0.02], [0, 0, 0.1, 0.2]])


def test_swirl_regulariser_documented_behaviour() -> None:
    """``r = sqrt(|p - p0|^2 + eps^2)``: finite (zero) at the centre, relative change below
    1e-6 anywhere farther than 1 m from it, |field| = |k| r_true / r."""
    k, x0, y0 = -1.2, 0.7, -0.4
    p = np.array([k, x0, y0])
    at_centre = field_accel(K.SWIRL, p, np.array([[x0, y0]]))
    np.testing.assert_array_equal(at_centre, 0.0)
    assert np.all(np.isfinite(field_jacobian(K.SWIRL, p, np.array([[x0, y0]]))))
    # one millimetre off the centre the field is |k| / sqrt(2)
    near = field_accel(K.SWIRL, p, np.array([[x0 + SWIRL_CORE_RADIUS_M, y0]]))
    assert np.linalg.norm(near) == pytest.approx(abs(k) / math.sqrt(2), rel=1e-12)

    angles = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    for dist in (1.0, 3.0, 15.0):
        pos = np.column_stack([x0 + dist * np.cos(angles), y0 + dist * np.sin(angles)])
        a, b = pos[:, 0] - x0, pos[:, 1] - y0
        exact = k * np.column_stack([b, -a]) / np.hypot(a, b)[:, None]
        got = field_accel(K.SWIRL, p, pos)
        rel = np.linalg.norm(got - exact, axis=1) / np.linalg.norm(exact, axis=1)
        assert rel.max() < 1e-6
        # tangential: perpendicular to p - p0, and clockwise for k > 0
        np.testing.assert_allclose(np.einsum("mc,mc->m", got, pos - [x0, y0]), 0.0, atol=1e-12)


def test_disturbance_validation_and_round_trip() -> None:
    d = Disturbance.from_dict("hcurrent", {"k": 1.0, "y0": 2.0, "width": 5.0})
    assert d.kind is K.HCURRENT and d.as_dict() == {"k": 1.0, "y0": 2.0, "width": 5.0}
    np.testing.assert_allclose(d.accel(np.array([1.0, 2.0])), [1.0, 0.0])
    with pytest.raises(ConfigError):
        Disturbance(K.SWIRL, (1.0, 2.0))
    with pytest.raises(ConfigError):
        Disturbance(K.VCURRENT, (1.0, 2.0, 0.0))
    with pytest.raises(ConfigError):
        Disturbance(K.CONSTANT, (math.nan, 0.0))
