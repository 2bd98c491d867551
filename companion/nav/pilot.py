"""The Pilot: one step of the pipeline, observation in, command out, no I/O.

``Pilot.step(observation)`` at step n (docs/architecture.md §3):

0. an identification update due at n (started at n - d, ``identification.apply_delay_steps``) is
   applied first: model and field together, only if it was found and finite;
1. state estimate ŝ_n: the KF (predict with the current model and u_{n-1}, update with o_n), or
   ŝ_n = o_n for the none-estimator and while there is no model yet;
2. append the sample (s_{n-1}, u_{n-1}, s_n) to the window (raw observations by default);
3. every ``identification.every`` steps an update is started on the executor (the method of
   ``identification.method``: the trajectory fit by default, or eq. 19/21 with Algorithm 1/2),
   after this step's command is computed; with d = 0 it is computed and applied here, before
   the control, as the paper's pipeline does;
4. during exploration (the first E steps, and until a first model is accepted) the command is
   uniform random in the actuator box (a new draw every ``exploration.hold_steps`` steps);
   afterwards it is the MPC's u_0, the cost taken on ``s - s_ref`` for the goal
   (``navigation.goal``, :meth:`Pilot.set_goal`) inside the operating area
   (``navigation.area``, the MPC's position box), plus a random dither for the steps
   E <= n < E + ``exploration.dither_steps`` (clipped to the box), and for the steps
   E <= n < E + ``exploration.orbit_steps`` the goal of the MPC's cost is a point on a circle
   round the goal (:func:`lead_point` or :func:`orbit_point`; the goal itself is unchanged),
   and again for ``orbit_steps`` from a later new goal (a mission item) when
   ``exploration.at_new_goal`` asks for it: by default when the identification is not
   confident of its family (:meth:`Pilot.identification_confident`);
5. the :class:`StepRecord` holds everything the step decided, for logs and replay.

The same object is driven by ``simbridge episode``, ``simbridge sweep`` and the MAVLink
companion, so the code that flies is the code that is evaluated.

Size: one module on purpose.  The step's order (apply, estimate, window, identify, control,
record) and the state it carries from step to step (the update in flight, the goal, leg and
orbit, the previous command) are one sequence; the pure pieces it calls (the draws, the orbit
points, :func:`selection_margin`) are module functions, and guidance, the MPC and the updates
live in their own modules.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np

from companion.errors import ShapeError
from companion.nav.config import (
    IdentificationMethod,
    NewGoalExploration,
    PilotConfig,
    SampleSource,
    StateEstimatorKind,
)
from companion.nav.disturbance import DisturbanceEstimate, FamilyFit
from companion.nav.guidance import Leg
from companion.nav.identification import LeastSquaresResult, SampleWindow
from companion.nav.kalman import KalmanFilter
from companion.nav.kernels import KernelGate
from companion.nav.model import (
    N_INPUT,
    N_STATE,
    DisturbanceKind,
    disturbance_state,
    field_accel,
    paper_matrices,
)
from companion.nav.mpc import MpcController, MpcResult, PreparedModel
from companion.nav.thrust import body_force_n
from companion.nav.trajectory import TrajectoryEstimate, TrajectoryOptions
from companion.nav.updates import (
    NO_FIT_TIMES,
    IdentificationSnapshot,
    InlineExecutor,
    UpdateExecutor,
    UpdateHandle,
    UpdateOutcome,
)

__all__ = [
    "Pilot",
    "StepRecord",
    "Phase",
    "held_draw",
    "lead_point",
    "orbit_point",
    "selection_margin",
]


_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class _Pending:
    """The one update in flight: started at step ``started``, due at step ``due``."""

    started: int
    due: int
    handle: UpdateHandle


@dataclass(frozen=True)
class _Applied:
    """What applying an update leaves in the step's record."""

    started: int
    identification: LeastSquaresResult | None
    disturbance_update: DisturbanceEstimate | None
    fit_times: dict[str, float]
    elapsed_s: float


class Phase:
    EXPLORATION = "exploration"
    MPC = "mpc"


@dataclass(frozen=True)
class StepRecord:
    """What one Pilot step saw and decided (arrays are copies, safe to keep)."""

    step: int
    phase: str
    observation: np.ndarray  # (4,)
    state_estimate: np.ndarray  # (4,)
    covariance: np.ndarray | None  # (4, 4) KF posterior, None without KF
    a: np.ndarray | None  # (4, 4) model in use after this step's identification
    b: np.ndarray | None  # (4, 2)
    model_version: int  # increments on every accepted model
    identification: LeastSquaresResult | None  # on the steps where an update is applied
    disturbance_update: DisturbanceEstimate | None  # idem
    disturbance: FamilyFit | None  # field estimate in use
    mpc: MpcResult | None
    command: np.ndarray  # (2,) m/s^2, inside the actuator box
    timing_s: dict[str, float] = field(default_factory=dict)
    deadline_missed: bool = False
    identification_started_at: int | None = None  # the step the applied update started at
    goal: np.ndarray | None = None  # (2,) the (north, east) goal of this step's control, m


class Pilot:
    """Observation → command for one vehicle; see the module docstring for the step."""

    def __init__(
        self,
        config: PilotConfig,
        *,
        rng: np.random.Generator,
        executor: UpdateExecutor | None = None,
        kernels: KernelGate | None = None,
    ) -> None:
        self.config = config
        #: the trajectory fit's compiled kernels, when this Pilot identifies with them: None
        #: means they are loaded here, now (episodes, sweeps, tests); a KernelGate (the
        #: companion) prepares them in the background and the updates wait for it
        self.kernels: KernelGate | None = None
        if (
            config.identification.method is IdentificationMethod.TRAJECTORY
            and config.model.estimates_transition
        ):
            if kernels is None:
                from companion.nav import filters  # numba: imported only where it is used

                filters.warm_up()  # compile or load them now, not inside a real-time step
            else:
                self.kernels = kernels
        self.executor: UpdateExecutor = executor if executor is not None else InlineExecutor()
        self.rng = rng
        self.dt_s = config.dt_s
        self.model_kind = config.model
        #: the field in use enters the MPC prediction (the +D models; simbridge's oracle too)
        self.field_in_prediction = config.model.disturbance_in_prediction
        self.input_bound = np.asarray(config.mpc.input_bound, dtype=float)
        self.mpc = MpcController(config.mpc, area=config.navigation.area)
        self.mpc.set_goal(config.navigation.goal)
        self.window = SampleWindow(config.identification.window)
        kc = config.kalman
        self.kf: KalmanFilter | None = None
        if config.state_estimator is StateEstimatorKind.KF:
            self.kf = KalmanFilter(
                q=kc.process_noise_matrix(),
                r=np.diag(np.square(kc.observation_noise_std)),
                p0=np.diag(np.square(kc.initial_std)),
            )
        self.a: np.ndarray | None = None
        self.b: np.ndarray | None = None
        self.model_version = 0
        self.disturbance: FamilyFit | None = None
        self._warm_start: dict = {}  # per identification method: its opaque warm start
        self._pending: _Pending | None = None
        self.started_updates = 0
        self.applied_updates = 0  # accepted and committed
        self.rejected_updates = 0  # finished but not accepted (eq. 19/21 refused the window)
        self.late_updates = 0  # applied after their due step (wait=False)
        self.skipped_updates = 0  # not started: the previous one was still in flight
        self.failed_updates = 0  # raised inside the worker, or not finite
        self.updates_deferred_compiling = 0  # not started: the kernels were not ready yet
        if not config.model.estimates_transition:
            a, b = paper_matrices(config.dt_s, config.known_friction_per_s)
            self._set_model(a, b)
        self._kernel_wait_s = 0.0  # this step's wait for the kernels (lockstep)
        self.n = 0
        self._prev_estimate: np.ndarray | None = None
        self._prev_sample: np.ndarray | None = None
        self._prev_command: np.ndarray | None = None
        self._prev_heading_rad: float | None = None  # the vehicle's, at the last observation
        self._last_plan: MpcResult | None = None
        self._held: np.ndarray | None = None  # the open-loop draw in use (hold_steps > 1)
        self._dither: np.ndarray | None = None  # the dither in use (dither_hold_steps > 1)
        self._orbit_phase: float | None = None  # rad, drawn at the orbit's first step
        #: the step the current orbit round the goal starts at (the exploration's end, then
        #: every new goal the identification is not confident at: ExplorationConfig)
        self._orbit_start = config.exploration.steps
        self.new_goal_orbits = 0  # orbits started at a new goal
        self.leg: Leg | None = None  # a mission leg being followed (set_leg), else None

    # ------------------------------------------------------------------ public

    def restart(self) -> None:
        """Begin a new trajectory keeping what was learned (model, window, field estimate).

        Used after the authors' random-control burn-in: the vehicle is put back at its initial
        state, so the next sample must not link across the jump, and exploration is over.
        """
        self._prev_estimate = None
        self._prev_sample = None
        self._prev_command = None
        self._prev_heading_rad = None
        self._last_plan = None
        self._held = None
        self._dither = None
        self._orbit_phase = None
        self.mpc.reset()  # a fallback must not replay a plan from before the jump
        if self.kf is not None:
            self.kf.x = None
        self.n = max(self.n, self.config.exploration.steps)

    @property
    def goal_ne_m(self) -> np.ndarray:
        """``(2,)`` the (north, east) goal in metres, local NED."""
        return self.mpc.goal_ne_m

    def set_goal(self, goal_ne_m: tuple[float, float] | np.ndarray) -> None:
        """Go to ``goal_ne_m`` from the next step on: the MPC's cost vector changes, and, once
        past the first exploration, the Pilot orbits the new goal for ``orbit_steps`` if
        ``exploration.at_new_goal`` says so (:meth:`identification_confident`).  A goal
        outside ``navigation.area`` raises ``GoalOutsideArea`` naming it.  Ends a leg
        (:meth:`set_leg`): a goal alone is the paper's problem."""
        self._go_to(np.asarray(goal_ne_m, dtype=float), None)

    def set_leg(
        self,
        start_ne_m: tuple[float, float] | np.ndarray,
        end_ne_m: tuple[float, float] | np.ndarray,
        speed_m_s: float | None = None,
    ) -> None:
        """Fly the mission leg ``start -> end`` (north, east m) at ``speed_m_s`` (default
        ``navigation.legs.speed_m_s``): the goal is ``end``, and with ``navigation.legs.follow``
        the MPC follows the line (:class:`companion.nav.guidance.Leg`).  A new leg is a new
        goal for the exploration too, but it orbits only with ``navigation.legs.orbit``."""
        legs = self.config.navigation.legs
        leg = None
        if legs.follow:
            speed = legs.speed_m_s if speed_m_s is None else speed_m_s
            leg = Leg.make(start_ne_m, end_ne_m, speed, legs.lookahead_m, legs.convergence_s)
        self._go_to(np.asarray(end_ne_m, dtype=float), leg)

    def _go_to(self, goal: np.ndarray, leg: Leg | None) -> None:
        """The goal (and leg) from the next step on; a new goal past the first exploration is
        orbited when ``exploration.at_new_goal`` asks and an orbit may run (:meth:`_orbits`)."""
        new = not np.array_equal(goal, self.mpc.goal_ne_m)
        self.mpc.set_goal(goal)
        self.leg = leg
        ec = self.config.exploration
        if not new or ec.orbit_steps == 0 or self.n <= ec.steps or not self._orbits():
            return  # the first orbit has not started yet: it goes round this goal
        if not self.config.model.estimates_transition:
            return  # nothing is identified: nothing to explore for
        mode = ec.at_new_goal
        if mode is NewGoalExploration.ALWAYS or (
            mode is NewGoalExploration.UNCONFIDENT and not self.identification_confident()
        ):
            self._orbit_start = self.n
            self._orbit_phase = None
            self.new_goal_orbits += 1

    @property
    def trajectory_estimate(self) -> TrajectoryEstimate | None:
        """The last accepted trajectory fit (its fits, statistics and ``meta``), if any."""
        est = self._warm_start.get(IdentificationMethod.TRAJECTORY)
        return est if isinstance(est, TrajectoryEstimate) else None

    def identification_confident(self) -> bool:
        """The last accepted trajectory fit is decisive: its family's statistic is at least
        ``exploration.confident_lr`` above every other family's (for "no field": the best
        plausible field's is that far below ``trajectory.threshold``).  False without a fit,
        or with the paper's method (it has no such statistic)."""
        est = self.trajectory_estimate
        if est is None or not est.found or est.selected is None:
            return False
        return selection_margin(est, self.config.trajectory) >= (
            self.config.exploration.confident_lr
        )

    def step(
        self,
        observation: np.ndarray,
        *,
        heading_rad: float | None = None,
        motors_pwm_us: np.ndarray | None = None,
    ) -> tuple[np.ndarray, StepRecord]:
        """One control step for observation ``(4,)``; returns command ``(2,)`` and the record.

        ``heading_rad`` (ATTITUDE's yaw) and ``motors_pwm_us`` ``(4,)`` (SERVO_OUTPUT_RAW's
        outputs 1-4), when the vehicle reports them with the observation: its heading now and
        its motors over the step that ends now; the identification then selects the field from
        the thrust (:mod:`companion.nav.thrust`).  Both or neither."""
        t_start, cpu_start = time.perf_counter(), time.thread_time()
        obs = np.array(observation, dtype=float)  # a copy: the window keeps it
        if obs.shape != (N_STATE,):
            raise ShapeError(f"Pilot.step: observation must have shape (4,), got {obs.shape}")
        if not np.all(np.isfinite(obs)):
            raise ShapeError(f"Pilot.step: observation must be finite, got {obs.tolist()}")
        force = self._vehicle_force(heading_rad, motors_pwm_us)
        cfg = self.config
        ic = cfg.identification
        n = self.n

        # 0. an update due now (or, real time, overdue and ready) is swapped in first
        applied: _Applied | None = None
        pending = self._pending
        wait_s = 0.0  # lockstep only: waiting for the update due now (deterministic runs)
        self._kernel_wait_s = 0.0
        if pending is not None and n >= pending.due:
            ready = pending.handle.done()
            if self.executor.wait or ready:
                self._pending = None
                t_wait = time.perf_counter()
                update = pending.handle.result()
                wait_s = 0.0 if ready else time.perf_counter() - t_wait
                applied = self._apply(n, pending, update)
        t_apply = time.perf_counter()

        # 1. state estimate
        covariance = None
        if self.kf is not None and self.a is not None and self._prev_command is not None:
            estimate = self.kf.step(obs, self.a, self.b, self._prev_command, self._kf_offset())
            covariance = self.kf.p.copy()
        elif self.kf is not None:
            estimate = self.kf.reset(obs)
            covariance = self.kf.p.copy()
        else:
            estimate = obs
        estimate = np.array(estimate, dtype=float)
        t_est = time.perf_counter()

        # 2. sample window
        sample = obs if cfg.identification.samples is SampleSource.OBSERVATION else estimate
        if self._prev_sample is not None and self._prev_command is not None:
            # the motors over the step that ends now and the heading at its start, or neither
            heading = None if force is None else self._prev_heading_rad
            self.window.append(self._prev_sample, self._prev_command, sample, force, heading)

        # 3. identification: start an update (at most one in flight); d = 0 applies it now
        submit_after_control = False
        if (
            cfg.model.estimates_transition
            and n > 0
            and n % ic.every == 0
            and len(self.window) >= ic.min_samples
        ):
            if self._pending is not None:
                self.skipped_updates += 1
            elif not self._kernels_ready():
                self.updates_deferred_compiling += 1
            elif ic.apply_delay_steps == 0:
                self.started_updates += 1
                handle = self.executor.submit(self._snapshot(n), cfg)
                applied = self._apply(n, _Pending(n, n, handle), handle.result())
            else:
                # Started once the command is computed (below): the worker then runs in the
                # idle time before the next observation, not against this step's MPC solve.
                submit_after_control = True
        wait_s += self._kernel_wait_s
        t_id = time.perf_counter()

        # 4-5. control
        mpc_result: MpcResult | None = None
        ec = cfg.exploration
        if n < ec.steps or self.a is None:
            phase = Phase.EXPLORATION
            self._held = held_draw(self.rng, self.input_bound, self._held, n, ec.hold_steps)
            command = self._held.copy()
        else:
            phase = Phase.MPC
            offset = self._prediction_offset(estimate)
            goal = self.mpc.goal_ne_m
            orbiting = (
                self._orbit_start <= n < self._orbit_start + ec.orbit_steps and self._orbits()
            )
            if orbiting:
                if ec.orbit_lead_deg is not None:
                    point = lead_point(goal, ec.orbit_radius_m, ec.orbit_lead_deg, estimate[:2])
                else:
                    if self._orbit_phase is None:
                        self._orbit_phase = float(self.rng.uniform(0.0, 2.0 * np.pi))
                    point = orbit_point(
                        goal,
                        ec.orbit_radius_m,
                        ec.orbit_period_s,
                        self._orbit_phase,
                        (n - self._orbit_start) * self.dt_s,
                    )
                area = self.mpc.area
                self.mpc.set_goal(np.clip(point, area.lower_ne_m, area.upper_ne_m))
            reference = None
            if self.leg is not None and not orbiting:  # a mission leg: its line (guidance)
                reference = self.leg.reference(estimate[:2], self.dt_s, cfg.mpc.horizon)
            try:
                mpc_result = self.mpc.solve(estimate, offset=offset, reference=reference)
            finally:
                self.mpc.set_goal(goal)
            command = np.array(mpc_result.u0, dtype=float)
            self._last_plan = mpc_result
            if n < ec.steps + ec.dither_steps:
                self._dither = held_draw(
                    self.rng, self.input_bound, self._dither, n - ec.steps, ec.dither_hold_steps
                )
                command = command + ec.dither_amplitude * self._dither
        command = np.clip(command, -self.input_bound, self.input_bound)
        t_control = time.perf_counter()
        if submit_after_control:
            self.started_updates += 1
            handle = self.executor.submit(self._snapshot(n), cfg, prepare=self.mpc.prepare_model)
            self._pending = _Pending(n, n + ic.apply_delay_steps, handle)
        t_end = time.perf_counter()

        self._prev_estimate = estimate
        self._prev_sample = sample
        self._prev_command = command
        self._prev_heading_rad = heading_rad if force is not None else None
        self.n = n + 1
        total = t_end - t_start
        record = StepRecord(
            step=n,
            phase=phase,
            observation=obs.copy(),
            state_estimate=estimate.copy(),
            covariance=covariance,
            a=None if self.a is None else self.a.copy(),
            b=None if self.b is None else self.b.copy(),
            model_version=self.model_version,
            identification=None if applied is None else applied.identification,
            disturbance_update=None if applied is None else applied.disturbance_update,
            disturbance=self.disturbance,
            mpc=mpc_result,
            command=command.copy(),
            timing_s={
                "estimate": t_est - t_apply,
                "identify": (t_apply - t_start) + (t_id - t_est) + (t_end - t_control),
                "control": t_control - t_id,
                **(NO_FIT_TIMES if applied is None else {**NO_FIT_TIMES, **applied.fit_times}),
                "identification_update": 0.0 if applied is None else applied.elapsed_s,
                "total": total,
                "total_cpu": time.thread_time() - cpu_start,
                "update_wait": wait_s,
            },
            # the deadline is the command's: an update started after it (inline, in
            # simulation) is not the control step's time, nor is lockstep's wait for the
            # update due now (the simulation stands still meanwhile; counted apart)
            deadline_missed=(t_control - t_start - wait_s) > cfg.mpc.time_budget_s,
            identification_started_at=None if applied is None else applied.started,
            goal=self.mpc.goal_ne_m,
        )
        return command, record

    # ------------------------------------------------------------------ internals

    def _orbits(self) -> bool:
        """Does the exploration orbit run?  Round a goal, yes; on a mission leg only with
        ``navigation.legs.orbit`` (else the legs' own turns are the excitation, and the
        vehicle stays on the line the mission gives)."""
        return self.leg is None or self.config.navigation.legs.orbit

    def _set_model(
        self, a: np.ndarray, b: np.ndarray, *, prepared: PreparedModel | None = None
    ) -> None:
        """Use model (a, b); ``prepared`` is its QP if the worker already built it (with this
        controller's ``prepare_model``)."""
        self.a, self.b = a, b
        self.model_version += 1
        if prepared is not None:
            self.mpc.install(prepared)
        else:
            self.mpc.set_model(a, b)

    def _vehicle_force(
        self, heading_rad: float | None, motors_pwm_us: np.ndarray | None
    ) -> np.ndarray | None:
        """The thrusters' body force ``(2,)`` N of the motors' outputs (None when the vehicle
        reported no heading or motors); ShapeError on malformed ones."""
        if heading_rad is None and motors_pwm_us is None:
            return None
        pwm = np.asarray(motors_pwm_us, dtype=float)
        if heading_rad is None or pwm.shape != (4,):
            raise ShapeError(
                "Pilot.step: give heading_rad and motors_pwm_us (4,) together, got "
                f"heading_rad={heading_rad!r}, motors_pwm_us={motors_pwm_us!r}"
            )
        if not (math.isfinite(heading_rad) and np.all(np.isfinite(pwm))):
            raise ShapeError(
                f"Pilot.step: heading and motor outputs must be finite, got {heading_rad!r}, "
                f"{pwm.tolist()}"
            )
        return body_force_n(pwm, self.config.thrusters)

    def _snapshot(self, n: int) -> IdentificationSnapshot:
        s, u, s_next = self.window.arrays()  # copies
        force, heading = self.window.vehicle_arrays()
        return IdentificationSnapshot(
            step=n,
            method=self.config.identification.method,
            model_kind=self.model_kind,
            dt_s=self.dt_s,
            state=s,
            control=u,
            next_state=s_next,
            force_body_n=force,
            heading_rad=heading,
            a=None if self.a is None else self.a.copy(),
            b=None if self.b is None else self.b.copy(),
            previous=self._warm_start.get(self.config.identification.method),
        )

    def _apply(self, n: int, pending: _Pending, outcome: UpdateOutcome) -> _Applied:
        """Commit an update's field and model together, or keep the previous ones."""
        update = outcome.update
        if n > pending.due:
            self.late_updates += 1
        if update is None:
            self.failed_updates += 1
            _log.error(
                "identification update started at step %d failed; keeping the previous model:\n%s",
                pending.started,
                outcome.error or "(no traceback)",
            )
            return _Applied(pending.started, None, None, {}, outcome.elapsed_s)
        if not update.is_finite():
            self.failed_updates += 1
            _log.error(
                "identification update started at step %d is not finite; keeping the previous"
                " model",
                pending.started,
            )
        else:
            self._warm_start[self.config.identification.method] = update.previous
            if update.found and update.a is not None and update.b is not None:
                # Field and model are committed together, only when the fit is accepted.
                self._set_model(update.a, update.b, prepared=outcome.prepared)
                self.disturbance = update.field
                self.applied_updates += 1
            else:
                self.rejected_updates += 1
        return _Applied(
            pending.started,
            update.least_squares,
            update.disturbance,
            dict(update.timing_s),
            update.elapsed_s,
        )

    @property
    def update_counters(self) -> dict[str, int]:
        """How the identification updates went (for the runner's summary)."""
        return {
            "started_updates": self.started_updates,
            "applied_updates": self.applied_updates,
            "rejected_updates": self.rejected_updates,
            "late_updates": self.late_updates,
            "skipped_updates": self.skipped_updates,
            "failed_updates": self.failed_updates,
            "updates_deferred_compiling": self.updates_deferred_compiling,
            "new_goal_orbits": self.new_goal_orbits,
        }

    def _kernels_ready(self) -> bool:
        """May an update start?  Always without a gate; in real time only once the gate is
        ready (else the update is deferred); a waiting executor (lockstep) waits for it, so
        the run stays deterministic (the time is the step's ``update_wait``)."""
        gate = self.kernels
        if gate is None or gate.ready():
            return True
        if not self.executor.wait:
            return False
        t0 = time.perf_counter()
        gate.wait()
        self._kernel_wait_s += time.perf_counter() - t0
        return True

    @property
    def update_in_flight(self) -> bool:
        """An update is started and not yet applied."""
        return self._pending is not None

    def wait_for_update(self) -> None:
        """Block until the update in flight (if any) is computed; it is still applied only at
        its due step.  A benchmark uses it to give the worker a real control period's idle."""
        if self._pending is not None:
            self._pending.handle.result()

    def close(self) -> None:
        """Shut the executor down (waits for an update in flight; idempotent)."""
        self.executor.shutdown()

    def _kf_offset(self) -> np.ndarray | None:
        """dt * d̂(ŝ_{n-1}) on the velocity rows, for the KF prior of the TCDE/TFDE models."""
        if (
            not self.config.kalman.predict_with_disturbance
            or self.disturbance is None
            or self._prev_estimate is None
        ):
            return None
        sel = self.disturbance
        field = field_accel(sel.kind, np.asarray(sel.params), self._prev_estimate[None, :2])
        return disturbance_state(field, self.dt_s)[0]

    def _prediction_offset(self, estimate: np.ndarray) -> np.ndarray | None:
        """Per-step affine term ``(N0, 4)`` for the +D models: the estimated field evaluated
        along the previous plan (shifted by one step), or at the current position."""
        if not self.field_in_prediction or self.disturbance is None:
            return None
        horizon = self.config.mpc.horizon
        positions = np.repeat(estimate[None, :2], horizon, axis=0)
        plan = self._last_plan
        if plan is not None and plan.found:
            # old plan's s_j is this step's s_{j-1}: old s_1..s_N0 -> new s_0..s_{N0-1};
            # the new s_0 is the estimate itself.
            predicted = np.asarray(plan.plan_s)[-horizon:, :2]  # s_1..s_N0 of the last plan
            positions[1:] = predicted[1:]
        sel = self.disturbance
        field = field_accel(sel.kind, np.asarray(sel.params), positions)
        return disturbance_state(field, self.dt_s)


def selection_margin(estimate: TrajectoryEstimate, options: TrajectoryOptions) -> float:
    """How decisive a trajectory fit's selection is, in LR units: the selected field's
    statistic less the best other plausible candidate's ("none" counts 0); for "no field"
    selected, the threshold less the best plausible field's statistic.  When the thrusters
    chose the family (``thrust_lr_*`` in the estimate's ``meta``), their statistics and
    ``options.thrust.threshold``; else the fit's and ``options.threshold``."""
    selected = estimate.selected
    thrust = {k[len("thrust_lr_"):]: v for k, v in estimate.meta.items()
              if k.startswith("thrust_lr_")}  # fmt: skip
    if thrust:
        threshold = options.thrust.threshold
        others = [v for k, v in thrust.items() if k != selected.kind.value]
        own = thrust.get(selected.kind.value, 0.0)
    else:
        threshold = options.threshold
        others = [
            f.statistic
            for f in estimate.fits
            if f.kind is not DisturbanceKind.NONE and f.plausible and f.kind is not selected.kind
        ]
        own = selected.statistic
    if selected.kind is DisturbanceKind.NONE:
        return threshold - max(others, default=-math.inf)
    return own - max([0.0, *others])


def held_draw(
    rng: np.random.Generator,
    bound: np.ndarray,
    previous: np.ndarray | None,
    k: int,
    period: int,
) -> np.ndarray:
    """Piecewise-constant random control ``(2,)``: a new ``rng.uniform(-bound, bound)`` when
    ``k % period == 0`` or there is no ``previous`` draw, else ``previous`` (a copy).

    ``bound (2,)`` is the actuator box; ``period`` 1 draws every call, as the paper's
    exploration does (one draw of two numbers per step)."""
    if previous is None or k % period == 0:
        return np.asarray(rng.uniform(-bound, bound), dtype=float)
    return np.array(previous, dtype=float)


def orbit_point(
    centre_ne_m: np.ndarray, radius_m: float, period_s: float, phase_rad: float, t_s: float
) -> np.ndarray:
    """``(2,)`` the point at ``radius_m`` from ``centre_ne_m (2,)`` at angle
    ``phase_rad + 2 pi t_s / period_s`` (north, east in metres)."""
    angle = phase_rad + 2.0 * np.pi * t_s / period_s
    return np.asarray(centre_ne_m, dtype=float) + radius_m * np.array(
        [np.cos(angle), np.sin(angle)]
    )


def lead_point(
    centre_ne_m: np.ndarray, radius_m: float, lead_deg: float, position_ne_m: np.ndarray
) -> np.ndarray:
    """``(2,)`` the point at ``radius_m`` from ``centre_ne_m (2,)``, ``lead_deg`` degrees ahead
    (from north towards east) of the bearing of ``position_ne_m (2,)`` from the centre: chased
    by the MPC, it brings the vehicle onto the circle without crossing its middle for a lead
    below 90 degrees, then round it (north, east in metres)."""
    rel = np.asarray(position_ne_m, dtype=float) - np.asarray(centre_ne_m, dtype=float)
    angle = math.atan2(rel[1], rel[0]) + math.radians(lead_deg)
    return np.asarray(centre_ne_m, dtype=float) + radius_m * np.array(
        [math.cos(angle), math.sin(angle)]
    )


def command_is_valid(command: np.ndarray, input_bound: np.ndarray) -> bool:
    """True when ``command (2,)`` is finite and inside the box (used by tests and the link)."""
    c = np.asarray(command, dtype=float)
    return (
        c.shape == (N_INPUT,)
        and bool(np.all(np.isfinite(c)))
        and bool(np.all(np.abs(c) <= input_bound + 1e-12))
    )
