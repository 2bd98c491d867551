"""Compiled kernels of the trajectory fit (companion.nav.trajectory): the design matrix of the
output-error problem, its QR projection, the trajectory's sensitivities and the damped
Gauss-Newton step.

Why compiled: a trajectory update solves a few hundred small least-squares problems (a window of
at most 300 samples, 6-8 columns).  Written with numpy, each one cost some twenty array calls of
a few microseconds each, while its arithmetic is a few thousand flops: the update spent almost
all of its time in call overhead (docs/performance.md, "The trajectory update").  numba compiles
the recursions below to machine code once (cached on disk beside this file), and the kernels
release the GIL, so the worker's fits do not hold up the control step.

Layout (shared with companion.nav.trajectory): a window is a list of chained segments; segment j
has L_j observations and occupies rows ``offsets[j] : offsets[j + 1]`` (4 L_j rows) of the
design matrix, as [x positions, y positions, x velocities, y velocities], each of length L_j.
Time-indexed inputs of all segments are concatenated along their last axis (T = Σ L_j); the
last sample of each segment drives nothing.  Every response is the recursion of the model::

    v_0 = 0,  v_{n+1} = a v_n + w_n          (velocity, friction a per axis)
    p_0 = 0,  p_{n+1} = p_n + dt v_n          (position)

The field's unit shapes g(p; θ) (k = 1) are those of :func:`companion.nav.model.field_accel`,
and their θ-derivatives those of :func:`companion.nav.model.field_jacobian`, written again here
as scalar code; ``tests/nav/test_filters.py`` checks them against the numpy originals.

Size: one module on purpose.  The kernels share the row layout above and call one another
(numba compiles a kernel's callees with it); split up, a change of the layout would have to be
made in several files at once, as in :mod:`companion.nav.trajectory`.
"""

from __future__ import annotations

import math
import time

import numba
import numpy as np

from companion.nav.model import SWIRL_CORE_RADIUS_M, DisturbanceKind

__all__ = [
    "KIND_CODE",
    "design_transposed",
    "project_qr",
    "sensitivities_transposed",
    "kaufman_transposed",
    "damped_step",
    "project_at",
    "jacobian_at",
    "levenberg_marquardt",
    "grid_gains",
    "refine_grid",
    "ar_log_likelihood_at",
    "thrust_projected_rss",
    "warm_up",
    "is_warm",
    "release_compiler_pages",
    "cache_is_warm",
    "cache_dir",
    "kernel_names",
    "COLD_COMPILE_ESTIMATE_S",
]

#: The integer code of each family in the kernels.
KIND_CODE = {
    DisturbanceKind.NONE: 0,
    DisturbanceKind.CONSTANT: 1,
    DisturbanceKind.HCURRENT: 2,
    DisturbanceKind.VCURRENT: 3,
    DisturbanceKind.SWIRL: 4,
}
_HCURRENT, _VCURRENT, _SWIRL = 2, 3, 4
_EPS2 = SWIRL_CORE_RADIUS_M**2

_JIT = {"cache": True, "nogil": True, "nopython": True, "fastmath": {"reassoc", "contract"}}


@numba.jit(**_JIT)
def _shape(kind: int, th0: float, th1: float, x: float, y: float) -> tuple[float, float]:
    """Unit field (k = 1) at (x, y): a current's θ = (centre, width), a swirl's its centre."""
    if kind == _HCURRENT:
        return math.exp(-((y - th0) ** 2) / th1**2), 0.0
    if kind == _VCURRENT:
        return 0.0, math.exp(-((x - th0) ** 2) / th1**2)
    if kind == _SWIRL:
        a, b = x - th0, y - th1
        r = math.sqrt(a * a + b * b + _EPS2)
        return b / r, -a / r
    return 0.0, 0.0


@numba.jit(**_JIT)
def _shape_jacobian(
    kind: int, k: float, th0: float, th1: float, x: float, y: float
) -> tuple[float, float, float, float]:
    """∂(k g)/∂θ at (x, y): (∂x/∂θ0, ∂y/∂θ0, ∂x/∂θ1, ∂y/∂θ1)."""
    if kind == _HCURRENT or kind == _VCURRENT:
        dist = (y if kind == _HCURRENT else x) - th0
        kappa = math.exp(-(dist**2) / th1**2)
        d0 = k * kappa * 2.0 * dist / th1**2
        d1 = k * kappa * 2.0 * dist**2 / th1**3
        if kind == _HCURRENT:
            return d0, 0.0, d1, 0.0
        return 0.0, d0, 0.0, d1
    if kind == _SWIRL:
        a, b = x - th0, y - th1
        r2 = a * a + b * b + _EPS2
        r3 = r2 * math.sqrt(r2)
        return k * a * b / r3, k * (r2 - a * a) / r3, k * (b * b - r2) / r3, -k * a * b / r3
    return 0.0, 0.0, 0.0, 0.0


@numba.jit(**_JIT)
def _respond(
    out: np.ndarray, row: int, r0: int, n_len: int, a: float, dt: float, w: np.ndarray, t0: int,
    axis: int,
) -> None:
    """Position and velocity responses of one axis to inputs ``w[t0 : t0 + n_len]``, written to
    ``out[row]`` at that axis' position and velocity rows of the segment starting at ``r0``."""
    v = 0.0
    p = 0.0
    pos_row = r0 + axis * n_len
    vel_row = r0 + (2 + axis) * n_len
    for n in range(n_len):
        out[row, pos_row + n] = p
        out[row, vel_row + n] = v
        p += dt * v
        v = a * v + w[t0 + n]


@numba.jit(**_JIT)
def design_transposed(
    a_x: float,
    a_y: float,
    dt: float,
    lengths: np.ndarray,
    offsets: np.ndarray,
    inputs: np.ndarray,
    kind: int,
    th0: float,
    th1: float,
    pos: np.ndarray,
    field_col: int,
) -> np.ndarray:
    """The design matrix transposed, ``(4 n_seg + m, rows)``, at frictions ``a_x, a_y``.

    Columns: per segment its initial x, y positions and x, y velocities; then one per input
    column of ``inputs (m, 2, T)`` (axis 1: x, y).  For a current or a swirl (``kind``), input
    column ``field_col`` is replaced by ``dt`` times the unit field of shape (th0, th1) at the
    observed positions ``pos (T, 2)``."""
    n_seg = lengths.shape[0]
    m = inputs.shape[0]
    n_total = pos.shape[0]
    ct = np.zeros((4 * n_seg + m, offsets[n_seg]))
    w = inputs
    if kind >= _HCURRENT:
        w = inputs.copy()
        t_end = 0
        for j in range(n_seg):
            t_end += lengths[j]
            for t in range(t_end - lengths[j], t_end - 1):
                gx, gy = _shape(kind, th0, th1, pos[t, 0], pos[t, 1])
                w[field_col, 0, t] = dt * gx
                w[field_col, 1, t] = dt * gy
            w[field_col, 0, t_end - 1] = 0.0
            w[field_col, 1, t_end - 1] = 0.0
        assert t_end == n_total
    t0 = 0
    for j in range(n_seg):
        n_len = lengths[j]
        r0 = offsets[j]
        for n in range(n_len):
            ct[4 * j, r0 + n] = 1.0
            ct[4 * j + 1, r0 + n_len + n] = 1.0
        for axis in range(2):
            a = a_x if axis == 0 else a_y
            col = 4 * j + 2 + axis
            v = 1.0
            p = 0.0
            for n in range(n_len):
                ct[col, r0 + axis * n_len + n] = p
                ct[col, r0 + (2 + axis) * n_len + n] = v
                p += dt * v
                v *= a
        for c in range(m):
            for axis in range(2):
                a = a_x if axis == 0 else a_y
                _respond(ct, 4 * n_seg + c, r0, n_len, a, dt, w[c, axis], t0, axis)
        t0 += n_len
    return ct


@numba.jit(**_JIT)
def project_qr(ct: np.ndarray, y: np.ndarray, singular_tol: float):
    """Least squares of ``y (rows,)`` on the columns of ``ct.T`` (``ct (n, rows)``): QR by
    classical Gram-Schmidt with one re-orthogonalisation ("twice is enough"), column by column.

    Returns ``(rss, beta (n,), qt (n, rows), resid (rows,), ok)``; ``ok`` is False (rss inf)
    when the matrix is not finite or a diagonal entry of R is at most ``singular_tol`` times
    the largest (or 1)."""
    n, n_rows = ct.shape
    qt = np.zeros((n, n_rows))
    r = np.zeros((n, n))
    fail = (math.inf, np.zeros(n), qt, np.zeros(n_rows), False)
    for j in range(n):
        v = qt[j]  # orthogonalised in place, then normalised
        for k in range(n_rows):
            v[k] = ct[j, k]
            if not math.isfinite(v[k]):
                return fail
        for _pass in range(2):
            for i in range(j):
                h = 0.0
                for k in range(n_rows):
                    h += qt[i, k] * v[k]
                r[i, j] += h
                for k in range(n_rows):
                    v[k] -= h * qt[i, k]
        norm2 = 0.0
        for k in range(n_rows):
            norm2 += v[k] * v[k]
        if not norm2 > 0.0:
            return fail
        norm = math.sqrt(norm2)
        r[j, j] = norm
        for k in range(n_rows):
            v[k] /= norm
    dmax = 1.0
    for i in range(n):
        dmax = max(dmax, r[i, i])
    for i in range(n):
        if not r[i, i] > singular_tol * dmax:
            return fail
    qty = np.zeros(n)
    for i in range(n):
        for k in range(n_rows):
            qty[i] += qt[i, k] * y[k]
    beta = np.zeros(n)
    for i in range(n - 1, -1, -1):  # back substitution
        s = qty[i]
        for k in range(i + 1, n):
            s -= r[i, k] * beta[k]
        beta[i] = s / r[i, i]
    resid = y.copy()
    for i in range(n):  # row-wise sweeps over contiguous memory (they vectorise)
        for k in range(n_rows):
            resid[k] -= qty[i] * qt[i, k]
    rss = 0.0
    for k in range(n_rows):
        rss += resid[k] * resid[k]
    return rss, beta, qt, resid, True


@numba.jit(**_JIT)
def sensitivities_transposed(
    a_x: float,
    a_y: float,
    dt: float,
    lengths: np.ndarray,
    offsets: np.ndarray,
    fitted: np.ndarray,
    isotropic: bool,
    kind: int,
    k: float,
    th0: float,
    th1: float,
    pos: np.ndarray,
) -> np.ndarray:
    """∂(trajectory)/∂η transposed, ``(n_a + n_θ, rows)``, at the fitted trajectory
    ``fitted (rows,)`` with field magnitude ``k``.  A friction's input is the fitted velocity of
    its axis (both axes' when ``isotropic``); θ's is dt times ∂(k g)/∂θ along the observed
    positions ``pos (T, 2)`` (currents and swirls; no θ otherwise)."""
    n_seg = lengths.shape[0]
    n_a = 1 if isotropic else 2
    n_theta = 2 if kind >= _HCURRENT else 0
    out = np.zeros((n_a + n_theta, offsets[n_seg]))
    w = np.zeros((4, pos.shape[0]))  # (∂x/∂θ0, ∂y/∂θ0, ∂x/∂θ1, ∂y/∂θ1) per sample
    if n_theta:
        t_end = 0
        for j in range(n_seg):
            t_end += lengths[j]
            for t in range(t_end - lengths[j], t_end - 1):
                d = _shape_jacobian(kind, k, th0, th1, pos[t, 0], pos[t, 1])
                for e in range(4):
                    w[e, t] = dt * d[e]
    t0 = 0
    for j in range(n_seg):
        n_len = lengths[j]
        r0 = offsets[j]
        v_x = fitted[r0 + 2 * n_len : r0 + 3 * n_len]
        v_y = fitted[r0 + 3 * n_len : r0 + 4 * n_len]
        # a diagonal model's friction of one axis leaves the other axis' rows at zero
        _respond(out, 0, r0, n_len, a_x, dt, v_x, 0, 0)
        _respond(out, 0 if isotropic else 1, r0, n_len, a_y, dt, v_y, 0, 1)
        for e in range(n_theta):
            _respond(out, n_a + e, r0, n_len, a_x, dt, w[2 * e], t0, 0)
            _respond(out, n_a + e, r0, n_len, a_y, dt, w[2 * e + 1], t0, 1)
        t0 += n_len
    return out


@numba.jit(**_JIT)
def kaufman_transposed(qt: np.ndarray, d_t: np.ndarray) -> np.ndarray:
    """Kaufman's Jacobian of the projected residual, transposed ``(p, rows)``:
    ``−(I − Q Qᵀ) D`` from ``qt (n, rows)`` (Qᵀ) and the sensitivities ``d_t (p, rows)`` (Dᵀ)."""
    jt = -d_t.copy()
    for e in range(d_t.shape[0]):
        for i in range(qt.shape[0]):
            h = 0.0
            for k in range(qt.shape[1]):
                h += qt[i, k] * d_t[e, k]
            for k in range(qt.shape[1]):
                jt[e, k] += h * qt[i, k]
    return jt


@numba.jit(**_JIT)
def damped_step(jt: np.ndarray, resid: np.ndarray, mu: float):
    """Levenberg-Marquardt's step for residual ``resid (rows,)`` and Jacobian transposed
    ``jt (p, rows)``: solves ``(JᵀJ + μ diag(JᵀJ)) δ = −Jᵀr`` (Marquardt's scaling, the
    diagonal floored at 1e-12) by Cholesky.  Returns ``(δ (p,), ok)``; ``ok`` is False when
    the damped matrix is not positive definite."""
    p, n_rows = jt.shape
    m = np.zeros((p, p))
    grad = np.zeros(p)
    for i in range(p):
        for k in range(n_rows):
            grad[i] += jt[i, k] * resid[k]
        for j in range(i + 1):
            s = 0.0
            for k in range(n_rows):
                s += jt[i, k] * jt[j, k]
            m[i, j] = s
            m[j, i] = s
    for i in range(p):
        m[i, i] += mu * max(m[i, i], 1e-12)
    low = np.zeros((p, p))
    for i in range(p):
        for j in range(i + 1):
            s = m[i, j]
            for q in range(j):
                s -= low[i, q] * low[j, q]
            if i == j:
                if not s > 0.0:
                    return np.zeros(p), False
                low[i, i] = math.sqrt(s)
            else:
                low[i, j] = s / low[j, j]
    z = np.zeros(p)
    for i in range(p):
        s = -grad[i]
        for q in range(i):
            s -= low[i, q] * z[q]
        z[i] = s / low[i, i]
    step = np.zeros(p)
    for i in range(p - 1, -1, -1):
        s = z[i]
        for q in range(i + 1, p):
            s -= low[q, i] * step[q]
        step[i] = s / low[i, i]
    return step, True



@numba.jit(**_JIT)
def grid_gains(
    q0t: np.ndarray,
    r0: np.ndarray,
    a_x: float,
    a_y: float,
    dt: float,
    lengths: np.ndarray,
    offsets: np.ndarray,
    kind: int,
    thetas: np.ndarray,
    pos: np.ndarray,
) -> np.ndarray:
    """For each candidate shape ``thetas[g]`` ``(G, 2)``, the share of the residual ``r0``
    (left by the fixed columns, orthonormal rows ``q0t``) that its unit field's column explains:
    ``(pᵀ r0)² / ||p||²`` with p the column projected off ``q0t`` (0 when ||p||² ≤ 1e-12)."""
    n_seg = lengths.shape[0]
    n_rows = offsets[n_seg]
    n_fixed = q0t.shape[0]
    out = np.zeros(thetas.shape[0])
    col = np.zeros((1, n_rows))
    w = np.zeros((2, pos.shape[0]))
    h = np.zeros(n_fixed)
    proj = np.zeros(n_rows)
    for g in range(thetas.shape[0]):
        t_end = 0
        for j in range(n_seg):
            t_end += lengths[j]
            for t in range(t_end - lengths[j], t_end - 1):
                gx, gy = _shape(kind, thetas[g, 0], thetas[g, 1], pos[t, 0], pos[t, 1])
                w[0, t] = dt * gx
                w[1, t] = dt * gy
        t0 = 0
        for j in range(n_seg):
            _respond(col, 0, offsets[j], lengths[j], a_x, dt, w[0], t0, 0)
            _respond(col, 0, offsets[j], lengths[j], a_y, dt, w[1], t0, 1)
            t0 += lengths[j]
        c = col[0]
        for i in range(n_fixed):  # classical Gram-Schmidt: every h from the unprojected column
            s = 0.0
            for k in range(n_rows):
                s += q0t[i, k] * c[k]
            h[i] = s
        proj[:] = c  # row-wise sweeps over contiguous memory (they vectorise)
        for i in range(n_fixed):
            hi = h[i]
            for k in range(n_rows):
                proj[k] -= hi * q0t[i, k]
        norm2 = 0.0
        dot = 0.0
        for k in range(n_rows):
            norm2 += proj[k] * proj[k]
            dot += proj[k] * r0[k]
        out[g] = dot * dot / norm2 if norm2 > 1e-12 else 0.0
    return out


@numba.jit(**_JIT)
def _unpack(eta: np.ndarray, n_a: int, n_theta: int) -> tuple[float, float, float, float]:
    """η = (frictions..., θ...) as (a_x, a_y, θ0, θ1): one friction for both axes if n_a = 1."""
    a_x = eta[0]
    a_y = eta[0] if n_a == 1 else eta[1]
    if n_theta:
        return a_x, a_y, eta[n_a], eta[n_a + 1]
    return a_x, a_y, 0.0, 0.0


@numba.jit(**_JIT)
def project_at(eta, n_a, kind, dt, lengths, offsets, inputs, pos, field_col, y, singular_tol):
    """:func:`project_qr` of the design matrix at η (frictions then θ, as the fit orders them);
    returns ``(rss, beta, ct, qt, resid, ok)``."""
    n_theta = 2 if kind >= _HCURRENT else 0
    a_x, a_y, th0, th1 = _unpack(eta, n_a, n_theta)
    ct = design_transposed(a_x, a_y, dt, lengths, offsets, inputs, kind, th0, th1, pos, field_col)
    rss, beta, qt, resid, ok = project_qr(ct, y, singular_tol)
    return rss, beta, ct, qt, resid, ok


@numba.jit(**_JIT)
def jacobian_at(eta, beta, ct, qt, n_a, kind, dt, lengths, offsets, pos, col_field):
    """Kaufman's Jacobian transposed ``(len(η), rows)`` at η from :func:`project_at`'s result."""
    n_theta = 2 if kind >= _HCURRENT else 0
    a_x, a_y, th0, th1 = _unpack(eta, n_a, n_theta)
    k = beta[col_field] if n_theta else 0.0
    fitted = ct.T @ beta
    d_t = sensitivities_transposed(
        a_x, a_y, dt, lengths, offsets, fitted, n_a == 1, kind, k, th0, th1, pos
    )
    return kaufman_transposed(qt, d_t)


@numba.jit(**_JIT)
def levenberg_marquardt(
    eta0: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    max_iter: int,
    rel_tol: float,
    n_a: int,
    kind: int,
    dt: float,
    lengths: np.ndarray,
    offsets: np.ndarray,
    inputs: np.ndarray,
    pos: np.ndarray,
    field_col: int,
    col_field: int,
    y: np.ndarray,
    singular_tol: float,
):
    """Minimise the projected RSS over η in the box [lo, hi] (Levenberg-Marquardt with
    Marquardt's scaling and Kaufman's Jacobian); returns ``(η, rss, β, iterations)``.

    Stops when the Gauss-Newton step (inside the box) predicts a decrease below ``rel_tol``
    of the RSS, when a step lowers the RSS by less than that, when no step of 8 tries (μ × 4
    each) lowers it, or at ``max_iter`` iterations."""
    eta = np.minimum(np.maximum(eta0, lo), hi)
    rss, beta, ct, qt, resid, ok = project_at(
        eta, n_a, kind, dt, lengths, offsets, inputs, pos, field_col, y, singular_tol
    )
    if not ok:
        return eta, rss, beta, 0
    jt = jacobian_at(eta, beta, ct, qt, n_a, kind, dt, lengths, offsets, pos, col_field)
    mu = 1e-3
    it = 0
    decrease = 0.0
    while it < max_iter:
        # Converged when even the undamped (Gauss-Newton) step predicts a decrease below the
        # tolerance: ``-gᵀδ`` for ``JᵀJ δ = -g``, ``g = Jᵀr``.  Without this test the last
        # iteration spent 8 rejected tries (8 projections) on finding no lower RSS.
        gn_step, gn_ok = damped_step(jt, resid, 0.0)
        if gn_ok:
            predicted = 0.0
            for i in range(jt.shape[0]):
                g_i = 0.0
                for k in range(jt.shape[1]):
                    g_i += jt[i, k] * resid[k]
                predicted -= g_i * gn_step[i]
            inside = True  # the prediction holds only if the step stays in the box
            for i in range(eta.shape[0]):
                if not lo[i] <= eta[i] + gn_step[i] <= hi[i]:
                    inside = False
            if inside and predicted <= rel_tol * rss:
                break
        it += 1
        accepted = False
        for _try in range(8):
            step, solved = damped_step(jt, resid, mu)
            if not solved:
                mu *= 10.0
                continue
            cand = np.minimum(np.maximum(eta + step, lo), hi)
            rss_c, beta_c, ct_c, qt_c, resid_c, ok_c = project_at(
                cand, n_a, kind, dt, lengths, offsets, inputs, pos, field_col, y, singular_tol
            )
            if ok_c and rss_c < rss:
                decrease = rss - rss_c
                eta, rss, beta, resid = cand, rss_c, beta_c, resid_c
                jt = jacobian_at(
                    eta, beta, ct_c, qt_c, n_a, kind, dt, lengths, offsets, pos, col_field
                )
                mu = max(mu / 3.0, 1e-9)
                accepted = True
                break
            mu *= 4.0
        if not accepted or decrease <= rel_tol * (rss + decrease) or rss < 1e-28:
            break
    return eta, rss, beta, it


@numba.jit(**_JIT)
def refine_grid(
    a_eta: np.ndarray,
    thetas: np.ndarray,
    count: int,
    warm_eta: np.ndarray,
    warm_rss: float,
    warm_beta: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    max_iter: int,
    rel_tol: float,
    n_a: int,
    kind: int,
    dt: float,
    lengths: np.ndarray,
    offsets: np.ndarray,
    inputs: np.ndarray,
    pos: np.ndarray,
    field_col: int,
    col_field: int,
    y: np.ndarray,
    singular_tol: float,
):
    """A full update's cold starts of one varying-field family, in one call (one release of
    the GIL instead of one per kernel): rank the θ grid ``thetas (G, 2)`` at frictions
    ``a_eta`` (:func:`grid_gains` on the residual of the fixed columns), take the ``count``
    best at least 2.5 apart, and refine them by :func:`levenberg_marquardt` from
    ``clip((a_eta, θ), lo, hi)``.  ``warm_eta`` (empty: none) is the warm start's result with
    ``warm_rss`` and ``warm_beta``: then the grid's best is always refined (a warm start can
    sit in the basin an earlier, shorter window preferred) and the others only if they start
    lower.  Returns ``(η, rss, β, its iterations, all iterations)`` of the lowest: the warm
    one if none is lower (its iterations then -1), rss inf if nothing converged."""
    n_theta = 2
    n_eta = n_a + n_theta
    eta0 = np.empty(n_eta)
    eta0[:n_a] = a_eta
    eta0[n_a:] = thetas[0]
    a_x, a_y, th0, th1 = _unpack(eta0, n_a, n_theta)
    ct = design_transposed(a_x, a_y, dt, lengths, offsets, inputs, kind, th0, th1, pos, field_col)
    fixed_t = np.ascontiguousarray(ct[:col_field])
    _rss, _beta, q0t, r0, ok = project_qr(fixed_t, y, singular_tol)
    if ok:
        gain = grid_gains(q0t, r0, a_x, a_y, dt, lengths, offsets, kind, thetas, pos)
    else:  # the fits of this window will fail too; any spread of candidates will do
        gain = np.zeros(thetas.shape[0])
    order = np.argsort(-gain, kind="mergesort")  # stable: ties keep the grid's order
    chosen = np.empty(count, dtype=np.int64)
    n_chosen = 0
    for i in order:
        spaced = True
        for c in range(n_chosen):
            d0 = thetas[i, 0] - thetas[chosen[c], 0]
            d1 = thetas[i, 1] - thetas[chosen[c], 1]
            if not math.sqrt(d0 * d0 + d1 * d1) >= 2.5:
                spaced = False
                break
        if spaced:
            chosen[n_chosen] = i
            n_chosen += 1
            if n_chosen == count:
                break
    has_warm = warm_eta.shape[0] > 0
    best_eta, best_beta = warm_eta.copy(), warm_beta.copy()
    best_rss = warm_rss if has_warm else math.inf
    found = has_warm  # best_* hold a fit (the warm one, or a refined start)
    iterations = 0
    best_it = -1
    for rank in range(n_chosen):
        start = np.empty(n_eta)
        start[:n_a] = a_eta
        start[n_a:] = thetas[chosen[rank]]
        start = np.minimum(np.maximum(start, lo), hi)
        if rank > 0 and has_warm:
            rss0, _b, _c, _q, _r, ok0 = project_at(
                start, n_a, kind, dt, lengths, offsets, inputs, pos, field_col, y, singular_tol
            )
            if (rss0 if ok0 else math.inf) >= best_rss:
                continue
        eta, rss, beta, it = levenberg_marquardt(
            start, lo, hi, max_iter, rel_tol, n_a, kind, dt, lengths, offsets, inputs, pos,
            field_col, col_field, y, singular_tol,
        )
        iterations += it
        if math.isfinite(rss) and (not found or rss < best_rss):
            best_eta, best_rss, best_beta, best_it, found = eta, rss, beta, it, True
    return best_eta, best_rss, best_beta, best_it, iterations


@numba.jit(**_JIT)
def _remove_projections(q: np.ndarray, kept: int, v: np.ndarray) -> float:
    """``v`` less its projections on the orthonormal rows ``q[:kept]``, in place (one
    Gram-Schmidt pass); returns ``|v|^2`` after."""
    for p in range(kept):
        h = 0.0
        for k in range(v.shape[0]):
            h += q[p, k] * v[k]
        for k in range(v.shape[0]):
            v[k] -= h * q[p, k]
    norm2 = 0.0
    for k in range(v.shape[0]):
        norm2 += v[k] * v[k]
    return norm2


@numba.jit(**_JIT)
def ar_log_likelihood_at(
    residual: np.ndarray, lengths: np.ndarray, order: int, floor2: float
) -> float:
    """:func:`companion.nav.trajectory.ar_log_likelihood` compiled: ``-Σ_blocks n_b
    log(max(σ̂_b², floor2))`` of the residual ``(Σ 4 L_j,)`` in the fit's row layout, the
    AR(``order``) coefficients of each block (0: positions, 1: velocities) by least squares
    on the lagged values of every run longer than ``order``.  The regression is solved by
    Gram-Schmidt with one re-orthogonalisation, as :func:`project_qr`; a lag column whose
    orthogonal part is at most ``eps·n`` of its own norm is dropped (the scale of numpy's
    ``lstsq`` cut-off, ``rcond=None``, but relative to each column rather than to the largest
    singular value).  A residual that is not finite gives NaN (the caller refuses it)."""
    total = 0.0
    for kind in range(2):
        n = 0
        for j in range(lengths.shape[0]):
            if lengths[j] > order:
                n += 2 * (lengths[j] - order)
        if n == 0:
            continue
        y = np.empty(n)
        xt = np.empty((order, n))
        i = 0
        offset = 0
        for j in range(lengths.shape[0]):
            m = lengths[j]
            if m > order:
                for block in range(2 * kind, 2 * kind + 2):
                    start = offset + block * m
                    for t in range(start + order, start + m):
                        y[i] = residual[t]
                        for lag in range(order):
                            xt[lag, i] = residual[t - 1 - lag]
                        i += 1
            offset += 4 * m
        cut = 2.220446049250313e-16 * max(n, order)
        q = np.zeros((order, n))
        kept = 0
        for c in range(order):
            v = q[kept]
            v[:] = xt[c]
            norm0 = _remove_projections(q, 0, v)  # nothing removed: |column|^2
            _remove_projections(q, kept, v)
            norm2 = _remove_projections(q, kept, v)  # twice is enough
            if not (norm2 > 0.0 and norm2 > cut * cut * norm0):
                continue  # dependent (or zero): not a column of the fit
            v /= math.sqrt(norm2)
            kept += 1
        ss = _remove_projections(q, kept, y)
        total -= n * math.log(max(ss / n, floor2))
    return total


_warm = False

#: What a cold cache costs, for the companion's one line: measured with ``companion warm-up``
#: on the 2-core 2.0 GHz Xeon of docs/performance.md (25-30 s; a Raspberry Pi 4 takes longer).
COLD_COMPILE_ESTIMATE_S = 30.0


@numba.jit(**_JIT)
def _solve3_rss(
    a00: float, a01: float, a02: float, a11: float, a12: float, a22: float,
    b0: float, b1: float, b2: float, yy: float, ridge: float,
) -> float:
    """``yy - b^T x`` for ``(A + ridge tr(A) I) x = b``, A symmetric 3x3 (Cholesky)."""
    lam = ridge * (a00 + a11 + a22) + 1e-300
    a00, a11, a22 = a00 + lam, a11 + lam, a22 + lam
    l00 = math.sqrt(a00)
    l10, l20 = a01 / l00, a02 / l00
    d1 = a11 - l10 * l10
    if d1 <= 0.0:
        return yy
    l11 = math.sqrt(d1)
    l21 = (a12 - l20 * l10) / l11
    d2 = a22 - l20 * l20 - l21 * l21
    if d2 <= 0.0:
        return yy
    l22 = math.sqrt(d2)
    z0 = b0 / l00
    z1 = (b1 - l10 * z0) / l11
    z2 = (b2 - l20 * z0 - l21 * z1) / l22
    return yy - (z0 * z0 + z1 * z1 + z2 * z2)  # b^T A^-1 b = |L^-1 b|^2


@numba.jit(**_JIT)
def thrust_projected_rss(
    kind: int, thetas: np.ndarray, pos: np.ndarray, vel: np.ndarray, cos_psi: np.ndarray,
    sin_psi: np.ndarray, accel_body: np.ndarray, force_body: np.ndarray, ridge: float,
) -> np.ndarray:
    """:mod:`companion.nav.thrust`'s least RSS ``(G,)`` over ``(beta, d1, d2)`` per body axis,
    for the family ``kind``'s ``G`` parameter vectors ``thetas (G, P)`` (constant: north and
    east m/s; the others: k m/s and :func:`_shape`'s θ); ``pos``, ``vel`` ``(M, 2)`` NED,
    ``cos_psi``, ``sin_psi`` ``(M,)`` the headings', ``accel_body``, ``force_body`` ``(M, 2)``.
    Per axis the columns are ``(F, -r, -|r| r)`` of the velocity through the water r."""
    g_n, m = thetas.shape[0], pos.shape[0]
    out = np.empty(g_n)
    sff = np.zeros(2)
    sfy = np.zeros(2)
    syy = np.zeros(2)
    for n in range(m):
        for i in range(2):
            sff[i] += force_body[n, i] * force_body[n, i]
            sfy[i] += force_body[n, i] * accel_body[n, i]
            syy[i] += accel_body[n, i] * accel_body[n, i]
    for g in range(g_n):
        s = np.zeros((2, 7))  # per axis: fr, fq, rr, rq, qq, yr, yq
        for n in range(m):
            wx, wy = 0.0, 0.0
            if kind == 1:
                wx, wy = thetas[g, 0], thetas[g, 1]
            elif kind != 0:
                ux, uy = _shape(kind, thetas[g, 1], thetas[g, 2], pos[n, 0], pos[n, 1])
                wx, wy = thetas[g, 0] * ux, thetas[g, 0] * uy
            ex, ey = vel[n, 0] - wx, vel[n, 1] - wy
            c, sn = cos_psi[n], sin_psi[n]
            rel0, rel1 = c * ex + sn * ey, -sn * ex + c * ey
            for i in range(2):
                r = rel0 if i == 0 else rel1
                q = abs(r) * r
                f, y = force_body[n, i], accel_body[n, i]
                s[i, 0] += f * r
                s[i, 1] += f * q
                s[i, 2] += r * r
                s[i, 3] += r * q
                s[i, 4] += q * q
                s[i, 5] += y * r
                s[i, 6] += y * q
        total = 0.0
        for i in range(2):
            total += _solve3_rss(
                sff[i], -s[i, 0], -s[i, 1], s[i, 2], s[i, 3], s[i, 4],
                sfy[i], -s[i, 5], -s[i, 6], syy[i], ridge,
            )
        out[g] = max(total, 0.0)
    return out


def kernel_names() -> list[str]:
    """The public compiled kernels of this module (what :func:`warm_up` compiles or loads; the
    private ones are compiled into them)."""
    dispatcher = numba.core.dispatcher.Dispatcher
    return [name for name in __all__ if isinstance(globals().get(name), dispatcher)]


def cache_dir() -> str | None:
    """Where numba keeps this module's compiled kernels (``__pycache__`` beside this file, or
    ``NUMBA_CACHE_DIR``, or numba's user-wide fallback when that is not writable); None when
    numba's private cache API cannot be read."""
    try:
        return str(refine_grid._cache._cache_path)
    except Exception:  # noqa: BLE001 - numba's private API moved: nothing to show
        return None


def cache_is_warm() -> bool:
    """True when every kernel has an entry for the current source in the on-disk cache, so
    :func:`warm_up` loads (about a second) instead of compiling (tens of seconds).  Reads
    only the cache's index files; False when numba's cache layout cannot be read."""
    if _warm:
        return True
    try:
        for name in kernel_names():
            if not globals()[name]._cache._cache_file._load_index():  # {} if stale or absent
                return False
    except Exception:  # noqa: BLE001 - numba's private API moved: assume cold, say so
        return False
    return True


def is_warm() -> bool:
    """The kernels are loaded in this process (:func:`warm_up` has run)."""
    return _warm


def droppable_mappings(smaps: str, name: str) -> list[tuple[int, int, int]]:
    """``(start, end, resident kB)`` of the mappings of the file ``name`` in ``smaps`` (the
    text of /proc/PID/smaps) that ``madvise(MADV_DONTNEED)`` may drop without losing data: not
    writable and with no anonymous page (no copy-on-write copy, such as relocated data: those
    exist nowhere else).  A page of the file that the page cache holds dirty (the library was
    written minutes ago: a fresh install, before the kernel's writeback) is the file's own
    content and counts in ``Private_Dirty``, not in ``Anonymous``; dropping it is safe."""
    out: list[tuple[int, int, int]] = []
    current: tuple[int, int, int] | None = None  # start, end, resident kB
    for line in smaps.splitlines():
        parts = line.split()
        if not parts:
            continue
        if "-" in parts[0] and not parts[0].endswith(":"):
            current = None
            path = parts[5] if len(parts) > 5 else ""
            if name in path and "w" not in parts[1]:
                start, end = (int(x, 16) for x in parts[0].split("-"))
                current = (start, end, 0)
        elif current is not None and parts[0] == "Rss:":
            current = (current[0], current[1], int(parts[1]))
        elif current is not None and parts[0] == "Anonymous:":
            if int(parts[1]) == 0:
                out.append(current)
            current = None
    return out


def release_compiler_pages() -> float:
    """Drop this process's resident pages of LLVM's code once the kernels are loaded; returns
    the MB released (0 where it cannot: not Linux, no llvmlite mapping).

    The compiled kernels run without LLVM: numba's dispatcher and runtime are other libraries.
    ``libllvmlite.so`` is some 69 MB resident after a load (of the companion's 178 MB), touched
    by the JIT's initialisation and the linking of the cached code, then never again unless
    numba compiles a new signature.  ``madvise(MADV_DONTNEED)`` on its mappings that are not
    writable and hold no anonymous page (its code and read-only data: see
    :func:`droppable_mappings`) gives those pages back; should LLVM run again they fault back
    in from the file, with the same contents, so nothing can break, it is only slower the first
    time.  The relocated read-only data (copied on write) and the writable data are left
    alone."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        madvise = libc.madvise
        madvise.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
        with open("/proc/self/smaps", encoding="ascii", errors="replace") as f:
            smaps = f.read()
    except (OSError, AttributeError):
        return 0.0
    madv_dontneed = 4
    released_kb = 0
    for start, end, rss_kb in droppable_mappings(smaps, "libllvmlite"):
        if madvise(start, end - start, madv_dontneed) == 0:
            released_kb += rss_kb
    trim = getattr(libc, "malloc_trim", None)  # glibc: the loader's freed heap back, ~1.5 MB
    if trim is not None:
        trim(0)
    return released_kb / 1024.0


def warm_up() -> float:
    """Compile (or load from the on-disk cache) every kernel by running each once on a tiny
    window; returns the seconds it took (0 once done).  A cold compile takes some 25-30 s here
    and holds the GIL, a cached load about half a second.  The Pilot calls it on construction
    unless it is given a :class:`KernelGate` (the companion), which prepares them in the
    background; ``companion warm-up`` runs it ahead, after install."""
    global _warm
    if _warm:
        return 0.0
    t0 = time.perf_counter()
    lengths = np.array([5], dtype=np.int64)
    offsets = np.array([0, 20], dtype=np.int64)
    pos = np.linspace(-1.0, 1.0, 10).reshape(5, 2)
    inputs = np.ones((2, 2, 5))
    ct = design_transposed(0.9, 0.9, 0.1, lengths, offsets, inputs, _SWIRL, 0.5, 0.5, pos, 1)
    y = np.linspace(0.0, 1.0, 20)
    _rss, beta, qt, resid, _ok = project_qr(ct, y, 1e-10)
    d_t = sensitivities_transposed(
        0.9, 0.9, 0.1, lengths, offsets, ct.T @ beta, True, _SWIRL, 1.0, 0.5, 0.5, pos
    )
    damped_step(kaufman_transposed(qt, d_t), resid, 1e-3)
    grid_gains(qt[:4], resid, 0.9, 0.9, 0.1, lengths, offsets, _SWIRL, pos[:2], pos)
    refine_grid(
        np.array([0.9]), pos[:3].copy(), 2, np.empty(0), math.inf, np.empty(0),
        np.array([0.5, -9.0, -9.0]), np.array([1.0, 9.0, 9.0]), 2, 1e-6, 1, _SWIRL, 0.1,
        lengths, offsets, inputs, pos, 1, 5, y, 1e-10,
    )  # fmt: skip
    # the two the fit also calls from Python (trajectory._Problem.project / .jacobian), with
    # the types it passes: without them the first update loaded them, some 12 ms
    eta = np.array([0.9, 0.5, 0.5])
    _rss, beta, ct, qt, _resid, _ok = project_at(
        eta, 1, _SWIRL, 0.1, lengths, offsets, inputs, pos, 1, y, 1e-10
    )
    jacobian_at(eta, beta, ct, qt, 1, _SWIRL, 0.1, lengths, offsets, pos, 1)
    ar_log_likelihood_at(y, lengths, 2, 1e-12)
    for kind, n_theta in ((0, 0), (1, 2), (_SWIRL, 3)):
        thrust_projected_rss(
            kind, np.full((2, n_theta), 0.5), pos, pos, pos[:, 0], pos[:, 1], pos, pos, 1e-10
        )
    for n_a in (1, 2):
        eta = np.array([0.9] * n_a + [0.5, 0.5])
        levenberg_marquardt(
            eta, eta - 0.1, eta + 0.1, 2, 1e-6, n_a, _SWIRL, 0.1, lengths, offsets, inputs, pos,
            1, 2 + n_a, y, 1e-10,
        )
    _warm = True
    return time.perf_counter() - t0
