"""Where the vehicle may go and where it is going: the operating area and the goal.

The Pilot tracks a reference state ``s_ref = (north, east, 0, 0)``: the cost of eq. 8 is taken
on ``s - s_ref``, and the MPC's position box is the operating area in world coordinates (the
vehicle's local NED frame, metres).  The paper's experiments are the special case goal
``(0, 0)`` and area ``north, east in [-10, 10]`` (the defaults).

Pure values and checks, no I/O: :class:`AreaConfig` (``navigation.area``),
:class:`NavigationConfig` (``navigation.area`` and ``navigation.goal``), :func:`goal_state` and
:func:`parse_goal` (the ``--goal N,E`` text).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from companion.errors import ConfigError, GoalOutsideArea
from companion.nav.guidance import LegConfig

__all__ = [
    "AreaConfig",
    "NavigationConfig",
    "GoalOutsideArea",
    "goal_state",
    "parse_goal",
]


def _limits(name: str, value: object) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in value)  # type: ignore[union-attr]
    except (TypeError, ValueError):
        raise ConfigError(f"{name}: expected [low, high] in metres, got {value!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ConfigError(f"{name}: expected finite [low, high] with low < high, got {[lo, hi]}")
    return lo, hi


@dataclass(frozen=True)
class AreaConfig:
    """The operating area: ``north`` and ``east`` limits ``[low, high]`` in metres (local NED).

    Default: the paper's box, ``|x|, |y| <= 10 m``.
    """

    north: tuple[float, float] = (-10.0, 10.0)
    east: tuple[float, float] = (-10.0, 10.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "north", _limits("north", self.north))
        object.__setattr__(self, "east", _limits("east", self.east))

    @property
    def lower_ne_m(self) -> np.ndarray:
        """``(2,)`` lower (north, east) limits."""
        return np.array([self.north[0], self.east[0]])

    @property
    def upper_ne_m(self) -> np.ndarray:
        """``(2,)`` upper (north, east) limits."""
        return np.array([self.north[1], self.east[1]])

    def contains(self, north_m: float, east_m: float) -> bool:
        return self.outside_axis(north_m, east_m) is None

    def outside_axis(self, north_m: float, east_m: float) -> str | None:
        """``"north"`` or ``"east"``: the first axis on which the point leaves the area (None
        when inside, limits included); a non-finite coordinate is outside."""
        for axis, value, (lo, hi) in (("north", north_m, self.north), ("east", east_m, self.east)):
            if not (math.isfinite(value) and lo <= value <= hi):
                return axis
        return None

    def describe(self) -> str:
        n, e = self.north, self.east
        return f"north [{n[0]:g}, {n[1]:g}] m, east [{e[0]:g}, {e[1]:g}] m"

    def check_goal(
        self, goal_ne_m: tuple[float, float] | np.ndarray, *, what: str = "goal"
    ) -> None:
        """Raise :class:`GoalOutsideArea` naming the point and the area when it is outside."""
        north, east = (float(v) for v in goal_ne_m)
        axis = self.outside_axis(north, east)
        if axis is not None:
            raise GoalOutsideArea(
                f"{what} (north {north:g} m, east {east:g} m) is outside the operating area "
                f"({self.describe()}): {axis} is out of range; widen navigation.area or "
                f"choose another {what}"
            )


@dataclass(frozen=True)
class NavigationConfig:
    """``navigation:`` in the companion's config: the operating area, the initial goal and how
    mission legs are flown."""

    area: AreaConfig = field(default_factory=AreaConfig)
    goal: tuple[float, float] = (0.0, 0.0)
    #: how mission legs are flown (path following, companion.nav.guidance); a goal alone is
    #: always the paper's cost
    legs: LegConfig = field(default_factory=LegConfig)

    def __post_init__(self) -> None:
        try:
            north, east = (float(v) for v in self.goal)
        except (TypeError, ValueError):
            raise ConfigError(
                f"goal: expected [north, east] in metres, got {self.goal!r}"
            ) from None
        object.__setattr__(self, "goal", (north, east))
        try:
            self.area.check_goal(self.goal)
        except GoalOutsideArea as exc:
            raise ConfigError(f"goal: {exc}") from None


def goal_state(goal_ne_m: tuple[float, float] | np.ndarray) -> np.ndarray:
    """The reference state ``(4,)`` of a goal: ``(north, east, 0, 0)`` (at rest there)."""
    north, east = (float(v) for v in goal_ne_m)
    return np.array([north, east, 0.0, 0.0])


def parse_goal(text: str) -> tuple[float, float]:
    """``"N,E"`` (metres, local NED) -> ``(north, east)``; ConfigError naming the text."""
    parts = text.split(",")
    try:
        if len(parts) != 2:
            raise ValueError
        north, east = float(parts[0]), float(parts[1])
    except ValueError:
        raise ConfigError(f"--goal: expected N,E in metres (e.g. 5,-3), got {text!r}") from None
    if not (math.isfinite(north) and math.isfinite(east)):
        raise ConfigError(f"--goal: expected finite numbers, got {text!r}")
    return north, east


def velocity_setpoint(
    state_estimate: np.ndarray, command_m_s2: np.ndarray, lead_s: float
) -> np.ndarray:
    """The velocity setpoint ``(2,)`` m/s that carries the MPC's input ``(2,)`` to a vehicle
    that takes velocity targets (ArduSub's GUIDED): ``v̂ + u·lead_s``, with v̂ the state
    estimate's velocity (``state_estimate`` ``(4,)``: north, east, vn, ve).

    ArduSub's velocity loop does not reach a target in one step: its P gain acts through the
    lean-angle-to-throttle map (full throttle at a 1.6 m/s error with PSC_VELXY_P 6), so a lead
    of one control period (0.2 m/s at |u| = 2) would use an eighth of the thrust.  The Pilot
    identifies the closed loop's response to u whatever the lead (the paper's unknown
    kinematics); the lead only sets how much of the thrust the input box reaches."""
    return np.asarray(state_estimate, dtype=float)[2:4] + np.asarray(command_m_s2) * lead_s
