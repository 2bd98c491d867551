"""Tests of companion.nav.disturbance: residuals (eq. 22), objective/gradients (eq. 23-31), CDE
(eq. 25) and FDE (Algorithm 1)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.errors import ConfigError, ShapeError
from companion.nav import disturbance as dist_mod
from companion.nav.disturbance import (
    DisturbanceEstimate,
    FamilyFit,
    FdeOptions,
    canonical_params,
    cde_fit,
    fde_fit,
    objective_and_gradient,
    residual_accel,
)
from companion.nav.model import (
    FDE_FAMILIES,
    Disturbance,
    DisturbanceKind,
    field_accel,
    paper_matrices,
    step_state,
)

K = DisturbanceKind
DT_S = 0.1
NONCONSTANT = (K.SWIRL, K.HCURRENT, K.VCURRENT)


def paper_params(kind: DisturbanceKind, rng: np.random.Generator) -> tuple[float, ...]:
    """Drawn like Section 4.1.1, with |k| >= 0.1 (a vanishing field has no parameters)."""
    k = rng.uniform(0.1, 1.5) * rng.choice([-1.0, 1.0])
    if kind is K.CONSTANT:
        return (k, rng.uniform(0, 2 * np.pi))
    if kind is K.SWIRL:
        return (k, rng.normal(0, 3), rng.normal(0, 3))
    return (k, rng.normal(0, 3), max(rng.normal(5, 1), 1.0))


def assert_params_close(got: tuple[float, ...], want: tuple[float, ...]) -> None:
    """Within 1 % (relative, with a floor of 1 % of one unit for values near zero)."""
    got_a, want_a = np.asarray(got), np.asarray(want)
    err = np.abs(got_a - want_a)
    assert np.all(err <= 0.01 * np.maximum(np.abs(want_a), 1.0)), (got, want)


def numeric_gradient(kind, p, pos, acc) -> np.ndarray:
    g = np.empty(p.size)
    for j in range(p.size):
        h = 1e-6 * max(1.0, abs(p[j]))
        up, dn = p.copy(), p.copy()
        up[j] += h
        dn[j] -= h
        g[j] = (
            objective_and_gradient(kind, up, pos, acc)[0]
            - objective_and_gradient(kind, dn, pos, acc)[0]
        ) / (2 * h)
    return g


def simulate(d: Disturbance, n_steps: int, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """Waypoint-following run with random excitation: states (n+1, 4), controls (n, 2)."""
    a, b = paper_matrices(DT_S, 0.5)
    s = np.concatenate([rng.uniform(-8, 8, 2), rng.uniform(-1, 1, 2)])
    goal = rng.uniform(-8, 8, 2)
    states, controls = [s], []
    for n in range(n_steps):
        if n % 100 == 0:
            goal = rng.uniform(-8, 8, 2)
        u = np.clip(-0.4 * (s[:2] - goal) - s[2:] + rng.normal(0, 0.7, 2), -2, 2)
        s = step_state(a, b, s, u, d.accel(s[:2]), DT_S)
        states.append(s)
        controls.append(u)
    return np.array(states), np.array(controls)


# ------------------------------------------------------------------------------- residuals


def test_residual_accel_recovers_the_field_from_a_simulation() -> None:
    rng = np.random.default_rng(0)
    d = Disturbance(K.SWIRL, (1.1, 1.0, -2.0))
    states, controls = simulate(d, 200, rng)
    a, b = paper_matrices(DT_S, 0.5)
    acc = residual_accel(states[:-1], controls, states[1:], a, b, DT_S)
    assert acc.shape == (200, 2)
    np.testing.assert_allclose(acc, d.accel(states[:-1, :2]), atol=1e-11)


def test_residual_accel_is_eq_22_divided_by_dt() -> None:
    rng = np.random.default_rng(1)
    s, u, s1 = rng.normal(size=(7, 4)), rng.normal(size=(7, 2)), rng.normal(size=(7, 4))
    a, b = rng.normal(size=(4, 4)), rng.normal(size=(4, 2))
    d_hat = s1 - s @ a.T - u @ b.T
    np.testing.assert_allclose(residual_accel(s, u, s1, a, b, 0.2), d_hat[:, 2:] / 0.2)


def test_residual_accel_rejects_bad_shapes() -> None:
    s, u = np.zeros((5, 4)), np.zeros((5, 2))
    a, b = paper_matrices()
    with pytest.raises(ShapeError, match="state"):
        residual_accel(np.zeros((5, 3)), u, s, a, b, DT_S)
    with pytest.raises(ShapeError, match="control"):
        residual_accel(s, np.zeros((5,)), s, a, b, DT_S)
    with pytest.raises(ShapeError, match="rows"):
        residual_accel(s, u, np.zeros((4, 4)), a, b, DT_S)
    with pytest.raises(ShapeError, match="a must"):
        residual_accel(s, u, s, np.eye(3), b, DT_S)
    with pytest.raises(ShapeError, match="b must"):
        residual_accel(s, u, s, a, b.T, DT_S)
    with pytest.raises(ConfigError, match="dt_s"):
        residual_accel(s, u, s, a, b, 0.0)


# ------------------------------------------------------------------------- objective, gradient


@pytest.mark.parametrize("kind", FDE_FAMILIES, ids=lambda k: k.value)
@pytest.mark.parametrize("seed", range(4))
def test_gradient_matches_finite_differences(kind: DisturbanceKind, seed: int) -> None:
    rng = np.random.default_rng(seed)
    p = np.array(paper_params(kind, rng))
    pos = rng.uniform(-10, 10, (60, 2))
    if kind is K.SWIRL:
        pos = pos[np.hypot(pos[:, 0] - p[1], pos[:, 1] - p[2]) > 0.5]
    acc = rng.normal(0, 1, pos.shape)  # arbitrary residuals: a non-trivial gradient
    f, g = objective_and_gradient(kind, p, pos, acc)
    res = field_accel(kind, p, pos) - acc
    assert f == pytest.approx(float(np.sum(res**2)), rel=1e-13)
    np.testing.assert_allclose(g, numeric_gradient(kind, p, pos, acc), rtol=1e-6, atol=1e-6)


def test_current_objective_counts_the_other_component() -> None:
    # eq. 26 / 28: the residual of the component a current does not act on still counts
    pos = np.array([[0.0, 0.0], [1.0, 2.0]])
    acc = np.array([[0.0, 3.0], [0.0, 4.0]])
    f, _ = objective_and_gradient(K.HCURRENT, np.array([0.0, 0.0, 5.0]), pos, acc)
    assert f == pytest.approx(25.0)
    f, _ = objective_and_gradient(K.VCURRENT, np.array([0.0, 0.0, 5.0]), pos, acc.T[::-1].T)
    assert f == pytest.approx(25.0)


def paper_eq27(p: np.ndarray, pos: np.ndarray, acc: np.ndarray) -> np.ndarray:
    """Eq. 27 as printed (horizontal current)."""
    k2, y0, w = p
    y, dx = pos[:, 1], acc[:, 0]
    kap = np.exp(-((y - y0) ** 2) / w**2)
    res = k2 * kap - dx
    return np.array(
        [
            np.sum(2 * kap * res),
            np.sum(4 * k2 * kap * (y - y0) / w**2 * res),
            np.sum(4 * k2 * kap * (y - y0) ** 2 / w**3 * res),
        ]
    )


def paper_eq29(p: np.ndarray, pos: np.ndarray, acc: np.ndarray) -> np.ndarray:
    """Eq. 29 as printed (vertical current)."""
    k2, x0, w = p
    x, dy = pos[:, 0], acc[:, 1]
    kap = np.exp(-((x - x0) ** 2) / w**2)
    res = k2 * kap - dy
    return np.array(
        [
            np.sum(2 * kap * res),
            np.sum(4 * k2 * kap * (x - x0) / w**2 * res),
            np.sum(4 * k2 * kap * (x - x0) ** 2 / w**3 * res),
        ]
    )


def paper_eq31(p: np.ndarray, pos: np.ndarray, acc: np.ndarray, *, corrected: bool) -> np.ndarray:
    """Eq. 31 (swirl) as printed, or with its three typos corrected.

    Eq. 31 as printed does NOT match the gradient of its own objective (30).  With
    ``a = x - x0``, ``b = y - y0``, ``kappa = |p - p0|``:

    * grad k3, second term: printed ``2 a / kappa (k3 a / kappa - d_y)``; correct is
      ``2 (x0 - x) / kappa (k3 (x0 - x) / kappa - d_y)`` (the sign of ``d_y`` is wrong);
    * grad x0, second term: printed ``2 k3 / kappa^2 (kappa - (x0 - x)(x - x0) / kappa)
      (k3 (x - x0) / kappa - d_y)``; correct is ``(kappa - (x - x0)^2 / kappa)`` and
      ``(k3 (x0 - x) / kappa - d_y)``;
    * grad y0, first term: printed ``(-kappa - (y - y0)^2 / kappa)``; correct is
      ``(-kappa + (y - y0)^2 / kappa)``.

    The other terms are right as printed.
    """
    k3, x0, y0 = p
    x, y = pos[:, 0], pos[:, 1]
    dx, dy = acc[:, 0], acc[:, 1]
    a, b = x - x0, y - y0
    kap = np.sqrt(a**2 + b**2)
    res_x = k3 * b / kap - dx
    if corrected:
        g_k = 2 * b / kap * res_x + 2 * (-a) / kap * (k3 * (-a) / kap - dy)
        g_x0 = 2 * k3 * b * a / kap**3 * res_x + 2 * k3 / kap**2 * (kap - a * a / kap) * (
            k3 * (-a) / kap - dy
        )
        g_y0 = 2 * k3 / kap**2 * (-kap + b * b / kap) * res_x + 2 * k3 * (-a) * b / kap**3 * (
            k3 * (-a) / kap - dy
        )
    else:
        g_k = 2 * b / kap * res_x + 2 * a / kap * (k3 * a / kap - dy)
        g_x0 = 2 * k3 * b * a / kap**3 * res_x + 2 * k3 / kap**2 * (kap - (-a) * a / kap) * (
            k3 * a / kap - dy
        )
        g_y0 = 2 * k3 / kap**2 * (-kap - b * b / kap) * res_x + 2 * k3 * (-a) * b / kap**3 * (
            k3 * (-a) / kap - dy
        )
    return np.array([g_k.sum(), g_x0.sum(), g_y0.sum()])


@pytest.mark.parametrize("seed", range(4))
def test_current_gradients_equal_eq_27_and_29_as_printed(seed: int) -> None:
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-10, 10, (40, 2))
    acc = rng.normal(0, 1, (40, 2))
    p = np.array(paper_params(K.HCURRENT, rng))
    np.testing.assert_allclose(
        objective_and_gradient(K.HCURRENT, p, pos, acc)[1], paper_eq27(p, pos, acc), rtol=1e-12
    )
    np.testing.assert_allclose(
        objective_and_gradient(K.VCURRENT, p, pos, acc)[1], paper_eq29(p, pos, acc), rtol=1e-12
    )


@pytest.mark.parametrize("seed", range(4))
def test_swirl_gradient_equals_corrected_eq_31_not_the_printed_one(seed: int) -> None:
    rng = np.random.default_rng(seed)
    p = np.array(paper_params(K.SWIRL, rng))
    pos = rng.uniform(-10, 10, (40, 2))
    pos = pos[np.hypot(pos[:, 0] - p[1], pos[:, 1] - p[2]) > 1.0]  # regulariser negligible
    acc = rng.normal(0, 1, pos.shape)
    ours = objective_and_gradient(K.SWIRL, p, pos, acc)[1]
    np.testing.assert_allclose(ours, paper_eq31(p, pos, acc, corrected=True), rtol=1e-5)
    printed = paper_eq31(p, pos, acc, corrected=False)
    # every component of the printed gradient is off (its typos are documented above)
    assert np.all(np.abs(printed - ours) > 1e-3 * np.maximum(np.abs(ours), 1.0))


def test_objective_and_gradient_validates_shapes() -> None:
    pos, acc = np.zeros((5, 2)), np.zeros((5, 2))
    with pytest.raises(ShapeError, match="params"):
        objective_and_gradient(K.SWIRL, np.zeros(2), pos, acc)
    with pytest.raises(ShapeError, match="position_m"):
        objective_and_gradient(K.SWIRL, np.zeros(3), np.zeros((5, 3)), acc)
    with pytest.raises(ShapeError, match="rows"):
        objective_and_gradient(K.SWIRL, np.zeros(3), pos, np.zeros((4, 2)))
    with pytest.raises(ConfigError, match="unknown disturbance kind"):
        objective_and_gradient("vortex", np.zeros(3), pos, acc)


@pytest.mark.parametrize("kind", NONCONSTANT, ids=lambda k: k.value)
def test_fused_kernels_agree_with_the_public_objective(kind: DisturbanceKind) -> None:
    rng = np.random.default_rng(5)
    pos = rng.uniform(-10, 10, (80, 2))
    acc = rng.normal(0, 1, (80, 2))
    if kind is K.SWIRL:
        problem = dist_mod._SwirlProblem(pos, acc, 20.0)
    elif kind is K.HCURRENT:
        problem = dist_mod._CurrentProblem(pos[:, 1], acc[:, 0], acc[:, 1], 20.0)
    else:
        problem = dist_mod._CurrentProblem(pos[:, 0], acc[:, 1], acc[:, 0], 20.0)
    for _ in range(5):
        p = np.array(paper_params(kind, rng))
        f, g = problem(p)
        f_ref, g_ref = objective_and_gradient(kind, p, pos, acc)
        assert f == pytest.approx(f_ref, rel=1e-12)
        np.testing.assert_allclose(g, g_ref, rtol=1e-10, atol=1e-10)
        # variable projection: k is optimal, and the reduced gradient is the partial gradient
        f_red, g_red = problem.reduced(p[1:])
        k_opt = problem.k_last
        f_opt, g_opt = objective_and_gradient(kind, np.r_[k_opt, p[1:]], pos, acc)
        assert f_red == pytest.approx(f_opt, rel=1e-12)
        assert abs(g_opt[0]) < 1e-9 * max(1.0, f_opt)
        np.testing.assert_allclose(g_red, g_opt[1:], rtol=1e-10, atol=1e-10)
        k_grid, f_grid = problem.projected(p[1:2], p[2:3])
        assert k_grid[0] == pytest.approx(k_opt) and f_grid[0] == pytest.approx(f_opt, rel=1e-9)


# ---------------------------------------------------------------------------------- CDE


@pytest.mark.parametrize("alpha", [0.0, 0.3, 1.2, math.pi / 2, 2.0, math.pi, 4.0, 5.5, 6.28])
@pytest.mark.parametrize("k", [0.05, 1.3])
def test_cde_returns_k_and_alpha_exactly(k: float, alpha: float) -> None:
    rng = np.random.default_rng(0)
    acc = field_accel(K.CONSTANT, np.array([k, alpha]), rng.uniform(-10, 10, (37, 2)))
    fit = cde_fit(acc)
    assert fit.kind is K.CONSTANT and fit.iterations == 0 and fit.converged
    assert fit.params[0] == pytest.approx(k, rel=1e-12)
    assert fit.params[1] == pytest.approx(alpha, abs=1e-12)
    assert fit.objective == pytest.approx(0.0, abs=1e-25)


def test_cde_arctan_is_the_right_way_up() -> None:
    # Regression: eq. 25 prints arctan(sum dx / sum dy), which returns pi/2 - alpha.
    acc = np.tile([math.cos(0.3), math.sin(0.3)], (10, 1))
    alpha = cde_fit(acc).params[1]
    assert alpha == pytest.approx(0.3, abs=1e-12)
    assert abs(alpha - (math.pi / 2 - 0.3)) > 0.5


def test_cde_canonical_form_for_negative_k() -> None:
    # k = -1 at alpha = 0.3 is the same field as k = 1 at alpha = 0.3 + pi
    acc = field_accel(K.CONSTANT, np.array([-1.0, 0.3]), np.zeros((5, 2)))
    k, alpha = cde_fit(acc).params
    assert k == pytest.approx(1.0) and alpha == pytest.approx(0.3 + math.pi)


def test_cde_is_eq_25_with_atan2() -> None:
    rng = np.random.default_rng(2)
    acc = rng.normal([0.4, -0.9], 0.5, (25, 2))
    sx, sy = acc.sum(axis=0)
    alpha = math.atan2(sy, sx)
    k = (math.cos(alpha) * sx + math.sin(alpha) * sy) / len(acc)
    fit = cde_fit(acc)
    assert fit.params[0] == pytest.approx(k, rel=1e-12)
    assert fit.params[1] == pytest.approx(alpha % (2 * math.pi), abs=1e-12)
    f_ref, g_ref = objective_and_gradient(K.CONSTANT, np.array(fit.params), np.zeros((25, 2)), acc)
    assert fit.objective == pytest.approx(f_ref, rel=1e-12)
    np.testing.assert_allclose(g_ref, 0.0, atol=1e-10)  # stationary point of eq. 24


def test_cde_rejects_bad_shapes() -> None:
    with pytest.raises(ShapeError):
        cde_fit(np.zeros(4))
    with pytest.raises(ShapeError):
        cde_fit(np.zeros((0, 2)))


@settings(max_examples=60, deadline=None, database=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    m=st.integers(1, 40),
    k=st.floats(-3, 3),
    alpha=st.floats(-10, 10),
)
def test_cde_objective_is_minimal(seed: int, m: int, k: float, alpha: float) -> None:
    rng = np.random.default_rng(seed)
    acc = rng.normal(rng.normal(0, 1, 2), rng.uniform(0.01, 2), (m, 2))
    fit = cde_fit(acc)
    other, _ = objective_and_gradient(K.CONSTANT, np.array([k, alpha]), np.zeros((m, 2)), acc)
    assert fit.objective <= other * (1 + 1e-12) + 1e-12
    assert fit.params[0] >= 0 and 0 <= fit.params[1] < 2 * math.pi


@settings(max_examples=60, deadline=None, database=None)
@given(
    k=st.floats(-5, 5),
    alpha=st.floats(-20, 20),
    width=st.floats(-20, 20).filter(lambda w: abs(w) > 1e-3),
)
def test_canonical_params_keep_the_field(k: float, alpha: float, width: float) -> None:
    pos = np.array([[0.0, 0.0], [1.0, -3.0], [7.0, 2.0]])
    for kind, p in ((K.CONSTANT, (k, alpha)), (K.HCURRENT, (k, 1.0, width))):
        c = canonical_params(kind, p)
        np.testing.assert_allclose(
            field_accel(kind, np.array(c), pos), field_accel(kind, np.array(p), pos), atol=1e-12
        )
    kk, aa = canonical_params(K.CONSTANT, (k, alpha))
    assert kk >= 0 and 0 <= aa < 2 * math.pi
    assert canonical_params(K.HCURRENT, (k, 1.0, width))[2] > 0


def test_canonical_alpha_never_equals_two_pi() -> None:
    assert canonical_params(K.CONSTANT, (1.0, -1e-17)) == (1.0, 0.0)
    with pytest.raises(ShapeError):
        canonical_params(K.SWIRL, (1.0, 2.0))


# ---------------------------------------------------------------------------------- FDE


@pytest.mark.parametrize("kind", FDE_FAMILIES, ids=lambda k: k.value)
def test_fde_recovers_each_family_from_random_positions(kind: DisturbanceKind) -> None:
    for seed in range(20):
        rng = np.random.default_rng(1000 + seed)
        truth = canonical_params(kind, paper_params(kind, rng))
        pos = rng.uniform(-10, 10, (300, 2))
        acc = field_accel(kind, np.array(truth), pos)
        est = fde_fit(pos, acc)
        assert est.found and est.reason == "ok" and est.n_samples == 300
        assert est.selected.kind is kind, (seed, [(f.kind, f.objective) for f in est.fits])
        assert_params_close(est.selected.params, truth)
        assert [f.kind for f in est.fits] == list(FDE_FAMILIES)


@pytest.mark.parametrize("kind", FDE_FAMILIES, ids=lambda k: k.value)
def test_fde_recovers_each_family_along_a_trajectory(kind: DisturbanceKind) -> None:
    a, b = paper_matrices(DT_S, 0.5)
    for seed in range(20):
        rng = np.random.default_rng(2000 + seed)
        d = Disturbance(kind, paper_params(kind, rng))
        states, controls = simulate(d, 300, rng)
        acc = residual_accel(states[:-1], controls, states[1:], a, b, DT_S)
        est = fde_fit(states[:-1, :2], acc)
        assert est.found and est.selected.kind is kind, seed
        assert_params_close(est.selected.params, canonical_params(kind, d.params))


def test_fde_objectives_are_eq_23_at_the_returned_parameters() -> None:
    # same sum over the same samples for every family: the values are comparable
    rng = np.random.default_rng(7)
    pos = rng.uniform(-10, 10, (120, 2))
    acc = field_accel(K.SWIRL, np.array([0.8, 1.0, 2.0]), pos) + rng.normal(0, 0.3, pos.shape)
    est = fde_fit(pos, acc)
    for fit in est.fits:
        f_ref, _ = objective_and_gradient(fit.kind, np.array(fit.params), pos, acc)
        assert fit.objective == pytest.approx(f_ref, rel=1e-10)
        assert fit.disturbance == Disturbance(fit.kind, fit.params)
    assert est.selected is min(est.fits, key=lambda f: f.objective)
    assert est.selected.kind is K.SWIRL
    assert est.disturbance == est.selected.disturbance


def test_fde_respects_bounds_and_canonical_forms() -> None:
    rng = np.random.default_rng(8)
    pos = rng.uniform(-10, 10, (100, 2))
    acc = rng.normal(0, 2, pos.shape)  # pure noise: fits wander towards the bounds
    opts = FdeOptions(param_bound=5.0, min_width_m=0.5)
    est = fde_fit(pos, acc, options=opts)
    assert est.found
    for fit in est.fits:
        if fit.kind is K.CONSTANT:
            assert fit.params[0] >= 0 and 0 <= fit.params[1] < 2 * math.pi
            continue
        assert all(abs(v) <= 5.0 + 1e-12 for v in fit.params)
        if fit.kind in (K.HCURRENT, K.VCURRENT):
            assert 0.5 - 1e-12 <= fit.params[2] <= 5.0 + 1e-12


def test_fde_warm_start_tracks_a_sliding_window() -> None:
    a, b = paper_matrices(DT_S, 0.5)
    rng = np.random.default_rng(11)
    d = Disturbance(K.HCURRENT, (1.2, -1.5, 4.5))
    states, controls = simulate(d, 400, rng)
    acc = residual_accel(states[:-1], controls, states[1:], a, b, DT_S)
    pos = states[:-1, :2]
    opts = FdeOptions(max_samples=200, max_iter=10)
    previous = fde_fit(pos[:200], acc[:200], options=opts)
    for end in range(205, 401, 5):
        est = fde_fit(pos[:end], acc[:end], previous=previous, options=opts)
        assert est.n_samples == 200 and est.selected.kind is K.HCURRENT
        assert_params_close(est.selected.params, d.params)
        assert all(f.iterations <= opts.max_iter for f in est.fits)
        previous = est


def test_fde_warm_start_alone_converges_without_the_grid() -> None:
    rng = np.random.default_rng(12)
    truth = (-0.9, 2.0, 5.5)
    pos = rng.uniform(-10, 10, (150, 2))
    acc = field_accel(K.VCURRENT, np.array(truth), pos)
    cold = fde_fit(pos, acc)
    # a perturbed previous estimate, refined from the warm start only
    perturbed = dataclasses.replace(cold.fit(K.VCURRENT), params=(-0.7, 2.5, 4.8))
    previous = dataclasses.replace(cold, fits=(perturbed,))
    opts = FdeOptions(grid_on_warm_start=False)
    est = fde_fit(pos, acc, previous=previous, options=opts)
    assert est.selected.kind is K.VCURRENT
    assert_params_close(est.selected.params, truth)


def test_fde_recovers_from_a_stale_warm_start() -> None:
    # the disturbance changed since the previous estimate: the grid rescues the warm start
    rng = np.random.default_rng(13)
    pos = rng.uniform(-10, 10, (200, 2))
    old = fde_fit(pos, field_accel(K.SWIRL, np.array([1.0, -6.0, 5.0]), pos))
    truth = (-0.6, 4.0, -3.0)
    est = fde_fit(pos, field_accel(K.SWIRL, np.array(truth), pos), previous=old)
    assert est.selected.kind is K.SWIRL
    assert_params_close(est.selected.params, truth)


def test_fde_uses_only_the_most_recent_samples() -> None:
    rng = np.random.default_rng(14)
    pos = rng.uniform(-10, 10, (250, 2))
    acc = field_accel(K.CONSTANT, np.array([0.5, 1.0]), pos)
    acc[:50] = np.nan  # older than the window: ignored
    est = fde_fit(pos, acc, options=FdeOptions(max_samples=200))
    assert est.found and est.n_samples == 200 and est.selected.kind is K.CONSTANT
    assert_params_close(est.selected.params, (0.5, 1.0))


def test_fde_mild_noise_still_selects_and_roughly_recovers() -> None:
    for kind in FDE_FAMILIES:
        rng = np.random.default_rng(15)
        truth = canonical_params(kind, paper_params(kind, rng))
        truth = (math.copysign(max(abs(truth[0]), 0.8), truth[0]), *truth[1:])
        pos = rng.uniform(-10, 10, (300, 2))
        acc = field_accel(kind, np.array(truth), pos) + rng.normal(0, 0.05, pos.shape)
        est = fde_fit(pos, acc)
        assert est.selected.kind is kind
        err = np.abs(np.subtract(est.selected.params, truth))
        assert np.all(err <= 0.1 * np.maximum(np.abs(truth), 1.0)), (kind, est.selected.params)


def test_fde_too_few_samples_is_not_found() -> None:
    est = fde_fit(np.zeros((3, 2)), np.zeros((3, 2)))
    assert not est.found and est.selected is None and est.fits == ()
    assert "too few samples" in est.reason and est.n_samples == 3
    assert est.disturbance == Disturbance(K.NONE)
    assert fde_fit(np.zeros((0, 2)), np.zeros((0, 2))).found is False


def test_fde_non_finite_window_is_not_found() -> None:
    rng = np.random.default_rng(16)
    pos = rng.uniform(-10, 10, (30, 2))
    acc = np.ones((30, 2))
    acc[-1, 0] = np.inf
    est = fde_fit(pos, acc)
    assert not est.found and "non-finite" in est.reason
    pos[3, 1] = np.nan
    assert not fde_fit(pos, np.ones((30, 2))).found


def test_fde_rejects_bad_shapes_and_arguments() -> None:
    with pytest.raises(ShapeError, match="position_m"):
        fde_fit(np.zeros((20, 3)), np.zeros((20, 2)))
    with pytest.raises(ShapeError, match="accel_m_s2"):
        fde_fit(np.zeros((20, 2)), np.zeros(20))
    with pytest.raises(ShapeError, match="rows"):
        fde_fit(np.zeros((20, 2)), np.zeros((19, 2)))
    with pytest.raises(ConfigError, match="options"):
        fde_fit(np.zeros((20, 2)), np.zeros((20, 2)), options={"max_iter": 3})
    with pytest.raises(ConfigError, match="previous"):
        fde_fit(np.zeros((20, 2)), np.zeros((20, 2)), previous=(1.0,))


def test_fde_family_subset() -> None:
    rng = np.random.default_rng(17)
    pos = rng.uniform(-10, 10, (50, 2))
    acc = field_accel(K.HCURRENT, np.array([1.0, 0.0, 4.0]), pos)
    est = fde_fit(pos, acc, options=FdeOptions(families=("constant", "swirl")))
    assert [f.kind for f in est.fits] == [K.CONSTANT, K.SWIRL]
    assert est.fit(K.HCURRENT) is None


def test_fde_zero_residuals() -> None:
    rng = np.random.default_rng(18)
    est = fde_fit(rng.uniform(-10, 10, (40, 2)), np.zeros((40, 2)))
    assert est.found
    assert all(f.objective == 0.0 for f in est.fits)
    assert est.fit(K.CONSTANT).params == (0.0, 0.0)


@pytest.mark.parametrize(
    ("field_name", "value"),
    [
        ("max_iter", 0),
        ("max_iter", 2.5),
        ("cold_max_iter", True),
        ("max_samples", 3),
        ("min_samples", 2),
        ("param_bound", -1.0),
        ("param_bound", math.inf),
        ("min_width_m", 0.0),
        ("min_width_m", 25.0),
        ("grid_size", 0),
        ("grid_widths", 0),
        ("ftol", -1.0),
        ("gtol", math.nan),
        ("grid_on_warm_start", 1),
        ("families", ()),
        ("families", ("none",)),
        ("families", ("swirl", "swirl")),
        ("families", ("vortex",)),
    ],
)
def test_fde_options_validation_names_the_field(field_name: str, value: object) -> None:
    with pytest.raises(ConfigError, match=field_name):
        FdeOptions(**{field_name: value})


def test_fde_options_defaults_and_immutability() -> None:
    opts = FdeOptions(families=("swirl", "constant"))
    assert opts.families == (K.SWIRL, K.CONSTANT)
    assert FdeOptions().max_iter == 30 and FdeOptions().max_samples == 300
    assert FdeOptions().param_bound == 20.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        opts.max_iter = 3  # type: ignore[misc]
    with pytest.raises(ConfigError, match="max_samples"):
        FdeOptions(min_samples=50, max_samples=40)


def test_result_types_are_frozen() -> None:
    fit = FamilyFit(K.SWIRL, (1.0, 0.0, 0.0), 0.0, 0, True)
    est = DisturbanceEstimate(True, fit, (fit,), 10, 0.0, "ok")
    with pytest.raises(dataclasses.FrozenInstanceError):
        est.found = False  # type: ignore[misc]
    assert est.fit(K.SWIRL) is fit and est.disturbance == Disturbance(K.SWIRL, (1.0, 0.0, 0.0))


def test_fde_extreme_values_do_not_warn_or_raise() -> None:
    # warnings are errors in this suite: overflow inside the kernels must not leak out
    rng = np.random.default_rng(19)
    pos = rng.uniform(-1e150, 1e150, (30, 2))
    acc = rng.normal(0, 1e150, (30, 2))
    est = fde_fit(pos, acc)
    assert isinstance(est, DisturbanceEstimate)
    assert all(math.isfinite(f.objective) for f in est.fits)


def test_fde_small_bounds() -> None:
    rng = np.random.default_rng(20)
    pos = rng.uniform(-1, 1, (40, 2))
    acc = field_accel(K.HCURRENT, np.array([0.2, 0.1, 0.25]), pos)
    est = fde_fit(pos, acc, options=FdeOptions(param_bound=0.3, min_width_m=0.05))
    assert est.found and est.selected.kind is K.HCURRENT
    assert_params_close(est.selected.params, (0.2, 0.1, 0.25))


# ------------------------------------------------------------------ the authors' FDE settings


def _fit(kind, objective):
    return FamilyFit(kind, (0.0,) * len(PARAM_NAMES_OF[kind]), objective, 0, True)


PARAM_NAMES_OF = {K.CONSTANT: "ka", K.SWIRL: "kxy", K.HCURRENT: "kcw", K.VCURRENT: "kcw"}


def test_tie_rule_constant_if_all_is_the_authors_rule():
    """estimators.py: the constant field when (max - min)/min <= 1e-3, else the argmin."""
    from companion.nav.disturbance import TieRule, _select

    near = [_fit(K.SWIRL, 1.0), _fit(K.HCURRENT, 1.0005), _fit(K.CONSTANT, 1.0009)]
    assert _select(near, TieRule.CONSTANT_IF_ALL, 1e-3).kind is K.CONSTANT
    apart = [_fit(K.SWIRL, 1.0), _fit(K.HCURRENT, 1.0005), _fit(K.CONSTANT, 1.002)]
    assert _select(apart, TieRule.CONSTANT_IF_ALL, 1e-3).kind is K.SWIRL
    # ours: the simplest among the fits within the tolerance of the lowest
    assert _select(apart, TieRule.SIMPLEST, 1e-3).kind is K.HCURRENT
    assert _select(apart).kind is K.SWIRL  # default tolerance 1e-9
    zeros = [_fit(K.SWIRL, 0.0), _fit(K.CONSTANT, 0.0)]
    assert _select(zeros, TieRule.CONSTANT_IF_ALL, 1e-3).kind is K.CONSTANT


def test_shared_warm_start_starts_every_family_from_the_last_selection(monkeypatch):
    from companion.nav.disturbance import WarmStart

    starts = {}
    real = dist_mod._fit_family

    def spy(kind, pos, acc, warm, opts):
        starts[kind] = warm
        return real(kind, pos, acc, warm, opts)

    monkeypatch.setattr(dist_mod, "_fit_family", spy)
    rng = np.random.default_rng(1)
    pos = rng.uniform(-8, 8, (200, 2))
    acc = field_accel(K.HCURRENT, np.array([1.0, 1.5, 4.0]), pos)
    opts = FdeOptions(warm_start=WarmStart.SHARED)
    first = fde_fit(pos, acc, options=opts)
    assert set(starts.values()) == {(1.0, 1.0, 1.0)}  # estimators.py: np.ones(3)
    assert first.selected.kind is K.HCURRENT
    fde_fit(pos, acc, previous=first, options=opts)
    assert set(starts.values()) == {tuple(first.selected.params)}
    constant = DisturbanceEstimate(True, _fit(K.CONSTANT, 1.0), (), 10, 0.0, "ok")
    constant = dataclasses.replace(
        constant, selected=FamilyFit(K.CONSTANT, (0.7, 2.0), 1.0, 0, True)
    )
    fde_fit(pos, acc, previous=constant, options=opts)
    assert set(starts.values()) == {(0.7, 2.0, 1.0)}  # (k, alpha) padded with 1


def test_bad_tie_and_warm_start_options():
    with pytest.raises(ConfigError, match="tie_rule must be one of"):
        FdeOptions(tie_rule="lowest")
    with pytest.raises(ConfigError, match="warm_start must be one of"):
        FdeOptions(warm_start="global")
    with pytest.raises(ConfigError, match="tie_tolerance must be in"):
        FdeOptions(tie_tolerance=-1.0)


def test_full_solver_fits_all_three_parameters_like_the_authors():
    from companion.nav.disturbance import FdeSolver, WarmStart

    rng = np.random.default_rng(4)
    pos = rng.uniform(-8, 8, (300, 2))
    true = (1.2, 1.5, -2.0)
    acc = field_accel(K.SWIRL, np.array(true), pos)
    opts = FdeOptions(solver=FdeSolver.FULL, warm_start=WarmStart.SHARED)
    est = fde_fit(pos, acc, options=opts)
    assert est.selected.kind is K.SWIRL
    assert_params_close(est.selected.params, true)
    # no field: every family's k stays ~0 and the authors' tie rule picks the constant
    zero = fde_fit(pos, np.zeros_like(acc) + 1e-15 * rng.normal(size=acc.shape),
                   options=dataclasses.replace(opts, tie_rule="constant_if_all",
                                               tie_tolerance=1e-3))
    assert zero.selected.kind is K.CONSTANT
    with pytest.raises(ConfigError, match="solver must be one of"):
        FdeOptions(solver="newton")
