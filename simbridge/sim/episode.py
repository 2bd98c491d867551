"""One closed-loop episode in-process: the companion's Pilot against the truth vehicle.

This is the single implementation behind ``simbridge episode`` and every episode of
``simbridge sweep``; the MAVLink lockstep run reproduces it (``wire_float32=True`` applies the
wire's float32 quantisation to observations and commands, as MAVLink does).
"""

from __future__ import annotations

import enum
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from companion.nav.config import ModelKind, PilotConfig
from companion.nav.model import PARAM_NAMES, DisturbanceKind, paper_matrices
from companion.nav.navigation import velocity_setpoint
from simbridge.errors import SimbridgeError
from simbridge.sim.ardusub.modes import ModeNumber
from simbridge.sim.ardusub.motors import motors_pwm_us
from simbridge.sim.physics import TruthVehicle, stage_cost
from simbridge.sim.plants.truth import BlueROV2Truth, make_truth
from simbridge.sim.profiles import ArduSubProfile, AutopilotKind, Setpoint, SetpointKind
from simbridge.sim.scenario import Scenario, episode_streams
from simbridge.sim.truth import BURN_IN_SOURCES, NO_TRUTH, TruthAccess, make_pilot

if TYPE_CHECKING:  # the vehicle (EpisodeStepper) runs no Pilot: its imports are the episode's
    from companion.nav.pilot import Pilot, StepRecord
    from companion.nav.updates import UpdateExecutor

__all__ = [
    "EpisodeResult",
    "EpisodeStepper",
    "RowBuffer",
    "Until",
    "run_episode",
    "percentiles_us",
    "guided_profile",
    "episode_config",
    "STATE_BOX",
]

#: The MPC's state box |x|,|y| <= 10 m, |v| <= 2 m/s, to report how often the truth leaves it.
STATE_BOX = np.array([10.0, 10.0, 2.0, 2.0])

#: The paper's box as (lower (2,) m, upper (2,) m, speed bound (2,) m/s): |x|, |y| <= 10, |v| <= 2.
PAPER_BOX = (-STATE_BOX[:2], STATE_BOX[:2], STATE_BOX[2:])


def episode_config(config: PilotConfig, scenario: Scenario) -> PilotConfig:
    """``config`` with the two settings a scenario sets: its target is the Pilot's goal, and
    its ``dynamics.dt`` the Pilot's period ``dt_s`` (one Pilot step per plant step)."""
    if config.navigation.goal != scenario.target_ne_m:
        config = config.replace(navigation=replace(config.navigation, goal=scenario.target_ne_m))
    if config.dt_s != scenario.dt_s:
        config = config.replace(dt_s=scenario.dt_s)
    return config


def mpc_box(config: PilotConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The MPC's box for ``config`` in :data:`PAPER_BOX`'s form: the operating area
    (``navigation.area``) and the speed bound of ``mpc.state_bound``."""
    area = config.navigation.area
    return area.lower_ne_m, area.upper_ne_m, np.asarray(config.mpc.state_bound, dtype=float)[2:]


def position_excess(state: np.ndarray, lower_ne_m: np.ndarray, upper_ne_m: np.ndarray) -> float:
    """How far ``state (4,)``'s position is outside ``[lower_ne_m, upper_ne_m]`` ``(2,)`` m
    (<= 0 inside)."""
    p = state[:2]
    return float(max(np.max(lower_ne_m - p), np.max(p - upper_ne_m)))


def box_excess(
    state: np.ndarray, lower_ne_m: np.ndarray, upper_ne_m: np.ndarray, speed_bound_m_s: np.ndarray
) -> float:
    """The largest excess of ``state (4,)`` over the box: positions within ``[lower_ne_m,
    upper_ne_m]`` ``(2,)`` m, speeds ``|v| <= speed_bound_m_s`` ``(2,)`` m/s (m or m/s; <= 0
    inside).  With :data:`PAPER_BOX` it is ``max(|s| - STATE_BOX)``."""
    speed = float(np.max(np.abs(state[2:]) - speed_bound_m_s))
    return max(position_excess(state, lower_ne_m, upper_ne_m), speed)


#: A true velocity component above this multiple of the MPC's bound counts as a violation
#: (0.5 % above: solver round-off at the bound is not one).
VELOCITY_VIOLATION_RATIO = 1.005


class RowBuffer:
    """Rows of ``width`` floats appended one at a time into one float64 array that doubles when
    full: 8 bytes a number, where a list of small arrays costs about 15 times that (a vehicle
    that runs for hours keeps its whole trajectory).  Reads like a sequence of ``(width,)``
    rows; :meth:`array` is the ``(len, width)`` view."""

    def __init__(self, width: int, rows: list[np.ndarray] | None = None) -> None:
        self._data = np.empty((64, width))
        self._n = 0
        for row in rows or []:
            self.append(row)

    def append(self, row: np.ndarray) -> None:
        if self._n == len(self._data):
            grown = np.empty((2 * len(self._data), self._data.shape[1]))
            grown[: self._n] = self._data
            self._data = grown
        self._data[self._n] = row
        self._n += 1

    def array(self) -> np.ndarray:
        """The rows so far, ``(len, width)`` (a view: copy it to keep it past the next append
        that grows the buffer)."""
        return self._data[: self._n]

    def __array__(self, dtype: Any = None, copy: Any = None) -> np.ndarray:
        out = self.array()
        return out.astype(dtype) if dtype is not None else out.copy()

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, index: Any) -> np.ndarray:
        return self.array()[index]

    def __iter__(self) -> Any:
        return iter(self.array())


class Until(enum.StrEnum):
    """When an episode ends by itself (``simbridge run --until``)."""

    REACHED = "reached"  # within reach_radius of the target, or failed, or the step cap
    MISSION = "mission"  # the mission is complete (``complete_mission``), or the step cap
    NEVER = "never"  # only when stopped


def percentiles_us(seconds: list[float] | np.ndarray) -> dict[str, float | None]:
    """p50/p99/max/mean of durations given in seconds, in microseconds (None when empty)."""
    arr = np.asarray(seconds, dtype=float) * 1e6
    if arr.size == 0:
        return {"p50": None, "p99": None, "max": None, "mean": None}
    return {
        "mean": float(arr.mean()),
        "p50": float(np.percentile(arr, 50)),
        "p99": float(np.percentile(arr, 99)),
        "max": float(arr.max()),
    }


@dataclass
class EpisodeResult:
    """Everything an episode measured; ``summary()`` is the JSON-able view."""

    scenario: Scenario
    model: ModelKind
    state_estimator: str
    seed: int
    reached: bool
    failed: bool
    steps: int
    cost: float
    wall_s: float
    model_error: float | None
    disturbance_detected: str | None
    disturbance_params: dict[str, float] | None
    mpc_solve_s: list[float]
    pilot_step_s: list[float]
    fallbacks: dict[str, int]
    deadline_misses: int
    box_violation_steps: int
    max_box_excess: float
    states: np.ndarray  # (steps + 1, 4) true states
    commands: np.ndarray  # (steps, 2) applied commands
    observations: np.ndarray  # (steps, 4) what the Pilot saw
    records: list[StepRecord] = field(default_factory=list)
    mpc_box_violation_steps: int = 0  # box violations on the steps the MPC controlled
    mpc_max_box_excess: float = 0.0
    exploration_steps: int = 0  # steps with random exploration controls (counted in steps)
    exploration_cost: float = 0.0  # their share of ``cost``
    mpc_cost: float = 0.0  # the rest: the cost from the first MPC step on
    update_counters: dict[str, int] = field(default_factory=dict)  # Pilot.update_counters
    #: Steps of data before the family in use became the true one and stayed so to the end
    #: (None: never, or no field to find, or a model without a field estimator).
    identified_step: int | None = None
    mpc_steps: int = 0  # steps the MPC controlled
    #: of those, steps whose true s_{n+1} has a velocity component above 1.005 x the bound
    velocity_violation_steps: int = 0
    #: of those, steps whose true s_{n+1} has |x| or |y| above the MPC's position bound, and
    #: the largest such excess (m)
    position_violation_steps: int = 0
    max_position_excess: float = 0.0

    def summary(self) -> dict[str, Any]:
        d = self.scenario.disturbance
        return {
            "scenario": self.scenario.name,
            "model": self.model.value,
            "state_estimator": self.state_estimator,
            "observation_noise_std": self.scenario.noise_std,
            "seed": self.seed,
            "reached": self.reached,
            "failed": self.failed,
            "steps": self.steps,
            "cost": self.cost,
            "exploration_steps": self.exploration_steps,
            "exploration_cost": self.exploration_cost,
            "mpc_cost": self.mpc_cost,
            "true_disturbance": d.kind.value,
            "true_params": d.as_dict(),
            "initial_state": list(self.scenario.initial_state),
            "target": list(self.scenario.target_ne_m),
            "disturbance_detected": self.disturbance_detected,
            "disturbance_params": self.disturbance_params,
            "model_error": self.model_error,
            "mpc_solve_us": percentiles_us(self.mpc_solve_s),
            "pilot_step_us": percentiles_us(self.pilot_step_s),
            "fallbacks": sum(self.fallbacks.values()),
            "fallback_reasons": dict(self.fallbacks),
            "deadline_misses": self.deadline_misses,
            "box_violation_steps": self.box_violation_steps,
            "max_box_excess": self.max_box_excess,
            "mpc_box_violation_steps": self.mpc_box_violation_steps,
            "mpc_max_box_excess": self.mpc_max_box_excess,
            "identified_step": self.identified_step,
            "mpc_steps": self.mpc_steps,
            "velocity_violation_steps": self.velocity_violation_steps,
            "position_violation_steps": self.position_violation_steps,
            "max_position_excess": self.max_position_excess,
            "wall_s": self.wall_s,
        }


def _q32(x: np.ndarray) -> np.ndarray:
    return np.asarray(x, dtype=np.float32).astype(np.float64)


class EpisodeStepper:
    """One episode's loop body, split at the Pilot call: :meth:`observe` o_n, then
    :meth:`advance` with u_n (integrate, cost, reach/fail checks, box statistics).

    ``run_episode`` and the MAVLink vehicle (``simbridge.vehicle.autopilot``) both drive this, so
    the
    lockstep run over MAVLink follows exactly the in-process loop.  ``wire_float32`` quantises
    observations and commands to float32 as the MAVLink wire does.
    """

    def __init__(
        self,
        scenario: Scenario,
        *,
        noise_rng: np.random.Generator,
        wire_float32: bool = True,
        until: Until = Until.REACHED,
        plant_rng: np.random.Generator | None = None,
        sensor_rng: np.random.Generator | None = None,
        box: tuple[np.ndarray, np.ndarray, np.ndarray] = PAPER_BOX,
    ) -> None:
        self.scenario = scenario
        self.until = Until(until)
        self.box = box  # (lower, upper, speed bound): the MPC's box the violations count
        self.mission_complete = False
        self.truth = make_truth(
            scenario, noise_rng=noise_rng, plant_rng=plant_rng, sensor_rng=sensor_rng
        )
        self._quant = _q32 if wire_float32 else (lambda x: np.asarray(x, dtype=float))
        self.n = 0
        self.cost = 0.0
        self.reached = False
        self.failed = False
        self.box_violation_steps = 0
        self.max_box_excess = 0.0
        self.last_box_excess = 0.0  # of the last step: > 0 when s_{n+1} left the MPC's box
        self.states = RowBuffer(4, [self.truth.state])
        self.commands = RowBuffer(2)
        self.observations = RowBuffer(4)
        self._obs: np.ndarray | None = None
        # the cost's reference: None for the origin keeps the paper's arithmetic exactly
        self._reference = None if scenario.target_ne_m == (0.0, 0.0) else scenario.target_state

    @property
    def done(self) -> bool:
        until = self.until
        if until is Until.NEVER:
            return False
        if until is Until.MISSION:
            return self.mission_complete or self.n >= self.scenario.max_steps
        return self.reached or self.failed or self.n >= self.scenario.max_steps

    @property
    def end_reason(self) -> str | None:
        if not self.done:
            return None
        if self.until is Until.MISSION:
            return "mission_complete" if self.mission_complete else "step_cap"
        if self.reached:
            return "reached"
        if self.failed:
            return "failed"
        return "step_cap"

    def complete_mission(self) -> None:
        """The vehicle's mission is complete: with ``until=mission`` the episode ends."""
        self.mission_complete = True

    def observe(self) -> np.ndarray:
        """o_n ``(4,)``, drawn once per step (repeated calls return the same draw)."""
        if self._obs is None:
            self._obs = self._quant(self.truth.observe())
        return self._obs.copy()

    def vehicle_report(self, autopilot: AutopilotKind | str) -> dict[str, Any]:
        """What an ArduSub on a plant with thrusters sends with o_n, as ``Pilot.step``'s
        keywords: ATTITUDE's yaw (the heading; float32 with ``wire_float32``) and SERVO_OUTPUT_RAW's
        motors 1-4 (their last command, :func:`~simbridge.sim.ardusub.motors.motors_pwm_us`), as
        simbridge's ArduSub vehicle builds them; nothing for the ideal vehicle or the paper
        plant, which report neither."""
        truth = self.truth
        if not takes_velocity_setpoints(autopilot) or not isinstance(truth, BlueROV2Truth):
            return {}
        heading = float(self._quant(np.array([truth.psi_rad]))[0])
        pwm = np.array(motors_pwm_us(truth.plant.motor_output), dtype=float)
        return {"heading_rad": heading, "motors_pwm_us": pwm}

    def last_observation(self) -> np.ndarray:
        """o_n while the episode runs; after its end the last observation the Pilot saw."""
        if self.done and self.observations:
            return self.observations[-1].copy()
        return self.observe()

    def advance(self, command: np.ndarray) -> np.ndarray:
        """Integrate step n with ``command (2,)`` m/s^2; returns s_{n+1} ``(4,)``."""
        if self.done:
            raise SimbridgeError("EpisodeStepper.advance: the episode is over")
        obs = self.observe()
        u = self._quant(command)
        if u.shape != (2,) or not np.all(np.isfinite(u)):
            raise SimbridgeError(f"EpisodeStepper.advance: command must be finite (2,), got {u}")
        return self._account(self.truth.step(u), u, obs)

    def advance_autopilot(self, profile: ArduSubProfile) -> np.ndarray:
        """Integrate step n through ``profile`` (its targets already set by the caller: the
        vehicle's setpoints, modes and mission); the recorded command is the mean acceleration
        the plant received.  Returns s_{n+1} ``(4,)``."""
        if self.done:
            raise SimbridgeError("EpisodeStepper.advance: the episode is over")
        obs = self.observe()
        u = profile.advance(self.truth, self.n * self.scenario.dt_s)
        return self._account(self.truth.state.copy(), u, obs)

    def advance_velocity(self, profile: ArduSubProfile, velocity_m_s: np.ndarray) -> np.ndarray:
        """Step n through ArduSub's GUIDED taking the velocity target ``(2,)`` m/s at boot time
        n·dt, quantised as the wire does: what the companion's SET_POSITION_TARGET_LOCAL_NED
        does over MAVLink.  Returns s_{n+1} ``(4,)``."""
        t_ms = int(round(self.n * self.scenario.dt_s * 1000))
        v = self._quant(velocity_m_s)
        sp = Setpoint(t_ms, SetpointKind.VELOCITY, velocity_m_s=(float(v[0]), float(v[1])))
        profile.guided(sp, self.truth.nav_state(), t_ms / 1000.0)
        return self.advance_autopilot(profile)

    def _account(self, s_next: np.ndarray, u: np.ndarray, obs: np.ndarray) -> np.ndarray:
        self.cost += stage_cost(s_next, u, self._reference)
        self.states.append(s_next)
        self.commands.append(u)
        self.observations.append(obs)
        self.last_box_excess = excess = box_excess(s_next, *self.box)
        if excess > 0:
            self.box_violation_steps += 1
            self.max_box_excess = max(self.max_box_excess, excess)
        self.n += 1
        self._obs = None
        dist = self.truth.distance_m
        if dist < self.scenario.reach_radius_m:
            self.reached = True
        elif dist >= self.scenario.fail_distance_m and self.until is Until.REACHED:
            self.failed = True
        return s_next.copy()


def _raw_burn_in(
    pilot: Pilot,
    vehicle: TruthVehicle | BlueROV2Truth,
    steps: int,
    quant: Callable[[Any], np.ndarray],
) -> None:
    """The authors' burn-in (experiment.py): ``steps`` random commands, uniform in the actuator
    box (the Pilot's exploration stream), and the samples (o_n, u_n, o_{n+1}) of RAW
    observations straight into the Pilot's window: no KF, no identification.  The first
    model then comes from the counted episode's first update (``Pilot.restart`` leaves n on an
    identification step); with ``apply_delay_steps`` d > 0 the first d counted steps explore."""
    bound = pilot.input_bound
    obs = quant(vehicle.observe())
    for _ in range(steps):
        u = quant(pilot.rng.uniform(-bound, bound))
        vehicle.step(u)
        obs_next = quant(vehicle.observe())
        pilot.window.append(obs, u, obs_next)
        obs = obs_next


def takes_velocity_setpoints(autopilot: AutopilotKind | str) -> bool:
    """Whether the Pilot's u goes to this vehicle as a velocity setpoint (ArduSub's GUIDED);
    the ideal vehicle applies u itself."""
    return AutopilotKind(autopilot) is not AutopilotKind.IDEAL


def guided_profile(
    autopilot: AutopilotKind | str, scenario: Scenario, vehicle: TruthVehicle | BlueROV2Truth
) -> ArduSubProfile | None:
    """None for the ideal vehicle; else an ArduSub armed in GUIDED at the vehicle's state (what
    the companion's handshake leaves over MAVLink)."""
    if not takes_velocity_setpoints(autopilot):
        return None
    profile = ArduSubProfile(scenario.dt_s, accel_limit_m_s2=vehicle.limit)
    profile.enter_mode(ModeNumber.GUIDED, vehicle.nav_state(), 0.0)
    profile.armed = True
    return profile


def run_episode(
    scenario: Scenario,
    config: PilotConfig,
    *,
    seed: int,
    burn_in_steps: int = 0,
    burn_in_source: str = "pilot",
    truth: TruthAccess = NO_TRUTH,
    wire_float32: bool = False,
    keep_records: bool = False,
    executor: UpdateExecutor | None = None,
    between_steps: Callable[[Pilot], None] | None = None,
    autopilot: AutopilotKind | str = AutopilotKind.IDEAL,
) -> EpisodeResult:
    """Run one episode; the seed's streams give noise and exploration (scenario already drawn).

    ``burn_in_steps`` > 0 is the authors' random-control warm-up: that many exploration steps
    from the initial state feed the estimators, then the vehicle is put back at its initial
    state and the counted episode starts (burn-in cost and steps are not counted).
    ``burn_in_source`` says how (:data:`simbridge.sim.truth.BURN_IN_SOURCES`); ``truth`` what
    of the truth the Pilot is given (:class:`simbridge.sim.truth.TruthAccess`).
    ``autopilot`` ``ardusub`` puts ArduSub's GUIDED between the Pilot and the plant: the
    Pilot's u_n becomes the velocity setpoint the companion sends (``v̂_n + u_n·lead``,
    :func:`companion.nav.navigation.velocity_setpoint`), as over MAVLink.
    The scenario sets two of the Pilot's settings: its target is the Pilot's goal, and its
    ``dynamics.dt`` the Pilot's period ``dt_s`` (one Pilot step per plant step).
    """
    from companion.nav.pilot import Phase  # here: the vehicle imports this module, no Pilot

    if burn_in_source not in BURN_IN_SOURCES:
        raise SimbridgeError(
            f"burn_in_source: expected one of {', '.join(BURN_IN_SOURCES)}, got {burn_in_source!r}"
        )
    streams = episode_streams(seed)
    box = mpc_box(config)  # the MPC's position box is the operating area
    stepper = EpisodeStepper(
        scenario, noise_rng=streams.noise, wire_float32=wire_float32,
        plant_rng=streams.plant, sensor_rng=streams.sensors, box=box,
    )
    vehicle = stepper.truth
    if burn_in_steps > 0:
        config = config.replace(exploration=replace(config.exploration, steps=burn_in_steps))
    config = episode_config(config, scenario)
    pilot = make_pilot(config, scenario, truth, rng=streams.exploration, executor=executor)
    quant = _q32 if wire_float32 else (lambda x: np.asarray(x, dtype=float))

    if burn_in_steps > 0:
        if burn_in_source == "raw":
            _raw_burn_in(pilot, vehicle, burn_in_steps, quant)
        else:
            for _ in range(burn_in_steps):
                u, _rec = pilot.step(quant(vehicle.observe()))
                vehicle.step(quant(u))
        pilot.restart()
        vehicle.reset()

    t0 = time.perf_counter()
    records: list[StepRecord] = []
    mpc_solve_s: list[float] = []
    pilot_step_s: list[float] = []
    fallbacks: dict[str, int] = {}
    deadline_misses = 0
    exploration_steps = 0
    exploration_cost = 0.0
    mpc_box_steps, mpc_max_excess = 0, 0.0
    mpc_steps, velocity_violations, mpc_cost = 0, 0, 0.0
    v_bound = np.asarray(config.mpc.state_bound, dtype=float)[2:]
    position_violations, max_position_excess = 0, 0.0
    true_kind = scenario.disturbance.kind
    identified_step: int | None = None  # first step of the current run of the true family
    profile = guided_profile(autopilot, scenario, vehicle)
    while not stepper.done:
        u, rec = pilot.step(stepper.observe(), **stepper.vehicle_report(autopilot))
        in_use = DisturbanceKind.NONE if rec.disturbance is None else rec.disturbance.kind
        if in_use is not true_kind or true_kind is DisturbanceKind.NONE:
            identified_step = None
        elif identified_step is None:
            identified_step = rec.step
        pilot_step_s.append(rec.timing_s["total"])
        if rec.mpc is not None:
            mpc_solve_s.append(rec.mpc.solve_time_s)
            if rec.mpc.fallback_reason:
                fallbacks[rec.mpc.fallback_reason] = fallbacks.get(rec.mpc.fallback_reason, 0) + 1
        deadline_misses += int(rec.deadline_missed)
        if keep_records:
            records.append(rec)
        cost_before = stepper.cost
        if profile is None:
            stepper.advance(u)
        else:
            stepper.advance_velocity(
                profile, velocity_setpoint(rec.state_estimate, u, config.velocity_lead_s)
            )
        if between_steps is not None:
            between_steps(pilot)
        if rec.phase == Phase.EXPLORATION:
            exploration_steps += 1
            exploration_cost += stepper.cost - cost_before
        else:  # the MPC's own steps, not the random exploration
            mpc_steps += 1
            mpc_cost += stepper.cost - cost_before
            velocity = np.abs(stepper.states[-1][2:])
            velocity_violations += int(np.any(velocity > VELOCITY_VIOLATION_RATIO * v_bound))
            outside = position_excess(stepper.states[-1], box[0], box[1])
            if outside > 0:
                position_violations += 1
                max_position_excess = max(max_position_excess, outside)
            if stepper.last_box_excess > 0:
                mpc_box_steps += 1
                mpc_max_excess = max(mpc_max_excess, stepper.last_box_excess)
    wall_s = time.perf_counter() - t0

    model_error = None
    if pilot.a is not None and config.model.estimates_transition:
        a_true, b_true = paper_matrices(scenario.dt_s, scenario.friction_per_s)
        model_error = float(np.sum((a_true - pilot.a) ** 2) + np.sum((b_true - pilot.b) ** 2))
    detected: str | None = None
    params: dict[str, float] | None = None
    if config.model.disturbance_estimator is not None:
        if pilot.disturbance is None:
            detected = DisturbanceKind.NONE.value
        else:
            detected = pilot.disturbance.kind.value
            params = dict(
                zip(PARAM_NAMES[pilot.disturbance.kind], pilot.disturbance.params, strict=True)
            )
    return EpisodeResult(
        scenario=scenario,
        model=config.model,
        state_estimator=config.state_estimator.value,
        seed=seed,
        reached=stepper.reached,
        failed=stepper.failed,
        steps=stepper.n,
        cost=stepper.cost,
        wall_s=wall_s,
        model_error=model_error,
        disturbance_detected=detected,
        disturbance_params=params,
        mpc_solve_s=mpc_solve_s,
        pilot_step_s=pilot_step_s,
        fallbacks=fallbacks,
        deadline_misses=deadline_misses,
        box_violation_steps=stepper.box_violation_steps,
        max_box_excess=stepper.max_box_excess,
        states=stepper.states.array().copy(),
        commands=stepper.commands.array().copy(),
        observations=stepper.observations.array().copy(),
        records=records,
        mpc_box_violation_steps=mpc_box_steps,
        mpc_max_box_excess=mpc_max_excess,
        exploration_steps=exploration_steps,
        exploration_cost=exploration_cost,
        mpc_cost=mpc_cost,
        update_counters=pilot.update_counters,
        identified_step=(
            identified_step if config.model.disturbance_estimator is not None else None
        ),
        mpc_steps=mpc_steps,
        velocity_violation_steps=velocity_violations,
        position_violation_steps=position_violations,
        max_position_excess=max_position_excess,
    )
