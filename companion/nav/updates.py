"""Identification updates off the control step: a pure function of a snapshot, and executors.

``identify(snapshot, config)`` is the whole re-estimation as a function: it reads only the
:class:`IdentificationSnapshot` (copies of the window, the model in use, the warm-start state of
the previous fits) and the config, and returns a frozen :class:`IdentificationUpdate`; it never
touches a Pilot.  It dispatches on ``identification.method`` (today only ``paper``: eq. 19/21
with Algorithm 1/2 or their joint form).

The Pilot hands snapshots to an executor and applies the result ``identification.apply_delay_steps``
steps later (see :class:`companion.nav.pilot.Pilot`):

* :class:`InlineExecutor` computes at submit time, in the caller's thread (deterministic, no
  threads: episodes, sweeps, tests);
* :class:`ThreadExecutor` runs it on one worker thread;
* :class:`ProcessExecutor` runs it in one long-lived child process fed the pickled snapshot (no
  GIL shared with the control step; the companion's default, see docs/performance.md).

Every executor has a ``wait`` flag: True (inline always) makes the Pilot block at the due step
until the result is there, so a run is deterministic; False (real time) applies a late result at
the first later step where it is ready.  An exception inside the function is caught where it
runs and comes back as an :class:`UpdateOutcome` with its traceback; it never reaches the loop.

Threads and a child process live here, not in the numeric modules: they are the one place in
``companion.nav`` that is concurrent, and they do no I/O besides the pipe to their own worker.

Size: the update functions and the executors that run them share the snapshot, the outcome and
the failure handling defined here; the executors are three small adapters of one protocol.
"""

from __future__ import annotations

import math
import multiprocessing
import signal
import time
import traceback
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from functools import partial
from typing import Any, Protocol

import numpy as np

from companion.errors import ConfigError
from companion.nav.config import (
    DisturbanceFit,
    Eq21Samples,
    IdentificationMethod,
    ModelKind,
    PilotConfig,
    ResidualModel,
)
from companion.nav.disturbance import (
    DisturbanceEstimate,
    FamilyFit,
    cde_fit,
    fde_fit,
    residual_accel,
)
from companion.nav.identification import LeastSquaresResult, least_squares_ab
from companion.nav.joint import joint_fit
from companion.nav.model import DisturbanceKind, disturbance_state, field_accel, paper_matrices
from companion.nav.thrust import select_kind, thrust_statistics
from companion.nav.trajectory import TrajectoryEstimate, TrajectoryOptions, fit_trajectory
from companion.osthread import name_os_thread
from companion.shutdown import exit_now

__all__ = [
    "IdentificationSnapshot",
    "IdentificationUpdate",
    "PaperWarmStart",
    "UpdateOutcome",
    "UpdateHandle",
    "UpdateExecutor",
    "IdentifyFn",
    "identify",
    "identify_paper",
    "run_update",
    "InlineExecutor",
    "ThreadExecutor",
    "ProcessExecutor",
    "make_executor",
    "EXECUTOR_KINDS",
]


@dataclass(frozen=True)
class IdentificationSnapshot:
    """What one update may read: copies, safe to hand to another thread or process.

    ``state``, ``control``, ``next_state`` are the whole sample window ``(M,4), (M,2), (M,4)``,
    oldest first (a method picks its own sub-window); ``a``, ``b`` the model in use (None before
    the first); ``previous`` the method's own warm-start state from the last applied update
    (opaque here; :class:`PaperWarmStart` for ``paper``)."""

    step: int  # the control step that started the update
    method: IdentificationMethod
    model_kind: ModelKind
    dt_s: float
    state: np.ndarray
    control: np.ndarray
    next_state: np.ndarray
    a: np.ndarray | None
    b: np.ndarray | None
    previous: Any = None
    #: what the vehicle reported of each sample's step (NaN where nothing): its thrusters'
    #: body force ``(M, 2)`` N and heading ``(M,)`` rad (companion.nav.thrust); None: never
    force_body_n: np.ndarray | None = None
    heading_rad: np.ndarray | None = None


@dataclass(frozen=True)
class PaperWarmStart:
    """The ``paper`` method's warm start: the last found alternating FDE and joint estimates."""

    fde: DisturbanceEstimate | None = None
    joint: DisturbanceEstimate | None = None


@dataclass(frozen=True)
class IdentificationUpdate:
    """One update's result: the model and field to commit together when ``found``.

    ``least_squares`` and ``disturbance`` are what the update produced, for the log;
    ``previous`` the warm-start state for the next update; ``timing_s`` the fit times
    (``disturbance_fit``, ``disturbance_fit_cpu``, ``fde``) measured where it ran."""

    found: bool
    a: np.ndarray | None  # (4, 4)
    b: np.ndarray | None  # (4, 2)
    field: FamilyFit | None
    least_squares: LeastSquaresResult | None
    disturbance: DisturbanceEstimate | None
    previous: Any
    elapsed_s: float
    reason: str
    started_step: int = -1
    timing_s: dict[str, float] = field(default_factory=dict)

    def is_finite(self) -> bool:
        """False when a, b or the field's parameters hold a NaN or an infinity."""
        arrays = [x for x in (self.a, self.b) if x is not None]
        if self.field is not None:
            arrays.append(np.asarray(self.field.params, dtype=float))
        return all(bool(np.all(np.isfinite(np.asarray(x, dtype=float)))) for x in arrays)


IdentifyFn = Callable[[IdentificationSnapshot, PilotConfig], IdentificationUpdate]

#: Per-update timings of the field fits (s): all of it, its CPU time, and the FDE of Algorithm 1
#: alone (``fde``; the joint refinement is the rest of ``disturbance_fit``).
NO_FIT_TIMES = {"disturbance_fit": 0.0, "disturbance_fit_cpu": 0.0, "fde": 0.0}


# --------------------------------------------------------------------------- the function


def identify(snapshot: IdentificationSnapshot, config: PilotConfig) -> IdentificationUpdate:
    """The one dispatch point: run ``snapshot.method`` and stamp step and elapsed time."""
    t0 = time.perf_counter()
    method = snapshot.method
    if method is IdentificationMethod.TRAJECTORY:
        update = identify_trajectory(snapshot, config)
    elif method is IdentificationMethod.PAPER:
        update = identify_paper(snapshot, config)
    else:  # pragma: no cover - the enum and this switch grow together
        raise ConfigError(f"identification.method: no implementation for {method.value!r}")
    return replace(update, started_step=snapshot.step, elapsed_s=time.perf_counter() - t0)


def _cde_estimate(accel_m_s2: np.ndarray) -> DisturbanceEstimate:
    t0 = time.perf_counter()
    n = accel_m_s2.shape[0]
    if n == 0 or not np.all(np.isfinite(accel_m_s2)):
        return DisturbanceEstimate(
            False, None, (), n, time.perf_counter() - t0, "no finite residuals"
        )
    fit = cde_fit(accel_m_s2)
    return DisturbanceEstimate(True, fit, (fit,), n, time.perf_counter() - t0, "ok")


def thrust_choice(
    snapshot: IdentificationSnapshot, opts: TrajectoryOptions
) -> tuple[DisturbanceKind | None, dict[str, float]]:
    """The family the thrusters' equation error selects (:mod:`companion.nav.thrust`) on the
    window's last ``opts.max_samples`` samples, from the newest back to the first one the
    vehicle reported nothing of, and what it measured (``thrust_*`` entries of the estimate's
    ``meta``): None and nothing when ``trajectory.thrust`` is off or fewer than its
    ``min_samples`` samples have the thrust."""
    t_opts = opts.thrust
    force, heading = snapshot.force_body_n, snapshot.heading_rad
    if not t_opts.enabled or force is None or heading is None:
        return None, {}
    m = min(snapshot.state.shape[0], opts.max_samples)
    known = np.all(np.isfinite(force[-m:]), axis=1) & np.isfinite(heading[-m:])
    run = m if bool(np.all(known)) else int(m - 1 - np.flatnonzero(~known)[-1])
    if run < t_opts.min_samples:
        return None, {}
    t0 = time.perf_counter()
    stats, lag_s = thrust_statistics(
        snapshot.state[-run:], snapshot.next_state[-run:], force[-run:], heading[-run:],
        snapshot.dt_s, opts.families, t_opts,
    )  # fmt: skip
    kind = select_kind(stats, t_opts)
    meta = {f"thrust_lr_{k.value}": v for k, v in stats.items()}
    meta.update(thrust_samples=float(run), thrust_lag_s=lag_s,
                thrust_fit_s=time.perf_counter() - t0)  # fmt: skip
    return kind, meta


def identify_trajectory(
    snapshot: IdentificationSnapshot, config: PilotConfig
) -> IdentificationUpdate:
    """Kinematics and field together by output error over the window
    (:func:`companion.nav.trajectory.fit_trajectory`), every family of ``trajectory.families``
    compared, whatever the model: the kinematics are those of the selected family, so a field
    does not bias them (fitted without a field model, the kinematics absorb the field and T
    pays for it on every step).  What the model then uses of the field: T nothing, TCDE the
    constant field when it passes the selection threshold, TFDE the selected family.  The warm
    start is the previous :class:`TrajectoryEstimate`."""
    t0, cpu0 = time.perf_counter(), time.thread_time()
    estimator = snapshot.model_kind.disturbance_estimator
    opts = config.trajectory
    previous = snapshot.previous if isinstance(snapshot.previous, TrajectoryEstimate) else None
    choice, thrust_meta = thrust_choice(snapshot, opts)
    est = fit_trajectory(
        snapshot.state,
        snapshot.control,
        snapshot.next_state,
        snapshot.dt_s,
        options=opts,
        previous=previous,
        choose=choice,
    )
    if thrust_meta:
        est = replace(est, meta={**est.meta, **thrust_meta})
    used = None  # the TrajectoryFit whose field the model uses
    if est.found and est.selected is not None:
        if estimator == "fde":
            used = est.selected
        elif estimator == "cde":
            constant = est.fit(DisturbanceKind.CONSTANT)
            if constant is not None and constant.plausible and constant.statistic > opts.threshold:
                used = constant
    field_fit: FamilyFit | None = None
    if used is not None and used.kind is not DisturbanceKind.NONE:
        field_fit = FamilyFit(used.kind, used.params, used.rss, used.iterations, True)
    least_squares = LeastSquaresResult(
        found=est.found,
        a=est.a,
        b=est.b,
        n_samples=est.n_samples,
        condition=math.nan,  # no normal matrix: the fit is output error, not eq. 19
        reason=f"trajectory fit: {est.reason}",
    )
    disturbance = None
    if estimator is not None:
        whole = est.as_disturbance_estimate()
        disturbance = replace(whole, selected=field_fit) if estimator == "cde" else whole
    elapsed = time.perf_counter() - t0
    timing = {
        "disturbance_fit": elapsed,
        "disturbance_fit_cpu": time.thread_time() - cpu0,
        "fde": 0.0,
    }
    return IdentificationUpdate(
        found=est.found,
        a=est.a if est.found else None,
        b=est.b if est.found else None,
        field=field_fit,
        least_squares=least_squares,
        disturbance=disturbance,
        previous=est if est.found else previous,
        elapsed_s=elapsed,
        reason=est.reason,
        started_step=snapshot.step,
        timing_s=timing,
    )


def identify_paper(snapshot: IdentificationSnapshot, config: PilotConfig) -> IdentificationUpdate:
    """One re-estimation: T by eq. 19, TCDE/TFDE by Algorithm 2/1 (alternating) or their joint
    least-squares form; exactly what ``Pilot._identify`` did inline before the executors."""
    t0 = time.perf_counter()
    ic = config.identification
    dt = snapshot.dt_s
    estimator = snapshot.model_kind.disturbance_estimator
    warm = snapshot.previous if isinstance(snapshot.previous, PaperWarmStart) else PaperWarmStart()
    times = dict(NO_FIT_TIMES)
    # The field and eq. 21 use the same samples (the paper's M): the FDE's bounded window;
    # eq21_samples=window keeps the whole window for eq. 21 (fde_fit still fits its last M).
    s, u, s_next = snapshot.state, snapshot.control, snapshot.next_state
    if estimator is not None and ic.eq21_samples is Eq21Samples.FDE:
        m = min(len(s), config.fde.max_samples)
        s, u, s_next = s[len(s) - m :], u[len(u) - m :], s_next[len(s_next) - m :]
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
    field_fit: FamilyFit | None = None
    if estimator is not None:
        a_ref, b_ref = _residual_model(snapshot, config, fit_ls)
        if a_ref is not None and b_ref is not None:
            t_fit, cpu_fit = time.perf_counter(), time.thread_time()
            dist_update, warm = _fit_disturbance(
                estimator, s, u, s_next, a_ref, b_ref, dt, config, warm, times
            )
            times["disturbance_fit"] = time.perf_counter() - t_fit
            times["disturbance_fit_cpu"] = time.thread_time() - cpu_fit
        # Without a usable field this update is eq. 19 and the field estimate is dropped.
        if dist_update is not None and dist_update.found and dist_update.selected is not None:
            sel = dist_update.selected
            if sel.kind is not DisturbanceKind.NONE:
                field_fit = sel
                accel = field_accel(sel.kind, np.asarray(sel.params), s[:, :2])
                d_state = disturbance_state(accel, dt)
    result = fit_ls(disturbance_state=d_state)
    found = bool(result.found and result.a is not None and result.b is not None)
    return IdentificationUpdate(
        found=found,
        a=result.a if found else None,
        b=result.b if found else None,
        field=field_fit,
        least_squares=result,
        disturbance=dist_update,
        previous=warm,
        elapsed_s=time.perf_counter() - t0,
        reason=result.reason,
        started_step=snapshot.step,
        timing_s=times,
    )


def _residual_model(
    snapshot: IdentificationSnapshot, config: PilotConfig, fit_ls
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The model that gives eq. 22 residuals: known (authors), previous, or a fresh eq. 19."""
    ic = config.identification
    if ic.residual_model is ResidualModel.KNOWN:
        return paper_matrices(snapshot.dt_s, config.known_friction_per_s)
    if snapshot.a is not None:
        return snapshot.a, snapshot.b
    if ic.disturbance_fit is DisturbanceFit.JOINT:
        first = fit_ls()  # only to seed the joint fit's starting points
        return first.a, first.b
    return None, None  # Algorithm 1 line 10: the first update is eq. 19 alone


def _fit_disturbance(
    estimator: str,
    s: np.ndarray,
    u: np.ndarray,
    s_next: np.ndarray,
    a_ref: np.ndarray,
    b_ref: np.ndarray,
    dt: float,
    config: PilotConfig,
    warm: PaperWarmStart,
    times: dict[str, float],
) -> tuple[DisturbanceEstimate, PaperWarmStart]:
    accel = residual_accel(s, u, s_next, a_ref, b_ref, dt)
    positions = s[:, :2]
    joint = config.identification.disturbance_fit is DisturbanceFit.JOINT
    if estimator == "cde":
        if joint:
            return (
                joint_fit(
                    s,
                    u,
                    s_next,
                    dt,
                    starts={},
                    options=config.fde,
                    families=(DisturbanceKind.CONSTANT,),
                ),
                warm,
            )
        return _cde_estimate(accel), warm
    t_fde = time.perf_counter()
    alternating = fde_fit(positions, accel, previous=warm.fde, options=config.fde)
    times["fde"] = time.perf_counter() - t_fde
    if alternating.found:
        warm = replace(warm, fde=alternating)
    if not joint:
        return alternating, warm
    starts: dict[DisturbanceKind, list[tuple[float, ...]]] = {}
    for source in (alternating, warm.joint):
        for fit in source.fits if source is not None else ():
            starts.setdefault(fit.kind, []).append(fit.params)
    # Refine jointly only the likely families: the alternating fit's two best and the
    # previous joint winner (the constant field is closed form and always included).
    ranked = sorted(alternating.fits, key=lambda f: f.objective) if alternating.found else []
    families = {f.kind for f in ranked[:2]} | {DisturbanceKind.CONSTANT}
    previous = warm.joint
    if previous is not None and previous.selected is not None:
        families.add(previous.selected.kind)
    families.discard(DisturbanceKind.NONE)
    order = [k for k in config.fde.families if k in families]
    estimate = joint_fit(s, u, s_next, dt, starts=starts, options=config.fde, families=order)
    if estimate.found:
        warm = replace(warm, joint=estimate)
    return estimate, warm


# --------------------------------------------------------------------------- executors


@dataclass(frozen=True)
class UpdateOutcome:
    """What came back from a worker: the update, or the traceback of what it raised."""

    update: IdentificationUpdate | None
    error: str | None = None  # formatted traceback
    elapsed_s: float = 0.0
    #: The controller's QP for the update's model, built by the worker (``prepare``), so the
    #: control step only swaps it in; None when not prepared (no prepare given, a failure).
    prepared: Any = None


#: Builds the controller's QP for ``(a, b)`` (``MpcController.prepare_model``).
PrepareFn = Callable[[np.ndarray, np.ndarray], Any]


def run_update(
    fn: IdentifyFn,
    snapshot: IdentificationSnapshot,
    config: PilotConfig,
    prepare: PrepareFn | None = None,
) -> UpdateOutcome:
    """Call ``fn`` (then ``prepare`` on a found, finite model) and turn anything it raises
    into an outcome (runs inside the worker)."""
    t0 = time.perf_counter()
    try:
        update = fn(snapshot, config)
    except Exception:  # noqa: BLE001 - a failed update must never reach the control loop
        return UpdateOutcome(None, traceback.format_exc(), time.perf_counter() - t0)
    return with_prepared(UpdateOutcome(update, None, time.perf_counter() - t0), prepare)


def with_prepared(outcome: UpdateOutcome, prepare: PrepareFn | None) -> UpdateOutcome:
    """``outcome`` with the controller's QP for its model built by ``prepare`` (when given and
    the update found a finite model); unchanged if ``prepare`` raises (the control step then
    builds the QP itself)."""
    update = outcome.update
    if prepare is None or update is None or not update.found or update.a is None:
        return outcome
    if not update.is_finite():
        return outcome
    try:
        return replace(outcome, prepared=prepare(update.a, update.b))
    except Exception:  # noqa: BLE001 - the control step then builds it itself
        return outcome


class UpdateHandle(Protocol):
    def done(self) -> bool: ...

    def result(self) -> UpdateOutcome: ...  # blocks until done


class UpdateExecutor(Protocol):
    wait: bool

    def submit(
        self,
        snapshot: IdentificationSnapshot,
        config: PilotConfig,
        prepare: PrepareFn | None = None,
    ) -> UpdateHandle: ...

    def shutdown(self) -> None: ...


class _Done:
    def __init__(self, outcome: UpdateOutcome) -> None:
        self._outcome = outcome

    def done(self) -> bool:
        return True

    def result(self) -> UpdateOutcome:
        return self._outcome


class InlineExecutor:
    """Computes at submit time in the caller's thread: deterministic, no threads."""

    wait = True
    kind = "inline"

    def __init__(self, identify_fn: IdentifyFn = identify) -> None:
        self.identify_fn = identify_fn

    def submit(
        self,
        snapshot: IdentificationSnapshot,
        config: PilotConfig,
        prepare: PrepareFn | None = None,
    ) -> UpdateHandle:
        return _Done(run_update(self.identify_fn, snapshot, config, prepare))

    def shutdown(self) -> None:
        pass


class _FutureHandle:
    def __init__(self, future: Future) -> None:
        self._future = future

    def done(self) -> bool:
        return self._future.done()

    def result(self) -> UpdateOutcome:
        try:
            return self._future.result()
        except BaseException:  # noqa: BLE001 - cancelled at shutdown
            return UpdateOutcome(None, traceback.format_exc())


class ThreadExecutor:
    """One worker thread; shares the GIL with the control step."""

    kind = "thread"

    def __init__(self, *, wait: bool, identify_fn: IdentifyFn = identify) -> None:
        self.wait = wait
        self.identify_fn = identify_fn
        self._pool = ThreadPoolExecutor(
            max_workers=1,
            thread_name_prefix="identification",
            initializer=name_os_thread,
            initargs=("identification",),
        )
        # Start the worker now: a pool starts its thread at the first submit, and the caller
        # then waits for the new thread to come up while it holds the GIL in the update's
        # Python (3.5-5.4 ms of the first update's control step in lockstep, bench-loop logs)
        self._pool.submit(int).result()

    def submit(
        self,
        snapshot: IdentificationSnapshot,
        config: PilotConfig,
        prepare: PrepareFn | None = None,
    ) -> UpdateHandle:
        """The update and, with ``prepare``, the controller's next QP, both in the worker."""
        return _FutureHandle(
            self._pool.submit(run_update, self.identify_fn, snapshot, config, prepare)
        )

    def shutdown(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


def _process_main(conn: Any, identify_fn: IdentifyFn) -> None:
    """The child's entry point: the loop, then out without the interpreter's teardown
    (:func:`companion.shutdown.exit_now`).  With numba loaded that teardown took 0.5-0.75 s
    of the parent's ``shutdown`` on this 2-core machine at load 2.5, and more than its 2 s
    grace (then SIGTERM) at nice 10 beside two other jobs; it frees nothing the operating
    system does not free anyway."""
    _process_worker(conn, identify_fn)
    conn.close()
    exit_now(0)


def _process_worker(conn: Any, identify_fn: IdentifyFn) -> None:
    """The child's loop: (config or None, snapshot) in, UpdateOutcome out; None stops it.
    It first loads the compiled kernels and says so (``_READY``): a lockstep run that waited
    for that at its first update would stand still long enough for the vehicle's failsafe."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent stops us, not the terminal
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    from companion.nav import filters  # numba: imported only where it is used

    filters.warm_up()
    try:
        conn.send(_READY)
    except (OSError, EOFError):
        return
    config: PilotConfig | None = None
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):
            return
        if message is None:
            return
        new_config, snapshot = message
        if new_config is not None:
            config = new_config
        assert config is not None
        conn.send(run_update(identify_fn, snapshot, config))


class ProcessExecutor:
    """One long-lived child process (spawned, so no lock or thread is inherited) fed the pickled
    snapshot over a pipe; the config goes over once.  The fit runs in the child, so its Python
    never waits for the control step's GIL (nor the control step for its); a receiver thread
    here waits for the result and builds the controller's next QP (``prepare``), as the
    thread executor's worker does.  Starting waits (at most ``start_timeout_s``) until the child
    has loaded the compiled kernels, so the first update does not pay the child's start-up.
    A dead child comes back as a failed outcome and is started again, in the receiver thread,
    for the next update."""

    kind = "process"

    def __init__(
        self, *, wait: bool, identify_fn: IdentifyFn = identify, start_timeout_s: float = 120.0
    ) -> None:
        self.wait = wait
        self.identify_fn = identify_fn
        self.start_timeout_s = start_timeout_s
        self._ctx = multiprocessing.get_context("spawn")
        self._conn: Any = None
        self._proc: Any = None
        self._sent_config: PilotConfig | None = None
        self._closed = False
        self._receiver = ThreadPoolExecutor(
            max_workers=1,
            thread_name_prefix="identification",
            initializer=name_os_thread,
            initargs=("ident-receiver",),
        )
        self._start()

    def _start(self) -> None:
        parent, child = self._ctx.Pipe(duplex=True)
        proc = self._ctx.Process(
            target=_process_main,
            args=(child, self.identify_fn),
            name="companion-identification",
            daemon=True,
        )
        proc.start()
        child.close()
        self._conn, self._proc, self._sent_config = parent, proc, None
        try:  # a child that is slow or dead here shows at the first submit or result
            if parent.poll(self.start_timeout_s):
                parent.recv()
        except (OSError, EOFError):
            pass

    def submit(
        self,
        snapshot: IdentificationSnapshot,
        config: PilotConfig,
        prepare: PrepareFn | None = None,
    ) -> UpdateHandle:
        """The update in the child; then, in the receiver thread, ``prepare`` on its model (a
        PIQP solver cannot cross a process boundary, so it is built on this side).  Returns at
        once: the snapshot is sent, and a dead child started again, by the receiver thread, so
        a restart (1-2 s) never stalls the control step."""
        if self._closed:
            return _Done(UpdateOutcome(None, "the identification executor is shut down"))
        return _FutureHandle(self._receiver.submit(self._run, snapshot, config, prepare))

    def _run(
        self, snapshot: IdentificationSnapshot, config: PilotConfig, prepare: PrepareFn | None
    ) -> UpdateOutcome:
        if self._closed:
            return UpdateOutcome(None, "the identification executor is shut down")
        if self._proc is None or not self._proc.is_alive():
            self._start()
        conn = self._conn
        new = None if config is self._sent_config else config
        try:
            conn.send((new, snapshot))
        except (OSError, EOFError, ValueError):
            return UpdateOutcome(None, traceback.format_exc())
        self._sent_config = config
        return with_prepared(self._receive(conn), prepare)

    def _receive(self, conn: Any) -> UpdateOutcome:
        try:
            outcome = conn.recv()
            while isinstance(outcome, str):  # _READY, late: the child started slowly
                outcome = conn.recv()
            return outcome
        except (OSError, EOFError, ValueError):
            self._proc = None if self._proc is None or not self._proc.is_alive() else self._proc
            return UpdateOutcome(
                None, "the identification worker process died:\n" + traceback.format_exc()
            )

    def shutdown(self) -> None:
        self._closed = True
        proc, conn = self._proc, self._conn
        self._proc = self._conn = None
        self._receiver.shutdown(wait=False, cancel_futures=True)
        if conn is not None:
            try:
                conn.send(None)
            except (OSError, EOFError, ValueError):
                pass
        if proc is not None:
            proc.join(2.0)
            if proc.is_alive():
                proc.terminate()
                proc.join(1.0)
        if conn is not None:
            conn.close()


#: What the child sends once its kernels are loaded.
_READY = "ready"

EXECUTOR_KINDS = ("inline", "thread", "process")


def make_executor(
    kind: str, *, wait: bool, identify_fn: IdentifyFn = identify
) -> InlineExecutor | ThreadExecutor | ProcessExecutor:
    """``inline`` (always waits), ``thread`` or ``process``."""
    if kind == "inline":
        return InlineExecutor(identify_fn)
    if kind == "thread":
        return ThreadExecutor(wait=wait, identify_fn=identify_fn)
    if kind == "process":
        return ProcessExecutor(wait=wait, identify_fn=identify_fn)
    raise ConfigError(f"executor: expected one of {', '.join(EXECUTOR_KINDS)}, got {kind!r}")
