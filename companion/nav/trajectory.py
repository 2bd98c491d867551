"""Trajectory-level identification of the kinematics and the field: output error by variable
projection, and a calibrated choice among none / constant / currents / swirl.

Why: the paper's pipeline fits A, B by least squares on one-step samples (eq. 19) and the field on
one-step residuals (eq. 22).  With observation noise σ on both ends of a 0.1 s step, a velocity
difference carries about 1.4 σ of noise while a field of 1 m/s^2 moves it by 0.1 m/s, and least
squares on noisy regressors is biased.  The positions carry far more: a field integrates twice
into them.  So we fit the whole window at once.

Model, per axis i ∈ {x, y} and per chained segment of the window (its own initial state)::

    p_{n+1} = p_n + Δ v_n                          (the one thing we know: position integrates)
    v_{n+1} = a_i v_n + b_i u_{n,i} + Δ f_i(o_n)    (friction a_i, actuator gain b_i)
    o_n     = s_n + e_n,   e_n ~ N(0, σ² I4)        (no process noise)

Kinematic structure: ``isotropic`` (a_x = a_y, b_x = b_y: the paper's eq. 34 shape, 2 unknowns)
or ``diagonal`` (4 unknowns).  The velocity blocks are not coupled: with a free 2x2 coupling the
closed loop lets the couplings and the feedback absorb most of a field (the likelihood ratio of
a true swirl against "no field" drops several-fold, docs/identification.md), and the full
24-entry A, B of eq. 19 absorbs the linear part of a current.  A small x-y coupling in the truth
is left in the residual (tested: the field's error grows with the unmodelled acceleration, the
fit does not break).

The field f(o_n) is evaluated at the *observed* positions: with σ = 0.1 m against field length
scales of metres the error is second order, and it makes the simulated trajectory linear in the
initial states, the gains b and the field's magnitude (k, or the constant field's two
components).  Output error ``min Σ ||o_n - s_n||²`` is then the maximum-likelihood criterion
(white observation noise, no process noise), and by variable projection (Golub-Pereyra) the
linear parameters are solved in closed form for every value of the nonlinear ones, η = (a, θ):
1-2 frictions plus the field's centre and width (0-2 values).  η is found by Levenberg-Marquardt
on the projected residual with Kaufman's Jacobian, built from analytic derivatives: the
trajectory's sensitivity to a friction is the friction filter applied to the velocity, and to θ
the filtered :func:`companion.nav.model.field_jacobian`.  Every response is the model's
first-order recursion, and the design matrix, its QR projection, the sensitivities and the whole
Levenberg-Marquardt loop run as compiled kernels (:mod:`companion.nav.filters`: numpy call
overhead, not arithmetic, was the cost of these small problems).  Cold starts rank a coarse θ
grid by a rank-one projection per grid point; warm starts begin from the previous update's η.

Selection.  With N scalar observations and residual sums of squares RSS_f, the statistic of a
field family against "no field" is ``LR_f = N log(RSS_none / RSS_f)`` (the likelihood ratio with σ
profiled out; scale-free).  The field families are not nested regularly in "none" (θ is
undefined at k = 0), so the threshold ``threshold`` is calibrated by simulation on closed-loop
no-field windows, not read from a χ² table (docs/identification.md).  The constant field is
the limit of a far swirl and of a wide current, so a three-parameter family replaces it only when
it beats it by ``simpler_margin`` in LR.  A fit whose field is implausible (|k| above
``max_field_m_s2``, a current narrower than ``min_width_m``) is not selected.

Non-convergence and ill-posed windows are results (``found=False`` and a reason), never
exceptions; malformed arrays raise :class:`ShapeError`.

Size: one module on purpose.  The variable-projection problem (columns, sensitivities, grid),
its Levenberg-Marquardt loop and the selection share the row and column layout of one design
matrix; split up, a change of that layout would have to be made in several files at once.
"""

from __future__ import annotations

import enum
import math
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from companion.errors import ConfigError, ShapeError
from companion.nav.disturbance import DisturbanceEstimate, FamilyFit, canonical_params
from companion.nav.model import (
    FDE_FAMILIES,
    N_INPUT,
    N_STATE,
    DisturbanceKind,
    field_accel,
)


class _LazyFilters:
    """:mod:`companion.nav.filters`, imported at first use.  Importing it loads numba (some
    50 MB and a quarter of a second here), which the config loader, the vehicle and the models
    without identification never need; the companion loads it in the background
    (:class:`companion.nav.kernels.KernelGate`).  An attribute, once fetched, is kept here."""

    def __getattr__(self, name: str):
        from companion.nav import filters as module

        value = getattr(module, name)
        setattr(self, name, value)
        return value


filters = _LazyFilters()

__all__ = [
    "Kinematics",
    "TrajectoryOptions",
    "TrajectoryFit",
    "TrajectoryEstimate",
    "split_segments",
    "fit_trajectory",
    "select_family",
    "simulate",
]

K = DisturbanceKind
#: Levenberg-Marquardt stops when a step moves the LR statistic by less than this.
_LR_TOLERANCE = 1e-3
#: A design whose R has a diagonal entry below this times the largest is singular.
_SINGULAR_TOL = 1e-10
_N_THETA = {K.NONE: 0, K.CONSTANT: 0, K.HCURRENT: 2, K.VCURRENT: 2, K.SWIRL: 2}
_THREE = (K.SWIRL, K.HCURRENT, K.VCURRENT)


class Kinematics(enum.StrEnum):
    """Which velocity blocks of A, B the fit estimates (position rows are fixed)."""

    ISOTROPIC = "isotropic"  # a_x = a_y, b_x = b_y (the paper's eq. 34 shape)
    DIAGONAL = "diagonal"  # a_x, a_y, b_x, b_y


@dataclass(frozen=True)
class TrajectoryOptions:
    """Settings of :func:`fit_trajectory` (validated on construction; errors name the field)."""

    kinematics: Kinematics = Kinematics.ISOTROPIC
    #: Field families compared with "none" (a subset of swirl, hcurrent, vcurrent, constant).
    families: tuple[DisturbanceKind, ...] = FDE_FAMILIES
    #: LR statistic a field needs against "none" (calibrated: docs/identification.md).
    threshold: float = 16.0
    #: LR a three-parameter family needs beyond the constant field to replace it.
    simpler_margin: float = 4.0
    max_samples: int = 300
    min_samples: int = 10
    max_iter_cold: int = 30
    max_iter_warm: int = 8
    #: Compare every family on every k-th update; between them re-fit only "none" and the
    #: family in use (1: always compare all).
    full_every: int = 1
    max_field_m_s2: float = 3.0
    min_width_m: float = 0.5
    max_width_m: float = 20.0
    #: A swirl's centre within this distance (m) of the window's positions (a far swirl is
    #: locally a constant field), a current's centre within ``max_current_offset_m``.
    max_distance_m: float = 50.0
    max_current_offset_m: float = 10.0
    #: Grid candidates refined by Levenberg-Marquardt on a full update (local minima).
    grid_starts: int = 3
    #: The kinematics are used only if every actuator gain is positive and this many standard
    #: errors from zero: a window that does not show what the commands do is refused.
    min_gain_t: float = 5.0
    #: RSS floor per scalar observation, (m)^2: total observation has a zero residual.
    noise_floor_m: float = 1e-6

    def __post_init__(self) -> None:
        object.__setattr__(self, "kinematics", Kinematics(self.kinematics))
        fams = tuple(K(f) for f in self.families)
        object.__setattr__(self, "families", fams)
        bad = [f.value for f in fams if f not in FDE_FAMILIES]
        if bad or len(set(fams)) != len(fams):
            raise ConfigError(
                f"families: expected distinct names among "
                f"{[f.value for f in FDE_FAMILIES]}, got {[f.value for f in fams]}"
            )
        for name in ("threshold", "simpler_margin", "min_gain_t"):
            if not (getattr(self, name) >= 0 and math.isfinite(getattr(self, name))):
                raise ConfigError(f"{name}: expected a number >= 0, got {getattr(self, name)}")
        for name in (
            "max_samples",
            "min_samples",
            "max_iter_cold",
            "max_iter_warm",
            "full_every",
            "grid_starts",
        ):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name}: expected an integer >= 1, got {getattr(self, name)}")
        if self.min_samples < 4:
            raise ConfigError(f"min_samples: expected >= 4, got {self.min_samples}")
        for name in (
            "max_field_m_s2",
            "min_width_m",
            "max_width_m",
            "max_distance_m",
            "max_current_offset_m",
            "noise_floor_m",
        ):
            if not (getattr(self, name) > 0 and math.isfinite(getattr(self, name))):
                raise ConfigError(f"{name}: expected a positive number, got {getattr(self, name)}")


@dataclass(frozen=True)
class TrajectoryFit:
    """One family's output-error fit over the window.

    ``params`` are canonical (order of ``PARAM_NAMES[kind]``; empty for none); ``friction``
    ``(2,)`` and ``gain`` ``(2,)`` are the velocity diagonals of A and B (per axis, equal when
    isotropic); ``rss`` is the residual sum of squares over all scalar observations (m² and
    (m/s)² alike); ``statistic`` the LR against "none"; ``plausible`` whether the field passes
    the plausibility limits."""

    kind: DisturbanceKind
    params: tuple[float, ...]
    friction: tuple[float, float]
    gain: tuple[float, float]
    rss: float
    statistic: float
    iterations: int
    plausible: bool
    #: The nonlinear parameters η = (frictions..., θ...) for the next warm start.
    eta: tuple[float, ...] = ()


@dataclass(frozen=True)
class TrajectoryEstimate:
    """Result of :func:`fit_trajectory`.  When ``found``: ``selected`` is the family in use
    (possibly NONE), ``a`` ``(4, 4)`` and ``b`` ``(4, 2)`` its kinematics."""

    found: bool
    selected: TrajectoryFit | None
    fits: tuple[TrajectoryFit, ...]
    a: np.ndarray | None
    b: np.ndarray | None
    n_samples: int
    n_segments: int
    noise_std: float
    full_update: bool
    update_index: int
    elapsed_s: float
    reason: str
    meta: dict[str, float] = field(default_factory=dict)

    def fit(self, kind: DisturbanceKind) -> TrajectoryFit | None:
        for f in self.fits:
            if f.kind is kind:
                return f
        return None

    def as_disturbance_estimate(self) -> DisturbanceEstimate:
        """The same result in the shape the log and the metrics read (objective = RSS)."""
        fits = tuple(
            FamilyFit(f.kind, f.params, f.rss, f.iterations, True)
            for f in self.fits
            if f.kind is not K.NONE
        )
        selected = None
        if self.selected is not None:
            s = self.selected
            selected = FamilyFit(s.kind, s.params, s.rss, s.iterations, True)
        return DisturbanceEstimate(
            self.found, selected, fits, self.n_samples, self.elapsed_s, self.reason
        )


# --------------------------------------------------------------------------------------------
# Windows and responses
# --------------------------------------------------------------------------------------------


def split_segments(
    state: np.ndarray, control: np.ndarray, next_state: np.ndarray
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Maximal chained runs of the window (``next_state[i] == state[i+1]``) as
    ``(observations (L, 4), controls (L-1, 2))`` with L = samples + 1."""
    s, u, s_next = (np.asarray(x, dtype=float) for x in (state, control, next_state))
    if s.ndim != 2 or s.shape[1] != N_STATE or u.shape != (s.shape[0], N_INPUT):
        raise ShapeError(
            f"expected state (M, 4), control (M, 2), next_state (M, 4); got {s.shape}, "
            f"{u.shape}, {s_next.shape}"
        )
    if s_next.shape != s.shape:
        raise ShapeError(f"next_state must have shape {s.shape}, got {s_next.shape}")
    m = s.shape[0]
    if m == 0:
        return []
    breaks = np.flatnonzero(np.any(s_next[:-1] != s[1:], axis=1)) + 1
    out = []
    for lo, hi in zip(np.r_[0, breaks], np.r_[breaks, m], strict=True):
        out.append((np.vstack([s[lo:hi], s_next[hi - 1 : hi]]), u[lo:hi]))
    return out


def simulate(
    observations: np.ndarray,
    controls: np.ndarray,
    *,
    initial_state: np.ndarray,
    friction: tuple[float, float],
    gain: tuple[float, float],
    kind: DisturbanceKind,
    params: tuple[float, ...],
    dt_s: float,
) -> np.ndarray:
    """The model's trajectory ``(L, 4)`` of one segment, the field evaluated at the observed
    positions ``observations[:-1, :2]`` (the model the fit uses; a reference for tests)."""
    obs = np.asarray(observations, dtype=float)
    u = np.asarray(controls, dtype=float)
    n = u.shape[0]
    out = np.zeros((n + 1, N_STATE))
    out[0] = initial_state
    accel = field_accel(kind, np.asarray(params, dtype=float), obs[:n, :2])
    for j in range(n):
        out[j + 1, :2] = out[j, :2] + dt_s * out[j, 2:]
        out[j + 1, 2:] = np.asarray(friction) * out[j, 2:] + np.asarray(gain) * u[j] + dt_s * (
            accel[j]
        )
    return out


# --------------------------------------------------------------------------------------------
# The variable-projection problem of one family
# --------------------------------------------------------------------------------------------


class _Problem:
    """Output error of one window for one family: columns, projection, residual and Kaufman
    Jacobian as functions of η.  Rows: per segment, [x positions, y positions, x velocities,
    y velocities], each of length L_j."""

    def __init__(
        self,
        segments: list[tuple[np.ndarray, np.ndarray]],
        kind: DisturbanceKind,
        kinematics: Kinematics,
        dt_s: float,
    ) -> None:
        self.segments = segments
        self.kind = kind
        self.iso = kinematics is Kinematics.ISOTROPIC
        self.dt = dt_s
        self.n_a = 1 if self.iso else 2
        self.n_theta = _N_THETA[kind]
        self.lengths = [obs.shape[0] for obs, _ in segments]
        self.offsets = np.cumsum([0, *(4 * n for n in self.lengths)])
        self.n_rows = int(self.offsets[-1])
        self.y = np.concatenate([obs[:, [0, 1, 2, 3]].T.ravel() for obs, _ in segments])
        self.n_seg = len(segments)
        n_b = 1 if self.iso else 2
        n_field = {K.NONE: 0, K.CONSTANT: 2}.get(kind, 1)
        self.n_lin = 4 * self.n_seg + n_b + n_field
        self.col_b = 4 * self.n_seg
        self.col_field = self.col_b + n_b
        # What does not depend on η, for the compiled kernels (companion.nav.filters): the
        # segments' lengths and row offsets, the observed positions the field is evaluated at
        # (all segments concatenated, T = Σ L_j rows; ``_live`` is False on each segment's last
        # sample, which drives nothing), and the inputs ``(n_b + n_field, 2, T)`` of the gains
        # and of a constant field; a varying field's shape fills its column per η.
        self._lengths = np.asarray(self.lengths, dtype=np.int64)
        self._offsets = np.asarray(self.offsets, dtype=np.int64)
        self._pos = np.vstack([obs[:, :2] for obs, _ in segments])
        self._live = np.ones(self._pos.shape[0], dtype=bool)
        self._live[np.cumsum(self.lengths) - 1] = False
        u_all = np.vstack([np.vstack([u, np.zeros((1, N_INPUT))]) for _, u in segments]).T
        w = np.zeros((n_b + n_field, 2, self._pos.shape[0]))
        if self.iso:
            w[0] = u_all
        else:
            w[0, 0], w[1, 1] = u_all[0], u_all[1]
        if kind is K.CONSTANT:
            w[n_b, 0] = w[n_b + 1, 1] = dt_s * self._live
        self._inputs = w
        self._code = filters.KIND_CODE[kind]

    # -- building blocks ------------------------------------------------------------------

    def axis_friction(self, eta: np.ndarray) -> tuple[float, float]:
        return (float(eta[0]), float(eta[0])) if self.iso else (float(eta[0]), float(eta[1]))

    def theta(self, eta: np.ndarray) -> np.ndarray:
        return np.asarray(eta[self.n_a :], dtype=float)

    def _theta_pair(self, eta: np.ndarray) -> tuple[float, float]:
        theta = self.theta(eta)
        return (float(theta[0]), float(theta[1])) if theta.size else (0.0, 0.0)

    def _design_t(self, eta: np.ndarray) -> np.ndarray:
        """The design matrix transposed, ``(n_lin, rows)`` (companion.nav.filters)."""
        a = self.axis_friction(eta)
        th0, th1 = self._theta_pair(eta)
        return filters.design_transposed(
            a[0], a[1], self.dt, self._lengths, self._offsets, self._inputs, self._code, th0,
            th1, self._pos, self.col_field - self.col_b,
        )

    def columns(self, eta: np.ndarray) -> np.ndarray:
        """Design matrix ``(rows, n_lin)`` for η: per segment the initial positions and
        velocities, then the gains, then the field's magnitude (k, or cx and cy)."""
        return self._design_t(eta).T

    def _derivatives_t(self, eta: np.ndarray, beta: np.ndarray, fitted: np.ndarray) -> np.ndarray:
        a = self.axis_friction(eta)
        th0, th1 = self._theta_pair(eta)
        k = float(beta[self.col_field]) if self.kind in _THREE else 0.0
        return filters.sensitivities_transposed(
            a[0], a[1], self.dt, self._lengths, self._offsets, np.ascontiguousarray(fitted),
            self.iso, self._code, k, th0, th1, self._pos,
        )

    def trajectory_derivatives(
        self, eta: np.ndarray, beta: np.ndarray, fitted: np.ndarray
    ) -> np.ndarray:
        """∂(C(η) β)/∂η ``(rows, len(η))`` at the fitted trajectory ``fitted = C(η) β``:
        analytic sensitivities.  A friction's is its filter applied to the fitted velocity
        (differentiate ``v_{n+1} = a v_n + w_n``); θ's is the filtered
        :func:`companion.nav.model.field_jacobian` at the fitted k."""
        return self._derivatives_t(eta, beta, fitted).T

    def _kernel_args(self) -> tuple[Any, ...]:
        """What :func:`companion.nav.filters.project_at` and the LM kernel take after η."""
        return (
            self.n_a, self._code, self.dt, self._lengths, self._offsets, self._inputs,
            self._pos, self.col_field - self.col_b,
        )

    def project(self, eta: np.ndarray) -> tuple[float, np.ndarray, Any]:
        """RSS and β at η, and what :meth:`jacobian` needs (None when the design is
        singular: RSS inf)."""
        eta = np.asarray(eta, dtype=float)
        rss, beta, ct, qt, resid, ok = filters.project_at(
            eta, *self._kernel_args(), self.y, _SINGULAR_TOL
        )
        if not ok:
            return math.inf, np.zeros(self.n_lin), None
        return rss, beta, (ct, qt, resid)

    def jacobian(
        self, eta: np.ndarray, beta: np.ndarray, projected: Any
    ) -> tuple[np.ndarray, np.ndarray]:
        """The projected residual and Kaufman's Jacobian ``(rows, len(η))`` at η, from
        :meth:`project`'s result."""
        ct, qt, resid = projected
        jt = filters.jacobian_at(
            np.asarray(eta, dtype=float), beta, ct, qt, self.n_a, self._code, self.dt,
            self._lengths, self._offsets, self._pos, self.col_field,
        )
        return resid, jt.T

    def solve(self, eta: np.ndarray, *, jacobian: bool) -> tuple[float, np.ndarray, Any, Any]:
        """RSS, β, and (when asked) the projected residual and Kaufman's Jacobian."""
        rss, beta, projected = self.project(eta)
        if not jacobian or projected is None:
            return rss, beta, None, None
        resid, jac = self.jacobian(eta, beta, projected)
        return rss, beta, resid, jac

    def gain_t_statistics(self, eta: np.ndarray) -> np.ndarray:
        """Each gain divided by its standard error (σ̂ from the residual, (RᵀR)⁻¹ from the
        QR of the design matrix); zeros when the design is singular."""
        c = self.columns(eta)
        q, r = np.linalg.qr(c, mode="reduced")
        n_gain = self.col_field - self.col_b
        try:
            r_inv = np.linalg.solve(r, np.eye(r.shape[0]))
        except np.linalg.LinAlgError:
            return np.zeros(n_gain)
        beta = r_inv @ (q.T @ self.y)
        resid = self.y - c @ beta
        dof = max(self.n_rows - self.n_lin - len(eta), 1)
        sigma2 = max(float(resid @ resid) / dof, 1e-300)
        cols = range(self.col_b, self.col_field)
        se = np.array([math.sqrt(sigma2 * float(r_inv[j] @ r_inv[j])) for j in cols])
        return beta[self.col_b : self.col_field] / se

    # -- parameters -----------------------------------------------------------------------

    def bounds(self, opts: TrajectoryOptions) -> tuple[np.ndarray, np.ndarray]:
        # frictions a = 1 - k_f dt with a drag k_f between 0 and 5/s: a vehicle does not
        # gain speed by itself (a > 1 is an unphysical local minimum of the fit)
        lo = [0.5] * self.n_a
        hi = [1.0] * self.n_a
        if self.n_theta:
            pmin, pmax = self._pos.min(axis=0), self._pos.max(axis=0)
            d = opts.max_distance_m
            if self.kind is K.SWIRL:
                lo += [pmin[0] - d, pmin[1] - d]
                hi += [pmax[0] + d, pmax[1] + d]
            else:  # a current's centre near the data: a far one is a ramp of huge k
                coord = 1 if self.kind is K.HCURRENT else 0
                near = opts.max_current_offset_m
                lo += [pmin[coord] - near, opts.min_width_m * 0.5]
                hi += [pmax[coord] + near, opts.max_width_m]
        return np.asarray(lo), np.asarray(hi)

    def params(self, eta: np.ndarray, beta: np.ndarray) -> tuple[float, ...]:
        if self.kind is K.NONE:
            return ()
        if self.kind is K.CONSTANT:
            cx, cy = beta[self.col_field], beta[self.col_field + 1]
            return canonical_params(K.CONSTANT, (math.hypot(cx, cy), math.atan2(cy, cx)))
        return canonical_params(self.kind, (float(beta[self.col_field]), *self.theta(eta)))

    def gains(self, beta: np.ndarray) -> tuple[float, float]:
        if self.iso:
            return (float(beta[self.col_b]), float(beta[self.col_b]))
        return (float(beta[self.col_b]), float(beta[self.col_b + 1]))

    # -- θ grid (cold starts) -------------------------------------------------------------

    def grid(self) -> np.ndarray:
        """Candidate θ ``(G, 2)`` on a coarse grid around the window's positions."""
        pmin, pmax = self._pos.min(axis=0) - 5.0, self._pos.max(axis=0) + 5.0
        if self.kind is K.SWIRL:
            xs, ys = np.linspace(pmin[0], pmax[0], 9), np.linspace(pmin[1], pmax[1], 9)
            gx, gy = np.meshgrid(xs, ys, indexing="ij")
            return np.column_stack([gx.ravel(), gy.ravel()])
        coord = 1 if self.kind is K.HCURRENT else 0
        centres = np.linspace(pmin[coord], pmax[coord], 13)
        widths = np.array([1.0, 2.5, 5.0, 10.0])
        gc, gw = np.meshgrid(centres, widths, indexing="ij")
        return np.column_stack([gc.ravel(), gw.ravel()])

    def refine_grid(
        self,
        a_eta: np.ndarray,
        warm: tuple[np.ndarray, float, np.ndarray, int] | None,
        lo: np.ndarray,
        hi: np.ndarray,
        opts: TrajectoryOptions,
    ) -> tuple[tuple[np.ndarray, float, np.ndarray, int], int]:
        """The grid's cold starts, ranked at frictions ``a_eta``, refined against the warm
        start's result ``warm`` (:func:`companion.nav.filters.refine_grid`, one compiled
        call); returns the best fit ``(η, rss, β, its iterations)`` (``warm`` if no start
        ends lower; rss inf when nothing converged) and the iterations of all starts."""
        empty = np.empty(0)
        warm_eta, warm_rss, warm_beta = (
            (empty, math.inf, empty) if warm is None else (warm[0], warm[1], warm[2])
        )
        eta, rss, beta, best_it, total = filters.refine_grid(
            np.asarray(a_eta, dtype=float), np.ascontiguousarray(self.grid(), dtype=float),
            int(opts.grid_starts), np.asarray(warm_eta, dtype=float), float(warm_rss),
            np.asarray(warm_beta, dtype=float), np.asarray(lo, dtype=float),
            np.asarray(hi, dtype=float), int(opts.max_iter_cold), _LR_TOLERANCE / self.n_rows,
            *self._kernel_args(), self.col_field, self.y, _SINGULAR_TOL,
        )  # fmt: skip
        if warm is not None and best_it < 0:
            return warm, int(total)
        return (eta, float(rss), beta, int(best_it)), int(total)


def _levenberg_marquardt(
    problem: _Problem, eta0: np.ndarray, lo: np.ndarray, hi: np.ndarray, max_iter: int
) -> tuple[np.ndarray, float, np.ndarray, int]:
    """Minimise the projected RSS over η in the box [lo, hi]; returns η, RSS, β, iterations
    (:func:`companion.nav.filters.levenberg_marquardt`, compiled).

    Stops when a step lowers the RSS by less than ``_LR_TOLERANCE / N`` of itself: the LR
    statistic ``N log RSS`` then moves by less than that, far below any decision margin."""
    eta, rss, beta, it = filters.levenberg_marquardt(
        np.asarray(eta0, dtype=float), np.asarray(lo, dtype=float), np.asarray(hi, dtype=float),
        int(max_iter), _LR_TOLERANCE / problem.n_rows, *problem._kernel_args(),
        problem.col_field, problem.y, _SINGULAR_TOL,
    )
    return eta, float(rss), beta, int(it)


# --------------------------------------------------------------------------------------------
# One update
# --------------------------------------------------------------------------------------------


def _kinematics_matrices(
    friction: tuple[float, float], gain: tuple[float, float], dt_s: float
) -> tuple[np.ndarray, np.ndarray]:
    a = np.eye(N_STATE)
    a[0, 2] = a[1, 3] = dt_s
    a[2, 2], a[3, 3] = friction
    b = np.zeros((N_STATE, N_INPUT))
    b[2, 0], b[3, 1] = gain
    return a, b


def _failed(reason: str, t0: float, index: int, n: int = 0, segs: int = 0) -> TrajectoryEstimate:
    return TrajectoryEstimate(
        False, None, (), None, None, n, segs, math.nan, False, index, time.perf_counter() - t0,
        reason,
    )


def fit_trajectory(
    state: np.ndarray,
    control: np.ndarray,
    next_state: np.ndarray,
    dt_s: float,
    *,
    options: TrajectoryOptions | None = None,
    previous: TrajectoryEstimate | None = None,
) -> TrajectoryEstimate:
    """One identification update on the window (samples ``(s_n, u_n, s_{n+1})``: state
    ``(M, 4)``, control ``(M, 2)``, next_state ``(M, 4)``, raw observations): every family's
    output-error fit, warm-started from ``previous``, and the selection (module docstring)."""
    t0 = time.perf_counter()
    opts = options or TrajectoryOptions()
    index = 0 if previous is None else previous.update_index + 1
    s, u, s_next = (np.asarray(x, dtype=float) for x in (state, control, next_state))
    if s.ndim != 2 or s.shape[1:] != (N_STATE,) or u.shape != (s.shape[0], N_INPUT):
        raise ShapeError(
            f"fit_trajectory: expected state (M, 4), control (M, 2), next_state (M, 4); got "
            f"{s.shape}, {u.shape}, {s_next.shape}"
        )
    if s_next.shape != s.shape:
        raise ShapeError(
            f"fit_trajectory: next_state must have shape {s.shape}, got {s_next.shape}"
        )
    if not (math.isfinite(dt_s) and dt_s > 0):
        raise ShapeError(f"fit_trajectory: dt_s must be a positive number, got {dt_s}")
    s, u, s_next = s[-opts.max_samples :], u[-opts.max_samples :], s_next[-opts.max_samples :]
    m = s.shape[0]
    if m < opts.min_samples:
        return _failed(f"{m} samples, need {opts.min_samples}", t0, index, m)
    if not (np.all(np.isfinite(s)) and np.all(np.isfinite(u)) and np.all(np.isfinite(s_next))):
        return _failed("non-finite values in the window", t0, index, m)
    segments = [seg for seg in split_segments(s, u, s_next) if seg[1].shape[0] >= 2]
    if not segments:
        return _failed("no segment of 2 or more chained samples", t0, index, m)

    full = previous is None or not previous.found or index % opts.full_every == 0
    families = [K.NONE, *opts.families]
    if not full and previous is not None and previous.selected is not None:
        families = [K.NONE] + ([previous.selected.kind] if previous.selected.kind in
                               opts.families else [])
    n_obs = sum(4 * obs.shape[0] for obs, _ in segments)
    floor = n_obs * opts.noise_floor_m**2
    fits: list[TrajectoryFit] = []
    iterations = 0
    a_none: np.ndarray | None = None
    rss_none = math.inf
    problems: dict[K, _Problem] = {}
    for kind in families:
        problem = problems[kind] = _Problem(segments, kind, opts.kinematics, dt_s)
        lo, hi = problem.bounds(opts)
        prev_fit = previous.fit(kind) if previous is not None and previous.found else None
        warm = None
        if prev_fit is not None and len(prev_fit.eta) == problem.n_a + problem.n_theta:
            warm = np.asarray(prev_fit.eta)
        a0 = a_none if a_none is not None else np.full(problem.n_a, 1.0 - 0.5 * dt_s)
        best: tuple[np.ndarray, float, np.ndarray, int] | None = None
        if warm is not None:
            best = _levenberg_marquardt(problem, warm, lo, hi, opts.max_iter_warm)
            iterations += best[3]
        elif problem.n_theta == 0:
            best = _levenberg_marquardt(problem, a0, lo, hi, opts.max_iter_cold)
            iterations += best[3]
        if problem.n_theta and (full or warm is None):
            # The grid's candidates, ranked at the no-field frictions, refined (the grid's best
            # always: a warm start can sit in the basin an earlier, shorter window preferred;
            # the others only if they start lower than the warm fit).
            best, total = problem.refine_grid(a0, best, lo, hi, opts)
            iterations += total
        if best is not None and not math.isfinite(best[1]):
            best = None
        if best is None:
            continue
        eta, rss, beta, it = best
        if kind is K.NONE:
            a_none, rss_none = eta[: problem.n_a].copy(), rss
        params = problem.params(eta, beta)
        plausible = kind is K.NONE or abs(params[0]) <= opts.max_field_m_s2
        if kind in (K.HCURRENT, K.VCURRENT):
            plausible = plausible and params[2] >= opts.min_width_m
        fits.append(
            TrajectoryFit(
                kind=kind,
                params=params,
                friction=problem.axis_friction(eta),
                gain=problem.gains(beta),
                rss=rss,
                statistic=0.0,  # against "none": set once every family is fitted
                iterations=it,
                plausible=plausible,
                eta=tuple(float(v) for v in eta),
            )
        )
    if not math.isfinite(rss_none):
        return _failed("the no-field fit failed (ill-posed window)", t0, index, m, len(segments))
    scored = [
        replace(f, statistic=n_obs * math.log(max(rss_none, floor) / max(f.rss, floor)))
        for f in fits
    ]
    selected = select_family(scored, opts)
    sel_problem = problems[selected.kind]  # the one its fit was made with
    gain_t = sel_problem.gain_t_statistics(np.asarray(selected.eta))
    if not np.all(gain_t >= opts.min_gain_t):
        return _failed(
            f"actuator gain not identified (t = {np.round(gain_t, 1).tolist()}, need "
            f">= {opts.min_gain_t})",
            t0,
            index,
            m,
            len(segments),
        )
    a_mat, b_mat = _kinematics_matrices(selected.friction, selected.gain, dt_s)
    if not (np.all(np.isfinite(a_mat)) and np.all(np.isfinite(b_mat))):
        return _failed("non-finite kinematics", t0, index, m, len(segments))
    n_par = 4 * len(segments) + (2 if opts.kinematics is Kinematics.ISOTROPIC else 4)
    noise = math.sqrt(max(rss_none, 0.0) / max(n_obs - n_par, 1))
    return TrajectoryEstimate(
        found=True,
        selected=selected,
        fits=tuple(scored),
        a=a_mat,
        b=b_mat,
        n_samples=m,
        n_segments=len(segments),
        noise_std=noise,
        full_update=full,
        update_index=index,
        elapsed_s=time.perf_counter() - t0,
        reason="ok",
        meta={"iterations": float(iterations)},
    )


def select_family(fits: list[TrajectoryFit], opts: TrajectoryOptions) -> TrajectoryFit:
    """None unless a plausible field beats it by ``threshold``; the constant field unless a
    three-parameter family beats it by ``simpler_margin`` (module docstring)."""
    none = next(f for f in fits if f.kind is K.NONE)
    fields = [f for f in fits if f.kind is not K.NONE and f.plausible]
    if not fields:
        return none
    constant = next((f for f in fields if f.kind is K.CONSTANT), None)
    three = [f for f in fields if f.kind in _THREE]
    best = constant
    if three:
        top = max(three, key=lambda f: f.statistic)
        if constant is None or top.statistic - constant.statistic > opts.simpler_margin:
            best = top
    if best is None or best.statistic <= opts.threshold:
        return none
    return best
