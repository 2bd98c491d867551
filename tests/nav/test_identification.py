"""Least squares (eq. 19, 21) and the sample window."""

from __future__ import annotations

import numpy as np
import pytest

from companion.errors import ShapeError
from companion.nav.identification import SampleWindow, least_squares_ab
from companion.nav.model import Disturbance, DisturbanceKind, disturbance_state, paper_matrices


def _samples(rng, m, disturbance=None, dt=0.1):
    a, b = paper_matrices(dt, 0.5)
    s = rng.uniform(-10, 10, size=(m, 4))
    u = rng.uniform(-2, 2, size=(m, 2))
    s_next = s @ a.T + u @ b.T
    d_state = np.zeros_like(s)
    if disturbance is not None:
        d_state = disturbance_state(disturbance.accel(s[:, :2]), dt)
        s_next = s_next + d_state
    return a, b, s, u, s_next, d_state


def test_eq19_recovers_a_b_exactly_without_disturbance():
    a, b, s, u, s_next, _ = _samples(np.random.default_rng(0), 50)
    res = least_squares_ab(s, u, s_next)
    assert res.found
    np.testing.assert_allclose(res.a, a, atol=1e-12)
    np.testing.assert_allclose(res.b, b, atol=1e-12)


def test_eq21_recovers_a_b_exactly_with_known_disturbance():
    swirl = Disturbance(DisturbanceKind.SWIRL, (1.2, 2.0, -3.0))
    a, b, s, u, s_next, d = _samples(np.random.default_rng(1), 80, swirl)
    biased = least_squares_ab(s, u, s_next)
    assert biased.found and np.abs(biased.a - a).max() > 1e-3  # eq 19 absorbs the field
    res = least_squares_ab(s, u, s_next, disturbance_state=d)
    np.testing.assert_allclose(res.a, a, atol=1e-12)
    np.testing.assert_allclose(res.b, b, atol=1e-12)


def test_zero_threshold_sets_small_entries_to_zero():
    rng = np.random.default_rng(2)
    a, b, s, u, s_next, _ = _samples(rng, 200)
    noisy = s_next + rng.normal(0, 1e-4, size=s_next.shape)
    res = least_squares_ab(s, u, noisy, zero_threshold=0.01)
    structural_zeros = a == 0
    assert np.all(res.a[structural_zeros] == 0.0)
    assert np.all(res.b[b == 0] == 0.0)


def test_too_few_samples_and_ill_conditioning_are_results_not_exceptions():
    a, b, s, u, s_next, _ = _samples(np.random.default_rng(3), 5)
    res = least_squares_ab(s, u, s_next)
    assert not res.found and "samples" in res.reason
    s = np.repeat(s[:1], 20, axis=0)
    u = np.repeat(u[:1], 20, axis=0)
    res = least_squares_ab(s, u, np.repeat(s_next[:1], 20, axis=0))
    assert not res.found and "ill-conditioned" in res.reason
    ridge = least_squares_ab(s, u, np.repeat(s_next[:1], 20, axis=0), ridge=1.0, max_condition=1e12)
    assert ridge.found


def test_non_finite_samples_rejected_and_bad_shapes_raise():
    a, b, s, u, s_next, _ = _samples(np.random.default_rng(4), 20)
    s_next[3, 1] = np.nan
    assert not least_squares_ab(s, u, s_next).found
    with pytest.raises(ShapeError, match="state"):
        least_squares_ab(s[:, :3], u, s_next)


def test_sample_window_keeps_the_last_capacity_in_order():
    w = SampleWindow(3)
    for k in range(5):
        w.append(np.full(4, k), np.full(2, k), np.full(4, k + 1))
    s, u, s_next = w.arrays()
    assert len(w) == 3
    np.testing.assert_array_equal(s[:, 0], [2, 3, 4])
    np.testing.assert_array_equal(s_next[:, 0], [3, 4, 5])
    s2, _, _ = w.arrays(last=2)
    np.testing.assert_array_equal(s2[:, 0], [3, 4])
