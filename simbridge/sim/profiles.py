"""Autopilot profiles: what the vehicle does with the setpoints a companion sends.

A profile sits between the companion's SET_POSITION_TARGET_LOCAL_NED and the plant.  It decides
which setpoints are taken (:meth:`accepts`), and it integrates the plant over one step of the
episode (:meth:`advance`), returning the acceleration the plant received on average over the step
(the paper's u_n, for the cost and the truth log).

* :class:`IdealProfile` (``autopilot: ideal``, the paper's world): an acceleration setpoint
  (type_mask 0x0C3F) is applied as is, saturated at the actuator limit; a velocity setpoint
  (0x0DC7) goes through a deadbeat loop ``(v_sp - v) / dt``.  Bit-identical to the simulator
  before profiles existed.
* :class:`ArduSubProfile` (``autopilot: ardusub``): ArduSub 4.5's GUIDED, AUTO and POSHOLD over
  AC_PosControl and AC_WPNav (:mod:`simbridge.sim.ardusub`), with the controllers run at
  ``inner_rate_hz`` inside each step.  The rules and numbers, each with its ArduSub source
  file, are in ``docs/ardusub-behaviour.md``.

No I/O here: the MAVLink vehicle (:mod:`simbridge.vehicle.autopilot`) and the in-process episode
(:mod:`simbridge.sim.episode`) both drive a profile, so a lockstep run over MAVLink and
``simbridge episode --float32`` integrate the same arithmetic.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np

from simbridge.errors import SimbridgeError
from simbridge.sim.ardusub import modes
from simbridge.sim.ardusub.modes import ModeNumber
from simbridge.sim.ardusub.poscontrol import (
    HeadingHold,
    PosControlParams,
    PositionController,
    accel_ned_to_body,
    lean_throttle_from_accel,
)
from simbridge.sim.ardusub.wpnav import WaypointNavigator, WpNavParams

__all__ = [
    "AutopilotKind",
    "SetpointKind",
    "Setpoint",
    "Plant",
    "IdealProfile",
    "ArduSubProfile",
    "TYPE_MASK_ACCEL",
    "TYPE_MASK_VELOCITY",
]

#: The ideal profile's masks, yaw bits (0x0C00) cleared: acceleration only, velocity only.
TYPE_MASK_ACCEL = 0x003F
TYPE_MASK_VELOCITY = 0x01C7
_YAW_BITS = 0x0C00
MAV_FRAME_LOCAL_NED = 1


class AutopilotKind(enum.StrEnum):
    IDEAL = "ideal"
    ARDUSUB = "ardusub"


class SetpointKind(enum.StrEnum):
    ACCEL = "accel"
    VELOCITY = "velocity"
    POSITION = "position"
    POSITION_VELOCITY = "position_velocity"


@dataclass(frozen=True)
class Setpoint:
    """A setpoint the vehicle took: the fields its kind uses, NED metres and seconds."""

    t_ms: int  # time_boot_ms of the setpoint (the state it answers)
    kind: SetpointKind
    position_m: tuple[float, float] = (0.0, 0.0)
    velocity_m_s: tuple[float, float] = (0.0, 0.0)
    accel_m_s2: tuple[float, float] = (0.0, 0.0)


class Plant(Protocol):
    """What ArduSub's profile needs of the truth: the vehicle's own estimate (n, e, vn, ve) and
    one inner tick of the controller's demand (:mod:`simbridge.sim.plants.truth`)."""

    def nav_state(self) -> np.ndarray: ...

    def apply_autopilot(
        self, profile: ArduSubProfile, accel_ned_m_s2: np.ndarray, dt_s: float
    ) -> np.ndarray: ...


class IdealProfile:
    """The paper's vehicle: the setpoint is the acceleration (see the module docstring)."""

    kind = AutopilotKind.IDEAL

    def __init__(self, dt_s: float, *, accel_limit_m_s2: float) -> None:
        self.dt_s = dt_s
        self.limit = float(accel_limit_m_s2)

    def accepts(self, type_mask: int, frame: int) -> SetpointKind | None:
        if frame != MAV_FRAME_LOCAL_NED:
            return None
        mask = type_mask & ~_YAW_BITS
        if mask == TYPE_MASK_ACCEL:
            return SetpointKind.ACCEL
        if mask == TYPE_MASK_VELOCITY:
            return SetpointKind.VELOCITY
        return None

    def command(self, sp: Setpoint | None, state: np.ndarray) -> np.ndarray:
        """u ``(2,)`` m/s^2 for one step: zero without a setpoint."""
        if sp is None:
            return np.zeros(2)
        if sp.kind is SetpointKind.VELOCITY:
            return self.command_values(sp.velocity_m_s, True, state)
        return self.command_values(sp.accel_m_s2, False, state)

    def command_values(
        self, values: tuple[float, float], velocity: bool, state: np.ndarray
    ) -> np.ndarray:
        """u ``(2,)`` m/s^2 from a setpoint's two values: the acceleration, or the velocity
        through the deadbeat loop ``(v_sp - v) / dt``; saturated at the actuator limit."""
        v = np.array(values, dtype=float)
        if velocity:
            v = (v - state[2:4]) / self.dt_s
        return np.clip(v, -self.limit, self.limit)


@dataclass
class _Guided:
    kind: SetpointKind
    position_m: np.ndarray | None
    velocity_m_s: np.ndarray
    updated_s: float


class ArduSubProfile:
    """ArduSub's modes over the plant; see the module docstring and docs/ardusub-behaviour.md.

    Time ``t_s`` is the vehicle's boot time (n * dt).  ``mode`` is ArduSub's mode number
    (:mod:`simbridge.sim.ardusub.modes`).  The controllers see ``state`` as the vehicle's own
    estimate (the truth on the paper plant: a perfect EKF; the fused sensors on bluerov2).
    """

    kind = AutopilotKind.ARDUSUB

    def __init__(
        self,
        dt_s: float,
        *,
        accel_limit_m_s2: float,
        inner_rate_hz: float = 50.0,
        poscontrol: PosControlParams | None = None,
        wpnav: WpNavParams | None = None,
    ) -> None:
        n = dt_s * inner_rate_hz
        if not (math.isfinite(n) and n >= 1 and abs(n - round(n)) < 1e-9):
            raise SimbridgeError(
                f"inner_rate_hz: {inner_rate_hz} Hz must be a whole multiple of the step rate "
                f"{1 / dt_s:g} Hz"
            )
        self.dt_s = dt_s
        self.substeps = int(round(n))
        self.inner_dt_s = dt_s / self.substeps
        self.limit = float(accel_limit_m_s2)
        self.pos_params = poscontrol or PosControlParams()
        self.wp_params = wpnav or WpNavParams()
        self.pos = PositionController(self.pos_params)
        self.wp = WaypointNavigator(self.wp_params)
        self.mode = int(ModeNumber.MANUAL)
        self.armed = False
        self._guided: _Guided | None = None
        self._hold_m: np.ndarray | None = None  # POSHOLD's (and a timed-out GUIDED's) point
        self._leg = False  # AUTO (or GUIDED position target): the waypoint navigator drives
        self.nav_guided = False  # AUTO during a NAV_GUIDED_ENABLE item
        self.velocity_timeouts = 0
        self.heading = HeadingHold()  # the yaw hold (a plant with a heading: bluerov2)
        self._psi_target: float | None = None  # held heading: the one at mode entry

    # ------------------------------------------------------------------ decisions

    def accepts(self, type_mask: int, frame: int) -> SetpointKind | None:
        """The kind ArduSub makes of this mask and frame (GCS_MAVLink_Sub.cpp), None: dropped."""
        kind = modes.guided_setpoint_kind(type_mask & 0xFFFF, frame)
        return None if kind is None else SetpointKind[kind.name]

    def takes_setpoints(self) -> bool:
        """GUIDED, or AUTO inside a NAV_GUIDED_ENABLE item (GCS_MAVLink_Sub.cpp)."""
        return self.armed and modes.accepts_companion_setpoints(self.mode, self.nav_guided)

    # ------------------------------------------------------------------ mode changes

    def enter_mode(self, mode: int, state: np.ndarray, t_s: float) -> None:
        """What entering ``mode`` initialises (mode_guided.cpp guided_init: hold the stopping
        point; mode_poshold.cpp: hold here; AUTO: the caller starts a leg)."""
        self.mode = int(mode)
        self.nav_guided = False
        self._guided = None
        self._leg = False
        self.pos.reset(state[:2], state[2:4])
        self._hold_m = np.array(state[:2], dtype=float)
        self._psi_target = None  # the heading at entry is taken at the next yaw tick

    def guided(self, sp: Setpoint, state: np.ndarray, t_s: float) -> None:
        """A setpoint the vehicle took in GUIDED (guided_set_velocity / _destination /
        _destination_posvel in mode_guided.cpp)."""
        if sp.kind is SetpointKind.POSITION:
            self.wp.set_destination(self._target_or(state), np.array(sp.position_m, dtype=float))
            self._leg = True
            self._guided = None
            return
        self._leg = False
        self._guided = _Guided(
            sp.kind,
            None
            if sp.kind is SetpointKind.VELOCITY
            else np.array(sp.position_m, dtype=float),
            np.array(sp.velocity_m_s, dtype=float),
            t_s,
        )

    def start_leg(
        self, origin_m: np.ndarray, destination_m: np.ndarray, speed_m_s: float | None = None
    ) -> None:
        """AUTO: fly a NAV_WAYPOINT leg with the waypoint navigator (mode_auto.cpp), at
        ``speed_m_s`` (a mission's DO_CHANGE_SPEED; None: WPNAV_SPEED)."""
        self.nav_guided = False
        self._guided = None
        self._leg = True
        speed = self.wp_params.speed_m_s if speed_m_s is None else float(speed_m_s)
        if speed != self.wp.params.speed_m_s:
            self.wp.params = replace(self.wp.params, speed_m_s=speed)
        self.wp.set_destination(np.asarray(origin_m, dtype=float), np.asarray(destination_m))

    def start_nav_guided(self, state: np.ndarray) -> None:
        """AUTO reached a NAV_GUIDED_ENABLE item: companion setpoints drive (commands_logic.cpp
        do_nav_guided_enable -> auto_nav_guided_start, which starts from a position hold)."""
        self._leg = False
        self._guided = None
        self.nav_guided = True
        self._hold_m = np.array(state[:2], dtype=float)

    def leg_reached(self, pos_m: np.ndarray) -> bool:
        return self._leg and self.wp.reached(np.asarray(pos_m, dtype=float))

    def _target_or(self, state: np.ndarray) -> np.ndarray:
        return np.array(state[:2], dtype=float) if self._hold_m is None else self._hold_m.copy()

    # ------------------------------------------------------------------ control

    def _accel(self, state: np.ndarray, t_s: float, dt_s: float) -> np.ndarray:
        """One inner tick: the position controller's NED acceleration demand ``(2,)`` m/s^2
        for the mode (zero in the modes without horizontal position control: with no pilot
        input in SITL their horizontal thrust is zero)."""
        pos, vel = state[:2], state[2:4]
        if not self.armed or self.mode not in _POSITION_CONTROLLED:
            return np.zeros(2)
        if self.mode == ModeNumber.POSHOLD:  # mode_poshold.cpp: input_vel_accel_NE_cm(0, 0)
            return self.pos.update_shaped(
                pos_cmd_m=None, vel_cmd_m_s=np.zeros(2), pos_m=pos, vel_m_s=vel, dt_s=dt_s
            )
        g = self._guided
        if g is not None and t_s - g.updated_s > modes.GUIDED_VELOCITY_TIMEOUT_S:
            # mode_guided.cpp: no update for 3 s: the desired velocity goes to zero
            self.velocity_timeouts += 1
            if g.kind is SetpointKind.VELOCITY:
                self._guided = g = None
                self._hold_m = None
            else:  # position + velocity: the velocity part is zeroed, the position kept
                g.velocity_m_s = np.zeros(2)
                g.updated_s = math.inf
        if self._leg:
            target_pos, target_vel = self.wp.update(dt_s)
            return self.pos.update(
                pos_target_m=target_pos, vel_target_m_s=target_vel, pos_m=pos, vel_m_s=vel,
                dt_s=dt_s,
            )
        if g is not None:
            if g.kind is SetpointKind.VELOCITY:  # guided_vel_control_run: no position hold
                return self.pos.update(
                    pos_target_m=None, vel_target_m_s=g.velocity_m_s, pos_m=pos, vel_m_s=vel,
                    dt_s=dt_s,
                )
            assert g.position_m is not None  # guided_posvel_control_run
            g.position_m = g.position_m + g.velocity_m_s * dt_s
            return self.pos.update_shaped(
                pos_cmd_m=g.position_m, vel_cmd_m_s=g.velocity_m_s, pos_m=pos, vel_m_s=vel,
                dt_s=dt_s,
            )
        if self._hold_m is None:  # a timed-out velocity target: velocity zero, no hold
            return self.pos.update(
                pos_target_m=None, vel_target_m_s=np.zeros(2), pos_m=pos, vel_m_s=vel, dt_s=dt_s
            )
        return self.pos.update(  # guided_pos_control_start: hold the stopping point
            pos_target_m=self._hold_m, vel_target_m_s=np.zeros(2), pos_m=pos, vel_m_s=vel,
            dt_s=dt_s,
        )

    def throttle(self, accel_ned_m_s2: np.ndarray, yaw_rad: float = 0.0) -> np.ndarray:
        """[forward, lateral] in [-1, 1]: ArduSub's lean angles over ANGLE_MAX
        (AC_PosControl accel_to_lean_angles, Sub::translate_pos_control_rp)."""
        body = accel_ned_to_body(accel_ned_m_s2, yaw_rad)
        return lean_throttle_from_accel(body, self.pos_params.angle_max_rad)

    def yaw_throttle(self, psi_rad: float, r_rad_s: float, dt_s: float) -> float:
        """The yaw thruster command in [-1, 1] holding the heading at mode entry
        (:class:`~simbridge.sim.ardusub.poscontrol.HeadingHold`, ArduSub's ATC yaw defaults)."""
        if self._psi_target is None:
            self._psi_target = float(psi_rad)
            self.heading.reset()
        return self.heading.update(self._psi_target, psi_rad, r_rad_s, dt_s)

    def advance(self, plant: Plant, t_s: float) -> np.ndarray:
        """Integrate the plant over one step from boot time ``t_s``: at each inner tick the
        controller, seeing the vehicle's estimate (``plant.nav_state()``), gives a NED demand
        that the plant applies through ``plant.apply_autopilot`` (the paper plant: forward/
        lateral throttle times the actuator limit, heading north; bluerov2: throttle in its
        body frame plus the yaw hold).  Returns the mean acceleration ``(2,)`` m/s^2 the plant
        received (its acceleration-equivalent on bluerov2)."""
        total = np.zeros(2)
        h = self.inner_dt_s
        for k in range(self.substeps):
            demand = self._accel(plant.nav_state(), t_s + k * h, h)
            total += plant.apply_autopilot(self, demand, h)
        return total / self.substeps


#: ArduSub's modes with horizontal position control (the others get no horizontal thrust).
_POSITION_CONTROLLED = (ModeNumber.GUIDED, ModeNumber.AUTO, ModeNumber.POSHOLD)
