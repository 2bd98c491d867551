"""Field selection from the thrusters' outputs: the equation error of a vehicle with drag in
the water (issue 21, docs/identification.md "Selection from the thrusters").

The trajectory fit (:mod:`companion.nav.trajectory`) models the velocity as the paper does, a
linear response to the MPC's command u plus a field of accelerations.  Behind ArduSub's GUIDED
the thrust is not u (the velocity loop saturates it), and a current acts through the drag on
the velocity *through the water*, so that fit's families explain each other and the vehicle's
own drag (a BlueROV2's per-family detection was 0.1-0.3).  When the vehicle reports its motors
(SERVO_OUTPUT_RAW) and heading (ATTITUDE), this module compares the families on what a
vehicle physically does instead.  Per body axis i (surge, sway), with ``psi_n`` the heading,
``R`` the body-to-NED rotation, ``F`` the thrusters' body force (through a first-order lag
``tau`` chosen from :attr:`ThrustOptions.lags_s` on the no-field fit, and for each family
among that lag and its neighbours on the grid), ``v_c(p)`` the family's
water velocity at the position and ``r = R(psi_n)^T (v_n - v_c(p_n))`` the velocity through
the water::

    [R(psi_n)^T (v_{n+1} - v_n) / dt]_i = beta_i F_i - d1_i r_i - d2_i |r_i| r_i + e_i

(``beta`` 1/mass, ``d1``/``d2`` the linear and quadratic drag over mass; Fossen's relative
motion less its Coriolis terms).  For a given ``p`` the equation is linear in
``(beta, d1, d2)``, which are solved for in closed form (variable projection); ``p`` is found by
a grid and a shrinking pattern search, all candidates of a round evaluated at once.  The
families' water velocities are :func:`companion.nav.model.field_accel`'s shapes read as m/s
(the constant one as north/east components).  The statistic of a family is
``N log(RSS_none / RSS_f)`` over the ``N = 2 M`` residuals, and the selection the trajectory
fit's rule (:func:`select_kind`) with this module's own threshold, calibrated on no-field
worlds (``benchmarks/identification_calibration.py --thrust``).

The thrust: ArduSub's motor output ``o = (pwm - 1500) / 400`` (``AP_Motors6DOF::
calc_thrust_to_pwm`` inverted), the T200's thrust ``o F_fwd`` forward and ``o F_rev`` in reverse
(linear between, as an ESC with a linearised curve), and the vectored frame's factors and 45°
angle (:data:`VECTORED_FORWARD_LATERAL`).  A wrong thrust scale is absorbed by ``beta``.

Everything here is pure numpy on arrays; shapes are in the names and docstrings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.errors import ConfigError
from companion.nav.model import DisturbanceKind

__all__ = [
    "ThrustOptions",
    "ThrusterSpec",
    "VECTORED_FORWARD_LATERAL",
    "body_force_n",
    "lagged_force",
    "motor_outputs",
    "select_kind",
    "thrust_statistics",
]

K = DisturbanceKind
_THREE = (K.SWIRL, K.HCURRENT, K.VCURRENT)

#: ArduSub ``AP_Motors6DOF::setup_motors``, ``case SUB_FRAME_VECTORED`` (ArduPilot
#: libraries/AP_Motors/AP_Motors6DOF.cpp, ``add_motor_raw_6dof(AP_MOTORS_MOT_1, 0, 0, 1.0f, 0,
#: -1.0f, 1.0f, 1)`` ...): the (forward, lateral) factors ``(4, 2)`` of motors 1-4 (front right,
#: front left, rear right, rear left).
VECTORED_FORWARD_LATERAL = np.array([[-1.0, 1.0], [-1.0, -1.0], [1.0, 1.0], [1.0, -1.0]])


@dataclass(frozen=True)
class ThrusterSpec:
    """The vehicle's horizontal thrusters (``thrusters`` in the companion config): a vectored
    frame of four T200s (BlueROV2 and Heavy), motors 1-4 on outputs 1-4."""

    #: Full forward / reverse thrust of one thruster, N (Blue Robotics T200 at 16 V: 5.1 and
    #: 4.1 kgf, 50.0 and 40.2 N).
    forward_max_n: float = 50.0
    reverse_max_n: float = 40.2
    #: The thrusters' angle to the vehicle's axis, degrees (vectored frame: 45).
    angle_deg: float = 45.0

    def __post_init__(self) -> None:
        for name in ("forward_max_n", "reverse_max_n"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"{name}: expected a number > 0 (N), got {value}")
        if not (math.isfinite(self.angle_deg) and 0 < self.angle_deg < 90):
            raise ConfigError(f"angle_deg: expected a number in (0, 90), got {self.angle_deg}")


@dataclass(frozen=True)
class ThrustOptions:
    """``trajectory.thrust``: select the field family from the thrusters' outputs when the
    vehicle reports them (SERVO_OUTPUT_RAW and ATTITUDE)."""

    enabled: bool = True
    #: The statistic a field needs against "none": 33.7 keeps 5 % of the BlueROV2's no-field
    #: episodes above it (``benchmarks/identification_calibration.py --thrust --episodes 150``,
    #: experiment seed 940000), rounded up (docs/identification.md "Selection from the
    #: thrusters").
    threshold: float = 35.0
    #: What a three-parameter family needs beyond the constant field to replace it.
    simpler_margin: float = 4.0
    #: Thruster time constants (s) the no-field fit chooses among.
    lags_s: tuple[float, ...] = (0.0, 0.05, 0.1, 0.2, 0.3)
    #: Fewer samples with the thrust known: the trajectory fit's own selection.
    min_samples: int = 30

    def __post_init__(self) -> None:
        lags = tuple(float(v) for v in self.lags_s)
        if not lags or any(not (math.isfinite(v) and v >= 0) for v in lags):
            raise ConfigError(f"lags_s: expected numbers >= 0 (s), got {list(self.lags_s)}")
        object.__setattr__(self, "lags_s", lags)
        for name in ("threshold", "simpler_margin"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"{name}: expected a number >= 0, got {value}")
        if self.min_samples < 10:
            raise ConfigError(f"min_samples: expected an integer >= 10, got {self.min_samples}")


# --------------------------------------------------------------------------- the thrust


def motor_outputs(pwm_us: np.ndarray) -> np.ndarray:
    """ArduSub's motor outputs ``(..., 4)`` in [-1, 1] of pulse widths ``(..., 4)`` µs:
    ``(pwm - 1500) / 400`` (``calc_thrust_to_pwm``: ``1500 + thrust * 400``)."""
    return np.clip((np.asarray(pwm_us, dtype=float) - 1500.0) / 400.0, -1.0, 1.0)


def body_force_n(pwm_us: np.ndarray, spec: ThrusterSpec) -> np.ndarray:
    """The horizontal thrusters' body force ``(..., 2)`` (surge, sway; N) of motors 1-4's pulse
    widths ``(..., 4)`` µs."""
    out = motor_outputs(pwm_us)
    thrust = np.where(out >= 0, out * spec.forward_max_n, out * spec.reverse_max_n)
    a = math.radians(spec.angle_deg)
    direction = VECTORED_FORWARD_LATERAL * np.array([math.cos(a), math.sin(a)])  # (4, 2)
    return thrust @ direction


def lagged_force(force: np.ndarray, dt_s: float, lag_s: float) -> np.ndarray:
    """``force (M, 2)`` through a first-order lag of time constant ``lag_s`` (0: unchanged),
    held over each step, starting at the first sample (``w_n = φ w_{n-1} + (1 - φ) f_n``)."""
    f = np.asarray(force, dtype=float)
    if lag_s <= 0 or f.shape[0] == 0:
        return f
    phi = math.exp(-dt_s / lag_s)
    out = np.empty_like(f)
    w = f[0].copy()
    for n in range(f.shape[0]):
        w = phi * w + (1.0 - phi) * f[n]
        out[n] = w
    return out


# --------------------------------------------------------------------------- the fit

#: Ridge of the 3x3 normal equations, relative to their trace (a window whose thrust or drag
#: columns are degenerate gets a finite RSS).
_RIDGE = 1e-10


def _rotate_to_body(heading_rad: np.ndarray, ned: np.ndarray) -> np.ndarray:
    """NED vectors ``(..., M, 2)`` in the body frames of headings ``(M,)``."""
    c, s = np.cos(heading_rad), np.sin(heading_rad)
    return np.stack([c * ned[..., 0] + s * ned[..., 1], -s * ned[..., 0] + c * ned[..., 1]], -1)


@dataclass(frozen=True)
class _Window:
    accel_body: np.ndarray  # (M, 2) m/s^2
    vel_ned: np.ndarray  # (M, 2) m/s
    pos_m: np.ndarray  # (M, 2) m
    cos_psi: np.ndarray  # (M,)
    sin_psi: np.ndarray  # (M,)
    force_body: np.ndarray  # (M, 2) N, lagged

    def rss(self, kind: DisturbanceKind, thetas: np.ndarray) -> np.ndarray:
        """RSS ``(G,)`` of the family's ``G`` parameter vectors ``(G, P)``
        (:func:`companion.nav.filters.thrust_projected_rss`)."""
        from companion.nav import filters  # numba: loaded at first use

        return filters.thrust_projected_rss(
            filters.KIND_CODE[kind], np.ascontiguousarray(thetas, dtype=float), self.pos_m,
            self.vel_ned, self.cos_psi, self.sin_psi, self.accel_body, self.force_body, _RIDGE,
        )  # fmt: skip


def _grid(kind: DisturbanceKind, pos_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The family's start grid ``(G, P)``, its bounds ``(P,)`` and first search steps ``(P,)``."""
    lo_p, hi_p = pos_m.min(axis=0), pos_m.max(axis=0)
    if kind is K.CONSTANT:
        g = np.linspace(-0.6, 0.6, 13)
        grid = np.array([[a, b] for a in g for b in g])
        return grid, np.array([[-1.0, -1.0], [1.0, 1.0]]), np.array([0.05, 0.05])
    ks = (-0.4, -0.15, 0.15, 0.4)
    if kind is K.SWIRL:
        xs = np.linspace(lo_p[0] - 5.0, hi_p[0] + 5.0, 7)
        ys = np.linspace(lo_p[1] - 5.0, hi_p[1] + 5.0, 7)
        grid = np.array([[k, x, y] for k in ks for x in xs for y in ys])
        bounds = np.array([[-1.0, lo_p[0] - 50.0, lo_p[1] - 50.0],
                           [1.0, hi_p[0] + 50.0, hi_p[1] + 50.0]])  # fmt: skip
        return grid, bounds, np.array([0.05, 1.0, 1.0])
    c = 1 if kind is K.HCURRENT else 0  # across the current: east for H, north for V
    cs = np.linspace(lo_p[c] - 5.0, hi_p[c] + 5.0, 11)
    grid = np.array([[k, x, w] for k in ks for x in cs for w in (1.0, 2.5, 5.0, 10.0)])
    bounds = np.array([[-1.0, lo_p[c] - 10.0, 0.5], [1.0, hi_p[c] + 10.0, 20.0]])
    return grid, bounds, np.array([0.05, 0.5, 0.5])


def _search(
    windows: list[_Window], kind: DisturbanceKind, starts: int = 3, rounds: int = 10
) -> float:
    """The family's least RSS: its grid in each of ``windows`` (the same samples through other
    thruster lags), then in the window whose grid did best the grid's best ``starts``
    candidates, all moved together by a pattern search (every ±step neighbour of each
    parameter; a start's step halves when none is better) for ``rounds`` rounds."""
    grid, bounds, step0 = _grid(kind, windows[0].pos_m)
    on_grid = [w.rss(kind, grid) for w in windows]
    best = int(np.argmin([r.min() for r in on_grid]))
    window, rss = windows[best], on_grid[best]
    order = np.argsort(rss)[:starts]
    x, fx = grid[order].copy(), rss[order].copy()  # (S, P), (S,)
    n_s, n_p = x.shape
    step = np.tile(step0, (n_s, 1))
    moves = np.vstack([np.eye(n_p), -np.eye(n_p)])  # (2P, P)
    for _ in range(rounds):
        cand = np.clip(x[:, None, :] + moves[None] * step[:, None, :], bounds[0], bounds[1])
        fc = window.rss(kind, cand.reshape(-1, n_p)).reshape(n_s, 2 * n_p)
        j = np.argmin(fc, axis=1)
        better = fc[np.arange(n_s), j] < fx
        x[better] = cand[np.arange(n_s), j][better]
        fx[better] = fc[np.arange(n_s), j][better]
        step[~better] /= 2.0
    return float(fx.min())


def thrust_statistics(
    state: np.ndarray,
    next_state: np.ndarray,
    force_body_n: np.ndarray,
    heading_rad: np.ndarray,
    dt_s: float,
    families: tuple[DisturbanceKind, ...],
    opts: ThrustOptions,
) -> tuple[dict[DisturbanceKind, float], float]:
    """Each family's statistic ``N log(RSS_none / RSS_f)`` (module docstring) on the samples
    ``(s_n, s_{n+1})`` — ``state``/``next_state`` ``(M, 4)`` (north, east m, v_n, v_e m/s),
    ``force_body_n (M, 2)`` the thrusters' body force over the step (unlagged), ``heading_rad
    (M,)`` at s_n — and the thruster lag (s) chosen on the no-field fit.  Raises ValueError on
    shapes that do not match or non-finite values."""
    s, s1 = np.asarray(state, dtype=float), np.asarray(next_state, dtype=float)
    f, psi = np.asarray(force_body_n, dtype=float), np.asarray(heading_rad, dtype=float)
    m = s.shape[0]
    if s.shape != (m, 4) or s1.shape != (m, 4) or f.shape != (m, 2) or psi.shape != (m,):
        raise ValueError(
            f"thrust_statistics: expected state, next_state (M, 4), force (M, 2), heading (M,);"
            f" got {s.shape}, {s1.shape}, {f.shape}, {psi.shape}"
        )
    if not all(np.all(np.isfinite(a)) for a in (s, s1, f, psi)):
        raise ValueError("thrust_statistics: non-finite values in the window")
    accel = _rotate_to_body(psi, (s1[:, 2:] - s[:, 2:]) / dt_s)
    pos, vel = np.ascontiguousarray(s[:, :2]), np.ascontiguousarray(s[:, 2:])
    cos_psi, sin_psi = np.cos(psi), np.sin(psi)
    windows = {
        lag: _Window(accel, vel, pos, cos_psi, sin_psi, lagged_force(f, dt_s, lag))
        for lag in opts.lags_s
    }
    none_rss = {lag: float(w.rss(K.NONE, np.zeros((1, 0)))[0]) for lag, w in windows.items()}
    lag = min(none_rss, key=lambda k: none_rss[k])
    rss_none = none_rss[lag]
    # each family at the no-field fit's lag and its neighbours on the grid (a field changes
    # which lag fits best; the grid's full span cost more and gave the same selections on the
    # development seeds, docs/identification.md)
    lags = sorted(opts.lags_s)
    i = lags.index(lag)
    near = [windows[v] for v in lags[max(i - 1, 0) : i + 2]]
    n_res = 2 * m
    floor = 1e-12 * n_res
    stats = {}
    for kind in families:
        rss_f = min(_search(near, kind), rss_none)  # the family nests "none" (k = 0)
        stats[kind] = n_res * math.log(max(rss_none, floor) / max(rss_f, floor))
    return stats, lag


def select_kind(stats: dict[DisturbanceKind, float], opts: ThrustOptions) -> DisturbanceKind:
    """The trajectory fit's rule on these statistics: "none" unless a field beats it by
    ``threshold``; the constant field unless a three-parameter family beats it by
    ``simpler_margin``."""
    three = [k for k in _THREE if k in stats]
    best: DisturbanceKind | None = K.CONSTANT if K.CONSTANT in stats else None
    if three:
        top = max(three, key=lambda k: stats[k])
        if best is None or stats[top] - stats[K.CONSTANT] > opts.simpler_margin:
            best = top
    if best is None or stats[best] <= opts.threshold:
        return K.NONE
    return best
