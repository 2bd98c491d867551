"""companion.nav.filters: the compiled kernels against plain numpy references."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import lfilter

from companion.nav import filters
from companion.nav.model import DisturbanceKind as K
from companion.nav.model import field_accel, field_jacobian

DT = 0.1
SHAPES = [(K.HCURRENT, (-0.5, 3.0)), (K.VCURRENT, (1.5, 4.0)), (K.SWIRL, (0.5, -1.5))]


def _window(lengths: tuple[int, ...], seed: int = 0):
    rng = np.random.default_rng(seed)
    total = sum(lengths)
    pos = rng.uniform(-6.0, 6.0, size=(total, 2))
    offsets = np.cumsum([0, *(4 * n for n in lengths)]).astype(np.int64)
    return np.asarray(lengths, dtype=np.int64), offsets, pos, rng


def _reference_response(w: np.ndarray, a: float) -> tuple[np.ndarray, np.ndarray]:
    """v_{n+1} = a v_n + w_n and p_{n+1} = p_n + dt v_n from zero, by scipy's lfilter."""
    v = lfilter([0.0, 1.0], [1.0, -a], w)
    p = np.r_[0.0, DT * np.cumsum(v[:-1])]
    return p, v


@pytest.mark.parametrize(("kind", "theta"), SHAPES)
def test_the_design_matrix_matches_a_numpy_reference(kind, theta):
    """Two segments, distinct frictions per axis, one gain and one field column."""
    lengths, offsets, pos, rng = _window((23, 17))
    total = int(lengths.sum())
    inputs = np.zeros((2, 2, total))
    inputs[0] = rng.normal(size=(2, total))
    a_x, a_y = 0.93, 0.97
    code = filters.KIND_CODE[kind]
    ct = filters.design_transposed(a_x, a_y, DT, lengths, offsets, inputs, code, *theta, pos, 1)
    assert ct.shape == (4 * 2 + 2, offsets[-1])
    field = DT * field_accel(kind, np.r_[1.0, theta], pos)  # (T, 2)
    t0 = 0
    for j, n_len in enumerate(lengths):
        rows = ct[:, offsets[j] : offsets[j + 1]].reshape(ct.shape[0], 4, n_len)
        np.testing.assert_array_equal(rows[4 * j, 0], 1.0)
        np.testing.assert_array_equal(rows[4 * j + 1, 1], 1.0)
        for axis, a in enumerate((a_x, a_y)):
            np.testing.assert_allclose(rows[4 * j + 2 + axis, 2 + axis], a ** np.arange(n_len))
            w_gain = np.r_[inputs[0, axis, t0 : t0 + n_len - 1], 0.0]
            w_field = np.r_[field[t0 : t0 + n_len - 1, axis], 0.0]
            for col, w in ((8, w_gain), (9, w_field)):
                p, v = _reference_response(w, a)
                np.testing.assert_allclose(rows[col, axis], p, rtol=1e-12, atol=1e-14)
                np.testing.assert_allclose(rows[col, 2 + axis], v, rtol=1e-12, atol=1e-14)
        # the other segment's columns are zero on this segment's rows
        other = [c for c in range(8) if c // 4 != j]
        assert not rows[other].any()
        t0 += n_len


@pytest.mark.parametrize(("kind", "theta"), SHAPES)
def test_field_shapes_and_derivatives_match_the_model(kind, theta):
    """The kernels' unit field and θ-derivatives are companion.nav.model's, via the
    sensitivity of a trajectory driven by the field alone (friction rows aside)."""
    lengths, offsets, pos, _rng = _window((31,), seed=3)
    k = 1.3
    code = filters.KIND_CODE[kind]
    fitted = np.zeros(int(offsets[-1]))
    d_t = filters.sensitivities_transposed(
        0.95, 0.95, DT, lengths, offsets, fitted, True, code, k, *theta, pos
    )
    jac = DT * field_jacobian(kind, np.r_[k, theta], pos)[:, :, 1:]  # (T, 2, 2)
    n_len = int(lengths[0])
    for e in range(2):
        rows = d_t[1 + e].reshape(4, n_len)
        for axis in (0, 1):
            p, v = _reference_response(np.r_[jac[:-1, axis, e], 0.0], 0.95)
            np.testing.assert_allclose(rows[axis], p, rtol=1e-12, atol=1e-14)
            np.testing.assert_allclose(rows[2 + axis], v, rtol=1e-12, atol=1e-14)
    np.testing.assert_array_equal(d_t[0], 0.0)  # zero fitted velocity: no friction response


def test_the_projection_matches_numpy_least_squares():
    rng = np.random.default_rng(1)
    c = rng.normal(size=(120, 6)) * np.array([1.0, 10.0, 0.1, 3.0, 1e3, 1e-2])
    y = rng.normal(size=120)
    rss, beta, qt, resid, ok = filters.project_qr(np.ascontiguousarray(c.T), y, 1e-10)
    assert ok
    ref, ref_rss, *_ = np.linalg.lstsq(c, y, rcond=None)
    np.testing.assert_allclose(beta, ref, rtol=1e-9)
    assert rss == pytest.approx(float(ref_rss[0]), rel=1e-10)
    np.testing.assert_allclose(qt @ qt.T, np.eye(6), atol=1e-12)
    np.testing.assert_allclose(resid, y - c @ ref, atol=1e-10)


def test_a_singular_or_non_finite_design_is_refused():
    rng = np.random.default_rng(2)
    c = rng.normal(size=(50, 3))
    c[:, 2] = c[:, 0] - 2.0 * c[:, 1]
    y = rng.normal(size=50)
    assert filters.project_qr(np.ascontiguousarray(c.T), y, 1e-10)[4] is False
    c[:, 2] = rng.normal(size=50)
    c[7, 1] = np.nan
    rss, *_rest, ok = filters.project_qr(np.ascontiguousarray(c.T), y, 1e-10)
    assert ok is False and rss == np.inf


def test_kaufman_jacobian_and_the_damped_step_match_numpy():
    rng = np.random.default_rng(4)
    c = rng.normal(size=(80, 5))
    d = rng.normal(size=(80, 3))
    resid = rng.normal(size=80)
    q, _r = np.linalg.qr(c)
    jt = filters.kaufman_transposed(np.ascontiguousarray(q.T), np.ascontiguousarray(d.T))
    jac = -(d - q @ (q.T @ d))
    np.testing.assert_allclose(jt.T, jac, atol=1e-12)
    mu = 0.3
    step, ok = filters.damped_step(np.ascontiguousarray(jac.T), resid, mu)
    jtj = jac.T @ jac
    ref = np.linalg.solve(jtj + mu * np.diag(np.diag(jtj)), -jac.T @ resid)
    assert ok
    np.testing.assert_allclose(step, ref, rtol=1e-10)
    zero = np.zeros((2, 80))
    assert filters.damped_step(zero, resid, 0.0)[1] is False


def test_levenberg_marquardt_restarted_at_its_minimum_takes_no_iteration():
    """The Gauss-Newton prediction stops the loop at once at a minimum (before, the last
    iteration spent 8 rejected tries there), and the minimum itself is the one found."""
    lengths, offsets, pos, rng = _window((60,), seed=5)
    inputs = np.zeros((2, 2, 60))
    inputs[0] = rng.normal(size=(2, 60))
    inputs[0][:, -1] = 0.0
    eta_true = np.array([0.95, 0.5, -1.5])
    ct = filters.design_transposed(0.95, 0.95, DT, lengths, offsets, inputs, 4, 0.5, -1.5, pos, 1)
    beta_true = np.array([1.0, -2.0, 0.3, 0.1, 0.8, 1.2])
    y = ct.T @ beta_true + 0.01 * rng.normal(size=ct.shape[1])
    lo, hi = np.array([0.5, -20.0, -20.0]), np.array([1.0, 20.0, 20.0])
    args = (1, 4, DT, lengths, offsets, inputs, pos, 1, 5, y, 1e-10)
    eta, rss, _beta, it = filters.levenberg_marquardt(eta_true + 0.05, lo, hi, 50, 1e-9, *args)
    assert 0 < it < 50
    np.testing.assert_allclose(eta, eta_true, atol=0.05)
    eta2, rss2, _beta2, it2 = filters.levenberg_marquardt(eta, lo, hi, 50, 1e-9, *args)
    assert it2 == 0
    assert rss2 == rss
    np.testing.assert_array_equal(eta2, eta)


def _reference_refine(a_eta, thetas, count, warm, lo, hi, args):
    """refine_grid written out with the single kernels, as the Python loop was."""
    n_a, kind, dt, lengths, offsets, inputs, pos, field_col, col_field, y, tol = args
    eta0 = np.r_[a_eta, thetas[0]]
    ct = filters.design_transposed(
        eta0[0], eta0[0], dt, lengths, offsets, inputs, kind, eta0[1], eta0[2], pos, field_col
    )
    _rss, _beta, q0t, r0, ok = filters.project_qr(np.ascontiguousarray(ct[:col_field]), y, tol)
    assert ok
    gain = filters.grid_gains(q0t, r0, eta0[0], eta0[0], dt, lengths, offsets, kind, thetas, pos)
    chosen: list[int] = []
    for i in np.argsort(-gain, kind="stable"):
        if all(np.linalg.norm(thetas[i] - thetas[c]) >= 2.5 for c in chosen):
            chosen.append(int(i))
            if len(chosen) == count:
                break
    best = warm
    for rank, i in enumerate(chosen):
        start = np.clip(np.r_[a_eta, thetas[i]], lo, hi)
        if rank > 0 and warm is not None:
            rss0 = filters.project_at(start, *args[:8], y, tol)[0]
            if rss0 >= best[1]:
                continue
        cand = filters.levenberg_marquardt(start, lo, hi, 30, 1e-9, *args)
        if np.isfinite(cand[1]) and (best is None or cand[1] < best[1]):
            best = cand
    return best


@pytest.mark.parametrize("warm_start", [False, True])
def test_refine_grid_equals_ranking_and_refining_candidate_by_candidate(warm_start):
    lengths, offsets, pos, rng = _window((80,), seed=6)
    inputs = np.zeros((2, 2, 80))
    inputs[0] = rng.normal(size=(2, 80))
    inputs[0][:, -1] = 0.0
    ct = filters.design_transposed(0.95, 0.95, DT, lengths, offsets, inputs, 4, 1.0, -2.0, pos, 1)
    y = ct.T @ np.array([1.0, -2.0, 0.3, 0.1, 0.8, 1.2]) + 0.05 * rng.normal(size=ct.shape[1])
    lo, hi = np.array([0.5, -20.0, -20.0]), np.array([1.0, 20.0, 20.0])
    args = (1, 4, DT, lengths, offsets, inputs, pos, 1, 5, y, 1e-10)
    gx, gy = np.meshgrid(np.linspace(-8, 8, 9), np.linspace(-8, 8, 9), indexing="ij")
    thetas = np.ascontiguousarray(np.column_stack([gx.ravel(), gy.ravel()]))
    warm = None
    if warm_start:  # a warm fit stuck away from the truth
        warm = filters.levenberg_marquardt(np.array([0.9, 6.0, 6.0]), lo, hi, 3, 1e-9, *args)
    ref = _reference_refine(np.array([0.94]), thetas, 3, warm, lo, hi, args)
    empty = np.empty(0)
    w_eta, w_rss, w_beta = (empty, np.inf, empty) if warm is None else warm[:3]
    eta, rss, beta, best_it, total = filters.refine_grid(
        np.array([0.94]), thetas, 3, w_eta, w_rss, w_beta, lo, hi, 30, 1e-9, *args
    )
    assert rss == ref[1] and np.isfinite(rss)
    np.testing.assert_array_equal(eta, ref[0])
    np.testing.assert_array_equal(beta, ref[2])
    assert best_it == ref[3] and total >= best_it > 0
    np.testing.assert_allclose(eta[1:], [1.0, -2.0], atol=0.3)


def _ar_reference(residual: np.ndarray, lengths: list[int], order: int, floor2: float) -> float:
    """The numpy original of ``ar_log_likelihood_at`` (gathers and ``lstsq``, to 2026-12-21)."""
    total = 0.0
    for kind in (0, 1):
        targets, offset = [], 0
        for n in lengths:
            if n > order:
                for block in (2 * kind, 2 * kind + 1):
                    targets.append(np.arange(offset + block * n + order, offset + (block + 1) * n))
            offset += 4 * n
        if not targets:
            continue
        target = np.concatenate(targets)
        y = residual[target]
        if order:
            x = residual[target[:, None] - np.arange(1, order + 1)[None, :]]
            y = y - x @ np.linalg.lstsq(x, y, rcond=None)[0]
        total -= y.size * np.log(max(float(y @ y) / y.size, floor2))
    return float(total)


def _wander(n_rows: int, rng: np.random.Generator) -> np.ndarray:
    e = rng.standard_normal(n_rows)
    x = np.zeros(n_rows)
    for t in range(2, n_rows):
        x[t] = 1.9 * x[t - 1] - 0.92 * x[t - 2] + e[t]  # slow: its lags are nearly collinear
    return x


@pytest.mark.parametrize("order", [0, 1, 2, 3])
@pytest.mark.parametrize("lengths", [(40,), (23, 17, 3), (2, 60), (1,)])
def test_the_ar_likelihood_matches_lstsq(order, lengths):
    """White and slowly wandering residuals, several segments (one too short for its runs)."""
    rng = np.random.default_rng(11)
    rows = 4 * sum(lengths)
    for r in (rng.standard_normal(rows), 1e-3 * _wander(rows, rng)):
        got = filters.ar_log_likelihood_at(r, np.asarray(lengths, dtype=np.int64), order, 1e-12)
        want = _ar_reference(r, list(lengths), order, 1e-12)
        # the same least squares by another factorisation: both within a few eps of the exact
        # residual sum of squares, and the log takes its relative error; × n rows for the sum
        assert got == pytest.approx(want, rel=1e-9, abs=1e-9)


def test_the_ar_likelihood_of_a_zero_or_constant_residual_is_the_floor():
    """Every lag column zero (dropped, not divided by) or every target predicted exactly: the
    innovation variance is the floor, as numpy's minimum-norm lstsq gives."""
    lengths = np.array([10], dtype=np.int64)
    n_fit = 2 * (10 - 2) * 2  # positions and velocities, two axes each
    for r in (np.zeros(40), np.ones(40)):
        got = filters.ar_log_likelihood_at(r, lengths, 2, 1e-12)
        assert got == pytest.approx(-n_fit * np.log(1e-12), rel=1e-12)
        assert _ar_reference(r, [10], 2, 1e-12) == pytest.approx(got, rel=1e-9)


def test_exactly_dependent_lags_are_dropped_not_divided_by():
    """Per block a geometric run c^t (c 0.93 for positions, 0.97 for velocities) with only its
    last value moved: the two lag columns are exactly dependent, yet the residual is above the
    floor. Dropping the dependent column gives lstsq's answer; keeping it (no cut-off) does
    not (found by a reviewer's mutation of the kernel)."""
    n = 40
    t = np.arange(n, dtype=float)
    r = np.concatenate([0.93**t, 0.93**t, 0.97**t, 0.97**t])
    for b in range(4):
        r[(b + 1) * n - 1] += 0.01
    lengths = np.array([n], dtype=np.int64)
    got = filters.ar_log_likelihood_at(r, lengths, 2, 1e-12)
    assert got == pytest.approx(_ar_reference(r, [n], 2, 1e-12), rel=1e-9)


def test_a_residual_that_is_not_finite_is_refused():
    from companion.nav.trajectory import ar_log_likelihood

    r = np.ones(40)
    r[7] = np.nan
    with pytest.raises(np.linalg.LinAlgError, match="not finite"):
        ar_log_likelihood(r, [10])
