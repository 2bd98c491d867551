"""BlueROV2 Heavy in the horizontal plane: a 3-DOF Fossen model with vectored T200 thrusters.

State: pose ``eta = (n_m, e_m, psi_rad)`` (NED, heading from north, clockwise positive) and body
velocity over ground ``nu = (u_m_s, v_m_s, r_rad_s)`` (surge forward, sway to starboard, yaw
rate).  Depth, roll and pitch are held (out of scope).  With the water's velocity ``v_c`` (NED,
``(2,)`` m/s) taken as irrotational and uniform at the vehicle, ``nu_c = R(psi)^T (v_c, 0)`` and
the relative velocity ``nu_r = nu - nu_c`` (Fossen 2011, Handbook of Marine Craft Hydrodynamics
and Motion Control, Ch. 10, equations of relative motion in a current)::

    M_RB nu_dot + C_RB(nu) nu + M_A nu_r_dot + C_A(nu_r) nu_r + D(nu_r) nu_r = tau
    eta_dot = R(psi) nu

    M_RB = diag(m, m, I_z)                        C_RB(nu) nu = (-m r v, m r u, 0)
    M_A  = diag(X_ud, Y_vd, N_rd)   (magnitudes)  C_A(nu_r) nu_r = (Y_vd v_r r, -X_ud u_r r,
                                                                    (X_ud - Y_vd) u_r v_r)
    D(nu_r) nu_r = ((X_u + X_uu |u_r|) u_r, (Y_v + Y_vv |v_r|) v_r, (N_r + N_rr |r|) r)

C_RB is the linear-velocity-independent parametrisation, so both C matrices are skew-symmetric
and, with no thrust and no current, ``d/dt (1/2 nu^T M nu) = -nu^T D nu <= 0``.  For a current
constant in NED, ``nu_c_dot = (r nu_c,y, -r nu_c,x, 0)`` (the body frame turns under it), so we
integrate ``(M_RB + M_A) nu_dot = tau - C_RB(nu) nu - C_A(nu_r) nu_r - D(nu_r) nu_r
+ M_A nu_c_dot``: a vehicle drifting with the water (``nu_r = 0``) then stays drifting with it.

Thrusters: the four horizontal T200s of the vectored frame at 45 degrees (the BlueROV2 and the
Heavy share this layout).  Motor ``i`` at body position ``(x_i, y_i)`` pushes along
``d_i = (f_i cos a, l_i sin a)`` with thrust ``T_i`` (positive = the T200's forward direction),
``(f_i, l_i, y_i)`` being ArduSub's AP_Motors6DOF ``SUB_FRAME_VECTORED`` factors.  Each thrust is
limited to the T200's forward/reverse maximum and follows its command through a first-order lag
``T_dot = (T_cmd - T) / tau_t``.  The integration is RK4 over the 10-vector
``(n, e, psi, u, v, r, T_1..T_4)`` at a fixed sub-step of at most ``MAX_SUBSTEP_S``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from simbridge.errors import ScenarioError

__all__ = [
    "BlueROV2Params",
    "BlueROV2Plant",
    "ARDUSUB_VECTORED_FACTORS",
    "MAX_SUBSTEP_S",
    "KGF_N",
    "allocation_matrix",
    "allocate_force",
    "mix_throttle",
    "thrust_from_motor_output",
    "ideal_force_from_accel",
    "rotation_2d",
    "body_derivatives",
    "HEADING_OMEGA_RAD_S",
    "HEADING_ZETA",
]

#: One kilogram-force in newtons (standard gravity, CGPM 1901).
KGF_N = 9.80665

#: Integration sub-step bound, s (``dt_s = 0.1`` is taken in 10 RK4 sub-steps).
MAX_SUBSTEP_S = 0.01

#: ArduSub ``AP_Motors6DOF::setup_motors``, ``case SUB_FRAME_VECTORED``: per motor
#: ``(yaw, forward, lateral)`` factors of motors 1-4 (front right, front left, rear right, rear
#: left).  ``add_motor_raw_6dof(AP_MOTORS_MOT_1, 0, 0, 1.0f, 0, -1.0f, 1.0f, 1)`` etc. (ArduPilot
#: libraries/AP_Motors/AP_Motors6DOF.cpp).  Rows: motors; columns: forward, lateral, yaw.
ARDUSUB_VECTORED_FACTORS = np.array(
    [
        [-1.0, 1.0, 1.0],  # motor 1, front right
        [-1.0, -1.0, -1.0],  # motor 2, front left
        [1.0, 1.0, -1.0],  # motor 3, rear right
        [1.0, -1.0, 1.0],  # motor 4, rear left
    ]
)

#: Body positions' signs (x forward, y starboard) of motors 1-4, in ArduSub's numbering.
_POSITION_SIGNS = np.array([[1.0, 1.0], [1.0, -1.0], [-1.0, 1.0], [-1.0, -1.0]])

#: The ideal autopilot's heading loop: natural frequency (rad/s) and damping ratio.
HEADING_OMEGA_RAD_S = 1.0
HEADING_ZETA = 1.0


@dataclass(frozen=True)
class BlueROV2Params:
    """BlueROV2 Heavy horizontal-plane parameters (SI; damping and added mass as magnitudes).

    Sources: [vB22] von Benzon, Sorensen, Uth, Jouffroy, Liniger, Pedersen 2022, "An Open-Source
    Benchmark Simulator: Control of a BlueROV2 Underwater Robot", J. Mar. Sci. Eng. 10(12) 1898,
    Table A1 (values as transcribed in public code that cites that table; the hydrodynamic
    values there come from Wu 2018, MSc thesis, Flinders University, and Einarsson & Lipenitis
    2020, per [vB22]); [T200] Blue Robotics T200 documentation, specification table
    (bluerobotics/bluerobotics.github.io thrusters/t200.md, commit 0b3da368); [hippo]
    HippoCampusRobotics hippo_sim BlueROV thruster xacro (horizontal thrusters at
    (+-0.14, +-0.10) m, yawed +-45 degrees).
    """

    mass_kg: float = 13.5  # [vB22] Table A1, m
    iz_kg_m2: float = 0.37  # [vB22] Table A1, I_z
    x_udot_kg: float = 6.36  # [vB22] Table A1, added mass surge |X_udot|
    y_vdot_kg: float = 7.12  # [vB22] Table A1, added mass sway |Y_vdot|
    n_rdot_kg_m2: float = 0.222  # [vB22] Table A1, added inertia yaw |N_rdot|
    x_u_n_s_m: float = 13.7  # [vB22] Table A1, linear damping surge |X_u|
    y_v_n_s_m: float = 0.0  # [vB22] Table A1, linear damping sway |Y_v|
    n_r_n_m_s: float = 0.0  # [vB22] Table A1, linear damping yaw |N_r|
    x_uu_n_s2_m2: float = 141.0  # [vB22] Table A1, quadratic damping surge |X_u|u||
    y_vv_n_s2_m2: float = 217.0  # [vB22] Table A1, quadratic damping sway |Y_v|v||
    n_rr_n_m_s2: float = 1.5  # [vB22] Table A1, |N_r|r||: two transcriptions say 1.5, one 1.15
    thrust_forward_max_n: float = 5.1 * KGF_N  # [T200] max forward thrust @ 16 V, 5.1 kgf
    thrust_reverse_max_n: float = 4.1 * KGF_N  # [T200] max reverse thrust @ 16 V, 4.1 kgf
    thruster_x_m: float = 0.14  # [hippo] |x| of the horizontal thrusters
    thruster_y_m: float = 0.10  # [hippo] |y| of the horizontal thrusters
    thruster_angle_rad: float = math.pi / 4  # vectored frame, 45 degrees ([hippo], ArduSub)
    thruster_time_constant_s: float = 0.1  # NOT SOURCED: justified in docs/vehicle-and-sea.md

    def __post_init__(self) -> None:
        positive = ("mass_kg", "iz_kg_m2", "thrust_forward_max_n", "thrust_reverse_max_n")
        positive += ("thruster_x_m", "thruster_y_m", "thruster_time_constant_s")
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ScenarioError(f"{f.name}: expected a number, got {value!r}")
            if not math.isfinite(value):
                raise ScenarioError(f"{f.name}: expected a finite number, got {value!r}")
            if f.name in positive and not value > 0:
                raise ScenarioError(f"{f.name}: expected a number > 0, got {value!r}")
            if value < 0:
                raise ScenarioError(f"{f.name}: expected a number >= 0, got {value!r}")
            object.__setattr__(self, f.name, float(value))
        if not 0 < self.thruster_angle_rad < math.pi / 2:
            raise ScenarioError(
                f"thruster_angle_rad: expected a number in (0, pi/2), got {self.thruster_angle_rad}"
            )

    @property
    def mass_matrix(self) -> np.ndarray:
        """``M = M_RB + M_A`` ``(3, 3)`` (kg, kg, kg m^2)."""
        return np.diag(
            [
                self.mass_kg + self.x_udot_kg,
                self.mass_kg + self.y_vdot_kg,
                self.iz_kg_m2 + self.n_rdot_kg_m2,
            ]
        )


def rotation_2d(psi_rad: float) -> np.ndarray:
    """``R(psi)`` ``(2, 2)``: body (forward, starboard) to NED (north, east)."""
    c, s = math.cos(psi_rad), math.sin(psi_rad)
    return np.array([[c, -s], [s, c]])


def allocation_matrix(params: BlueROV2Params) -> np.ndarray:
    """``B`` ``(3, 4)``: body ``(X N, Y N, N Nm)`` per newton of thrust of each motor."""
    f = ARDUSUB_VECTORED_FACTORS
    a = params.thruster_angle_rad
    dx, dy = f[:, 0] * math.cos(a), f[:, 1] * math.sin(a)
    x = _POSITION_SIGNS[:, 0] * params.thruster_x_m
    y = _POSITION_SIGNS[:, 1] * params.thruster_y_m
    return np.vstack([dx, dy, x * dy - y * dx])


def thrust_from_motor_output(output: np.ndarray, params: BlueROV2Params) -> np.ndarray:
    """Thrust ``(4,)`` N of motor outputs ``(4,)`` in [-1, 1] (1: full T200 forward thrust, -1:
    full reverse; linear in between, i.e. an ideally linearised ESC curve)."""
    out = np.clip(np.asarray(output, dtype=float), -1.0, 1.0)
    return np.where(out >= 0, out * params.thrust_forward_max_n, out * params.thrust_reverse_max_n)


def mix_throttle(throttle: np.ndarray) -> np.ndarray:
    """Motor outputs ``(4,)`` of ``(forward, lateral, yaw)`` throttle ``(3,)`` each in [-1, 1], as
    AP_Motors6DOF mixes them: ``o_i = forward f_i + lateral l_i + yaw y_i``, all divided by the
    largest ``|o_i|`` when it exceeds 1 (ArduSub's separate roll/pitch/yaw headroom logic is not
    modelled: only these three axes exist here)."""
    t = np.asarray(throttle, dtype=float)
    if t.shape != (3,) or not np.all(np.isfinite(t)):
        raise ValueError(f"throttle: expected (3,) finite [forward, lateral, yaw], got {t!r}")
    t = np.clip(t, -1.0, 1.0)
    out = ARDUSUB_VECTORED_FACTORS @ t
    peak = float(np.max(np.abs(out)))
    return out / peak if peak > 1.0 else out


def allocate_force(tau_body: np.ndarray, params: BlueROV2Params) -> np.ndarray:
    """Thrust commands ``(4,)`` N for a body force/moment demand ``(3,)`` ``(X N, Y N, N Nm)``.

    The minimum-norm solution ``T = B^+ tau`` (B is 3x4 of full rank, so a demand every thrust
    of which is within its limit is met exactly); when some thrust exceeds its limit, all four
    are scaled down by the same factor (the achieved force keeps the demand's direction).
    """
    tau = np.asarray(tau_body, dtype=float)
    if tau.shape != (3,) or not np.all(np.isfinite(tau)):
        raise ValueError(f"tau_body: expected (3,) finite [X, Y, N], got {tau!r}")
    thrust = np.linalg.pinv(allocation_matrix(params)) @ tau
    limit = np.where(thrust >= 0, params.thrust_forward_max_n, params.thrust_reverse_max_n)
    ratio = float(np.max(np.abs(thrust) / limit))
    return thrust / ratio if ratio > 1.0 else thrust


def body_derivatives(
    nu: np.ndarray, nu_c: np.ndarray, tau: np.ndarray, params: BlueROV2Params
) -> np.ndarray:
    """``nu_dot`` ``(3,)`` of body velocity ``nu`` ``(3,)``, current ``nu_c`` ``(2,)`` (body frame,
    m/s) and force ``tau`` ``(3,)`` (see the module docstring)."""
    p = params
    u, v, r = nu
    ur, vr = u - nu_c[0], v - nu_c[1]
    c_rb = np.array([-p.mass_kg * r * v, p.mass_kg * r * u, 0.0])
    c_a = np.array(
        [p.y_vdot_kg * vr * r, -p.x_udot_kg * ur * r, (p.x_udot_kg - p.y_vdot_kg) * ur * vr]
    )
    damp = np.array(
        [
            (p.x_u_n_s_m + p.x_uu_n_s2_m2 * abs(ur)) * ur,
            (p.y_v_n_s_m + p.y_vv_n_s2_m2 * abs(vr)) * vr,
            (p.n_r_n_m_s + p.n_rr_n_m_s2 * abs(r)) * r,
        ]
    )
    nuc_dot = np.array([r * nu_c[1], -r * nu_c[0], 0.0])
    added = np.array([p.x_udot_kg, p.y_vdot_kg, p.n_rdot_kg_m2]) * nuc_dot
    total = np.array(
        [p.mass_kg + p.x_udot_kg, p.mass_kg + p.y_vdot_kg, p.iz_kg_m2 + p.n_rdot_kg_m2]
    )
    return (tau - c_rb - c_a - damp + added) / total


def _wrap(angle_rad: float) -> float:
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def ideal_force_from_accel(
    accel_ned_m_s2: np.ndarray,
    psi_rad: float,
    r_rad_s: float,
    params: BlueROV2Params,
    psi_target_rad: float,
) -> np.ndarray:
    """The "ideal autopilot": body force ``(3,)`` ``(X N, Y N, N Nm)`` for a commanded NED
    acceleration ``(2,)`` m/s^2, holding heading ``psi_target_rad``.

    ``(X, Y) = diag(m + X_ud, m + Y_vd) R(psi)^T a`` (rigid plus added mass times the
    acceleration in body axes; drag and Coriolis are NOT compensated: they are the plant's
    departure from the paper's model), and
    ``N = (I_z + N_rd) (w^2 wrap(psi_t - psi) - 2 zeta w r)`` with ``w = HEADING_OMEGA_RAD_S``
    (1 rad/s) and ``zeta = HEADING_ZETA`` (1): a critically damped heading loop on the rigid plus
    added inertia (0.592 kg m^2: Kp = 0.592 Nm/rad, Kd = 1.18 Nm s/rad); the yaw drag adds damping.
    """
    a = np.asarray(accel_ned_m_s2, dtype=float)
    if a.shape != (2,) or not np.all(np.isfinite(a)):
        raise ValueError(f"accel_ned_m_s2: expected (2,) finite, got {a!r}")
    a_body = rotation_2d(psi_rad).T @ a
    inertia = params.iz_kg_m2 + params.n_rdot_kg_m2
    w, z = HEADING_OMEGA_RAD_S, HEADING_ZETA
    moment = inertia * (w * w * _wrap(psi_target_rad - psi_rad) - 2.0 * z * w * r_rad_s)
    return np.array(
        [
            (params.mass_kg + params.x_udot_kg) * a_body[0],
            (params.mass_kg + params.y_vdot_kg) * a_body[1],
            moment,
        ]
    )


def _check_vec(value: np.ndarray, shape: tuple[int, ...], name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != shape or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected finite shape {shape}, got {arr!r}")
    return arr


class BlueROV2Plant:
    """The BlueROV2 Heavy truth: pose, body velocity and the four horizontal thrusts."""

    def __init__(
        self,
        params: BlueROV2Params,
        *,
        state_ned: np.ndarray,
        psi_rad: float = 0.0,
        r_rad_s: float = 0.0,
    ) -> None:
        self.params = params
        s = _check_vec(state_ned, (4,), "state_ned")
        self._b = allocation_matrix(params)
        uv = rotation_2d(float(psi_rad)).T @ s[2:]
        # x = (n, e, psi, u, v, r, T_1..T_4)
        head = [s[0], s[1], float(psi_rad), uv[0], uv[1], float(r_rad_s)]
        self._x = np.concatenate([head, np.zeros(4)])
        self._thrust_cmd = np.zeros(4)

    # -- properties --------------------------------------------------------------------------
    @property
    def state_ned(self) -> np.ndarray:
        """``(4,)`` ``(n m, e m, vn m/s, ve m/s)``: position and NED velocity over ground."""
        v = rotation_2d(self._x[2]) @ self._x[3:5]
        return np.array([self._x[0], self._x[1], v[0], v[1]])

    @property
    def psi_rad(self) -> float:
        """Heading, rad, wrapped to [-pi, pi)."""
        return _wrap(float(self._x[2]))

    @property
    def nu(self) -> np.ndarray:
        """Body velocity over ground ``(3,)`` ``(u m/s, v m/s, r rad/s)``."""
        return self._x[3:6].copy()

    @property
    def thrust_n(self) -> np.ndarray:
        """Actual (lagged) thrust of motors 1-4 ``(4,)`` N."""
        return self._x[6:10].copy()

    @property
    def thrust_command_n(self) -> np.ndarray:
        """Last thrust command of motors 1-4 ``(4,)`` N (within the T200 limits)."""
        return self._thrust_cmd.copy()

    @property
    def motor_output(self) -> np.ndarray:
        """Last command of motors 1-4 as ArduSub's motor outputs ``(4,)`` in [-1, 1] (the
        inverse of :func:`thrust_from_motor_output`)."""
        p = self.params
        cmd = self._thrust_cmd
        return np.where(cmd >= 0, cmd / p.thrust_forward_max_n, cmd / p.thrust_reverse_max_n)

    def kinetic_energy_j(self) -> float:
        """``1/2 nu^T M nu`` with the rigid plus added mass, J."""
        nu = self._x[3:6]
        return float(0.5 * nu @ self.params.mass_matrix @ nu)

    # -- stepping ----------------------------------------------------------------------------
    def step(self, throttle: np.ndarray, water_velocity_ned_m_s: np.ndarray, dt_s: float) -> None:
        """Advance ``dt_s`` with ``(forward, lateral, yaw)`` throttle ``(3,)`` in [-1, 1] (each a
        fraction of that axis's maximum, mixed as AP_Motors6DOF does) in water moving at
        ``water_velocity_ned_m_s`` ``(2,)`` (held over the step)."""
        cmd = thrust_from_motor_output(mix_throttle(throttle), self.params)
        self._advance(cmd, water_velocity_ned_m_s, dt_s)

    def step_force(
        self, tau_body: np.ndarray, water_velocity_ned_m_s: np.ndarray, dt_s: float
    ) -> None:
        """Advance ``dt_s`` with a body force/moment demand ``(3,)`` ``(X N, Y N, N Nm)`` allocated
        to the thrusters by :func:`allocate_force` (the "ideal" autopilot's path)."""
        self._advance(allocate_force(tau_body, self.params), water_velocity_ned_m_s, dt_s)

    def _advance(self, thrust_cmd: np.ndarray, water: np.ndarray, dt_s: float) -> None:
        vc = _check_vec(water, (2,), "water_velocity_ned_m_s")
        if isinstance(dt_s, bool) or not (math.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"dt_s: expected a number > 0, got {dt_s!r}")
        self._thrust_cmd = np.asarray(thrust_cmd, dtype=float).copy()
        n_sub = max(1, math.ceil(dt_s / MAX_SUBSTEP_S - 1e-9))
        h = dt_s / n_sub
        x = self._x
        for _ in range(n_sub):
            k1 = self._deriv(x, vc)
            k2 = self._deriv(x + 0.5 * h * k1, vc)
            k3 = self._deriv(x + 0.5 * h * k2, vc)
            k4 = self._deriv(x + h * k3, vc)
            x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        self._x = x

    def _deriv(self, x: np.ndarray, vc_ned: np.ndarray) -> np.ndarray:
        # Scalar arithmetic (the same equations as :func:`body_derivatives`, which the tests
        # compare against): small numpy temporaries would dominate the cost here.
        p = self.params
        psi, u, v, r = float(x[2]), float(x[3]), float(x[4]), float(x[5])
        c, s = math.cos(psi), math.sin(psi)
        ucn, ucb = float(vc_ned[0]), float(vc_ned[1])
        nuc_x, nuc_y = c * ucn + s * ucb, -s * ucn + c * ucb
        ur, vr = u - nuc_x, v - nuc_y
        tx, ty, tn = (self._b @ x[6:10]).tolist()
        m, xa, ya, na = p.mass_kg, p.x_udot_kg, p.y_vdot_kg, p.n_rdot_kg_m2
        fx = tx + m * r * v - ya * vr * r - (p.x_u_n_s_m + p.x_uu_n_s2_m2 * abs(ur)) * ur
        fx += xa * r * nuc_y
        fy = ty - m * r * u + xa * ur * r - (p.y_v_n_s_m + p.y_vv_n_s2_m2 * abs(vr)) * vr
        fy -= ya * r * nuc_x
        fn = tn - (xa - ya) * ur * vr - (p.n_r_n_m_s + p.n_rr_n_m_s2 * abs(r)) * r
        out = np.empty(10)
        out[0] = c * u - s * v
        out[1] = s * u + c * v
        out[2] = r
        out[3] = fx / (m + xa)
        out[4] = fy / (m + ya)
        out[5] = fn / (p.iz_kg_m2 + na)
        out[6:10] = (self._thrust_cmd - x[6:10]) / p.thruster_time_constant_s
        return out
