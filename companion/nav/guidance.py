"""Path following for mission legs: the MPC's reference moves along the leg.

A goal alone (``navigation.goal``, ``--goal``) is the paper's problem: the cost of eq. 8 is taken
on ``s_k - s_ref`` with one ``s_ref = (goal, 0, 0)`` for every stage, and the vehicle goes to the
goal by whatever path the cost prefers (in a current, the field bends it).  A mission leg is a
line, from the previous waypoint (or where the vehicle was when the leg started) to the next
one, and ArduSub's AUTO flies it along that line at WPNAV_SPEED.  For a leg the Pilot therefore
gives the MPC one reference per stage (:func:`leg_reference`), the along-track path-following
reference of marine guidance (Fossen, *Handbook of Marine Craft Hydrodynamics and Motion
Control*, 2011, §10.3; Breivik and Fossen 2004):

* the vehicle's position ``p`` is projected on the leg ``a -> b`` (unit tangent ``t``, length
  ``L``): the along-track coordinate ``s_0 = clip((p - a)·t, 0, L)``; the cross-track error is
  the distance from ``p`` to the segment (:func:`cross_track_m`);
* stage ``k = 1..N`` of the horizon takes the point ``a + s_k t`` with
  ``s_k = min(s_0 + lookahead_m + speed_m_s · k · dt_s, L)``: a carrot that starts at the
  vehicle's own progress and runs ahead at the leg speed, so the along-track errors of the plan
  ask for the leg speed and the cross-track errors for the line, each under the same Q as the
  paper's goal; and the velocity ``(s_k - s_{k-1}) / dt_s · t`` (the leg speed along the leg,
  then zero once the carrot sits on ``b``), so the plan arrives at ``b`` at rest;
* because ``s_0`` is re-taken from the vehicle at every step (path following, not trajectory
  tracking), a vehicle that falls behind (against a current) is not chased by a clock: the
  carrot waits for it and only the line and the speed are asked for.

With the +D models the MPC's prediction already carries the estimated field along the plan
(:meth:`companion.nav.pilot.Pilot._prediction_offset`), so the plan leans into a current before
the vehicle is pushed off the line.

The leg speed (``navigation.legs.speed_m_s``) defaults to ArduSub's WPNAV_SPEED, 1.0 m/s
(``ArduSub/Parameters.h`` defaults_table ``{ "WPNAV_SPEED", 100.0f }`` in cm/s, overriding the
library's ``AC_WPNav.h`` ``WPNAV_WP_SPEED``), the speed the vehicle's own AUTO flies the same
legs at.

Pure functions on numpy arrays and a frozen config; no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.errors import ConfigError, ShapeError
from companion.nav.model import N_STATE

__all__ = ["Leg", "LegConfig", "leg_reference", "cross_track_m", "along_track_m", "WPNAV_SPEED_M_S"]

#: ArduSub's default WPNAV_SPEED (ArduSub/Parameters.h defaults_table: 100 cm/s).
WPNAV_SPEED_M_S = 1.0


@dataclass(frozen=True)
class LegConfig:
    """``navigation.legs``: how the Pilot flies a mission leg.

    ``follow``: follow the line from the previous waypoint (True), or go to each waypoint as a
    goal, the paper's cost (False).  ``speed_m_s``: the leg speed when the mission gives none
    (ArduSub's WPNAV_SPEED by default).  ``lookahead_m``: how far ahead of the vehicle's
    projection on the leg the carrot starts (0: at the projection).  ``convergence_s``: the
    time constant of the reference's approach to the line (:func:`leg_reference`; 0: on the
    line at every stage).  ``orbit``: run the exploration orbit (round the first item) on a
    leg too; by default a leg is flown from its first MPC step, the mission's turns being the
    excitation."""

    follow: bool = True
    speed_m_s: float = WPNAV_SPEED_M_S
    lookahead_m: float = 0.0
    #: tuned on bench-mission seeds 100-102 (docs/missions.md), never on the reported seeds
    convergence_s: float = 1.0
    orbit: bool = False

    def __post_init__(self) -> None:
        for name in ("follow", "orbit"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"{name}: expected true or false, got {getattr(self, name)!r}")
        for name, low in (("speed_m_s", 0.0), ("lookahead_m", None), ("convergence_s", None)):
            value = getattr(self, name)
            try:
                num = float(value)
            except (TypeError, ValueError):
                raise ConfigError(f"{name}: expected a number, got {value!r}") from None
            bad = not math.isfinite(num) or (num <= low if low is not None else num < 0)
            if bad:
                kind = "a positive" if low is not None else "a non-negative"
                raise ConfigError(f"{name}: expected {kind} finite number, got {value!r}")
            object.__setattr__(self, name, num)


def _vec2(name: str, value: object) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (2,):
        raise ShapeError(f"{name} must have shape (2,), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ShapeError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def _leg(start_ne_m: object, end_ne_m: object) -> tuple[np.ndarray, np.ndarray, float]:
    """``(a (2,), unit tangent (2,), length m)``; a zero-length leg has tangent 0."""
    a, b = _vec2("start_ne_m", start_ne_m), _vec2("end_ne_m", end_ne_m)
    ab = b - a
    length = float(math.hypot(ab[0], ab[1]))
    return a, (ab / length if length > 0.0 else np.zeros(2)), length


def along_track_m(position_ne_m: np.ndarray, start_ne_m: np.ndarray, end_ne_m: np.ndarray) -> float:
    """The along-track coordinate ``m`` of ``position (2,)``'s projection on the leg
    ``start (2,) -> end (2,)``, clipped to ``[0, leg length]``."""
    a, t, length = _leg(start_ne_m, end_ne_m)
    p = _vec2("position_ne_m", position_ne_m)
    return min(max(float((p - a) @ t), 0.0), length)


def cross_track_m(position_ne_m: np.ndarray, start_ne_m: np.ndarray, end_ne_m: np.ndarray) -> float:
    """Distance ``m`` from ``position (2,)`` to the segment ``start (2,)``-``end (2,)``."""
    a, t, _length = _leg(start_ne_m, end_ne_m)
    p = _vec2("position_ne_m", position_ne_m)
    closest = a + along_track_m(p, start_ne_m, end_ne_m) * t
    return float(math.hypot(*(p - closest)))


def leg_reference(
    position_ne_m: np.ndarray,
    start_ne_m: np.ndarray,
    end_ne_m: np.ndarray,
    *,
    speed_m_s: float,
    dt_s: float,
    horizon: int,
    lookahead_m: float = 0.0,
    convergence_s: float = 0.0,
) -> np.ndarray:
    """The MPC's reference ``(horizon, 4)`` (north m, east m, vn m/s, ve m/s) for stages
    ``k = 1..horizon`` on the leg ``start (2,) -> end (2,)`` seen from ``position (2,)``: the
    carrot of the module docstring.  With ``convergence_s > 0`` the reference does not sit on
    the line at once: its cross-track offset starts at the vehicle's, ``e_0``, and decays as
    ``e_0 exp(-k dt_s / convergence_s)`` (and its velocity has the matching cross-track part),
    the role the lookahead distance plays in line-of-sight guidance (approach the line at a
    rate proportional to the error); 0 asks for the line at every stage.  A zero-length leg
    gives ``(end, 0, 0)`` at every stage, the paper's goal reference."""
    if not (math.isfinite(speed_m_s) and speed_m_s > 0):
        raise ConfigError(f"leg_reference: speed_m_s must be positive, got {speed_m_s!r}")
    if not (math.isfinite(dt_s) and dt_s > 0):
        raise ConfigError(f"leg_reference: dt_s must be positive, got {dt_s!r}")
    if isinstance(horizon, bool) or int(horizon) != horizon or horizon < 1:
        raise ConfigError(f"leg_reference: horizon must be a positive integer, got {horizon!r}")
    if not (math.isfinite(lookahead_m) and lookahead_m >= 0):
        raise ConfigError(f"leg_reference: lookahead_m must be >= 0, got {lookahead_m!r}")
    if not (math.isfinite(convergence_s) and convergence_s >= 0):
        raise ConfigError(f"leg_reference: convergence_s must be >= 0, got {convergence_s!r}")
    a, t, length = _leg(start_ne_m, end_ne_m)
    s0 = along_track_m(position_ne_m, start_ne_m, end_ne_m)
    k = np.arange(0, int(horizon) + 1, dtype=float)
    s = np.minimum(s0 + lookahead_m + speed_m_s * dt_s * k, length)  # (horizon + 1,) m
    ref = np.empty((int(horizon), N_STATE))
    ref[:, :2] = a + s[1:, None] * t
    ref[:, 2:] = (np.diff(s) / dt_s)[:, None] * t
    if convergence_s > 0 and length > 0:
        normal = np.array([-t[1], t[0]])  # (2,) to the left of the leg
        e0 = float((_vec2("position_ne_m", position_ne_m) - a) @ normal)  # signed, m
        e = e0 * np.exp(-k * dt_s / convergence_s)  # (horizon + 1,) m
        ref[:, :2] += e[1:, None] * normal
        ref[:, 2:] += (np.diff(e) / dt_s)[:, None] * normal
    return ref


@dataclass(frozen=True)
class Leg:
    """A leg being flown: ``start_ne_m (2,) -> end_ne_m (2,)`` at ``speed_m_s``, the carrot
    ``lookahead_m`` ahead (validated by :meth:`make`)."""

    start_ne_m: tuple[float, float]
    end_ne_m: tuple[float, float]
    speed_m_s: float
    lookahead_m: float = 0.0
    convergence_s: float = 0.0

    @classmethod
    def make(
        cls,
        start_ne_m: object,
        end_ne_m: object,
        speed_m_s: float,
        lookahead_m: float = 0.0,
        convergence_s: float = 0.0,
    ) -> Leg:
        a, b = _vec2("start_ne_m", start_ne_m), _vec2("end_ne_m", end_ne_m)
        checked = LegConfig(
            speed_m_s=speed_m_s, lookahead_m=lookahead_m, convergence_s=convergence_s
        )  # the same checks
        return cls(
            (float(a[0]), float(a[1])), (float(b[0]), float(b[1])),
            checked.speed_m_s, checked.lookahead_m, checked.convergence_s,
        )  # fmt: skip

    def reference(self, position_ne_m: np.ndarray, dt_s: float, horizon: int) -> np.ndarray:
        """:func:`leg_reference` ``(horizon, 4)`` for this leg from ``position_ne_m (2,)``."""
        return leg_reference(
            position_ne_m, np.array(self.start_ne_m), np.array(self.end_ne_m),
            speed_m_s=self.speed_m_s, dt_s=dt_s, horizon=horizon, lookahead_m=self.lookahead_m,
            convergence_s=self.convergence_s,
        )  # fmt: skip
