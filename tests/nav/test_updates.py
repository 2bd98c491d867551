"""Identification off the control step: executors, delayed application, failures, counters.

Real Pilot, real estimators and MPC; only the identification function is replaced where a test
needs a slow, failing or non-finite update.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from companion.errors import ConfigError
from companion.nav.config import (
    DisturbanceFit,
    ExplorationConfig,
    IdentificationMethod,
    ModelKind,
    PilotConfig,
    StateEstimatorKind,
    load_mapping,
)
from companion.nav.model import paper_matrices
from companion.nav.pilot import Pilot
from companion.nav.updates import (
    IdentificationSnapshot,
    IdentificationUpdate,
    InlineExecutor,
    ProcessExecutor,
    ThreadExecutor,
    UpdateOutcome,
    identify,
    with_prepared,
)
from simbridge.sim.episode import run_episode
from simbridge.sim.scenario import episode_streams, load_scenario

REFERENCE = Path(__file__).parent / "data" / "inline_reference.npz"
#: The episodes of ``inline_reference.npz``, recorded by the code before this change (the
#: identification inline in Pilot.step): scenario, model, state estimator, seed, field fit.
REFERENCE_CASES = [
    ("swirl", "TFDE", "kf", 0, "joint"),
    ("hcurrent", "TFDE", "none", 1, "alternating"),
    ("constant", "TCDE", "kf", 2, "joint"),
    ("vcurrent", "TCDE", "none", 3, "alternating"),
    ("none", "T", "kf", 4, "joint"),
    ("swirl", "TFDE+D", "kf", 5, "joint"),
]


def _config(
    model="TFDE", estimator="kf", fit="joint", method="paper", **ident
) -> PilotConfig:
    """The reference episodes were recorded with the paper's method (the default then)."""
    cfg = PilotConfig(model=ModelKind(model), state_estimator=StateEstimatorKind(estimator))
    return cfg.replace(
        exploration=ExplorationConfig(steps=20, orbit_steps=0),  # the protocol of then
        identification=replace(
            cfg.identification,
            disturbance_fit=DisturbanceFit(fit),
            method=IdentificationMethod(method),
            **ident,
        )
    )


def _episode(config, scenario="swirl", seed=0, executor=None):
    sc = load_scenario(scenario).resolve(episode_streams(seed), noise_std=0.1)
    return run_episode(sc, config, seed=seed, keep_records=True, executor=executor)


def _reference_fields(records) -> dict[str, np.ndarray]:
    """The fields ``inline_reference.npz`` holds per case, from an episode's records."""
    nan_a, nan_b = np.full((4, 4), np.nan), np.full((4, 2), np.nan)
    return {
        "commands": np.array([r.command for r in records]),
        "estimates": np.array([r.state_estimate for r in records]),
        "model_version": np.array([r.model_version for r in records]),
        "a": np.array([nan_a if r.a is None else r.a for r in records]),
        "b": np.array([nan_b if r.b is None else r.b for r in records]),
        "ident_steps": np.array([r.step for r in records if r.identification is not None]),
        "dist": np.array(
            [
                (list(r.disturbance.params) + [0] * 3)[:3] if r.disturbance else [np.nan] * 3
                for r in records
            ]
        ),
    }


#: The integer fields: the same on any machine unless a decision (a model accepted, an update
#: due) flips, and such a flip is a change of behaviour worth failing on.
_INTEGER_FIELDS = ("model_version", "ident_steps")
_FLOAT_FIELDS = ("commands", "estimates", "a", "b", "dist")


def _reference_rtol(config: PilotConfig, records) -> float:
    """How far, relative to each field's magnitude, an episode on another CPU/BLAS may be from
    ``inline_reference.npz`` (recorded on another machine: other BLAS and SIMD kernels round
    differently, so float64 results agree only to a tolerance).

    * Round-off: each step's least-squares fit solves a normal matrix of condition kappa
      (``LeastSquaresResult.condition``, in the records), so a fit carries a relative error of
      about eps * kappa; the model feeds the next steps' estimates, MPC solves and fits, so
      over the N steps of the episode these add up to at most N * eps * kappa_max.
    * The FDE fields (TFDE) are fitted by L-BFGS-B (the alternating fit stops on a relative
      change of its normalised objective of ``fde.ftol``, the joint refinement on 1e-15: the
      looser one counts).  Near a minimum f(x + d) - f(x) ~ d^T H d / 2, so a stop at ftol
      fixes the parameters only to about sqrt(ftol) relative (3e-7 for the default 1e-13): an
      iteration that rounds differently may stop anywhere in that band, far above the
      round-off term.
    * A factor 10 for the closed loop: an error in one step's model or field moves the
      following commands and estimates.  Measured: on an AMD EPYC the largest difference from
      the stored episodes is 0.56 of the bound without this factor (case 1, hcurrent TFDE
      alternating, commands: 3.6e-7 of the bound 2); every other field and case is below 0.25.
    """
    eps = np.finfo(float).eps
    kappa = max(r.identification.condition for r in records if r.identification is not None)
    roundoff = len(records) * eps * kappa
    fde = np.sqrt(config.fde.ftol) if config.model.disturbance_estimator == "fde" else 0.0
    return 10.0 * max(roundoff, fde)


@pytest.mark.parametrize("case", range(len(REFERENCE_CASES)))
def test_apply_delay_zero_reproduces_the_inline_pipeline_bit_for_bit(case):
    """d = 0 is the inline pipeline: the update computed inside the step and applied before
    its control, as the paper's pipeline does.  Bit for bit, against two runs made here on the
    same machine: the update computed inline in Pilot.step (the default InlineExecutor) and
    the same d = 0 episode with the update computed in a worker thread and a worker process
    (wait=True).  The episodes recorded by the code before the executors (the identification
    inline in Pilot.step, ``inline_reference.npz``) are a regression check on another
    machine's floats: integers exact, floats to :func:`_reference_rtol`."""
    scenario, model, estimator, seed, fit = REFERENCE_CASES[case]
    cfg = _config(model, estimator, fit, apply_delay_steps=0)
    inline = _episode(cfg, scenario, seed)
    got = _reference_fields(inline.records)
    for executor in (ThreadExecutor(wait=True), ProcessExecutor(wait=True)):
        try:
            worker = _episode(cfg, scenario, seed, executor=executor)
        finally:
            executor.shutdown()
        where = type(executor).__name__
        for name, values in _reference_fields(worker.records).items():
            np.testing.assert_array_equal(values, got[name], err_msg=f"{where}: {name}")
        assert worker.update_counters == inline.update_counters
    assert all(r.identification_started_at == r.step for r in inline.records if r.identification)

    ref = np.load(REFERENCE)
    for name in _INTEGER_FIELDS:
        np.testing.assert_array_equal(got[name], ref[f"{case}_{name}"], err_msg=name)
    rtol = _reference_rtol(cfg, inline.records)
    for name in _FLOAT_FIELDS:
        expected = ref[f"{case}_{name}"]
        np.testing.assert_array_equal(np.isnan(got[name]), np.isnan(expected), err_msg=name)
        scale = np.abs(expected[~np.isnan(expected)]).max(initial=0.0)
        np.testing.assert_allclose(
            got[name], expected, rtol=0.0, atol=rtol * scale, equal_nan=True, err_msg=name
        )


def _trace(ep):
    return (
        np.array([r.command for r in ep.records]),
        np.array([r.state_estimate for r in ep.records]),
        [(r.step, r.identification_started_at) for r in ep.records if r.identification],
    )


@pytest.mark.parametrize(
    ("delay", "method"), [(1, "paper"), (5, "paper"), (7, "paper"), (5, "trajectory")]
)
def test_an_update_started_at_n_is_applied_at_exactly_n_plus_d_inline_and_thread(delay, method):
    cfg = _config(apply_delay_steps=delay, method=method)
    inline = _episode(cfg)
    applied = [(r.step, r.identification_started_at) for r in inline.records if r.identification]
    assert applied and all(step == started + delay for step, started in applied)
    assert all(started % cfg.identification.every == 0 for _step, started in applied)
    if delay > cfg.identification.every:  # the next one is due while this one is in flight
        assert inline.update_counters["skipped_updates"] > 0
    else:
        assert inline.update_counters["skipped_updates"] == 0
    executor = ThreadExecutor(wait=True)
    try:
        threaded = _episode(cfg, executor=executor)
    finally:
        executor.shutdown()
    for x, y in zip(_trace(inline), _trace(threaded), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert threaded.update_counters == inline.update_counters
    assert inline.update_counters["late_updates"] == 0


def test_the_process_worker_with_wait_gives_the_inline_episode():
    cfg = _config(apply_delay_steps=5)
    inline = _episode(cfg)
    executor = ProcessExecutor(wait=True)
    try:
        worker = _episode(cfg, executor=executor)
    finally:
        executor.shutdown()
    for x, y in zip(_trace(inline), _trace(worker), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    rec = next(r for r in worker.records if r.identification)
    assert rec.timing_s["identification_update"] > 0
    assert rec.timing_s["disturbance_fit"] > 0


class _Gated:
    """The real ``identify`` that waits for the test to open a gate (a slow update)."""

    def __init__(self) -> None:
        self.gate = threading.Event()
        self.calls = 0

    def __call__(self, snapshot: IdentificationSnapshot, config: PilotConfig):
        self.calls += 1
        assert self.gate.wait(30)
        return identify(snapshot, config)


def _drive(pilot, steps, s0=(6.0, -4.0, 0.5, 0.0), on_step=None):
    from companion.nav.model import paper_matrices

    a, b = paper_matrices()
    rng = np.random.default_rng(0)
    s = np.array(s0)
    records = []
    for _ in range(steps):
        if on_step is not None:
            on_step(pilot)
        u, rec = pilot.step(s + rng.normal(0, 0.05, 4))
        records.append(rec)
        s = a @ s + b @ u
    return records


def test_real_time_applies_a_slow_update_late_and_counts_it_and_the_skipped_one():
    gated = _Gated()
    executor = ThreadExecutor(wait=False, identify_fn=gated)
    cfg = _config("T", apply_delay_steps=5)
    pilot = Pilot(cfg, rng=np.random.default_rng(0), executor=executor)
    try:
        records = _drive(pilot, 18)  # the first update starts at step 10, due at 15
        assert [r.identification for r in records] == [None] * 18
        assert pilot.a is None and pilot.skipped_updates == 1  # step 15: still in flight
        gated.gate.set()
        pending = pilot._pending
        assert pending is not None and pending.started == 10
        pending.handle.result()  # the worker is done now; the next step applies it
        records += _drive(pilot, 1)
    finally:
        executor.shutdown()
    rec = records[-1]
    assert rec.step == 18 and rec.identification is not None and rec.identification.found
    assert rec.identification_started_at == 10
    assert pilot.late_updates == 1 and pilot.a is not None and rec.model_version == 1
    assert pilot.update_counters["failed_updates"] == 0


def test_wait_blocks_at_the_due_step_for_a_slow_update():
    gated = _Gated()
    executor = ThreadExecutor(wait=True, identify_fn=gated)
    pilot = Pilot(_config("T", apply_delay_steps=2), rng=np.random.default_rng(0),
                  executor=executor)  # fmt: skip
    opener = threading.Timer(0.2, gated.gate.set)
    try:
        opener.start()
        records = _drive(pilot, 13)
    finally:
        opener.cancel()
        executor.shutdown()
    assert records[12].identification_started_at == 10 and pilot.late_updates == 0
    assert records[12].timing_s["identify"] > 0.1  # it waited for the worker
    # the wait is counted apart, not as the control step's deadline miss
    assert records[12].timing_s["update_wait"] > 0.1 and not records[12].deadline_missed
    assert all(r.timing_s["update_wait"] == 0.0 for r in records[:12])


def _with_previous_model(executor, cfg):
    pilot = Pilot(cfg, rng=np.random.default_rng(0), executor=executor)
    _drive(pilot, 31)  # step 30 applies the update of step 25 and starts one
    assert pilot.model_version >= 1
    return pilot


def _non_finite(snapshot, config):
    update = identify(snapshot, config)
    if snapshot.step < 30:
        return update
    return replace(update, a=np.full((4, 4), np.nan))


class _Raises:
    def __call__(self, snapshot, config):
        if snapshot.step >= 30:
            raise FloatingPointError("a worker that blows up")
        return identify(snapshot, config)


@pytest.mark.parametrize("kind", ["inline", "thread"])
@pytest.mark.parametrize("bad", ["non-finite", "raises"])
def test_a_failed_or_non_finite_update_keeps_the_previous_model_and_is_counted(kind, bad, caplog):
    fn = _non_finite if bad == "non-finite" else _Raises()
    executor = InlineExecutor(fn) if kind == "inline" else ThreadExecutor(wait=True, identify_fn=fn)
    cfg = _config("TFDE", apply_delay_steps=5)
    try:
        pilot = _with_previous_model(executor, cfg)
        version, a, field = pilot.model_version, pilot.a.copy(), pilot.disturbance
        with caplog.at_level(logging.ERROR, logger="companion.nav.pilot"):
            records = _drive(pilot, 16, s0=tuple(records_state(pilot)))
    finally:
        executor.shutdown()
    assert pilot.model_version == version and pilot.disturbance is field
    np.testing.assert_array_equal(pilot.a, a)
    assert pilot.failed_updates == 3  # started at 30, 35, 40; applied at 35, 40, 45
    assert all(r.a is not None and np.all(np.isfinite(r.a)) for r in records)
    errors = [r for r in caplog.records if r.levelno == logging.ERROR]
    assert len(errors) == 3
    if bad == "raises":
        assert "FloatingPointError: a worker that blows up" in errors[0].getMessage()
        assert "Traceback" in errors[0].getMessage()
        assert all(r.identification is None for r in records)


def records_state(pilot):
    return pilot._prev_estimate if pilot._prev_estimate is not None else (6.0, -4.0, 0.5, 0.0)


def test_a_rejected_update_keeps_the_previous_model():
    executor = InlineExecutor()
    cfg = _config("T", apply_delay_steps=3)
    pilot = _with_previous_model(executor, cfg)
    _drive(pilot, 3)  # step 33 applies the update of step 30: nothing in flight
    assert pilot._pending is None
    version, a_before = pilot.model_version, pilot.a.copy()
    for _ in range(cfg.identification.window):  # rank deficient: refused
        pilot.window.append(np.ones(4), np.ones(2), np.ones(4))
    pilot.n = 35
    for _ in range(3):
        pilot.step(np.array([1.0, 1.0, 0.0, 0.0]))
    _u, rec = pilot.step(np.array([1.0, 1.0, 0.0, 0.0]))
    assert rec.step == 38 and rec.identification is not None and not rec.identification.found
    assert pilot.model_version == version and pilot.rejected_updates == 1
    np.testing.assert_array_equal(pilot.a, a_before)


def test_the_snapshot_carries_copies_of_the_whole_window():
    seen = []

    def spy(snapshot, config):
        seen.append(snapshot)
        return identify(snapshot, config)

    pilot = Pilot(_config("TFDE"), rng=np.random.default_rng(0), executor=InlineExecutor(spy))
    _drive(pilot, 21)
    snap = seen[-1]
    assert snap.step == 20 and snap.method is IdentificationMethod.PAPER
    assert snap.state.shape == (20, 4) and snap.control.shape == (20, 2)
    assert snap.next_state.shape == (20, 4) and snap.dt_s == pilot.dt_s
    s, _u, _n = pilot.window.arrays()
    assert not np.shares_memory(snap.state, s)


@pytest.mark.parametrize(
    ("key", "value", "needle"),
    [
        ("apply_delay_steps", -1, "identification.apply_delay_steps"),
        ("apply_delay_steps", 1.5, "identification.apply_delay_steps"),
        ("method", "kalman", "identification.method"),
    ],
)
def test_bad_update_settings_name_the_key(key, value, needle):
    with pytest.raises(ConfigError, match=needle.replace(".", r"\.")):
        load_mapping(PilotConfig, {"identification": {key: value}}, source="c.yaml")


def test_method_trajectory_is_the_default_and_paper_loads():
    cfg = load_mapping(
        PilotConfig, {"identification": {"method": "paper", "apply_delay_steps": 0}}, source="x"
    )
    assert cfg.identification.method is IdentificationMethod.PAPER
    assert cfg.identification.apply_delay_steps == 0
    assert PilotConfig().identification.method is IdentificationMethod.TRAJECTORY
    assert PilotConfig().identification.apply_delay_steps == 5


def test_the_process_worker_stops_on_shutdown_and_a_raising_update_comes_back_as_a_failure():
    executor = ProcessExecutor(wait=True, identify_fn=_raises_everywhere)
    try:
        snap = IdentificationSnapshot(
            step=10, method=IdentificationMethod.PAPER, model_kind=ModelKind.T, dt_s=0.1,
            state=np.zeros((10, 4)), control=np.zeros((10, 2)), next_state=np.zeros((10, 4)),
            a=None, b=None,
        )  # fmt: skip
        outcome = executor.submit(snap, PilotConfig()).result()
        assert outcome.update is None and "ZeroDivisionError" in (outcome.error or "")
        proc = executor._proc
        assert proc is not None and proc.is_alive()
    finally:
        executor.shutdown()
    assert not proc.is_alive() and proc.exitcode == 0


def _raises_everywhere(snapshot, config):
    return 1 / 0


def _says_if_the_kernels_are_loaded(snapshot, config):
    from companion.nav import filters

    raise RuntimeError(f"kernels loaded: {filters._warm}")


def _tiny_snapshot() -> IdentificationSnapshot:
    return IdentificationSnapshot(
        step=10, method=IdentificationMethod.PAPER, model_kind=ModelKind.T, dt_s=0.1,
        state=np.zeros((10, 4)), control=np.zeros((10, 2)), next_state=np.zeros((10, 4)),
        a=None, b=None,
    )  # fmt: skip


@pytest.mark.parametrize("start_timeout_s", [120.0, 0.0])
def test_the_process_worker_loads_its_kernels_before_the_first_update(start_timeout_s):
    """Started, the child has loaded the compiled kernels (a lockstep run that paid for them at
    its first update stood still past the vehicle's failsafe); a child still starting when the
    parent stops waiting (timeout 0) sends its ready note late, and the first result is still
    the update's."""
    executor = ProcessExecutor(
        wait=True, identify_fn=_says_if_the_kernels_are_loaded, start_timeout_s=start_timeout_s
    )
    try:
        outcome = executor.submit(_tiny_snapshot(), PilotConfig()).result()
        assert outcome.update is None
        assert "kernels loaded: True" in (outcome.error or "")
    finally:
        executor.shutdown()


def _sleeps(snapshot, config):
    import time

    time.sleep(60.0)


def test_a_killed_process_worker_is_a_failed_update_and_is_started_again_off_the_control_step():
    """SIGKILL of the child mid-update (the OOM killer, say): that update comes back as a
    failure naming the dead worker; the next submit returns at once (the restart runs in the
    receiver thread) and its update runs in a new child."""
    import signal
    import time

    executor = ProcessExecutor(wait=True, identify_fn=_sleeps)
    try:
        first = executor._proc
        handle = executor.submit(_tiny_snapshot(), PilotConfig())
        time.sleep(0.5)  # the child is in the update
        first.kill()
        outcome = handle.result()
        assert outcome.update is None and "worker process died" in (outcome.error or "")
        first.join(5.0)  # its pipe closed first: the exit status may come a moment later
        assert first.exitcode == -signal.SIGKILL
        executor.identify_fn = _says_if_the_kernels_are_loaded  # what a new child will run
        started_by = []
        start = executor._start

        def recorded_start():
            started_by.append(threading.current_thread())
            start()

        executor._start = recorded_start
        outcome = executor.submit(_tiny_snapshot(), PilotConfig()).result()
        assert "kernels loaded: True" in (outcome.error or "")
        assert executor._proc is not first and executor._proc.is_alive()
        assert len(started_by) == 1 and started_by[0] is not threading.main_thread()
    finally:
        executor.shutdown()
    assert executor.submit(_tiny_snapshot(), PilotConfig()).result().error == (
        "the identification executor is shut down")


def test_eq21_on_the_whole_window_or_on_the_fdes_samples():
    """identification.eq21_samples: eq. 21 on the FDE's last fde.max_samples (default, the
    paper's M) or on the whole window (the authors' estimators.py)."""
    from companion.nav.config import Eq21Samples, ResidualModel
    from companion.nav.model import DisturbanceKind, field_accel, paper_matrices

    rng = np.random.default_rng(0)
    a, b = paper_matrices(0.1, 0.5)
    s = rng.uniform(-5, 5, (500, 4))
    u = rng.uniform(-2, 2, (500, 2))
    d = field_accel(DisturbanceKind.CONSTANT, np.array([0.8, 1.0]), s[:, :2])
    s_next = s @ a.T + u @ b.T
    s_next[:, 2:] += 0.1 * d
    snap = IdentificationSnapshot(
        step=500, method=IdentificationMethod.PAPER, model_kind=ModelKind.TFDE, dt_s=0.1,
        state=s, control=u, next_state=s_next, a=None, b=None,
    )  # fmt: skip
    base = PilotConfig(model=ModelKind.TFDE)
    ident = replace(
        base.identification,
        method=IdentificationMethod.PAPER,
        residual_model=ResidualModel.KNOWN,
        disturbance_fit=DisturbanceFit.ALTERNATING,
    )
    fde = identify(snap, base.replace(identification=ident))
    assert fde.least_squares.n_samples == base.fde.max_samples == 300
    window = base.replace(identification=replace(ident, eq21_samples=Eq21Samples.WINDOW))
    whole = identify(snap, window)
    assert whole.least_squares.n_samples == 500
    assert whole.field.kind is DisturbanceKind.CONSTANT
    np.testing.assert_allclose(whole.a, a, atol=1e-9)


def _found_model(snapshot, config):
    a, b = paper_matrices()
    return IdentificationUpdate(True, a, b, None, None, None, None, 0.0, "ok")


def _builds(a, b):
    return ("QP for", a.shape, b.shape)


def _raises(a, b):
    raise RuntimeError("no solver today")


def test_with_prepared_builds_the_qp_only_for_a_found_finite_model_and_survives_a_failure():
    found = UpdateOutcome(_found_model(None, None))
    assert with_prepared(found, _builds).prepared == ("QP for", (4, 4), (4, 2))
    assert with_prepared(found, _raises) is found  # the control step builds it itself then
    assert with_prepared(found, None) is found
    assert with_prepared(UpdateOutcome(None, "Traceback ..."), _builds).prepared is None
    a, b = paper_matrices()
    a = a.copy()
    a[0, 0] = np.nan
    bad = UpdateOutcome(IdentificationUpdate(True, a, b, None, None, None, None, 0.0, "ok"))
    assert with_prepared(bad, _builds).prepared is None
    lost = UpdateOutcome(IdentificationUpdate(False, None, None, None, None, None, None, 0, "x"))
    assert with_prepared(lost, _builds).prepared is None


def test_the_process_executor_prepares_the_next_qp_on_this_side():
    """The update comes from the child; its QP is built by the receiver thread, not in the
    control step (which then only swaps it in)."""
    executor = ProcessExecutor(wait=True, identify_fn=_found_model)
    try:
        outcome = executor.submit(_tiny_snapshot(), PilotConfig(), prepare=_builds).result()
    finally:
        executor.shutdown()
    assert outcome.error is None and outcome.update is not None and outcome.update.found
    assert outcome.prepared == ("QP for", (4, 4), (4, 2))


def test_the_thread_executor_starts_its_worker_when_built():
    """The worker thread exists before the first submit (a pool would start it there, and the
    first update's control step would wait for it); shutdown joins it."""
    import threading

    def workers() -> list[threading.Thread]:
        return [t for t in threading.enumerate() if t.name.startswith("identification")]

    before = set(workers())
    executor = ThreadExecutor(wait=True)
    started = [t for t in workers() if t not in before]
    assert len(started) == 1 and started[0].is_alive()
    executor.shutdown()
    assert not started[0].is_alive()


def _thrust_snapshot(m: int, *, known_from: int = 0) -> IdentificationSnapshot:
    rng = np.random.default_rng(7)
    s = rng.normal(size=(m, 4))
    force = rng.normal(size=(m, 2))
    heading = rng.normal(size=m)
    force[:known_from] = np.nan
    return IdentificationSnapshot(
        step=m, method=IdentificationMethod.TRAJECTORY, model_kind=ModelKind.TFDE, dt_s=0.1,
        state=s, control=rng.normal(size=(m, 2)), next_state=s + 0.01, a=None, b=None,
        force_body_n=force, heading_rad=heading,
    )  # fmt: skip


def test_thrust_choice_uses_the_samples_since_the_vehicle_last_reported_nothing():
    from companion.nav.trajectory import TrajectoryOptions
    from companion.nav.updates import thrust_choice

    opts = TrajectoryOptions()
    kind, meta = thrust_choice(_thrust_snapshot(80, known_from=30), opts)
    assert kind is not None and meta["thrust_samples"] == 50.0
    assert {f"thrust_lr_{k.value}" for k in opts.families} <= set(meta)
    # too few samples with the thrust, the option off, no thrust at all: the fit's own rule
    assert thrust_choice(_thrust_snapshot(80, known_from=60), opts) == (None, {})
    off = replace(opts, thrust=replace(opts.thrust, enabled=False))
    assert thrust_choice(_thrust_snapshot(80), off) == (None, {})
    bare = replace(_thrust_snapshot(80), force_body_n=None, heading_rad=None)
    assert thrust_choice(bare, opts) == (None, {})
