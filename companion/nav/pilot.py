"""The Pilot: one step of the paper's pipeline, observation in, command out, no I/O.

``Pilot.step(observation)`` at step n (docs/architecture.md §3):

1. state estimate ŝ_n: the KF (predict with the current model and u_{n-1}, update with o_n), or
   ŝ_n = o_n for the none-estimator and while there is no model yet;
2. append the sample (ŝ_{n-1}, u_{n-1}, ŝ_n) to the window;
3. every ``identification.every`` steps re-estimate: T by eq. 19, TCDE by Algorithm 2, TFDE by
   Algorithm 1 (FDE warm-started from the previous fit).  A rejected fit keeps the previous model;
4. during exploration (the first E steps, and until a first model is accepted) the command is
   uniform random in the actuator box; afterwards it is the MPC's u_0;
5. the :class:`StepRecord` holds everything the step decided, for logs and replay.

The same object is driven by ``simbridge episode``, ``simbridge sweep`` and the MAVLink
companion, so the code that flies is the code that is evaluated.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import partial

import numpy as np

from companion.errors import ShapeError
from companion.nav.config import (
    DisturbanceFit,
    PilotConfig,
    ResidualModel,
    SampleSource,
    StateEstimatorKind,
)
from companion.nav.disturbance import (
    DisturbanceEstimate,
    FamilyFit,
    cde_fit,
    fde_fit,
    residual_accel,
)
from companion.nav.identification import LeastSquaresResult, SampleWindow, least_squares_ab
from companion.nav.joint import joint_fit
from companion.nav.kalman import KalmanFilter
from companion.nav.model import (
    N_INPUT,
    N_STATE,
    DisturbanceKind,
    disturbance_state,
    field_accel,
    paper_matrices,
)
from companion.nav.mpc import MpcController, MpcResult

__all__ = ["Pilot", "StepRecord", "Phase"]


#: Per-step timings of the field fits (s): all of it, its CPU time, and the FDE of Algorithm 1
#: alone (``fde``; the joint refinement is the rest of ``disturbance_fit``).
_NO_FIT_TIMES = {"disturbance_fit": 0.0, "disturbance_fit_cpu": 0.0, "fde": 0.0}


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
    identification: LeastSquaresResult | None  # on re-estimation steps
    disturbance_update: DisturbanceEstimate | None  # on re-estimation steps
    disturbance: FamilyFit | None  # field estimate in use
    mpc: MpcResult | None
    command: np.ndarray  # (2,) m/s^2, inside the actuator box
    timing_s: dict[str, float] = field(default_factory=dict)
    deadline_missed: bool = False


def _cde_estimate(accel_m_s2: np.ndarray) -> DisturbanceEstimate:
    t0 = time.perf_counter()
    n = accel_m_s2.shape[0]
    if n == 0 or not np.all(np.isfinite(accel_m_s2)):
        return DisturbanceEstimate(
            False, None, (), n, time.perf_counter() - t0, "no finite residuals"
        )
    fit = cde_fit(accel_m_s2)
    return DisturbanceEstimate(True, fit, (fit,), n, time.perf_counter() - t0, "ok")


class Pilot:
    """Observation → command for one vehicle; see the module docstring for the step."""

    def __init__(self, config: PilotConfig, *, rng: np.random.Generator) -> None:
        self.config = config
        self.rng = rng
        self.dt_s = config.dt_s
        self.model_kind = config.model
        self.input_bound = np.asarray(config.mpc.input_bound, dtype=float)
        self.mpc = MpcController(config.mpc)
        self.window = SampleWindow(config.identification.window)
        kc = config.kalman
        self.kf: KalmanFilter | None = None
        if config.state_estimator is StateEstimatorKind.KF:
            self.kf = KalmanFilter(
                q=np.diag(np.square(kc.process_noise_std)),
                r=np.diag(np.square(kc.observation_noise_std)),
                p0=np.diag(np.square(kc.initial_std)),
            )
        self.a: np.ndarray | None = None
        self.b: np.ndarray | None = None
        self.model_version = 0
        self.disturbance: FamilyFit | None = None
        self._fde_previous: DisturbanceEstimate | None = None
        self._joint_previous: DisturbanceEstimate | None = None
        self._fit_times: dict[str, float] = dict(_NO_FIT_TIMES)
        if not config.model.estimates_transition:
            a, b = paper_matrices(config.dt_s, config.known_friction_per_s)
            self._set_model(a, b)
        self.n = 0
        self._prev_estimate: np.ndarray | None = None
        self._prev_sample: np.ndarray | None = None
        self._prev_command: np.ndarray | None = None
        self._last_plan: MpcResult | None = None

    # ------------------------------------------------------------------ public

    def restart(self) -> None:
        """Begin a new trajectory keeping what was learned (model, window, field estimate).

        Used after the authors' random-control burn-in: the vehicle is put back at its initial
        state, so the next sample must not link across the jump, and exploration is over.
        """
        self._prev_estimate = None
        self._prev_sample = None
        self._prev_command = None
        self._last_plan = None
        self.mpc.reset()  # a fallback must not replay a plan from before the jump
        if self.kf is not None:
            self.kf.x = None
        self.n = max(self.n, self.config.exploration.steps)

    def step(self, observation: np.ndarray) -> tuple[np.ndarray, StepRecord]:
        """One control step for observation ``(4,)``; returns command ``(2,)`` and the record."""
        t_start, cpu_start = time.perf_counter(), time.thread_time()
        obs = np.array(observation, dtype=float)  # a copy: the window keeps it
        if obs.shape != (N_STATE,):
            raise ShapeError(f"Pilot.step: observation must have shape (4,), got {obs.shape}")
        if not np.all(np.isfinite(obs)):
            raise ShapeError(f"Pilot.step: observation must be finite, got {obs.tolist()}")
        cfg = self.config
        n = self.n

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
            self.window.append(self._prev_sample, self._prev_command, sample)

        # 3. identification
        ident: LeastSquaresResult | None = None
        dist_update: DisturbanceEstimate | None = None
        ic = cfg.identification
        self._fit_times = dict(_NO_FIT_TIMES)
        if (
            cfg.model.estimates_transition
            and n > 0
            and n % ic.every == 0
            and len(self.window) >= ic.min_samples
        ):
            ident, dist_update = self._identify()
        t_id = time.perf_counter()

        # 4-5. control
        mpc_result: MpcResult | None = None
        if n < cfg.exploration.steps or self.a is None:
            phase = Phase.EXPLORATION
            command = self.rng.uniform(-self.input_bound, self.input_bound)
        else:
            phase = Phase.MPC
            offset = self._prediction_offset(estimate)
            mpc_result = self.mpc.solve(estimate, offset=offset)
            command = np.array(mpc_result.u0, dtype=float)
            self._last_plan = mpc_result
        command = np.clip(command, -self.input_bound, self.input_bound)
        t_end = time.perf_counter()

        self._prev_estimate = estimate
        self._prev_sample = sample
        self._prev_command = command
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
            identification=ident,
            disturbance_update=dist_update,
            disturbance=self.disturbance,
            mpc=mpc_result,
            command=command.copy(),
            timing_s={
                "estimate": t_est - t_start,
                "identify": t_id - t_est,
                "control": t_end - t_id,
                **self._fit_times,
                "total": total,
                "total_cpu": time.thread_time() - cpu_start,
            },
            deadline_missed=total > cfg.mpc.time_budget_s,
        )
        return command, record

    # ------------------------------------------------------------------ internals

    def _set_model(self, a: np.ndarray, b: np.ndarray) -> None:
        self.a, self.b = a, b
        self.model_version += 1
        self.mpc.set_model(a, b)

    def _identify(self) -> tuple[LeastSquaresResult, DisturbanceEstimate | None]:
        """One re-estimation: Algorithm 1/2 (alternating) or its joint least-squares form."""
        ic = self.config.identification
        estimator = self.model_kind.disturbance_estimator
        # The field and eq. 21 use the same samples (the paper's M): the FDE's bounded window.
        last = self.config.fde.max_samples if estimator is not None else None
        s, u, s_next = self.window.arrays(last=last)
        fit_ls = partial(
            least_squares_ab,
            s,
            u,
            s_next,
            zero_threshold=ic.zero_threshold,
            max_condition=ic.max_condition,
            ridge=ic.ridge,
            max_standard_error=(
                float("inf") if ic.max_standard_error is None else ic.max_standard_error
            ),
        )
        dist_update: DisturbanceEstimate | None = None
        d_state = None
        field_fit: FamilyFit | None = self.disturbance
        if estimator is not None:
            a_ref, b_ref = self._residual_model(fit_ls)
            if a_ref is not None and b_ref is not None:
                t_fit, cpu_fit = time.perf_counter(), time.thread_time()
                dist_update = self._fit_disturbance(estimator, s, u, s_next, a_ref, b_ref)
                self._fit_times["disturbance_fit"] = time.perf_counter() - t_fit
                self._fit_times["disturbance_fit_cpu"] = time.thread_time() - cpu_fit
            # Without a usable field this update is eq. 19 and the field estimate is dropped.
            field_fit = None
            if dist_update is not None and dist_update.found and dist_update.selected is not None:
                sel = dist_update.selected
                if sel.kind is not DisturbanceKind.NONE:
                    field_fit = sel
                    field = field_accel(sel.kind, np.asarray(sel.params), s[:, :2])
                    d_state = disturbance_state(field, self.dt_s)
        result = fit_ls(disturbance_state=d_state)
        if result.found and result.a is not None and result.b is not None:
            # Field and model are committed together, only when eq. 19/21 is accepted.
            self._set_model(result.a, result.b)
            self.disturbance = field_fit
        return result, dist_update

    def _residual_model(self, fit_ls) -> tuple[np.ndarray | None, np.ndarray | None]:
        """The model that gives eq. 22 residuals: known (authors), previous, or a fresh eq. 19."""
        ic = self.config.identification
        if ic.residual_model is ResidualModel.KNOWN:
            return paper_matrices(self.dt_s, self.config.known_friction_per_s)
        if self.a is not None:
            return self.a, self.b
        if ic.disturbance_fit is DisturbanceFit.JOINT:
            first = fit_ls()  # only to seed the joint fit's starting points
            return first.a, first.b
        return None, None  # Algorithm 1 line 10: the first update is eq. 19 alone

    def _fit_disturbance(
        self,
        estimator: str,
        s: np.ndarray,
        u: np.ndarray,
        s_next: np.ndarray,
        a_ref: np.ndarray,
        b_ref: np.ndarray,
    ) -> DisturbanceEstimate:
        accel = residual_accel(s, u, s_next, a_ref, b_ref, self.dt_s)
        positions = s[:, :2]
        joint = self.config.identification.disturbance_fit is DisturbanceFit.JOINT
        if estimator == "cde":
            if joint:
                return joint_fit(
                    s,
                    u,
                    s_next,
                    self.dt_s,
                    starts={},
                    options=self.config.fde,
                    families=(DisturbanceKind.CONSTANT,),
                )
            return _cde_estimate(accel)
        t_fde = time.perf_counter()
        alternating = fde_fit(
            positions, accel, previous=self._fde_previous, options=self.config.fde
        )
        self._fit_times["fde"] = time.perf_counter() - t_fde
        if alternating.found:
            self._fde_previous = alternating
        if not joint:
            return alternating
        starts: dict[DisturbanceKind, list[tuple[float, ...]]] = {}
        for source in (alternating, self._joint_previous):
            for fit in source.fits if source is not None else ():
                starts.setdefault(fit.kind, []).append(fit.params)
        # Refine jointly only the likely families: the alternating fit's two best and the
        # previous joint winner (the constant field is closed form and always included).
        ranked = sorted(alternating.fits, key=lambda f: f.objective) if alternating.found else []
        families = {f.kind for f in ranked[:2]} | {DisturbanceKind.CONSTANT}
        previous = self._joint_previous
        if previous is not None and previous.selected is not None:
            families.add(previous.selected.kind)
        families.discard(DisturbanceKind.NONE)
        order = [k for k in self.config.fde.families if k in families]
        estimate = joint_fit(
            s, u, s_next, self.dt_s, starts=starts, options=self.config.fde, families=order
        )
        if estimate.found:
            self._joint_previous = estimate
        return estimate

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
        if not self.model_kind.disturbance_in_prediction or self.disturbance is None:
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


def command_is_valid(command: np.ndarray, input_bound: np.ndarray) -> bool:
    """True when ``command (2,)`` is finite and inside the box (used by tests and the link)."""
    c = np.asarray(command, dtype=float)
    return (
        c.shape == (N_INPUT,)
        and bool(np.all(np.isfinite(c)))
        and bool(np.all(np.abs(c) <= input_bound + 1e-12))
    )
