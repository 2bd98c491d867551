"""Vehicle model and disturbance families of the paper (Barreno, Parras, Zazo 2023).

State ``s = (x_m, y_m, vx_m_s, vy_m_s)`` (shape ``(4,)``), control ``u = (ax_m_s2, ay_m_s2)``
(shape ``(2,)``).  The discrete dynamics are eq. 32-34::

    s_{n+1} = A s_n + B u_n + d(s_n),   d(s) = (0, 0, dt*dx(s), dt*dy(s))

The four disturbance families (eq. 2-4) are accelerations (m/s^2) on the horizontal plane, with
parameter vectors in this order (the scenario files use the same names):

==========  ======================  =========================================
family      params                  field (dx, dy)
==========  ======================  =========================================
constant    (k, alpha)              (k cos alpha, k sin alpha)
hcurrent    (k, y0, width)          (k exp(-(y-y0)^2/width^2), 0)
vcurrent    (k, x0, width)          (0, k exp(-(x-x0)^2/width^2))
swirl       (k, x0, y0)             k (y-y0, -(x-x0)) / r,  r = |p - p0|
==========  ======================  =========================================

The swirl is singular at its centre; we use ``r = sqrt((x-x0)^2 + (y-y0)^2 + eps^2)`` with
``eps = SWIRL_CORE_RADIUS_M`` (1 mm) on both sides (truth and estimator), which changes the field
by less than 1e-6 relative anywhere farther than 1 m from the centre.

Every family has an analytic Jacobian with respect to its parameters (the building block of the
paper's gradients 27, 29 and 31), checked against finite differences in the tests.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from companion.errors import ConfigError, ShapeError

__all__ = [
    "N_STATE",
    "N_INPUT",
    "SWIRL_CORE_RADIUS_M",
    "DisturbanceKind",
    "Disturbance",
    "PARAM_NAMES",
    "paper_matrices",
    "field_accel",
    "field_jacobian",
    "disturbance_state",
    "step_state",
]

N_STATE = 4
N_INPUT = 2
SWIRL_CORE_RADIUS_M = 1e-3


class DisturbanceKind(enum.StrEnum):
    """Disturbance family; the value is the name used in files, JSON and logs."""

    NONE = "none"
    CONSTANT = "constant"
    HCURRENT = "hcurrent"
    VCURRENT = "vcurrent"
    SWIRL = "swirl"


PARAM_NAMES: dict[DisturbanceKind, tuple[str, ...]] = {
    DisturbanceKind.NONE: (),
    DisturbanceKind.CONSTANT: ("k", "alpha"),
    DisturbanceKind.HCURRENT: ("k", "y0", "width"),
    DisturbanceKind.VCURRENT: ("k", "x0", "width"),
    DisturbanceKind.SWIRL: ("k", "x0", "y0"),
}

#: The families FDE chooses between, in the paper's table order.
FDE_FAMILIES: tuple[DisturbanceKind, ...] = (
    DisturbanceKind.SWIRL,
    DisturbanceKind.HCURRENT,
    DisturbanceKind.VCURRENT,
    DisturbanceKind.CONSTANT,
)


@dataclass(frozen=True)
class Disturbance:
    """One disturbance field: its family and its parameters (order as in :data:`PARAM_NAMES`)."""

    kind: DisturbanceKind
    params: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        kind = DisturbanceKind(self.kind)
        object.__setattr__(self, "kind", kind)
        params = tuple(float(p) for p in self.params)
        object.__setattr__(self, "params", params)
        expected = PARAM_NAMES[kind]
        if len(params) != len(expected):
            raise ConfigError(
                f"disturbance {kind.value!r} takes parameters {expected}, got {len(params)} values"
            )
        if not all(math.isfinite(p) for p in params):
            raise ConfigError(f"disturbance {kind.value!r} parameters must be finite: {params}")
        if kind in (DisturbanceKind.HCURRENT, DisturbanceKind.VCURRENT) and params[2] == 0.0:
            raise ConfigError(f"disturbance {kind.value!r}: width must be non-zero")

    @classmethod
    def from_dict(cls, kind: DisturbanceKind | str, values: dict[str, float]) -> Disturbance:
        kind = DisturbanceKind(kind)
        return cls(kind, tuple(float(values[name]) for name in PARAM_NAMES[kind]))

    def as_dict(self) -> dict[str, float]:
        """Parameters keyed by the scenario file's names."""
        return dict(zip(PARAM_NAMES[self.kind], self.params, strict=True))

    def accel(self, position_m: np.ndarray) -> np.ndarray:
        """Field at positions ``(M, 2)`` or ``(2,)``; same leading shape, in m/s^2."""
        pos = np.asarray(position_m, dtype=float)
        out = field_accel(self.kind, np.asarray(self.params), pos.reshape(-1, 2))
        return out.reshape(pos.shape)


def paper_matrices(dt_s: float = 0.1, friction_per_s: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """A ``(4, 4)`` and B ``(4, 2)`` of eq. 34 for time step ``dt_s`` and friction ``k_f``."""
    if not (dt_s > 0 and math.isfinite(dt_s)):
        raise ConfigError(f"dt must be a positive number of seconds, got {dt_s}")
    a = np.eye(N_STATE)
    a[0, 2] = a[1, 3] = dt_s
    a[2, 2] = a[3, 3] = 1.0 - friction_per_s * dt_s
    b = np.zeros((N_STATE, N_INPUT))
    b[2, 0] = b[3, 1] = dt_s
    return a, b


def _kind(kind: DisturbanceKind | str) -> DisturbanceKind:
    """The family as an enum member (a plain name such as ``"swirl"`` used to fall through the
    ``is`` tests: an all-zero Jacobian); unknown names raise :class:`ConfigError`."""
    try:
        return DisturbanceKind(kind)
    except ValueError:
        raise ConfigError(f"unknown disturbance kind {kind!r}") from None


def _positions(position_m: np.ndarray) -> np.ndarray:
    pos = np.asarray(position_m, dtype=float)
    if pos.ndim != 2 or pos.shape[1] != 2:
        raise ShapeError(f"positions must have shape (M, 2), got {pos.shape}")
    return pos


def field_accel(kind: DisturbanceKind, params: np.ndarray, position_m: np.ndarray) -> np.ndarray:
    """Disturbance acceleration ``(M, 2)`` in m/s^2 at positions ``(M, 2)`` in m (eq. 2-4)."""
    kind = _kind(kind)
    pos = _positions(position_m)
    x, y = pos[:, 0], pos[:, 1]
    out = np.zeros_like(pos)
    if kind is DisturbanceKind.NONE:
        return out
    p = np.asarray(params, dtype=float)
    if kind is DisturbanceKind.CONSTANT:
        out[:, 0] = p[0] * math.cos(p[1])
        out[:, 1] = p[0] * math.sin(p[1])
    elif kind is DisturbanceKind.HCURRENT:
        out[:, 0] = p[0] * np.exp(-((y - p[1]) ** 2) / p[2] ** 2)
    elif kind is DisturbanceKind.VCURRENT:
        out[:, 1] = p[0] * np.exp(-((x - p[1]) ** 2) / p[2] ** 2)
    elif kind is DisturbanceKind.SWIRL:
        a, b = x - p[1], y - p[2]
        r = np.sqrt(a * a + b * b + SWIRL_CORE_RADIUS_M**2)
        out[:, 0] = p[0] * b / r
        out[:, 1] = -p[0] * a / r
    else:  # pragma: no cover - enum is closed
        raise ConfigError(f"unknown disturbance kind {kind!r}")
    return out


def field_jacobian(kind: DisturbanceKind, params: np.ndarray, position_m: np.ndarray) -> np.ndarray:
    """Jacobian ``(M, 2, P)`` of :func:`field_accel` with respect to the family's parameters."""
    kind = _kind(kind)
    pos = _positions(position_m)
    x, y = pos[:, 0], pos[:, 1]
    m = pos.shape[0]
    n_p = len(PARAM_NAMES[kind])
    jac = np.zeros((m, 2, n_p))
    if kind is DisturbanceKind.NONE:
        return jac
    p = np.asarray(params, dtype=float)
    if kind is DisturbanceKind.CONSTANT:
        c, s = math.cos(p[1]), math.sin(p[1])
        jac[:, 0, 0], jac[:, 1, 0] = c, s
        jac[:, 0, 1], jac[:, 1, 1] = -p[0] * s, p[0] * c
    elif kind in (DisturbanceKind.HCURRENT, DisturbanceKind.VCURRENT):
        coord, row = (y, 0) if kind is DisturbanceKind.HCURRENT else (x, 1)
        k, c0, w = p
        dist = coord - c0
        kappa = np.exp(-(dist**2) / w**2)
        jac[:, row, 0] = kappa
        jac[:, row, 1] = k * kappa * 2.0 * dist / w**2
        jac[:, row, 2] = k * kappa * 2.0 * dist**2 / w**3
    elif kind is DisturbanceKind.SWIRL:
        k = p[0]
        a, b = x - p[1], y - p[2]
        r2 = a * a + b * b + SWIRL_CORE_RADIUS_M**2
        r = np.sqrt(r2)
        r3 = r2 * r
        jac[:, 0, 0] = b / r
        jac[:, 1, 0] = -a / r
        jac[:, 0, 1] = k * a * b / r3
        jac[:, 1, 1] = k * (r2 - a * a) / r3
        jac[:, 0, 2] = k * (b * b - r2) / r3
        jac[:, 1, 2] = -k * a * b / r3
    return jac


def disturbance_state(accel_m_s2: np.ndarray, dt_s: float) -> np.ndarray:
    """State-space disturbance ``(M, 4)`` (eq. 33: zeros on positions, dt*accel on velocities)."""
    acc = np.asarray(accel_m_s2, dtype=float).reshape(-1, 2)
    out = np.zeros((acc.shape[0], N_STATE))
    out[:, 2:] = dt_s * acc
    return out


def step_state(
    a: np.ndarray,
    b: np.ndarray,
    state: np.ndarray,
    control: np.ndarray,
    accel_m_s2: np.ndarray,
    dt_s: float,
) -> np.ndarray:
    """One step of eq. 33 for state ``(4,)``, control ``(2,)``, disturbance accel ``(2,)``."""
    nxt = a @ state + b @ control
    nxt[2:] += dt_s * np.asarray(accel_m_s2, dtype=float)
    return nxt
