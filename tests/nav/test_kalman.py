"""Kalman filter: free functions against the class, closed forms, PSD covariance (property)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.nav.kalman import KalmanFilter, kf_predict, kf_update, kf_update_direct
from companion.nav.model import paper_matrices


def test_scalar_update_matches_closed_form():
    x, p = np.array([0.0]), np.array([[4.0]])
    z, h, r = np.array([2.0]), np.eye(1), np.array([[1.0]])
    x1, p1 = kf_update(x, p, z, h, r)
    assert np.isclose(x1[0], 4.0 / 5.0 * 2.0)
    assert np.isclose(p1[0, 0], 4.0 * 1.0 / 5.0)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), scale=st.floats(1e-6, 1e3))
def test_the_direct_update_equals_the_general_one_with_h_identity(seed, scale):
    rng = np.random.default_rng(seed)
    m = rng.normal(size=(4, 4))
    p = scale * (m @ m.T + 1e-3 * np.eye(4))
    r = np.diag(rng.uniform(1e-4, 1.0, 4))
    x, z = rng.normal(size=4), rng.normal(size=4)
    x1, p1 = kf_update_direct(x, p, z, r)
    x2, p2 = kf_update(x, p, z, np.eye(4), r)
    np.testing.assert_allclose(x1, x2, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(p1, p2, rtol=1e-9, atol=1e-12 * scale)
    assert np.array_equal(p1, p1.T)


def test_class_agrees_with_free_functions():
    a, b = paper_matrices()
    q, r, p0 = np.eye(4) * 1e-3, np.eye(4) * 1e-2, np.eye(4)
    kf = KalmanFilter(q=q, r=r, p0=p0)
    rng = np.random.default_rng(0)
    z0 = rng.normal(size=4)
    kf.step(z0, a, b, np.zeros(2))
    x, p = z0.copy(), p0.copy()
    for _ in range(20):
        u, z = rng.normal(size=2), rng.normal(size=4)
        kf.step(z, a, b, u)
        x, p = kf_predict(x, p, a, b, u, q)
        x, p = kf_update(x, p, z, np.eye(4), r)
    np.testing.assert_allclose(kf.x, x)
    np.testing.assert_allclose(kf.p, p)


def test_filter_reduces_noise_on_the_true_model():
    a, b = paper_matrices()
    rng = np.random.default_rng(1)
    kf = KalmanFilter(q=np.eye(4) * 1e-8, r=np.eye(4) * 0.01, p0=np.eye(4))
    s = np.array([5.0, -3.0, 0.5, 0.2])
    err_raw, err_kf = [], []
    for _ in range(300):
        u = rng.uniform(-2, 2, size=2)
        s = a @ s + b @ u
        z = s + rng.normal(0, 0.1, size=4)
        est = kf.step(z, a, b, u)
        err_raw.append(np.sum((z - s) ** 2))
        err_kf.append(np.sum((est - s) ** 2))
    assert np.mean(err_kf[100:]) < 0.3 * np.mean(err_raw[100:])


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    q_scale=st.floats(1e-9, 10.0),
    r_scale=st.floats(1e-9, 10.0),
    steps=st.integers(1, 40),
)
def test_covariance_stays_symmetric_positive_semidefinite(seed, q_scale, r_scale, steps):
    rng = np.random.default_rng(seed)
    a = np.eye(4) + rng.normal(0, 0.3, size=(4, 4))  # arbitrary, possibly unstable model
    b = rng.normal(size=(4, 2))
    kf = KalmanFilter(q=np.eye(4) * q_scale, r=np.eye(4) * r_scale, p0=np.eye(4))
    kf.reset(rng.normal(size=4))
    for _ in range(steps):
        kf.step(rng.normal(size=4), a, b, rng.normal(size=2))
        assert np.array_equal(kf.p, kf.p.T)
        assert np.linalg.eigvalsh(kf.p).min() >= -1e-9 * max(1.0, np.abs(kf.p).max())


def test_covariance_can_follow_a_fixed_transition():
    """The authors' KF: the state follows the model given, P the fixed (true) A."""
    a_true, b = paper_matrices(0.1, 0.5)
    a_est = a_true.copy()
    a_est[2, 2] = 0.8
    x, p, u, q = np.ones(4), np.eye(4), np.zeros(2), 0.01 * np.eye(4)
    x1, p1 = kf_predict(x, p, a_est, b, u, q, covariance_a=a_true)
    np.testing.assert_allclose(x1, a_est @ x)
    np.testing.assert_allclose(p1, a_true @ p @ a_true.T + q)
    kf = KalmanFilter(q=q, r=0.1 * np.eye(4), p0=np.eye(4))
    kf.covariance_a = a_true
    kf.reset(np.zeros(4))
    kf.step(np.zeros(4), a_est, b, u)
    ref = KalmanFilter(q=q, r=0.1 * np.eye(4), p0=np.eye(4))
    ref.reset(np.zeros(4))
    ref.step(np.zeros(4), a_true, b, u)
    np.testing.assert_allclose(kf.p, ref.p)
