"""companion.nav.trajectory: the kinematic structure chosen from the data (velocity blocks, an
input lag) and the AR(2) residual model of the selection."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.errors import ConfigError
from companion.nav.model import DisturbanceKind as K
from companion.nav.model import field_accel
from companion.nav.trajectory import (
    Kinematics,
    NoiseModel,
    StructureSearch,
    TrajectoryOptions,
    ar_log_likelihood,
    candidate_structures,
    fit_trajectory,
    lagged_controls,
    neighbour_structures,
    structure_parameters,
)

DT = 0.1


def _window(
    *,
    n: int = 150,
    friction: tuple[float, float] = (0.95, 0.95),
    gain: tuple[float, float] = (0.1, 0.1),
    lag_s: float = 0.0,
    process_std: float = 0.0,
    sigma: float = 0.05,
    kind: K = K.NONE,
    params: tuple[float, ...] = (),
    seed: int = 0,
    feedback: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Samples of a truth with per-axis friction, a first-order actuator lag (as the paper
    plant's ``actuator_lag_s``) and white acceleration noise, under random held commands
    (``feedback``: plus a PD law on the observation towards the origin, as in closed loop)."""
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.uniform(-2.0, 2.0, (n // 5 + 1, 2)), 5, axis=0)[:n]
    obs = np.zeros((n + 1, 4))
    phi = math.exp(-DT / lag_s) if lag_s > 0 else 0.0
    w = u[0].copy()
    s = np.zeros((n + 1, 4))
    s[0] = (1.0, -1.0, 0.2, 0.1)
    obs[0] = s[0] + sigma * rng.standard_normal(4)
    for j in range(n):
        if feedback:
            u[j] = np.clip(0.5 * u[j] - 1.0 * obs[j, :2] - 2.0 * obs[j, 2:], -2.0, 2.0)
        w = phi * w + (1.0 - phi) * u[j]
        accel = field_accel(kind, np.asarray(params), s[j : j + 1, :2])[0] if params else 0.0
        s[j + 1, :2] = s[j, :2] + DT * s[j, 2:]
        s[j + 1, 2:] = (
            np.asarray(friction) * s[j, 2:] + np.asarray(gain) * w + DT * accel
            + DT * process_std * rng.standard_normal(2)
        )  # fmt: skip
        obs[j + 1] = s[j + 1] + sigma * rng.standard_normal(4)
    return obs[:-1], u, obs[1:]


def test_lagged_controls_is_the_plants_first_order_lag():
    u = np.random.default_rng(1).uniform(-2, 2, (40, 2))
    tau = 0.2
    phi = math.exp(-DT / tau)
    w, expected = u[0].copy(), []
    for row in u:
        w = phi * w + (1 - phi) * row
        expected.append(w.copy())
    np.testing.assert_allclose(lagged_controls(u, DT, tau), np.array(expected), rtol=1e-13)
    assert lagged_controls(u, DT, 0.0) is not None
    np.testing.assert_array_equal(lagged_controls(u, DT, 0.0), u)
    # a constant command is its own steady state: no transient at the window's start
    np.testing.assert_allclose(lagged_controls(np.ones((10, 2)), DT, 0.3), np.ones((10, 2)))


def test_candidate_structures_and_their_parameters():
    opts = TrajectoryOptions()
    structures = candidate_structures(opts)
    assert structures[0] == (Kinematics.ISOTROPIC, 0.0)
    assert len(structures) == 2 * len(opts.lag_s)
    assert structure_parameters((Kinematics.ISOTROPIC, 0.0)) == 0
    assert structure_parameters((Kinematics.DIAGONAL, 0.2)) == 3
    fixed = TrajectoryOptions(kinematics="isotropic", lag_s=(0.0,))
    assert candidate_structures(fixed) == [(Kinematics.ISOTROPIC, 0.0)]


def test_ar_log_likelihood_of_order_zero_is_the_white_noise_likelihood_per_block():
    rng = np.random.default_rng(2)
    lengths = [30, 20]
    r = rng.standard_normal(4 * sum(lengths))
    pos = np.concatenate([r[0:60], r[120:160]])
    vel = np.concatenate([r[60:120], r[160:200]])
    expected = -sum(x.size * math.log(x @ x / x.size) for x in (pos, vel))
    assert ar_log_likelihood(r, lengths, order=0) == pytest.approx(expected, rel=1e-12)


def test_ar_log_likelihood_credits_a_correlated_residual():
    """An AR(2) wander is mostly predictable: its likelihood under the AR(2) model is far above
    the white-noise one, while for a white residual the two nearly agree."""
    rng = np.random.default_rng(3)
    n = 200
    white = rng.standard_normal(4 * n)
    wander = np.zeros(4 * n)
    for b in range(4):
        e = rng.standard_normal(n)
        x = np.zeros(n)
        for t in range(2, n):
            x[t] = 1.6 * x[t - 1] - 0.7 * x[t - 2] + e[t]
        wander[b * n : (b + 1) * n] = x
    gain_white = ar_log_likelihood(white, [n]) - ar_log_likelihood(white, [n], order=0)
    gain_wander = ar_log_likelihood(wander, [n]) - ar_log_likelihood(wander, [n], order=0)
    assert abs(gain_white) < 15  # 4 spare coefficients buy about 4 units of chance
    assert gain_wander > 500


@pytest.mark.parametrize("lag_s", [0.15, 0.3])
def test_an_actuator_lag_is_found_and_not_taken_for_a_field(lag_s):
    s, u, s_next = _window(lag_s=lag_s, seed=4)
    est = fit_trajectory(s, u, s_next, DT)
    assert est.found
    assert est.selected.kind is K.NONE
    assert est.structure[0] is Kinematics.ISOTROPIC
    assert 0.5 * lag_s <= est.structure[1] <= 2.0 * lag_s
    # without the lag state the same window's best field is a strong candidate
    no_lag = fit_trajectory(s, u, s_next, DT, options=TrajectoryOptions(lag_s=(0.0,)))
    best = max(f.statistic for f in no_lag.fits if f.kind is not K.NONE)
    assert best > max(f.statistic for f in est.fits if f.kind is not K.NONE)


def test_anisotropic_drag_chooses_the_diagonal_blocks():
    s, u, s_next = _window(friction=(0.97, 0.91), seed=5)
    est = fit_trajectory(s, u, s_next, DT)
    assert est.structure == (Kinematics.DIAGONAL, 0.0)
    assert est.selected.kind is K.NONE
    np.testing.assert_allclose(est.selected.friction, (0.97, 0.91), atol=0.01)


def test_the_exact_model_keeps_the_simplest_structure():
    s, u, s_next = _window(seed=6)
    est = fit_trajectory(s, u, s_next, DT)
    assert est.structure == (Kinematics.ISOTROPIC, 0.0)


@pytest.mark.parametrize("seed", [7, 8, 9])
def test_process_noise_is_not_taken_for_a_field_in_closed_loop(seed):
    """White acceleration noise of 0.1 m/s^2 (the calibration worlds' largest) under feedback,
    observation noise 0.1, a 250-sample window: no field is selected.  The fields that fit the
    residual's wander there are a few hundredths of a m/s^2 (below ``min_field_m_s2``); without
    that floor the same windows can select them (docs/identification.md)."""
    s, u, s_next = _window(process_std=0.1, n=250, sigma=0.1, feedback=True, seed=seed)
    est = fit_trajectory(s, u, s_next, DT)
    assert est.selected.kind is K.NONE
    for f in est.fits:
        if f.kind is not K.NONE and f.statistic > est.fits[0].statistic + 80.0:
            assert abs(f.params[0]) < 0.05


def test_the_ar2_statistic_is_below_the_white_one_under_process_noise():
    s, u, s_next = _window(process_std=0.1, n=150, sigma=0.1, feedback=True, seed=11)
    floor_off = {"min_field_m_s2": 0.0}
    ar2 = fit_trajectory(s, u, s_next, DT, options=TrajectoryOptions(**floor_off))
    white = fit_trajectory(
        s, u, s_next, DT, options=TrajectoryOptions(noise_model="white", **floor_off)
    )
    assert ar2.structure == white.structure
    best = max(f.statistic for f in ar2.fits if f.kind is not K.NONE)
    assert best < max(f.statistic for f in white.fits if f.kind is not K.NONE)


@pytest.mark.parametrize(
    ("kind", "params"), [(K.SWIRL, (1.0, 2.0, -1.0)), (K.CONSTANT, (0.6, 0.5))]
)
def test_a_field_is_still_found_under_the_chosen_structure(kind, params):
    s, u, s_next = _window(kind=kind, params=params, lag_s=0.2, friction=(0.96, 0.92), seed=10)
    est = fit_trajectory(s, u, s_next, DT)
    assert est.selected.kind is kind


def test_the_structure_options_are_validated():
    with pytest.raises(ConfigError, match="lag_s"):
        TrajectoryOptions(lag_s=(0.0, -0.1))
    with pytest.raises(ConfigError, match="lag_s"):
        TrajectoryOptions(lag_s=())
    with pytest.raises(ConfigError, match="structure_penalty"):
        TrajectoryOptions(structure_penalty=-1.0)
    with pytest.raises(ConfigError, match="min_field_m_s2"):
        TrajectoryOptions(min_field_m_s2=5.0)
    with pytest.raises(ValueError, match="ar3"):
        TrajectoryOptions(noise_model="ar3")
    assert TrajectoryOptions(noise_model="white").noise_model is NoiseModel.WHITE


def test_structure_every_keeps_the_previous_structure_between_its_updates():
    s, u, s_next = _window(lag_s=0.3, seed=4)
    opts = TrajectoryOptions(structure_every=3)
    first = fit_trajectory(s[:-20], u[:-20], s_next[:-20], DT, options=opts)
    assert first.meta["structures"] == len(candidate_structures(opts))
    second = fit_trajectory(s, u, s_next, DT, options=opts, previous=first)
    assert second.update_index == 1 and second.meta["structures"] == 1
    assert second.structure == first.structure
    with pytest.raises(ConfigError, match="structure_every"):
        TrajectoryOptions(structure_every=0)


def test_neighbour_structures_are_one_step_along_each_axis():
    grid = candidate_structures(TrajectoryOptions())  # iso, diag x lags 0, .1, .2, .3, .5
    iso, dia = Kinematics.ISOTROPIC, Kinematics.DIAGONAL
    near = [(iso, 0.1), (iso, 0.2), (iso, 0.3), (dia, 0.2)]
    assert neighbour_structures(grid, (iso, 0.2)) == near
    assert neighbour_structures(grid, (dia, 0.0)) == [(iso, 0.0), (dia, 0.0), (dia, 0.1)]
    assert neighbour_structures(grid, (dia, 0.5)) == [(iso, 0.5), (dia, 0.3), (dia, 0.5)]


def test_local_search_climbs_to_the_lag_from_a_far_start():
    """From the simplest structure, the local search reaches the window's lag in a few updates
    of the same window (one lag step per update), and then compares 3-4 structures, not 10."""
    s, u, s_next = _window(lag_s=0.3, seed=4)
    full = fit_trajectory(s, u, s_next, DT)
    opts = TrajectoryOptions(structure_search="local")
    assert opts.structure_search is StructureSearch.LOCAL
    assert full.structure == (Kinematics.ISOTROPIC, 0.3)
    first = fit_trajectory(s, u, s_next, DT, options=opts)
    assert first.meta["structures"] == len(candidate_structures(opts))  # the first: all
    no_lag = TrajectoryOptions(kinematics="isotropic", lag_s=(0.0,))
    est = fit_trajectory(s, u, s_next, DT, options=no_lag)  # a previous update at lag 0
    lags = []
    for _ in range(4):
        est = fit_trajectory(s, u, s_next, DT, options=opts, previous=est)
        assert est.meta["structures"] <= 4
        lags.append(est.structure[1])
    assert lags == [0.1, 0.2, 0.3, 0.3]
    with pytest.raises(ValueError, match="nearby"):
        TrajectoryOptions(structure_search="nearby")
