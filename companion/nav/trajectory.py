"""Trajectory-level identification of the kinematics and the field: output error by variable
projection, and a calibrated choice among none / constant / currents / swirl.

Why: the paper's pipeline fits A, B by least squares on one-step samples (eq. 19) and the field on
one-step residuals (eq. 22).  With observation noise σ on both ends of a 0.1 s step, a velocity
difference carries about 1.4 σ of noise while a field of 1 m/s^2 moves it by 0.1 m/s, and least
squares on noisy regressors is biased.  The positions carry far more: a field integrates twice
into them.  So we fit the whole window at once.

Model, per axis i ∈ {x, y} and per chained segment of the window (its own initial state)::

    p_{n+1} = p_n + Δ v_n                          (the one thing we know: position integrates)
    v_{n+1} = a_i v_n + b_i w_{n,i} + Δ f_i(o_n)    (friction a_i, actuator gain b_i)
    w_n     = φ w_{n-1} + (1 - φ) u_n               (an input lag, φ = exp(-Δ/τ); τ = 0: w = u)
    o_n     = s_n + e_n                             (e white in the fit, AR(2) in the selection)

Kinematic structure: ``isotropic`` (a_x = a_y, b_x = b_y: the paper's eq. 34 shape, 2 unknowns)
or ``diagonal`` (4 unknowns), each with an input lag τ from ``lag_s``; ``auto`` (the default)
chooses the structure per update by the best family's likelihood less ``structure_penalty``
per added parameter, and the selection scores each family's residual as an AR(2) process per
block (:func:`ar_log_likelihood`), so process noise, lags and drag the model lacks do not pass
for a field (docs/identification.md, "When the world is not the model").  The velocity blocks
are not coupled: with a free 2x2 coupling the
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
``max_field_m_s2`` or below ``min_field_m_s2``, a current narrower than ``min_width_m``) is not
selected.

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
from companion.nav.thrust import ThrustOptions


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
    AUTO = "auto"  # isotropic or diagonal, chosen from the data (``structure_penalty``)


class StructureSearch(enum.StrEnum):
    """Which kinematic structures an update compares (``candidate_structures``)."""

    FULL = "full"  # every structure of the grid, on every update
    LOCAL = "local"  # the previous update's and its neighbours (one step along each axis)


class NoiseModel(enum.StrEnum):
    """What the selection assumes of the output error's residual (module docstring)."""

    WHITE = "white"  # white observation noise: N log(RSS_none / RSS_f)
    AR2 = "ar2"  # an AR(2) process per block (positions, velocities), fitted to each residual


@dataclass(frozen=True)
class TrajectoryOptions:
    """Settings of :func:`fit_trajectory` (validated on construction; errors name the field)."""

    kinematics: Kinematics = Kinematics.AUTO
    #: Field families compared with "none" (a subset of swirl, hcurrent, vcurrent, constant).
    families: tuple[DisturbanceKind, ...] = FDE_FAMILIES
    #: LR statistic a field needs against "none" (calibrated on mismatched worlds:
    #: docs/identification.md).
    threshold: float = 80.0
    #: Input-lag time constants (s) the fit may put between the command and the velocity (one
    #: first-order lag state; 0: none), chosen from the data with the kinematics.
    lag_s: tuple[float, ...] = (0.0, 0.1, 0.2, 0.3, 0.5)
    #: LR (2 Δ log-likelihood) an extra kinematic parameter (a diagonal's second friction and
    #: gain, a lag) must buy to be used: the order-selection criterion.
    structure_penalty: float = 12.0
    #: With no field selected, the kinematics are those of the likeliest plausible family
    #: when its statistic is at least this (else "none"'s): a field below the threshold can
    #: still explain the window better than "none", whose kinematics absorb it.  0: always
    #: the likeliest ("none" counts 0); the selected family's only: a value above any statistic.
    #: 16 (chosen on development seeds, docs/identification.md): a likelier field whose LR no
    #: noise-free exact-null episode reaches does not lend "none" its kinematics.
    kinematics_lr: float = 16.0
    #: Re-choose the structure on every k-th update only (between them, the previous one's:
    #: about k times less of the structure search's cost; 1, the default, every update).
    structure_every: int = 1
    #: ``full``: every structure on every update; ``local``: after the first update, the
    #: previous update's structure and its neighbours only (the next and previous lag of the
    #: grid, the other velocity blocks at the same lag): a climb along the criterion across
    #: updates, 3-4 structures instead of 10 (docs/identification.md, "Speed").
    structure_search: StructureSearch = StructureSearch.LOCAL
    noise_model: NoiseModel = NoiseModel.AR2
    #: LR a three-parameter family needs beyond the constant field to replace it.
    simpler_margin: float = 4.0
    max_samples: int = 300
    min_samples: int = 10
    max_iter_cold: int = 30
    max_iter_warm: int = 8
    #: Compare every family on every k-th update; between them re-fit only "none" and the
    #: family in use (1: always compare all).
    full_every: int = 1
    #: Once the window is full (``max_samples``) it slides by a few samples an update: compare
    #: every family, and re-choose the structure, on every k-th update only (at least
    #: ``full_every``, ``structure_every``); between them re-fit the structure and the family in
    #: use.  Station keeping's steady state costs about half the worker's time (a change of
    #: family is seen up to k - 1 updates later; docs/performance.md).  1: every update.
    full_window_every: int = 4
    max_field_m_s2: float = 3.0
    #: Nor one weaker than this (2.5 % of the 2 m/s^2 input bound): under process noise a long
    #: window's residual wanders, and fields of 0.01-0.04 m/s^2 fit the wander
    #: (docs/identification.md).  0 turns the floor off.
    min_field_m_s2: float = 0.05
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
    #: The family chosen from the thrusters' outputs when the vehicle reports them
    #: (:mod:`companion.nav.thrust`), instead of by this fit's statistics.
    thrust: ThrustOptions = field(default_factory=ThrustOptions)

    def __post_init__(self) -> None:
        object.__setattr__(self, "kinematics", Kinematics(self.kinematics))
        object.__setattr__(self, "noise_model", NoiseModel(self.noise_model))
        object.__setattr__(self, "structure_search", StructureSearch(self.structure_search))
        lags = tuple(float(v) for v in self.lag_s)
        if (
            not lags
            or any(not (math.isfinite(v) and v >= 0) for v in lags)
            or len(set(lags)) != (len(lags))
        ):
            raise ConfigError(f"lag_s: expected distinct numbers >= 0 (s), got {list(self.lag_s)}")
        object.__setattr__(self, "lag_s", lags)
        fams = tuple(K(f) for f in self.families)
        object.__setattr__(self, "families", fams)
        bad = [f.value for f in fams if f not in FDE_FAMILIES]
        if bad or len(set(fams)) != len(fams):
            raise ConfigError(
                f"families: expected distinct names among "
                f"{[f.value for f in FDE_FAMILIES]}, got {[f.value for f in fams]}"
            )
        for name in (
            "threshold",
            "simpler_margin",
            "min_gain_t",
            "structure_penalty",
            "kinematics_lr",
        ):
            if not (getattr(self, name) >= 0 and math.isfinite(getattr(self, name))):
                raise ConfigError(f"{name}: expected a number >= 0, got {getattr(self, name)}")
        for name in (
            "max_samples",
            "min_samples",
            "max_iter_cold",
            "max_iter_warm",
            "full_every",
            "full_window_every",
            "structure_every",
            "grid_starts",
        ):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name}: expected an integer >= 1, got {getattr(self, name)}")
        if self.min_samples < 4:
            raise ConfigError(f"min_samples: expected >= 4, got {self.min_samples}")
        if self.max_samples < self.min_samples:  # 5 against 10: no update ever had enough to fit
            raise ConfigError(
                f"max_samples: expected >= min_samples ({self.min_samples}), got "
                f"{self.max_samples}"
            )
        if not (0 <= self.min_field_m_s2 < self.max_field_m_s2):
            raise ConfigError(
                f"min_field_m_s2: expected a number in [0, max_field_m_s2), got "
                f"{self.min_field_m_s2}"
            )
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
    (possibly NONE), ``a`` ``(4, 4)`` and ``b`` ``(4, 2)`` its kinematics (with NONE selected,
    the likeliest plausible family's: a field below the threshold still explains the window
    better than none's kinematics, which absorb it)."""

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
    #: The kinematic structure the fits are of: (velocity blocks, input lag in s).
    structure: tuple[Kinematics, float] = (Kinematics.ISOTROPIC, 0.0)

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
        out[j + 1, 2:] = (
            np.asarray(friction) * out[j, 2:] + np.asarray(gain) * u[j] + dt_s * (accel[j])
        )
    return out


# --------------------------------------------------------------------------------------------
# The variable-projection problem of one family
# --------------------------------------------------------------------------------------------


class _Window:
    """What every family's problem of one window (and one input lag) shares, computed once:
    the segments' lengths and row offsets, the observations in row order ``y``, the observed
    positions ``(T, 2)`` the field is evaluated at (all segments concatenated, T = Σ L_j;
    ``live`` is False on each segment's last sample, which drives nothing) and the commands
    ``(2, T)`` (zero on those last samples)."""

    def __init__(self, segments: list[tuple[np.ndarray, np.ndarray]]) -> None:
        self.segments = segments
        self.lengths = [obs.shape[0] for obs, _ in segments]
        self.offsets = np.cumsum([0, *(4 * n for n in self.lengths)])
        self.y = np.concatenate([obs[:, [0, 1, 2, 3]].T.ravel() for obs, _ in segments])
        self.lengths_i64 = np.asarray(self.lengths, dtype=np.int64)
        self.offsets_i64 = np.asarray(self.offsets, dtype=np.int64)
        self.pos = np.vstack([obs[:, :2] for obs, _ in segments])
        # the observed positions' extent (2,) each: every family's bounds and θ grid use it
        self.pos_min, self.pos_max = self.pos.min(axis=0), self.pos.max(axis=0)
        self.live = np.ones(self.pos.shape[0], dtype=bool)
        self.live[np.cumsum(self.lengths) - 1] = False
        self.u_all = np.vstack([np.vstack([u, np.zeros((1, N_INPUT))]) for _, u in segments]).T
        self._problems: dict[tuple[DisturbanceKind, Kinematics, float], _Problem] = {}

    def __len__(self) -> int:
        return len(self.segments)

    def problem(self, kind: DisturbanceKind, kinematics: Kinematics, dt_s: float) -> _Problem:
        """The family's problem on this window, built once (a problem holds no state of a
        fit: its fit, scoring and gain check share it)."""
        key = (kind, kinematics, dt_s)
        if key not in self._problems:
            self._problems[key] = _Problem(self, kind, kinematics, dt_s)
        return self._problems[key]


class _Problem:
    """Output error of one window for one family: columns, projection, residual and Kaufman
    Jacobian as functions of η.  Rows: per segment, [x positions, y positions, x velocities,
    y velocities], each of length L_j.  ``segments``: the window's chained segments, or their
    :class:`_Window` when several problems share it."""

    def __init__(
        self,
        segments: list[tuple[np.ndarray, np.ndarray]] | _Window,
        kind: DisturbanceKind,
        kinematics: Kinematics,
        dt_s: float,
    ) -> None:
        win = segments if isinstance(segments, _Window) else _Window(segments)
        self.segments = win.segments
        self.kind = kind
        if kinematics is Kinematics.AUTO:
            raise ShapeError("a fit is of one structure: isotropic or diagonal, not auto")
        self.iso = kinematics is Kinematics.ISOTROPIC
        self.dt = dt_s
        self.n_a = 1 if self.iso else 2
        self.n_theta = _N_THETA[kind]
        self.lengths = win.lengths
        self.offsets = win.offsets
        self.n_rows = int(self.offsets[-1])
        self.y = win.y
        self.n_seg = len(win.segments)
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
        self._lengths = win.lengths_i64
        self._offsets = win.offsets_i64
        self._pos = win.pos
        self._pos_min, self._pos_max = win.pos_min, win.pos_max
        self._live = win.live
        u_all = win.u_all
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
            a[0],
            a[1],
            self.dt,
            self._lengths,
            self._offsets,
            self._inputs,
            self._code,
            th0,
            th1,
            self._pos,
            self.col_field - self.col_b,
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
            a[0],
            a[1],
            self.dt,
            self._lengths,
            self._offsets,
            np.ascontiguousarray(fitted),
            self.iso,
            self._code,
            k,
            th0,
            th1,
            self._pos,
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
            self.n_a,
            self._code,
            self.dt,
            self._lengths,
            self._offsets,
            self._inputs,
            self._pos,
            self.col_field - self.col_b,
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
            np.asarray(eta, dtype=float),
            beta,
            ct,
            qt,
            self.n_a,
            self._code,
            self.dt,
            self._lengths,
            self._offsets,
            self._pos,
            self.col_field,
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
            pmin, pmax = self._pos_min, self._pos_max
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
        pmin, pmax = self._pos_min - 5.0, self._pos_max + 5.0
        if self.kind is K.SWIRL:
            first = np.linspace(pmin[0], pmax[0], 9)
            second = np.linspace(pmin[1], pmax[1], 9)
        else:
            coord = 1 if self.kind is K.HCURRENT else 0
            first = np.linspace(pmin[coord], pmax[coord], 13)
            second = np.array([1.0, 2.5, 5.0, 10.0])
        # every (first, second) pair, first-major (meshgrid's "ij" order), C-contiguous
        out = np.empty((first.size * second.size, 2))
        out[:, 0] = np.repeat(first, second.size)
        out[:, 1] = np.tile(second, first.size)
        return out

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
        np.asarray(eta0, dtype=float),
        np.asarray(lo, dtype=float),
        np.asarray(hi, dtype=float),
        int(max_iter),
        _LR_TOLERANCE / problem.n_rows,
        *problem._kernel_args(),
        problem.col_field,
        problem.y,
        _SINGULAR_TOL,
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
        False,
        None,
        (),
        None,
        None,
        n,
        segs,
        math.nan,
        False,
        index,
        time.perf_counter() - t0,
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
    choose: DisturbanceKind | None = None,
) -> TrajectoryEstimate:
    """One identification update on the window (samples ``(s_n, u_n, s_{n+1})``: state
    ``(M, 4)``, control ``(M, 2)``, next_state ``(M, 4)``, raw observations): every family's
    output-error fit, warm-started from ``previous``, and the selection (module docstring).
    ``choose``: the family selected elsewhere (the thrusters' choice,
    :mod:`companion.nav.thrust`; fitted on every update), used when its fit is plausible,
    else "none"."""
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

    slides = m >= opts.max_samples  # a full window: each update moves it by a few samples
    full_period = max(opts.full_every, opts.full_window_every if slides else 1)
    structure_period = max(opts.structure_every, opts.full_window_every if slides else 1)
    full = previous is None or not previous.found or index % full_period == 0
    families = [K.NONE, *opts.families]
    if not full and previous is not None and previous.selected is not None:
        families = [K.NONE] + (
            [previous.selected.kind] if previous.selected.kind in opts.families else []
        )
        if choose is not None and choose in opts.families and choose not in families:
            families.append(choose)
    n_obs = sum(4 * obs.shape[0] for obs, _ in segments)
    floor = n_obs * opts.noise_floor_m**2
    structures = candidate_structures(opts)
    base = structures[0]
    if previous is not None and previous.found and previous.structure in structures:
        base = previous.structure
        if index % structure_period != 0:
            structures = [base]  # the structure is re-chosen on every structure_period-th update
        elif opts.structure_search is StructureSearch.LOCAL:
            structures = neighbour_structures(structures, base)
    lagged = {lag: _Window([(obs, lagged_controls(u, dt_s, lag)) for obs, u in segments])
              for lag in {st[1] for st in structures}}  # fmt: skip
    # The base structure (the previous update's) gets the whole search (warm starts, the θ
    # grid); every other candidate structure starts from the base's fit of the same family.
    prev_fits = {}
    if previous is not None and previous.found:
        prev_fits = {f.kind: f for f in previous.fits}
    fitted: dict[tuple[Kinematics, float], list[TrajectoryFit]] = {}
    fitted[base], iterations = _fit_families(
        lagged[base[1]], base[0], families, opts, dt_s, prev_fits, search=True, full=full
    )
    # The other structures are judged on "none" and the base's best field (what decides
    # _choose_structure); the chosen one, if not the base, then fits the remaining families.
    seeds = {f.kind: f for f in fitted[base]}
    plausible = [f for f in fitted[base] if f.kind is not K.NONE and f.plausible]
    judged = [K.NONE] + ([min(plausible, key=lambda f: f.rss).kind] if plausible else [])
    for st in structures:
        if st != base:
            fitted[st], it = _fit_families(
                lagged[st[1]],
                st[0],
                [k for k in judged if k in seeds],
                opts,
                dt_s,
                seeds,
                search=False,
                full=full,
            )
            iterations += it
    structure = _choose_structure(fitted, base, n_obs, floor, opts)
    fits = fitted[structure]
    rest = [k for k in families if k in seeds and all(f.kind is not k for f in fits)]
    if rest:
        more, it = _fit_families(
            lagged[structure[1]], structure[0], rest, opts, dt_s, seeds, search=False, full=full
        )
        fits, iterations = fits + more, iterations + it
        fits.sort(key=lambda f: families.index(f.kind))
    kinematics, lag = structure
    segments = lagged[lag]
    rss_none = next((f.rss for f in fits if f.kind is K.NONE), math.inf)
    if not math.isfinite(rss_none):
        return _failed("the no-field fit failed (ill-posed window)", t0, index, m, len(segments))
    scored = _score(fits, segments, kinematics, dt_s, n_obs, floor, opts)
    selected = select_family(scored, opts) if choose is None else chosen_family(scored, choose)
    # The kinematics: the selected field's; with no field selected, those of the likeliest
    # plausible field when its statistic reaches ``kinematics_lr``.  A field too uncertain to
    # be used can still be the better account of the window, and "none"'s kinematics absorb it
    # (T pays every step).
    source = selected
    if selected.kind is K.NONE:
        likeliest = max((f for f in scored if f.kind is K.NONE or f.plausible),
                        key=lambda f: f.statistic)  # fmt: skip
        if likeliest.statistic >= opts.kinematics_lr:
            source = likeliest
    sel_problem = segments.problem(source.kind, kinematics, dt_s)
    gain_t = sel_problem.gain_t_statistics(np.asarray(source.eta))
    if not np.all(gain_t >= opts.min_gain_t):
        return _failed(
            f"actuator gain not identified (t = {np.round(gain_t, 1).tolist()}, need "
            f">= {opts.min_gain_t})",
            t0,
            index,
            m,
            len(segments),
        )
    a_mat, b_mat = _kinematics_matrices(source.friction, source.gain, dt_s)
    if not (np.all(np.isfinite(a_mat)) and np.all(np.isfinite(b_mat))):
        return _failed("non-finite kinematics", t0, index, m, len(segments))
    n_par = 4 * len(segments) + (2 if kinematics is Kinematics.ISOTROPIC else 4)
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
        meta={"iterations": float(iterations), "structures": float(len(structures))},
        structure=structure,
    )


def candidate_structures(opts: TrajectoryOptions) -> list[tuple[Kinematics, float]]:
    """The kinematic structures ``(velocity blocks, input lag s)`` a fit chooses among, the
    simplest first."""
    kins = (
        [Kinematics.ISOTROPIC, Kinematics.DIAGONAL]
        if opts.kinematics is Kinematics.AUTO
        else [opts.kinematics]
    )
    lags = sorted(opts.lag_s)
    return [(k, lag) for k in kins for lag in lags]


def neighbour_structures(
    structures: list[tuple[Kinematics, float]], base: tuple[Kinematics, float]
) -> list[tuple[Kinematics, float]]:
    """``base`` and its neighbours among ``structures`` (in their order): the same velocity
    blocks with the next shorter and longer lag of the grid, the other blocks with the same
    lag."""
    lags = sorted({lag for _kin, lag in structures})
    i = lags.index(base[1])
    near = set(lags[max(i - 1, 0) : i + 2])
    return [st for st in structures if st == base or (st[0] == base[0] and st[1] in near)
            or st[1] == base[1]]  # fmt: skip


def structure_parameters(structure: tuple[Kinematics, float]) -> int:
    """Kinematic parameters a structure adds to the simplest one (isotropic, no lag)."""
    kin, lag = structure
    return (2 if kin is Kinematics.DIAGONAL else 0) + (1 if lag > 0 else 0)


def lagged_controls(controls: np.ndarray, dt_s: float, lag_s: float) -> np.ndarray:
    """The commands ``(n, 2)`` through a first-order lag of time constant ``lag_s``, discretised
    exactly for commands held over a step: ``w_n = φ w_{n-1} + (1 - φ) u_n``, φ = exp(-Δ/τ),
    starting at rest on the first command (``w_{-1} = u_0``).  ``lag_s`` 0: the commands."""
    u = np.asarray(controls, dtype=float)
    if lag_s <= 0 or u.shape[0] == 0:
        return u
    phi = math.exp(-dt_s / lag_s)
    out = np.empty_like(u)
    for axis in range(u.shape[1]):
        col = u[:, axis].tolist()
        w = col[0]
        res = out[:, axis]
        for n, value in enumerate(col):
            w = phi * w + (1.0 - phi) * value
            res[n] = w
    return out


def _fit_families(
    segments: _Window,
    kinematics: Kinematics,
    families: list[DisturbanceKind],
    opts: TrajectoryOptions,
    dt_s: float,
    starts: dict[DisturbanceKind, TrajectoryFit],
    *,
    search: bool,
    full: bool,
) -> tuple[list[TrajectoryFit], int]:
    """Every family's output-error fit under one kinematic structure (``segments`` carry its
    lagged commands), started from ``starts`` (a fit per family, of this structure or another:
    the frictions are mapped); ``search``: also the cold starts and the θ grid (the base
    structure).  Returns the fits (statistic 0) and the iterations."""
    fits: list[TrajectoryFit] = []
    iterations = 0
    a_none: np.ndarray | None = None
    for kind in families:
        problem = segments.problem(kind, kinematics, dt_s)
        lo, hi = problem.bounds(opts)
        warm = _start_eta(starts.get(kind), problem)
        a0 = a_none if a_none is not None else np.full(problem.n_a, 1.0 - 0.5 * dt_s)
        best: tuple[np.ndarray, float, np.ndarray, int] | None = None
        if warm is not None:
            best = _levenberg_marquardt(problem, np.clip(warm, lo, hi), lo, hi, opts.max_iter_warm)
            iterations += best[3]
        elif problem.n_theta == 0:
            best = _levenberg_marquardt(problem, a0, lo, hi, opts.max_iter_cold)
            iterations += best[3]
        if search and problem.n_theta and (full or warm is None):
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
            a_none = eta[: problem.n_a].copy()
        params = problem.params(eta, beta)
        strength = abs(params[0]) if params else 0.0
        plausible = kind is K.NONE or opts.min_field_m_s2 <= strength <= opts.max_field_m_s2
        if kind in (K.HCURRENT, K.VCURRENT):
            plausible = plausible and params[2] >= opts.min_width_m
        fits.append(
            TrajectoryFit(
                kind=kind,
                params=params,
                friction=problem.axis_friction(eta),
                gain=problem.gains(beta),
                rss=rss,
                statistic=0.0,  # against "none": set by _score
                iterations=it,
                plausible=plausible,
                eta=tuple(float(v) for v in eta),
            )
        )
    return fits, iterations


def _start_eta(fit: TrajectoryFit | None, problem: _Problem) -> np.ndarray | None:
    """A start for ``problem`` from a fit of the same family under any structure: its θ, and
    its frictions averaged (to isotropic) or repeated (to diagonal)."""
    if fit is None or len(fit.eta) == 0:
        return None
    n_a_fit = len(fit.eta) - problem.n_theta
    if n_a_fit not in (1, 2):
        return None
    frictions = np.asarray(fit.eta[:n_a_fit])
    a = np.full(problem.n_a, frictions.mean()) if n_a_fit != problem.n_a else frictions
    return np.concatenate([a, np.asarray(fit.eta[n_a_fit:])])


def _choose_structure(
    fitted: dict[tuple[Kinematics, float], list[TrajectoryFit]],
    base: tuple[Kinematics, float],
    n_obs: int,
    floor: float,
    opts: TrajectoryOptions,
) -> tuple[Kinematics, float]:
    """The structure whose best plausible family (or "none") has the highest log-likelihood
    under white noise, ``-N log RSS``, less ``structure_penalty`` per parameter it adds
    (:func:`structure_parameters`); a structure without a no-field fit is not a candidate.
    Judged by its best family, not by "none" alone: an unmodelled field makes "none" prefer
    the more flexible kinematics that absorb part of it."""
    best, best_score = base, -math.inf
    for st, fits in fitted.items():
        if not any(f.kind is K.NONE for f in fits):
            continue
        top = min(max(f.rss, floor) for f in fits if f.kind is K.NONE or f.plausible)
        score = -n_obs * math.log(top) - opts.structure_penalty * structure_parameters(st)
        if score > best_score or (score == best_score and st == base):
            best, best_score = st, score
    return best


def _score(
    fits: list[TrajectoryFit],
    segments: _Window,
    kinematics: Kinematics,
    dt_s: float,
    n_obs: int,
    floor: float,
    opts: TrajectoryOptions,
) -> list[TrajectoryFit]:
    """Each fit with its LR statistic against "none" under ``opts.noise_model``: white,
    ``N log(RSS_none / RSS_f)``; AR(2), twice the difference of the residuals' log-likelihoods
    under an AR(2) process fitted to each (:func:`ar_log_likelihood`)."""
    rss_none = next(f.rss for f in fits if f.kind is K.NONE)
    if opts.noise_model is NoiseModel.WHITE:
        return [
            replace(f, statistic=n_obs * math.log(max(rss_none, floor) / max(f.rss, floor)))
            for f in fits
        ]
    lengths = segments.lengths
    loglik = {}
    for f in fits:
        problem = segments.problem(f.kind, kinematics, dt_s)
        _rss, _beta, projected = problem.project(np.asarray(f.eta))
        loglik[f.kind] = (
            -math.inf if projected is None
            else ar_log_likelihood(projected[2], lengths, floor_m=opts.noise_floor_m)
        )  # fmt: skip
    return [replace(f, statistic=loglik[f.kind] - loglik[K.NONE]) for f in fits]


def ar_log_likelihood(
    residual: np.ndarray, lengths: list[int], *, order: int = 2, floor_m: float = 1e-6
) -> float:
    """Twice the profiled conditional log-likelihood (constants dropped) of an output-error
    residual ``(Σ 4 L_j,)`` in the fit's row layout (per segment of ``lengths[j]`` samples:
    x positions, y positions, x velocities, y velocities) under an AR(``order``) process with
    its own coefficients and innovation variance for the positions and for the velocities
    (pooled over axes and segments; least squares, conditional on each run's first ``order``
    values): ``-Σ_blocks n_b log(σ̂_b²)``.

    Why: with process noise, lags or drag the model does not have, the residual of the
    no-field fit is a slow, correlated wander, and a white-noise likelihood ratio credits any
    field that bends along it with hundreds of independent observations.  An AR(2) per block
    can represent that wander (a position residual integrates a velocity residual), so a field
    wins only by what the innovations, not the raw residual, lose."""
    r = np.ascontiguousarray(residual, dtype=float)
    n_rows = np.asarray(lengths, dtype=np.int64)
    if r.shape != (4 * int(n_rows.sum()),):
        raise ValueError(f"ar_log_likelihood: residual {r.shape} does not fit lengths {lengths}")
    # compiled (companion.nav.filters): in numpy its gathers and two lstsq calls held the GIL
    # for some 30 % of an update's Python time (docs/performance.md, session 14)
    value = float(filters.ar_log_likelihood_at(r, n_rows, int(order), float(floor_m) ** 2))
    if not math.isfinite(value):  # a NaN would pass every selection test (NaN <= x is False)
        raise np.linalg.LinAlgError("ar_log_likelihood: the residual is not finite")
    return value


def chosen_family(fits: list[TrajectoryFit], kind: DisturbanceKind) -> TrajectoryFit:
    """The fit of family ``kind`` if it is plausible, else "none"'s."""
    none = next(f for f in fits if f.kind is K.NONE)
    return next((f for f in fits if f.kind is kind and f.plausible), none)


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
