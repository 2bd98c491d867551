"""Joint (variable projection) fit of A, B and the field: gradients and exact recovery."""

from __future__ import annotations

import numpy as np
import pytest

from companion.nav.disturbance import FdeOptions
from companion.nav.identification import least_squares_ab
from companion.nav.joint import (
    joint_fit,
    joint_objective_and_gradient,
    project_out,
    projection_basis,
    velocity_targets,
)
from companion.nav.model import Disturbance, DisturbanceKind, disturbance_state, paper_matrices

CASES = {
    DisturbanceKind.CONSTANT: (1.0, 2.2),
    DisturbanceKind.HCURRENT: (1.2, 1.5, 5.0),
    DisturbanceKind.VCURRENT: (-1.2, -2.0, 4.5),
    DisturbanceKind.SWIRL: (1.2, 2.0, -3.0),
}


def _trajectory(kind, params, m=120, seed=0):
    """A short trajectory: random controls near a start point, then a straight approach."""
    rng = np.random.default_rng(seed)
    a, b = paper_matrices()
    field = Disturbance(kind, params)
    s = np.array([8.0, -5.0, 0.0, 0.5])
    rows = []
    for n in range(m):
        u = rng.uniform(-2, 2, 2) if n < 20 else np.clip(-0.4 * s[:2] - 1.0 * s[2:], -2, 2)
        s_next = a @ s + b @ u + disturbance_state(field.accel(s[:2]), 0.1)[0]
        rows.append((s, u, s_next))
        s = s_next
    s, u, s_next = (np.array(x) for x in zip(*rows, strict=True))
    return a, b, s, u, s_next


@pytest.mark.parametrize("kind", [k for k in CASES if k is not DisturbanceKind.CONSTANT])
def test_projected_gradient_matches_finite_differences(kind):
    _a, _b, s, u, s_next = _trajectory(kind, CASES[kind])
    x, y = velocity_targets(s, u, s_next, 0.1)
    q = projection_basis(x)
    y_t = project_out(q, y)
    p = np.array(CASES[kind]) * 0.8 + 0.3
    f0, g = joint_objective_and_gradient(kind, p, s[:, :2], y_t, q)
    h = 1e-6
    fd = [
        (joint_objective_and_gradient(kind, p + h * e, s[:, :2], y_t, q)[0]
         - joint_objective_and_gradient(kind, p - h * e, s[:, :2], y_t, q)[0]) / (2 * h)
        for e in np.eye(len(p))
    ]
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-6 * max(1.0, f0))


@pytest.mark.parametrize("kind", list(CASES))
def test_joint_fit_recovers_field_and_model_exactly(kind):
    a, b, s, u, s_next = _trajectory(kind, CASES[kind])
    # Starting points as the Pilot gives them: a perturbed guess of every family.
    starts = {k: [tuple(np.array(v) * 0.7 + 0.2)] for k, v in CASES.items()}
    est = joint_fit(s, u, s_next, 0.1, starts=starts, options=FdeOptions(max_iter=200))
    assert est.found and est.selected.kind is kind
    np.testing.assert_allclose(est.selected.params, CASES[kind], rtol=1e-4, atol=1e-6)
    d = disturbance_state(est.selected.disturbance.accel(s[:, :2]), 0.1)
    ls = least_squares_ab(s, u, s_next, disturbance_state=d)
    np.testing.assert_allclose(ls.a, a, atol=1e-6)
    np.testing.assert_allclose(ls.b, b, atol=1e-6)


def test_joint_constant_is_exact_where_alternation_is_biased():
    truth = CASES[DisturbanceKind.CONSTANT]
    a, b, s, u, s_next = _trajectory(DisturbanceKind.CONSTANT, truth, m=40)
    est = joint_fit(s, u, s_next, 0.1, starts={}, options=FdeOptions(),
                    families=(DisturbanceKind.CONSTANT,))
    np.testing.assert_allclose(est.selected.params, CASES[DisturbanceKind.CONSTANT], atol=1e-9)
    # The paper's first pass (eq 19, then eq 22 residuals) gets the field's direction wrong here.
    first = least_squares_ab(s, u, s_next)
    resid = (s_next - s @ first.a.T - u @ first.b.T)[:, 2:] / 0.1
    alpha = np.arctan2(resid[:, 1].sum(), resid[:, 0].sum()) % (2 * np.pi)
    assert abs(alpha - 2.2) > 0.5


def test_too_few_samples_is_a_result():
    _a, _b, s, u, s_next = _trajectory(DisturbanceKind.SWIRL, CASES[DisturbanceKind.SWIRL], m=5)
    est = joint_fit(s, u, s_next, 0.1, starts={}, options=FdeOptions())
    assert not est.found and "few" in est.reason
