"""The truth object of one episode for either plant, behind one interface, and its factory.

:class:`simbridge.sim.physics.TruthVehicle` (the paper's plant) and :class:`BlueROV2Truth` both
offer what the episode (:class:`simbridge.sim.episode.EpisodeStepper`), the autopilot profiles
and the MAVLink vehicle use: ``state`` ``(4,)`` NED ``(n, e, vn, ve)`` over ground, ``step(u,
dt_s=None)`` with an acceleration command (the ideal autopilot), ``observe()``, ``last_field``,
``last_noise``, ``field_at(state)``, ``limit``, ``distance_m``, ``reset()``, and the two methods
the ArduSub profile drives a plant through: ``nav_state()`` (what the vehicle's own EKF says:
what its controllers see) and ``apply_autopilot(profile, accel_ned, dt_s)`` (one inner tick of
the position controller's demand; returns the acceleration-equivalent command it applied).

:func:`make_truth` builds the right one from a scenario; both the in-process episode and the
MAVLink vehicle (through EpisodeStepper) use it, so they integrate the same arithmetic.

BlueROV2 (``plant: bluerov2``):

* **water**: the scenario's disturbance family read as water velocity over ground
  (:func:`simbridge.sim.water.water_velocity_ned`, times ``speed_scale``) at the vehicle's
  position, plus Gauss-Markov turbulence (``plant.turbulence``) from the seed's plant stream.
  ``last_field`` is that water velocity ``(2,)`` m/s (NOT an acceleration) of the last step;
  ``field_at(state)`` the mean water velocity (no turbulence) at a state's position.
* **observation**: ``noise_std > 0`` (``--observation partial``) is the vehicle's fused estimate
  (:class:`simbridge.sim.sensors.SensorSuite`: DVL, delayed position fixes, a Kalman filter,
  with the scenario's ``sensors:`` or their defaults, from the seed's sensor stream);
  ``noise_std == 0`` (total) the exact state.  ``last_noise`` is ``observation - state``.
* **ideal autopilot** (``step(u)``): the commanded NED acceleration ``u`` (saturated at
  ``limit``) becomes a body force by :func:`simbridge.sim.plants.bluerov2.ideal_force_from_accel`
  (rigid plus added mass times the acceleration; drag not compensated), and the heading is held
  at the initial heading (``plant.heading``) by that function's critically damped PD on yaw.
* **ArduSub** (``apply_autopilot``): the position controller's NED demand becomes forward and
  lateral throttle through ArduSub's lean translation in the BODY frame (the plant's heading),
  the yaw throttle comes from the profile's :class:`~simbridge.sim.ardusub.poscontrol.HeadingHold`
  (ArduSub's yaw hold of the heading at mode entry), and the three are mixed onto the four
  thrusters (AP_Motors6DOF).  The returned command, for the cost and the logs, is the throttle
  rotated to NED times ``limit`` (what the paper plant would have received).
* ``last_thrust_ned_n`` ``(2,)`` N: the thrusters' horizontal force over the last step, in NED,
  averaged over it (trapezoidal over the plant's ticks; the lagged thrust, not the command):
  what the water and the drag were fought with, for analyses of what identification could
  see (``benchmarks/bluerov2_identification_bound.py``).
* The sensors advance once per scenario step ``dt`` (at the step boundaries); between them,
  over an autopilot's inner ticks, ``nav_state()`` is the estimate propagated by its own
  velocity (the EKF's constant-velocity prediction).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from simbridge.errors import ScenarioError
from simbridge.sim.physics import ACTUATOR_LIMIT_M_S2, TruthVehicle
from simbridge.sim.plants.bluerov2 import (
    BlueROV2Params,
    BlueROV2Plant,
    allocation_matrix,
    ideal_force_from_accel,
    rotation_2d,
)
from simbridge.sim.plants.spec import BlueROV2Spec, PaperPlantSpec
from simbridge.sim.scenario import Scenario
from simbridge.sim.sensors import SensorSpec, SensorSuite
from simbridge.sim.water import GaussMarkovTurbulence, water_velocity_ned

__all__ = ["BlueROV2Truth", "make_truth"]

_STEP_EPS = 1e-9


class BlueROV2Truth:
    """The BlueROV2 of one episode, its sea and its sensors (see the module docstring)."""

    def __init__(
        self,
        scenario: Scenario,
        *,
        plant_rng: np.random.Generator | None = None,
        sensor_rng: np.random.Generator | None = None,
        actuator_limit_m_s2: float = ACTUATOR_LIMIT_M_S2,
        params: BlueROV2Params | None = None,
    ) -> None:
        spec = scenario.plant
        if not isinstance(spec, BlueROV2Spec):
            raise ScenarioError(f"plant: BlueROV2Truth takes plant: bluerov2, got {spec!r}")
        self.scenario = scenario
        self.spec = spec
        self.params = params or BlueROV2Params()
        self.limit = float(actuator_limit_m_s2)
        self.psi_target_rad = spec.heading_rad
        self.turbulence: GaussMarkovTurbulence | None = None
        if spec.turbulence is not None and spec.turbulence.intensity_m_s > 0:
            if plant_rng is None:
                raise ScenarioError("plant.turbulence: needs the seed's plant stream")
            t = spec.turbulence
            self.turbulence = GaussMarkovTurbulence(t.intensity_m_s, t.time_constant_s, plant_rng)
        self.sensor_spec: SensorSpec | None = None
        if scenario.noise_std > 0:
            self.sensor_spec = scenario.sensors or SensorSpec()
            if sensor_rng is None:
                raise ScenarioError("sensors: need the seed's sensor stream")
        self.sensor_rng = sensor_rng
        self.last_noise = np.zeros(4)
        self.last_field = np.zeros(2)
        self._allocation_xy = allocation_matrix(self.params)[:2]  # (2, 4): thrust -> body X, Y
        self.reset()

    # ------------------------------------------------------------------ the interface

    def reset(self) -> np.ndarray:
        """Back at the initial state, at rest in yaw, the sensors restarted (their stream and
        the turbulence go on)."""
        s0 = np.array(self.scenario.initial_state, dtype=float)
        self.plant = BlueROV2Plant(self.params, state_ned=s0, psi_rad=self.spec.heading_rad)
        self._steps = 0
        self._since_step_s = 0.0
        self._impulse_ned_n_s = np.zeros(2)
        self._thrust_now_ned_n = self._thrust_ned_n()  # the ticks' trapezoid starts here
        self.last_thrust_ned_n = np.zeros(2)
        self.sensors: SensorSuite | None = None
        if self.sensor_spec is not None:
            assert self.sensor_rng is not None
            self.sensors = SensorSuite(
                self.sensor_spec, self.sensor_rng, self.scenario.dt_s, initial_state_ned=s0
            )
            self.sensors.step(0.0, s0)
        self.state = self.plant.state_ned
        return self.state.copy()

    def field_at(self, state: np.ndarray) -> np.ndarray:
        """Mean water velocity ``(2,)`` m/s at the state's position (no turbulence)."""
        return water_velocity_ned(
            self.scenario.disturbance,
            np.asarray(state, dtype=float)[:2],
            speed_scale=self.spec.speed_scale,
        )

    def _water(self, dt_s: float) -> np.ndarray:
        water = self.field_at(self.state)
        if self.turbulence is not None:
            water = water + self.turbulence.step(dt_s)
        self.last_field = water
        return water

    def step(self, control: np.ndarray, dt_s: float | None = None) -> np.ndarray:
        """The ideal autopilot: NED acceleration ``control`` ``(2,)`` (saturated at ``limit``)
        as a body force, heading held by the PD of ``ideal_force_from_accel``."""
        u = np.clip(np.asarray(control, dtype=float), -self.limit, self.limit)
        h = self.scenario.dt_s if dt_s is None else float(dt_s)
        water = self._water(h)
        tau = ideal_force_from_accel(
            u, self.plant.psi_rad, float(self.plant.nu[2]), self.params, self.psi_target_rad
        )
        self.plant.step_force(tau, water, h)
        self._after(h)
        return self.state.copy()

    def apply_autopilot(self, profile: Any, accel_ned_m_s2: np.ndarray, dt_s: float) -> np.ndarray:
        """One inner tick of ArduSub (module docstring); returns the NED acceleration-equivalent
        command ``(2,)`` m/s^2."""
        psi, r = self.plant.psi_rad, float(self.plant.nu[2])
        fwd_lat = profile.throttle(accel_ned_m_s2, psi)
        yaw = profile.yaw_throttle(psi, r, dt_s)
        water = self._water(dt_s)
        self.plant.step(np.array([fwd_lat[0], fwd_lat[1], yaw]), water, dt_s)
        self._after(dt_s)
        return rotation_2d(psi) @ fwd_lat * profile.limit

    def _thrust_ned_n(self) -> np.ndarray:
        """The thrusters' horizontal force now ``(2,)`` N, NED."""
        return rotation_2d(self.plant.psi_rad) @ (self._allocation_xy @ self.plant.thrust_n)

    def _after(self, dt_s: float) -> None:
        self.state = self.plant.state_ned
        before, self._thrust_now_ned_n = self._thrust_now_ned_n, self._thrust_ned_n()
        self._impulse_ned_n_s += 0.5 * (before + self._thrust_now_ned_n) * dt_s
        self._since_step_s += dt_s
        if self._since_step_s >= self.scenario.dt_s - _STEP_EPS:
            self.last_thrust_ned_n = self._impulse_ned_n_s / self.scenario.dt_s
            self._impulse_ned_n_s = np.zeros(2)
            self._since_step_s = 0.0
            self._steps += 1
            if self.sensors is not None:
                self.sensors.step(self._steps * self.scenario.dt_s, self.state)

    def nav_state(self) -> np.ndarray:
        """What the vehicle's EKF says ``(4,)`` now: the truth without sensors, else the fused
        estimate, propagated by its velocity over the inner ticks since the last step."""
        if self.sensors is None:
            return self.state
        est = self.sensors.estimate()
        if self._since_step_s > 0:
            est[:2] += est[2:] * self._since_step_s
        return est

    def observe(self) -> np.ndarray:
        """What the vehicle reports: the fused estimate (partial) or the exact state (total)."""
        obs = self.state.copy() if self.sensors is None else self.sensors.estimate()
        self.last_noise = obs - self.state
        return obs

    @property
    def psi_rad(self) -> float:
        return self.plant.psi_rad

    @property
    def distance_m(self) -> float:
        tn, te = self.scenario.target_ne_m
        return float(np.hypot(self.state[0] - tn, self.state[1] - te))

    def counters(self) -> dict[str, int]:
        return {} if self.sensors is None else self.sensors.counters()


def make_truth(
    scenario: Scenario,
    *,
    noise_rng: np.random.Generator,
    plant_rng: np.random.Generator | None = None,
    sensor_rng: np.random.Generator | None = None,
    actuator_limit_m_s2: float = ACTUATOR_LIMIT_M_S2,
) -> TruthVehicle | BlueROV2Truth:
    """The truth of ``scenario``'s plant: None or ``paper`` the paper plant (its knobs, process
    noise from ``plant_rng``), ``bluerov2`` :class:`BlueROV2Truth`."""
    plant = scenario.plant
    if isinstance(plant, BlueROV2Spec):
        return BlueROV2Truth(
            scenario,
            plant_rng=plant_rng,
            sensor_rng=sensor_rng,
            actuator_limit_m_s2=actuator_limit_m_s2,
        )
    if plant is not None and not isinstance(plant, PaperPlantSpec):
        raise ScenarioError(f"plant: unknown plant spec {plant!r}")
    if plant is None or plant.is_default:
        return TruthVehicle(scenario, noise_rng=noise_rng, actuator_limit_m_s2=actuator_limit_m_s2)
    return TruthVehicle(
        scenario,
        noise_rng=noise_rng,
        actuator_limit_m_s2=actuator_limit_m_s2,
        plant=plant,
        process_rng=plant_rng,
    )
