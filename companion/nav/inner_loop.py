"""What the vehicle's own velocity loop makes of the companion's velocity setpoint.

With velocity setpoints (ArduSub's GUIDED) the MPC's input u is not what drives the thrusters:
the companion sends ``v_sp = v̂ + u·lead`` (:func:`companion.nav.navigation.velocity_setpoint`)
and ArduSub turns the error ``v_sp − v`` (v: its own velocity estimate, the one it reports in
LOCAL_POSITION_NED) into thrust.  Its law and default gains are public, and the companion knows
what it sent and what the vehicle reported, so it can compute the input the thrusters get:

1. the velocity PID, ``a = P·e + I``, ``I += I_gain·e·Δ`` (held when the output is limited in
   its direction, ``|I| <= IMAX``): ``AC_PID_2D::update_all`` / ``update_i``
   (``libraries/AC_PID/AC_PID_2D.cpp``), PSC_VELXY_P 6 (``ArduSub/Parameters.h``
   defaults_table), PSC_VELXY_I 0.5, IMAX 1000 cm/s² (``AC_PosControl.cpp``, Sub defaults);
   GUIDED's velocity mode has no position correction (``guided_vel_control_run`` calls
   ``stop_pos_xy_stabilisation``, ``ArduSub/mode_guided.cpp``);
2. the vector limit ``|a| <= g·tan(ANGLE_MAX)`` (``AC_PosControl::update_xy_controller``);
3. lean angles and their share of ANGLE_MAX (``AC_PosControl::accel_to_lean_angles``, then
   ``Sub::translate_pos_control_rp``), the body frame taken as NED (heading north);
4. with ``frame: vectored``, the motor mix's normalisation (``AP_Motors6DOF``,
   ``SUB_FRAME_VECTORED``: every horizontal motor takes ``±forward ± lateral``, all divided by
   the largest ``|output|`` above 1, so ``|forward| + |lateral| <= 1``).

5. with ``drag: quadratic``, the signed square root of each axis' share: against a drag
   ``D |v_r| v_r`` (the BlueROV2's, X_uu 141 and Y_vv 217 N s²/m² against X_u 13.7 N s/m,
   docs/vehicle-and-sea.md) a thrust share t holds the speed through the water
   ``sign(t) sqrt(|t| T_max / D)``, so the vehicle's velocity is that plus the water's: linear
   in this input and in the water's velocity field, which is what the identification's model
   assumes (with ``linear`` the field's pull would scale with the speed through the water).

The result is returned in the MPC's input units: times ``g·ANGLE_MAX / (P·lead)``, so that with
``drag: linear`` a small command with ``v̂`` equal to the reported velocity gives back u. The
measured reason (docs/identification.md, "What it gives"): the MPC's u sits on its bound in most
steps, the demand then on the vector limit, and a diagonal command gets about 0.5 of the thrust
per axis where a command along one axis gets 1.

Not modelled: the 5 Hz error and derivative filters (shorter than a control period), the
vehicle's heading (the lean and the mix are taken in NED), the thrusters' forward/reverse
asymmetry and their lag.  Pure arithmetic; the Pilot runs one per velocity-setpoint vehicle.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from companion.errors import ConfigError

__all__ = [
    "InnerLoopKind",
    "InnerLoopFrame",
    "InnerLoopDrag",
    "InnerLoopConfig",
    "GuidedInput",
    "GRAVITY_M_S2",
]

#: AP_Math's GRAVITY_MSS.
GRAVITY_M_S2 = 9.80665


class InnerLoopKind(enum.StrEnum):
    NONE = "none"  # identify on the MPC's u
    ARDUSUB_GUIDED = "ardusub_guided"  # identify on what ArduSub's GUIDED applies (above)


class InnerLoopDrag(enum.StrEnum):
    LINEAR = "linear"  # the input is the thrust share
    QUADRATIC = "quadratic"  # its signed square root: the speed it holds against v|v| drag


class InnerLoopFrame(enum.StrEnum):
    NONE = "none"  # no motor-mix stage
    VECTORED = "vectored"  # the BlueROV2's vectored frame: |forward| + |lateral| <= 1


@dataclass(frozen=True)
class InnerLoopConfig:
    """``inner_loop`` in config/companion.yaml: what the identification takes as its input when
    the commands go out as velocity setpoints (with acceleration setpoints it is always u)."""

    model: InnerLoopKind = InnerLoopKind.NONE  # opt-in: docs/identification.md, "What it gives"
    vel_xy_p: float = 6.0  # PSC_VELXY_P, 1/s
    vel_xy_i: float = 0.5  # PSC_VELXY_I, 1/s^2
    vel_xy_imax_m_s2: float = 10.0  # PSC_VELXY_IMAX, m/s^2
    angle_max_deg: float = 45.0  # ANGLE_MAX, deg
    frame: InnerLoopFrame = InnerLoopFrame.VECTORED
    drag: InnerLoopDrag = InnerLoopDrag.QUADRATIC

    def __post_init__(self) -> None:
        object.__setattr__(self, "model", InnerLoopKind(self.model))
        object.__setattr__(self, "frame", InnerLoopFrame(self.frame))
        object.__setattr__(self, "drag", InnerLoopDrag(self.drag))
        if not (self.vel_xy_p > 0 and math.isfinite(self.vel_xy_p)):
            raise ConfigError(f"vel_xy_p: expected a number > 0, got {self.vel_xy_p}")
        for name in ("vel_xy_i", "vel_xy_imax_m_s2"):
            value = getattr(self, name)
            if not (value >= 0 and math.isfinite(value)):
                raise ConfigError(f"{name}: expected a number >= 0, got {value}")
        if not (0 < self.angle_max_deg <= 85):
            raise ConfigError(
                f"angle_max_deg: expected a number in (0, 85], got {self.angle_max_deg}"
            )


class GuidedInput:
    """ArduSub GUIDED's velocity loop replayed on the companion's side (module docstring).

    ``step(v_sp, v_reported)`` once per control step, in order; :meth:`reset` when the vehicle's
    loop restarts (a new trajectory, a mode change)."""

    def __init__(self, config: InnerLoopConfig, *, dt_s: float, lead_s: float) -> None:
        if not (dt_s > 0 and lead_s > 0):
            raise ConfigError(f"GuidedInput: dt_s and lead_s must be > 0, got {dt_s}, {lead_s}")
        self.config = config
        self.dt_s = float(dt_s)
        self.angle_max = math.radians(config.angle_max_deg)
        self.accel_max = GRAVITY_M_S2 * math.tan(self.angle_max)
        #: throttle share -> the MPC's input units (a small u comes back as u)
        self.scale = GRAVITY_M_S2 * self.angle_max / (config.vel_xy_p * lead_s)
        self.reset()

    def reset(self) -> None:
        self.integrator = np.zeros(2)
        self._limit = np.zeros(2)

    def step(self, velocity_setpoint: np.ndarray, velocity_reported: np.ndarray) -> np.ndarray:
        """The effective input ``(2,)`` (MPC units) of one step's setpoint."""
        c = self.config
        e = np.asarray(velocity_setpoint, dtype=float) - np.asarray(velocity_reported, dtype=float)
        # AC_PID_2D::update_i: no growth in the direction of the limited output
        delta = e * (c.vel_xy_i * self.dt_s)
        before = float(np.hypot(*self.integrator))
        integ = self.integrator + delta
        if float(delta @ self._limit) > 0.0:
            integ = _limit_length(integ, before)
        self.integrator = _limit_length(integ, c.vel_xy_imax_m_s2)
        accel = c.vel_xy_p * e + self.integrator
        norm = float(np.hypot(*accel))
        if norm > self.accel_max:
            accel = accel * (self.accel_max / norm)
            self._limit = accel.copy()
        else:
            self._limit = np.zeros(2)
        # accel_to_lean_angles (forward = north, right = east) and translate_pos_control_rp
        pitch = math.atan(-accel[0] / GRAVITY_M_S2)
        roll = math.atan(accel[1] * math.cos(pitch) / GRAVITY_M_S2)
        lim = self.angle_max
        throttle = np.array([min(max(-pitch, -lim), lim), min(max(roll, -lim), lim)]) / lim
        if c.frame is InnerLoopFrame.VECTORED:
            peak = abs(throttle[0]) + abs(throttle[1])
            if peak > 1.0:
                throttle = throttle / peak
        if c.drag is InnerLoopDrag.QUADRATIC:
            throttle = np.sign(throttle) * np.sqrt(np.abs(throttle))
        return throttle * self.scale


def _limit_length(v: np.ndarray, max_length: float) -> np.ndarray:
    n = float(np.hypot(*v))
    return v * (max_length / n) if n > max_length and n > 0 else v
