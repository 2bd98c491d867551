"""A Pilot ``StepRecord`` as plain, picklable values: what crosses the recorder's queue and pipe.

``companion.log.recorder.McapRecorder.record_step`` keeps the record and :func:`frozen_mpc` of its
MPC result on the queue (cheap: references; the record's arrays are copies, MpcController's are
read-only, writable MPC arrays are copied); the feeder or writer thread then calls
:func:`pack_step`, and :class:`companion.log.topics.CompanionConverter` reads the
:class:`PackedStep` in the writer.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from companion.nav.model import DisturbanceKind

if TYPE_CHECKING:  # only StepRecord fields are read; no import cycle with the Pilot
    from companion.nav.pilot import StepRecord

__all__ = ["PackedFit", "PackedMpc", "PackedStep", "frozen_mpc", "pack_step"]


def _enum_str(x: Any) -> str:
    if x is None:
        return ""
    value = getattr(x, "value", x)
    return value if isinstance(value, str) else str(value)


class PackedFit(NamedTuple):
    kind: str
    params: tuple[float, ...]
    objective: float
    iterations: int
    converged: bool


class PackedMpc(NamedTuple):
    """The MPC fields the log needs, copied at ``record_step`` time (the controller may reuse
    its arrays on the next solve)."""

    found: bool
    u0: np.ndarray
    plan_u: np.ndarray
    plan_s: np.ndarray
    status: str
    solver_status: str
    iterations: int
    solve_time_s: float
    fallback_reason: str
    deadline_missed: bool
    max_slack: float


class PackedStep(NamedTuple):
    """A StepRecord as plain values (what crosses the pipe to the writer)."""

    step: int
    phase: str
    log_time_ns: int
    observation: np.ndarray
    state_estimate: np.ndarray
    covariance: np.ndarray | None
    a: np.ndarray | None
    b: np.ndarray | None
    model_version: int
    identification: tuple[bool, float, str, int] | None  # found, condition, reason, n_samples
    disturbance_update: tuple[bool, PackedFit | None, tuple[PackedFit, ...], int, float, str] | None
    disturbance: PackedFit | None
    mpc: PackedMpc | None
    command: np.ndarray
    timing_s: dict[str, float]
    deadline_missed: bool
    extra: dict[str, Any] | None
    queue_depth: int
    goal: tuple[float, float] | None = None  # the (north, east) goal of the step, m


def _pack_fit(f: Any) -> PackedFit | None:
    if f is None:
        return None
    return PackedFit(
        DisturbanceKind(f.kind).value,
        tuple(float(p) for p in f.params),
        float(f.objective),
        int(f.iterations),
        bool(f.converged),
    )


def _frozen(a: Any) -> np.ndarray:
    """``a`` itself when it is a read-only float array (MpcController returns those), else a
    copy: what is queued must not change before the writer reads it."""
    if isinstance(a, np.ndarray) and not a.flags.writeable and a.dtype == np.float64:
        return a
    return np.array(a, dtype=float)


def _mpc_is_frozen(m: Any) -> bool:
    return all(
        isinstance(a, np.ndarray) and not a.flags.writeable for a in (m.u0, m.plan_u, m.plan_s)
    )


def _snapshot_mpc(m: Any) -> PackedMpc:
    return PackedMpc(
        bool(m.found),
        _frozen(m.u0),
        _frozen(m.plan_u),
        _frozen(m.plan_s),
        _enum_str(m.status),
        _enum_str(m.solver_status),
        int(m.iterations),
        float(m.solve_time_s),
        _enum_str(m.fallback_reason),
        bool(m.deadline_missed),
        float(m.max_slack),
    )


def frozen_mpc(m: Any) -> Any:
    """``m`` itself when None or when its arrays are read-only (MpcController's are), else a
    snapshot of the fields the log needs: what is queued must not change before it is packed."""
    if m is None or _mpc_is_frozen(m):
        return m
    return _snapshot_mpc(m)


def pack_step(
    rec: StepRecord, *, mpc: Any, log_time_ns: int, extra: dict[str, Any] | None, queue_depth: int
) -> PackedStep:
    """A queued step as the plain values the converter reads (``mpc`` from :func:`frozen_mpc`,
    ``queue_depth`` the recorder's queue length now)."""
    ident, upd = rec.identification, rec.disturbance_update
    identification = None
    if ident is not None:
        identification = (
            bool(ident.found),
            float(ident.condition),
            str(ident.reason),
            int(ident.n_samples),
        )
    disturbance_update = None
    if upd is not None:
        fits = tuple(f for f in (_pack_fit(x) for x in upd.fits) if f is not None)
        selected = _pack_fit(upd.selected)
        disturbance_update = (
            bool(upd.found),
            selected,
            fits,
            int(upd.n_samples),
            float(upd.elapsed_s),
            str(upd.reason),
        )
    return PackedStep(
        step=int(rec.step),
        phase=str(rec.phase),
        log_time_ns=log_time_ns,
        observation=rec.observation,
        state_estimate=rec.state_estimate,
        covariance=rec.covariance,
        a=rec.a,
        b=rec.b,
        model_version=int(rec.model_version),
        identification=identification,
        disturbance_update=disturbance_update,
        disturbance=_pack_fit(rec.disturbance),
        mpc=None if mpc is None else _snapshot_mpc(mpc),
        command=rec.command,
        timing_s=dict(rec.timing_s or {}),
        deadline_missed=bool(rec.deadline_missed),
        extra=extra,
        queue_depth=queue_depth,
        goal=None if getattr(rec, "goal", None) is None else tuple(map(float, rec.goal)),
    )
