"""companion.nav.trajectory: output-error identification of the kinematics and the field."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.errors import ConfigError, ShapeError
from companion.nav.model import DisturbanceKind as K
from companion.nav.model import field_accel, paper_matrices
from companion.nav.trajectory import (
    Kinematics,
    TrajectoryOptions,
    _Problem,
    fit_trajectory,
    simulate,
    split_segments,
)

DT = 0.1
CASES = [
    (K.CONSTANT, (0.8, 1.0)),
    (K.HCURRENT, (1.0, -1.0, 4.0)),
    (K.VCURRENT, (-0.9, 2.0, 5.0)),
    (K.SWIRL, (1.2, 1.0, -2.0)),
]


def _trajectory(
    kind: K,
    params: tuple[float, ...],
    *,
    n: int = 80,
    sigma: float = 0.0,
    seed: int = 0,
    friction: tuple[float, float] = (0.95, 0.95),
    gain: tuple[float, float] = (0.1, 0.1),
    coupling: float = 0.0,
    start: tuple[float, ...] = (3.0, -2.0, 0.5, -0.3),
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Samples (s_n, u_n, s_{n+1}) of the true dynamics (field at the true position) under
    random controls, observed with N(0, sigma^2) noise."""
    rng = np.random.default_rng(seed)
    s = np.zeros((n + 1, 4))
    s[0] = start
    u = rng.uniform(-2.0, 2.0, (n, 2))
    f_block = np.diag(friction) + coupling * np.array([[0.0, 1.0], [1.0, 0.0]])
    for j in range(n):
        accel = field_accel(kind, np.asarray(params), s[j : j + 1, :2])[0]
        s[j + 1, :2] = s[j, :2] + DT * s[j, 2:]
        s[j + 1, 2:] = f_block @ s[j, 2:] + np.asarray(gain) * u[j] + DT * accel
    obs = s + sigma * rng.standard_normal(s.shape)
    return obs[:-1], u, obs[1:]


@pytest.mark.parametrize("kinematics", list(Kinematics))
@pytest.mark.parametrize(("kind", "params"), CASES)
def test_exact_recovery_on_noiseless_data_with_unknown_kinematics(kinematics, kind, params):
    s, u, s_next = _trajectory(kind, params)
    est = fit_trajectory(s, u, s_next, DT, options=TrajectoryOptions(kinematics=kinematics))
    assert est.found and est.selected is not None
    assert est.selected.kind is kind
    np.testing.assert_allclose(est.selected.params, params, atol=1e-6)
    a, b = paper_matrices(DT, 0.5)
    np.testing.assert_allclose(est.a, a, atol=1e-8)
    np.testing.assert_allclose(est.b, b, atol=1e-8)


def test_exact_recovery_of_anisotropic_kinematics_with_the_diagonal_structure():
    s, u, s_next = _trajectory(K.SWIRL, (1.0, 0.0, 1.0), friction=(0.93, 0.97), gain=(0.12, 0.08))
    est = fit_trajectory(s, u, s_next, DT, options=TrajectoryOptions(kinematics="diagonal"))
    assert est.selected.kind is K.SWIRL
    np.testing.assert_allclose(np.diag(est.a)[2:], (0.93, 0.97), atol=1e-8)
    np.testing.assert_allclose(np.diag(est.b[2:]), (0.12, 0.08), atol=1e-8)


def test_two_segments_each_with_its_own_initial_state():
    s1, u1, n1 = _trajectory(K.CONSTANT, (0.7, 2.0), n=40, seed=1)
    s2, u2, n2 = _trajectory(K.CONSTANT, (0.7, 2.0), n=40, seed=2, start=(-4.0, 5.0, 0.0, 0.0))
    s, u, s_next = np.vstack([s1, s2]), np.vstack([u1, u2]), np.vstack([n1, n2])
    assert len(split_segments(s, u, s_next)) == 2
    est = fit_trajectory(s, u, s_next, DT)
    assert est.n_segments == 2 and est.selected.kind is K.CONSTANT
    np.testing.assert_allclose(est.selected.params, (0.7, 2.0), atol=1e-6)


@pytest.mark.parametrize("seed", range(8))
def test_a_noise_only_window_selects_no_field(seed):
    s, u, s_next = _trajectory(K.NONE, (), sigma=0.1, seed=seed)
    est = fit_trajectory(s, u, s_next, DT)
    assert est.found and est.selected.kind is K.NONE
    assert 0.07 < est.noise_std < 0.13


@pytest.mark.parametrize(("kind", "params"), CASES)
def test_noisy_windows_find_a_strong_field(kind, params):
    s, u, s_next = _trajectory(kind, params, sigma=0.1, n=120, seed=3)
    est = fit_trajectory(s, u, s_next, DT)
    assert est.selected.kind is kind
    assert abs(est.selected.params[0] - params[0]) < 0.2


@pytest.mark.parametrize("coupling", [0.002, 0.005, 0.01])
def test_an_xy_coupling_in_the_truth_degrades_gracefully(coupling):
    """The fitted structure has no x-y coupling.  With one in the truth the family stays the
    swirl and the field the model uses along the path is off by about the unmodelled
    acceleration (coupling x speed / dt), not more: the error grows with the mismatch and
    nothing breaks."""
    kind, params = K.SWIRL, (1.2, 1.0, -2.0)
    s, u, s_next = _trajectory(kind, params, sigma=0.1, n=120, seed=2, coupling=coupling)
    est = fit_trajectory(s, u, s_next, DT)
    assert est.selected.kind is kind
    a, _b = paper_matrices(DT, 0.5)
    assert np.max(np.abs(est.a - a)) < 0.03
    true_field = field_accel(kind, np.asarray(params), s[:, :2])
    fitted = field_accel(kind, np.asarray(est.selected.params), s[:, :2])
    rms_error = float(np.sqrt(np.mean(np.sum((fitted - true_field) ** 2, axis=1))))
    unmodelled = coupling * float(np.sqrt(np.mean(np.sum(s[:, 2:] ** 2, axis=1)))) / DT
    assert rms_error < 2.0 * unmodelled + 0.05


@pytest.mark.parametrize(("kind", "params"), [(K.NONE, ()), *CASES])
@pytest.mark.parametrize("kinematics", [Kinematics.ISOTROPIC, Kinematics.DIAGONAL])
def test_analytic_jacobian_matches_finite_differences(kind, params, kinematics):
    """The trajectory's sensitivities, and 2 J^T r as the gradient of the projected RSS."""
    s, u, s_next = _trajectory(kind, params, sigma=0.1, n=50, seed=5)
    problem = _Problem(split_segments(s, u, s_next), kind, kinematics, DT)
    n_a = problem.n_a
    theta = {K.HCURRENT: (-0.5, 3.0), K.VCURRENT: (1.5, 4.0), K.SWIRL: (0.5, -1.5)}.get(kind, ())
    eta = np.r_[np.linspace(0.93, 0.96, n_a), theta]
    rss, beta, resid, jac = problem.solve(eta, jacobian=True)
    fitted = problem.columns(eta) @ beta
    d = problem.trajectory_derivatives(eta, beta, fitted)
    for i in range(len(eta)):
        h = 1e-6 * max(1.0, abs(eta[i]))
        up, down = eta.copy(), eta.copy()
        up[i] += h
        down[i] -= h
        fd = (problem.columns(up) @ beta - problem.columns(down) @ beta) / (2 * h)
        np.testing.assert_allclose(d[:, i], fd, rtol=1e-5, atol=1e-7)
        fd_rss = (problem.solve(up, jacobian=False)[0] - problem.solve(down, jacobian=False)[0]) / (
            2 * h
        )
        assert math.isclose(2 * jac[:, i] @ resid, fd_rss, rel_tol=1e-4, abs_tol=1e-6)


def test_the_fit_model_is_the_simulated_model():
    """The design matrix times beta reproduces :func:`simulate` with the fitted values."""
    kind, params = K.HCURRENT, (1.0, -1.0, 4.0)
    s, u, s_next = _trajectory(kind, params, sigma=0.05, n=60, seed=6)
    (obs, ctrl), = split_segments(s, u, s_next)
    problem = _Problem([(obs, ctrl)], kind, Kinematics.ISOTROPIC, DT)
    eta = np.array([0.95, -1.0, 4.0])
    _rss, beta, _r, _j = problem.solve(eta, jacobian=False)
    fitted = (problem.columns(eta) @ beta).reshape(4, -1).T
    sim = simulate(
        obs,
        ctrl,
        initial_state=beta[:4][[0, 1, 2, 3]],
        friction=(0.95, 0.95),
        gain=problem.gains(beta),
        kind=kind,
        params=(beta[problem.col_field], -1.0, 4.0),
        dt_s=DT,
    )
    np.testing.assert_allclose(fitted, sim, atol=1e-10)


def test_warm_start_reaches_the_cold_result_with_fewer_iterations():
    s, u, s_next = _trajectory(K.SWIRL, (1.2, 1.0, -2.0), sigma=0.1, n=100, seed=7)
    first = fit_trajectory(s[:95], u[:95], s_next[:95], DT)
    cold = fit_trajectory(s, u, s_next, DT)
    warm = fit_trajectory(s, u, s_next, DT, previous=first)
    assert warm.selected.kind is cold.selected.kind is K.SWIRL
    np.testing.assert_allclose(warm.selected.params, cold.selected.params, atol=1e-3)
    assert warm.meta["iterations"] < cold.meta["iterations"]
    assert warm.update_index == first.update_index + 1


def test_partial_updates_refit_only_none_and_the_family_in_use():
    s, u, s_next = _trajectory(K.CONSTANT, (0.8, 1.0), sigma=0.1, n=100, seed=8)
    opts = TrajectoryOptions(full_every=3)
    first = fit_trajectory(s[:90], u[:90], s_next[:90], DT, options=opts)
    second = fit_trajectory(s[:95], u[:95], s_next[:95], DT, options=opts, previous=first)
    assert first.full_update and not second.full_update
    assert {f.kind for f in second.fits} == {K.NONE, K.CONSTANT}


def test_unusable_windows_are_results_not_exceptions():
    s, u, s_next = _trajectory(K.NONE, (), n=30)
    s_bad = s.copy()
    s_bad[3, 1] = np.nan
    est = fit_trajectory(s_bad, u, s_next, DT)
    assert not est.found and "non-finite" in est.reason
    short = fit_trajectory(s[:5], u[:5], s_next[:5], DT)
    assert not short.found and "samples" in short.reason


def test_malformed_arrays_raise_shape_errors():
    s, u, s_next = _trajectory(K.NONE, (), n=20)
    with pytest.raises(ShapeError, match="control"):
        fit_trajectory(s, u[:, :1], s_next, DT)
    with pytest.raises(ShapeError, match="next_state"):
        fit_trajectory(s, u, s_next[:-1], DT)


def test_total_observation_has_no_division_by_zero():
    s, u, s_next = _trajectory(K.NONE, (), n=40)
    est = fit_trajectory(s, u, s_next, DT)
    assert est.found and est.selected.kind is K.NONE
    assert all(math.isfinite(f.statistic) for f in est.fits)


def test_options_are_validated_and_errors_name_the_field():
    with pytest.raises(ConfigError, match="threshold"):
        TrajectoryOptions(threshold=-1.0)
    with pytest.raises(ConfigError, match="families"):
        TrajectoryOptions(families=("none",))
    with pytest.raises(ConfigError, match="max_width_m"):
        TrajectoryOptions(max_width_m=0.0)
    with pytest.raises(ValueError):
        TrajectoryOptions(kinematics="coupled")


def test_a_full_window_compares_everything_on_every_kth_update_only():
    s, u, s_next = _trajectory(K.CONSTANT, (0.8, 1.0), sigma=0.1, n=110, seed=8)
    opts = TrajectoryOptions(max_samples=80, full_window_every=3)
    updates, est = [], None
    for end in (70, 75, 80, 85, 90, 95, 100):  # the window is full (80 samples) from end 80 on
        est = fit_trajectory(s[:end], u[:end], s_next[:end], DT, options=opts, previous=est)
        updates.append(est)
    # indices 0..6; growing (index 0, 1) every update is full; full (2..6) every 3rd: 3 and 6
    assert [e.full_update for e in updates] == [True, True, False, True, False, False, True]
    assert all(e.meta["structures"] == 1 for e in updates if not e.full_update)
    for light in (e for e in updates if not e.full_update):
        assert {f.kind for f in light.fits} == {K.NONE, K.CONSTANT}
    assert updates[-1].selected.kind is K.CONSTANT


def test_full_window_every_one_is_every_update_and_zero_is_refused():
    s, u, s_next = _trajectory(K.NONE, (), n=60)
    opts = TrajectoryOptions(max_samples=40, full_window_every=1)
    first = fit_trajectory(s[:50], u[:50], s_next[:50], DT, options=opts)
    second = fit_trajectory(s, u, s_next, DT, options=opts, previous=first)
    assert first.full_update and second.full_update
    with pytest.raises(ConfigError, match="full_window_every"):
        TrajectoryOptions(full_window_every=0)
