"""Reference solvers for a :class:`companion.nav.mpc.DenseQP` (tests and
``benchmarks/mpc_timing.py``).

Each takes the exported condensed QP ``min 1/2 z'Pz + c'z  s.t. h_l <= Gz <= h_u, x_l <= z <= x_u``
and returns the minimiser ``z`` (``qp.plan_u(z)`` / ``qp.u0(z)`` map it back to inputs), or raises
:class:`BaselineError` when the solver does not report success.

* :func:`solve_daqp`: DAQP, a dual active-set solver (exact once the active set is found).
* :func:`solve_osqp`: OSQP (ADMM), tolerance 1e-5 plus solution polishing (see its docstring).
* :func:`solve_slsqp`: ``scipy.optimize.minimize(method="SLSQP")``, the tool of the paper
  (Section 2.4), set up fairly: analytic gradient ``Pz + c``, constant analytic constraint
  Jacobian, the input box and slack signs passed as ``bounds`` (not as constraints), only the
  finite constraint rows, the objective scaled to O(1) curvature (SLSQP's line search and its
  absolute ``ftol`` are scale sensitive: unscaled, most of these QPs fail), a start inside the
  bounds (``x0`` defaults to zero; a warm start may be passed).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.linalg import solve_triangular
from scipy.optimize import minimize

from companion.nav.mpc import DenseQP
from simbridge.errors import SimbridgeError

__all__ = ["BaselineError", "solve_daqp", "solve_osqp", "solve_slsqp"]

#: DAQP's representation of an absent bound.
_DAQP_INF = 1e30


class BaselineError(SimbridgeError, RuntimeError):
    """A reference solver did not solve the QP; the message names the solver and its status."""


def solve_daqp(qp: DenseQP, *, primal_tol: float = 1e-9) -> np.ndarray:
    """Solve ``qp`` with DAQP (``exitflag == 1`` required)."""
    import daqp  # test extra; imported lazily so the module loads without it

    bu = np.concatenate([qp.x_u, qp.h_u])
    bl = np.concatenate([qp.x_l, qp.h_l])
    bu = np.where(np.isfinite(bu), bu, _DAQP_INF)
    bl = np.where(np.isfinite(bl), bl, -_DAQP_INF)
    # DAQP needs writable buffers; the exported arrays are read-only.
    h = np.array(qp.P, dtype=float, order="C")
    f = np.array(qp.c, dtype=float)
    g = np.array(qp.G, dtype=float, order="C")
    x, _fval, exitflag, _info = daqp.solve(h, f, g, bu, bl, primal_tol=primal_tol)
    if exitflag != 1:
        raise BaselineError(f"DAQP failed with exitflag {exitflag}")
    return np.asarray(x, dtype=float)


def solve_osqp(
    qp: DenseQP,
    *,
    eps: float = 1e-5,
    max_iter: int = 200_000,
    require_polish: bool = False,
) -> np.ndarray:
    """Solve ``qp`` with OSQP at tolerance ``eps`` (absolute and relative), then polish.

    ADMM converges slowly on these QPs (large exact-penalty weights on the slacks): at
    ``eps <= 1e-7`` a sizeable fraction of the MPC's QPs hit 1e5 iterations.  ``eps = 1e-5`` plus
    polishing (an equality-constrained solve on the detected active set, 10 refinement steps) gives
    ``u_0`` to ~1e-8 when polishing succeeds and to ~1e-5 otherwise; ``require_polish=True`` raises
    :class:`BaselineError` unless polishing succeeded.
    """
    n = qp.n
    a = sp.vstack([sp.csc_matrix(qp.G), sp.identity(n, format="csc")], format="csc")
    lo = np.concatenate([qp.h_l, qp.x_l])
    hi = np.concatenate([qp.h_u, qp.x_u])
    import osqp  # test-only reference; not needed by `simbridge bench`

    solver = osqp.OSQP()
    solver.setup(
        P=sp.triu(sp.csc_matrix(qp.P), format="csc"),
        q=np.array(qp.c, dtype=float),
        A=a,
        l=np.where(np.isfinite(lo), lo, -np.inf),
        u=np.where(np.isfinite(hi), hi, np.inf),
        eps_abs=eps,
        eps_rel=eps,
        max_iter=max_iter,
        polishing=True,
        polish_refine_iter=10,
        verbose=False,
    )
    res = solver.solve(raise_error=False)
    if res.info.status_val != osqp.SolverStatus.OSQP_SOLVED:
        raise BaselineError(f"OSQP failed with status {res.info.status!r}")
    if require_polish and res.info.status_polish != 1:
        raise BaselineError(f"OSQP polishing failed (status_polish {res.info.status_polish})")
    return np.asarray(res.x, dtype=float)


def solve_slsqp(
    qp: DenseQP,
    *,
    x0: np.ndarray | None = None,
    ftol: float = 1e-7,
    maxiter: int = 500,
    objective_scale: float | None = None,
    precondition: bool = False,
) -> np.ndarray:
    """Solve ``qp`` with scipy's SLSQP (analytic gradient and constraint Jacobian).

    SLSQP's stopping test is absolute on the objective and its line search is sensitive to the
    objective's scale, so the objective is multiplied by ``objective_scale`` (default
    ``1 / max(1, max diag P)``, ~0.04 for the paper's weights).  Measured on 20 MPC QPs of the
    initial-state box: unscaled, 12 of 20 soft QPs fail ("positive directional derivative for
    linesearch") at ``ftol = 1e-6``; scaled, ``ftol = 1e-7`` solves them.  SLSQP builds its
    Hessian by BFGS from the identity and stops on a small objective change, so on these
    ill-conditioned QPs (Hessian eigenvalues 0.2..150) it often stops early: ``u_0`` errors of
    1e-3..0.5 on a sizeable share of closed-loop states, with "success" (the benchmark reports it).
    The scaling is a trade-off: near the origin (small objectives) the scaled problem stops
    earlier (closed-loop median ``u_0`` error on the hard QP 2e-3, against 3e-4 unscaled with
    scipy's default ``ftol``, which however fails more often far from it).

    ``precondition=True`` substitutes ``z = L^-T y`` with ``P = L L^T`` so the Hessian is the
    identity BFGS starts from (the bounds become general rows): on the hard QP of eq. 15 it
    converges in 2-3 iterations to ~1e-8.  That is SLSQP turned into a QP solver rather than the
    paper's use of it; it is offered for a best-case comparison.  On the soft QP it mostly fails
    with status 8.
    """
    p = np.asarray(qp.P, dtype=float)
    c = np.asarray(qp.c, dtype=float)
    g = np.asarray(qp.G, dtype=float)
    up = np.isfinite(qp.h_u)
    lo = np.isfinite(qp.h_l)
    # One stacked inequality "fun(z) >= 0": h_u - Gz >= 0 and Gz - h_l >= 0 (finite rows only).
    a_ineq = np.vstack([-g[up], g[lo]])
    b_ineq = np.concatenate([np.asarray(qp.h_u)[up], -np.asarray(qp.h_l)[lo]])
    start = np.zeros(qp.n) if x0 is None else np.asarray(x0, dtype=float).copy()
    start = np.clip(start, qp.x_l, qp.x_u)
    if precondition:
        chol = np.linalg.cholesky(p)  # P = L L^T
        m = solve_triangular(chol, np.eye(qp.n), lower=True).T  # L^-T
        xu, xl = np.isfinite(qp.x_u), np.isfinite(qp.x_l)
        a_ineq = np.vstack([a_ineq @ m, -m[xu], m[xl]])
        b_ineq = np.concatenate([b_ineq, np.asarray(qp.x_u)[xu], -np.asarray(qp.x_l)[xl]])
        p, c = np.eye(qp.n), m.T @ c
        start = chol.T @ start
        bounds = None
    else:
        bounds = [
            (lo_i if np.isfinite(lo_i) else None, hi_i if np.isfinite(hi_i) else None)
            for lo_i, hi_i in zip(qp.x_l, qp.x_u, strict=True)
        ]
    scale = (
        1.0 / max(1.0, float(np.max(np.abs(np.diag(p))))) if objective_scale is None
        else float(objective_scale)
    )  # fmt: skip
    ps, cs = scale * p, scale * c

    def fun(z: np.ndarray) -> tuple[float, np.ndarray]:
        pz = ps @ z
        return float(0.5 * z @ pz + cs @ z), pz + cs

    constraints = [
        {
            "type": "ineq",
            "fun": lambda z: b_ineq + a_ineq @ z,
            "jac": lambda z: a_ineq,
        }
    ]
    res = minimize(
        fun,
        start,
        jac=True,
        method="SLSQP",
        bounds=bounds,
        constraints=constraints,
        options={"ftol": ftol, "maxiter": maxiter},
    )
    if not res.success:
        raise BaselineError(f"SLSQP failed: {res.message} (status {res.status})")
    x = np.asarray(res.x, dtype=float)
    return m @ x if precondition else x
