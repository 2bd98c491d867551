"""companion.nav.mpc: the PIQP MPC against an independent QP solver, budget and fallback."""

from __future__ import annotations

import numpy as np
import pytest

from companion.errors import CompanionError, ConfigError, ShapeError
from companion.nav.model import paper_matrices
from companion.nav.mpc import (
    FallbackReason,
    MpcController,
    MpcNotReady,
    MpcResult,
    MpcSettings,
    MpcStatus,
)
from simbridge.qp_baselines import BaselineError, solve_daqp, solve_osqp, solve_slsqp

U0_TOL = 1e-5
SETTINGS = MpcSettings()
UB = np.array(SETTINGS.input_bound)
SB = np.array(SETTINGS.state_bound)


def random_states(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    """Initial states as in the authors' code: uniform in [-10, 10]^2 x [-2, 2]^2."""
    return [np.concatenate([rng.uniform(-10, 10, 2), rng.uniform(-2, 2, 2)]) for _ in range(n)]


def perturbed_model(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """An 'estimated' model: the paper's with noise, small entries zeroed as in identification."""
    a, b = paper_matrices(0.1, 0.5)
    a = a + rng.normal(0.0, 0.02, a.shape)
    b = b * (1.0 + rng.normal(0.0, 0.15, b.shape)) + rng.normal(0.0, 0.005, b.shape)
    a[np.abs(a) < 0.01] = 0.0
    b[np.abs(b) < 0.01] = 0.0
    return a, b


def controller(a=None, b=None, **kw) -> MpcController:
    ctrl = MpcController(MpcSettings(**kw))
    if a is None:
        a, b = paper_matrices(0.1, 0.5)
    ctrl.set_model(a, b)
    return ctrl


def assert_input_box(res: MpcResult) -> None:
    assert np.all(np.isfinite(res.plan_u))
    assert np.all(np.abs(res.plan_u) <= UB)
    assert np.all(np.abs(res.u0) <= UB)
    np.testing.assert_array_equal(res.u0, res.plan_u[0])


def check_against_daqp(ctrl: MpcController, state0, offset=None) -> MpcResult:
    res = ctrl.solve(state0, offset=offset)
    assert res.status == MpcStatus.SOLVED, res.fallback_reason
    assert res.found and res.fallback_reason is None
    qp = ctrl.export_qp()
    z = solve_daqp(qp)
    assert np.max(np.abs(qp.u0(z) - res.u0)) < U0_TOL
    assert_input_box(res)
    return res


def rollout(a, b, s0, plan_u, offset):
    s = [np.asarray(s0, dtype=float)]
    for k, u in enumerate(plan_u):
        s.append(a @ s[-1] + b @ u + offset[k])
    return np.array(s)


# --------------------------------------------------------------------------- agreement with DAQP
def test_matches_daqp_paper_model():
    ctrl = controller()
    for s0 in random_states(np.random.default_rng(1), 40):
        res = check_against_daqp(ctrl, s0)
        assert res.plan_u.shape == (20, 2) and res.plan_s.shape == (21, 4)
        np.testing.assert_array_equal(res.plan_s[0], s0)
        assert res.solver_status == "PIQP_SOLVED" and res.iterations > 0
        assert 0.0 < res.solve_time_s <= res.total_time_s
        assert not res.deadline_missed


def test_matches_daqp_estimated_models():
    rng = np.random.default_rng(2)
    for _ in range(6):
        a, b = perturbed_model(rng)
        ctrl = controller(a, b)
        for s0 in random_states(rng, 8):
            check_against_daqp(ctrl, s0)


def test_matches_daqp_with_offset_and_prediction_uses_it():
    rng = np.random.default_rng(3)
    a, b = paper_matrices(0.1, 0.5)
    for model in ((a, b), perturbed_model(rng)):
        ctrl = controller(*model)
        for s0 in random_states(rng, 10):
            offset = np.zeros((20, 4))
            offset[:, 2:] = 0.1 * rng.uniform(-0.8, 0.8, 2)  # dt * constant current (m/s^2)
            offset[:, :2] = rng.normal(0.0, 0.01, (20, 2))  # any affine term is allowed
            res = check_against_daqp(ctrl, s0, offset)
            # The predicted states are the model rolled forward with the plan and the offset.
            np.testing.assert_allclose(
                res.plan_s, rollout(*model, s0, res.plan_u, offset), atol=1e-6
            )
            plain = ctrl.solve(s0)
            assert np.max(np.abs(plain.plan_u - res.plan_u)) > 1e-3  # the offset is used


def test_baselines_agree_with_daqp():
    ctrl = controller()
    rng = np.random.default_rng(4)
    for s0 in random_states(rng, 2):
        res = ctrl.solve(s0)
        qp = ctrl.export_qp()
        z_d = solve_daqp(qp)
        np.testing.assert_allclose(qp.u0(z_d), res.u0, atol=U0_TOL)
        z_o = solve_osqp(qp)
        assert np.max(np.abs(qp.u0(z_o) - qp.u0(z_d))) < 1e-4
        assert qp.violation(z_o) < 1e-5
        # SLSQP (BFGS Hessian, stops on a small objective change) is near-optimal, not exact.
        z_s = solve_slsqp(qp)
        assert qp.violation(z_s) < 1e-6
        assert np.max(np.abs(qp.u0(z_s) - qp.u0(z_d))) < 1e-2
        # Its objective gap is not bounded by its ftol: SLSQP reports success where BFGS
        # stalls (the same z for ftol 1e-7 .. 1e-14, and restarted from its own z, measured on
        # these QPs), so the gap is wherever the stall happens to be, which moves with the
        # rounding of the BLAS (below 1e-4 of |f*| on the machine the old bound was set on,
        # 1.015e-4 of it on an AMD EPYC).  What the benchmark relies on is "near-optimal": most of
        # the decrease SLSQP can make from its start point (z = 0 clipped to the bounds), so the
        # gap is bounded relative to that decrease: at most 1e-3 of it (9e-5 measured, the
        # worst of 6 states).  DAQP is exact: SLSQP cannot beat it beyond round-off.
        f_d, f_s = qp.objective(z_d), qp.objective(z_s)
        decrease = qp.objective(np.clip(np.zeros(qp.n), qp.x_l, qp.x_u)) - f_d
        assert -1e-9 * abs(f_d) <= f_s - f_d <= 1e-3 * decrease
        # On the paper's hard QP, the preconditioned SLSQP is exact.
        hard = ctrl.export_qp(hard_state_box=True)
        z_h = solve_daqp(hard)
        np.testing.assert_allclose(hard.u0(solve_slsqp(hard, precondition=True)), hard.u0(z_h),
                                   atol=1e-6)  # fmt: skip
        np.testing.assert_allclose(hard.u0(z_h), res.u0, atol=U0_TOL)  # exact penalty


# --------------------------------------------------------------------------- soft state box
@pytest.mark.parametrize(
    ("state0", "offset_vel"),
    [
        ((0.0, 0.0, 3.0, 0.0), 0.0),  # 3 m/s: beyond the 2 m/s bound, cannot brake in one step
        ((5.0, -4.0, -2.9, 3.2), 0.0),
        ((9.5, 0.0, 1.8, 0.0), 0.3),  # strong outward current pushes past x = 10
        ((8.0, 8.0, 1.9, 1.9), 0.25),  # push beyond the actuator's reach: drifts out of the box
    ],
)
def test_input_box_holds_when_state_box_cannot(state0, offset_vel):
    ctrl = controller()
    offset = np.zeros((20, 4))
    offset[:, 2:] = offset_vel  # per-step velocity gain (dt * 3 m/s^2 for 0.3)
    res = check_against_daqp(ctrl, np.array(state0), offset)
    assert res.max_slack > 1e-3
    # The hard QP of eq. 15 is infeasible there: the slacks are needed.
    with pytest.raises(BaselineError):
        solve_daqp(ctrl.export_qp(hard_state_box=True))


def test_slacks_zero_when_state_box_feasible():
    ctrl = controller()
    feasible = 0
    for s0 in random_states(np.random.default_rng(5), 40):
        res = ctrl.solve(s0)
        try:
            z_hard = solve_daqp(ctrl.export_qp(hard_state_box=True))
        except BaselineError:
            continue  # hard box infeasible from this state (e.g. cannot brake before the edge)
        feasible += 1
        assert res.max_slack < 1e-6
        # Exact penalty: the soft problem's solution is the paper's hard one (eq. 15).
        np.testing.assert_allclose(res.u0, z_hard[:2], atol=U0_TOL)
        assert np.all(np.abs(res.plan_s[1:]) <= SB + 1e-6)
    assert feasible >= 30


# --------------------------------------------------------------------------- budget and fallback
def test_fallback_on_max_iter_shifts_previous_plan():
    ctrl = controller()
    s0 = np.array([7.0, 6.0, 0.0, -0.5])
    first = ctrl.solve(s0, max_iter=1)  # no previous plan: zero
    assert first.status == MpcStatus.FALLBACK and not first.found
    assert first.fallback_reason == FallbackReason.MAX_ITER == "max_iter"
    assert first.solver_status == "PIQP_MAX_ITER_REACHED" and first.iterations == 1
    np.testing.assert_array_equal(first.plan_u, np.zeros((20, 2)))

    good = ctrl.solve(s0)
    assert good.status == "solved"
    a, b = paper_matrices()
    s1 = a @ s0 + b @ good.u0
    late = ctrl.solve(s1, max_iter=1)
    assert late.fallback_reason == "max_iter"
    expected = np.vstack([good.plan_u[1:], good.plan_u[-1:]])
    np.testing.assert_array_equal(late.plan_u, np.clip(expected, -UB, UB))
    np.testing.assert_array_equal(late.u0, good.plan_u[1])
    assert_input_box(late)
    # The fallback's prediction is the model rolled forward with the shifted plan.
    np.testing.assert_allclose(late.plan_s, rollout(a, b, s1, late.plan_u, np.zeros((20, 4))))
    again = ctrl.solve(a @ s1 + b @ late.u0, max_iter=1)
    np.testing.assert_array_equal(again.u0, good.plan_u[2])
    # The settings' max_iter applies again afterwards.
    assert ctrl.solve(s1).status == MpcStatus.SOLVED


def test_fallback_with_max_iter_setting():
    ctrl = controller(max_iter=1)
    res = ctrl.solve(np.array([1.0, 2.0, 0.0, 0.0]))
    assert res.fallback_reason == FallbackReason.MAX_ITER
    assert_input_box(res)


def test_nonfinite_inputs_fall_back_without_exception():
    ctrl = controller()
    good = ctrl.solve(np.array([3.0, -2.0, 0.5, 0.0]))
    for bad in (np.nan, np.inf, -np.inf):
        res = ctrl.solve(np.array([3.0, bad, 0.5, 0.0]))
        assert res.status == MpcStatus.FALLBACK
        assert res.fallback_reason == FallbackReason.NONFINITE_STATE
        assert res.solver_status == "not_run" and res.iterations == 0
        assert res.solve_time_s == 0.0
        assert np.all(np.isnan(res.plan_s)) and np.isnan(res.max_slack)
        assert_input_box(res)
    np.testing.assert_array_equal(res.plan_u[0], good.plan_u[3])  # shifted three times
    with pytest.raises(MpcNotReady):
        ctrl.export_qp()  # no valid state to export after a non-finite one
    offset = np.zeros((20, 4))
    offset[7, 3] = np.nan
    res = ctrl.solve(np.array([3.0, -2.0, 0.5, 0.0]), offset=offset)
    assert res.fallback_reason == FallbackReason.NONFINITE_OFFSET
    assert_input_box(res)
    check_against_daqp(ctrl, np.array([3.0, -2.0, 0.5, 0.0]))  # still healthy


def test_deadline_is_reported_but_solution_used():
    ctrl = controller(time_budget_s=1e-9)
    res = ctrl.solve(np.array([1.0, 1.0, 0.0, 0.0]))
    assert res.status == MpcStatus.SOLVED and res.deadline_missed


# --------------------------------------------------------------------------- shapes and setup
@pytest.mark.parametrize(
    "state0", [np.zeros(3), np.zeros(5), np.zeros((4, 1)), np.zeros((1, 4)), 0.0]
)
def test_wrong_state_shape_raises(state0):
    ctrl = controller()
    with pytest.raises(ShapeError):
        ctrl.solve(state0)


@pytest.mark.parametrize("shape", [(19, 4), (21, 4), (20, 3), (4,), (80,)])
def test_wrong_offset_shape_raises(shape):
    ctrl = controller()
    with pytest.raises(ShapeError):
        ctrl.solve(np.zeros(4), offset=np.zeros(shape))
    check_against_daqp(ctrl, np.array([2.0, 1.0, 0.0, 0.0]))  # not corrupted


def test_set_model_rejects_bad_matrices_and_keeps_the_old_one():
    ctrl = controller()
    a, b = paper_matrices()
    bad_a = a.copy()
    bad_a[1, 2] = np.nan
    for args in ((a[:3, :3], b), (a, b[:, :1]), (a, b.T), (bad_a, b)):
        with pytest.raises(ShapeError):
            ctrl.set_model(*args)
    np.testing.assert_array_equal(ctrl.model[0], a)
    check_against_daqp(ctrl, np.array([2.0, 1.0, 0.0, 0.0]))


def test_set_model_rebuild_many_times():
    rng = np.random.default_rng(6)
    a0, b0 = paper_matrices()
    models = [(a0, b0)] + [perturbed_model(rng) for _ in range(4)]
    ctrl = MpcController()
    states = random_states(rng, 3)
    reference = {}
    for cycle in range(60):
        i = cycle % len(models)
        ctrl.set_model(*models[i])
        for j, s0 in enumerate(states):
            res = ctrl.solve(s0)
            assert res.status == MpcStatus.SOLVED
            if (i, j) in reference:  # same model and state: the same answer (to rounding)
                np.testing.assert_allclose(res.plan_u, reference[i, j], rtol=0, atol=1e-12)
            else:
                check_against_daqp(ctrl, s0)
                reference[i, j] = res.plan_u
    fresh = controller(*models[2])
    np.testing.assert_allclose(fresh.solve(states[0]).plan_u, reference[2, 0], rtol=0, atol=1e-12)


def test_prepare_refills_the_spare_solver_and_answers_as_a_fresh_one():
    """Double-buffered solvers: the one an install replaced is refilled by the next prepare
    (its equality matrix only), even across a goal change and a per-stage reference, and every
    answer is a fresh controller's to the solver's tolerance (not bit for bit: another path
    through PIQP's setup)."""
    rng = np.random.default_rng(11)
    models = [paper_matrices()] + [perturbed_model(rng) for _ in range(3)]
    states = random_states(rng, 2)
    ctrl = MpcController()
    ctrl.set_model(*models[0])
    first = ctrl._solver
    seen = {id(first)}
    for cycle in range(8):
        a, b = models[(cycle + 1) % len(models)]
        if cycle == 3:
            ctrl.set_goal((2.0, -1.5))
        if cycle == 5:  # a reference solve leaves the current solver with its own c
            ctrl.solve(states[0], reference=np.tile([1.0, 1.0, 0.0, 0.0], (SETTINGS.horizon, 1)))
        prepared = ctrl.prepare_model(a, b)
        ctrl.install(prepared)
        seen.add(id(ctrl._solver))
        fresh = MpcController()
        if cycle >= 3:
            fresh.set_goal((2.0, -1.5))
        fresh.set_model(a, b)
        for s0 in states:
            got, want = ctrl.solve(s0), fresh.solve(s0)
            assert got.status == want.status == MpcStatus.SOLVED
            np.testing.assert_allclose(got.plan_u, want.plan_u, rtol=0, atol=1e-6)
            check_against_daqp(ctrl, s0)
    assert len(seen) == 2  # two solvers, alternating: no setup after the second model


def test_two_prepares_before_an_install_each_get_their_own_solver():
    ctrl = controller()
    one = ctrl.prepare_model(*paper_matrices(0.1, 0.4))
    two = ctrl.prepare_model(*paper_matrices(0.1, 0.6))
    assert one.solver is not two.solver is not ctrl._solver
    ctrl.install(two)
    np.testing.assert_allclose(
        ctrl.solve(np.array([2.0, 1.0, 0.0, 0.0])).plan_u,
        controller(*paper_matrices(0.1, 0.6)).solve(np.array([2.0, 1.0, 0.0, 0.0])).plan_u,
        rtol=0, atol=1e-6,
    )  # fmt: skip


def test_solve_before_model_raises():
    ctrl = MpcController()
    assert not ctrl.has_model
    with pytest.raises(MpcNotReady):
        ctrl.solve(np.zeros(4))
    with pytest.raises(CompanionError):
        ctrl.export_qp(np.zeros(4))


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("horizon", 0),
        ("horizon", 2.5),
        ("horizon", True),
        ("q_diag", (1.0, 1.0, 1.0)),
        ("q_diag", (1.0, -1.0, 1.0, 1.0)),
        ("r_diag", (0.0, 0.1)),
        ("state_bound", (10.0, 10.0, 2.0, np.inf)),
        ("input_bound", (2.0, -2.0)),
        ("slack_linear_penalty", 0.0),
        ("slack_quadratic_penalty", np.nan),
        ("max_iter", 0),
        ("time_budget_s", -0.01),
        ("eps_abs", "tight"),
    ],
)
def test_settings_validation_names_the_field(field, value):
    with pytest.raises(ConfigError, match=field):
        MpcSettings(**{field: value})


def test_settings_defaults_are_the_papers():
    st = MpcSettings(q_diag=[100, 100, 1, 1])
    assert st.horizon == 20 and st.q_diag == (100.0, 100.0, 1.0, 1.0)
    assert st.r_diag == (0.1, 0.1) and st.state_bound == (10.0, 10.0, 2.0, 2.0)
    assert st.input_bound == (2.0, 2.0)


# --------------------------------------------------------------------------- closed loop
def test_closed_loop_reaches_origin():
    a, b = paper_matrices(0.1, 0.5)
    ctrl = controller(a, b)
    s = np.array([7.0, 6.0, 0.0, -0.5])
    reached_at = None
    for n in range(200):
        res = ctrl.solve(s)
        assert res.status == MpcStatus.SOLVED
        assert_input_box(res)
        s = a @ s + b @ res.u0
        if np.hypot(s[0], s[1]) < 1.0:
            reached_at = n + 1
            break
    assert reached_at is not None, f"not within 1 m of the origin after 200 steps: {s}"
    assert reached_at < 100


def test_the_dynamics_rows_filled_into_their_fixed_pattern_equal_the_block_construction():
    """The equality matrix of every model is the stored pattern filled with that model's values:
    the same CSC matrix, entry for entry, as building the blocks and converting them."""
    import scipy.sparse as sp

    from companion.nav.mpc import _S, _STAGE, _U

    ctl = MpcController(MpcSettings(horizon=7))
    rng = np.random.default_rng(5)
    n, n_eq, n_var = 7, 7 * 4, 7 * _STAGE
    for a, b in [
        (rng.normal(size=(4, 4)), rng.normal(size=(4, 2))),
        (np.zeros((4, 4)), np.zeros((4, 2))),  # zeros stay stored: the pattern never changes
    ]:
        rows, cols, vals = [], [], []
        for k in range(n):
            for i in range(4):
                rows.append(4 * k + i)
                cols.append(k * _STAGE + _S.start + i)
                vals.append(1.0)
                for j in range(2):
                    rows.append(4 * k + i)
                    cols.append(k * _STAGE + _U.start + j)
                    vals.append(-b[i, j])
                if k > 0:
                    for j in range(4):
                        rows.append(4 * k + i)
                        cols.append((k - 1) * _STAGE + _S.start + j)
                        vals.append(-a[i, j])
        want = sp.coo_matrix((vals, (rows, cols)), shape=(n_eq, n_var)).tocsc()
        want.sort_indices()
        got = ctl._dynamics_matrix(a, b)
        assert got.shape == want.shape and got.has_sorted_indices
        assert np.array_equal(got.indptr, want.indptr)
        assert np.array_equal(got.indices, want.indices)
        assert np.array_equal(got.data, want.data)
