"""The Pilot's step contract (docs/architecture.md §3) with the real estimators and MPC."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from companion.errors import ShapeError
from companion.nav.config import ExplorationConfig, ModelKind, PilotConfig, StateEstimatorKind
from companion.nav.model import paper_matrices
from companion.nav.pilot import Phase, Pilot, command_is_valid


def _inline(cfg: PilotConfig) -> PilotConfig:
    """The step contract with the update computed and applied inside its step (d = 0)."""
    return cfg.replace(identification=replace(cfg.identification, apply_delay_steps=0))


def _drive(pilot, steps, seed=0, noise=0.0):
    """Drive a pilot against the true disturbance-free model; returns the records."""
    a, b = paper_matrices()
    rng = np.random.default_rng(seed)
    s = np.array([6.0, -4.0, 0.5, 0.0])
    records = []
    for _ in range(steps):
        u, rec = pilot.step(s + rng.normal(0, noise, 4) if noise else s)
        records.append(rec)
        s = a @ s + b @ u
    return records


def test_exploration_then_mpc_and_commands_always_in_the_box():
    cfg = _inline(PilotConfig(model=ModelKind.T, exploration=ExplorationConfig(steps=12)))
    pilot = Pilot(cfg, rng=np.random.default_rng(0))
    records = _drive(pilot, 60)
    phases = [r.phase for r in records]
    assert phases[:12] == [Phase.EXPLORATION] * 12
    assert phases[12:] == [Phase.MPC] * 48
    bound = np.asarray(cfg.mpc.input_bound)
    assert all(command_is_valid(r.command, bound) for r in records)
    assert all(r.mpc is None for r in records[:12]) and all(r.mpc for r in records[12:])


def test_re_estimation_every_five_steps_and_exact_model_on_clean_data():
    cfg = _inline(PilotConfig(model=ModelKind.T, state_estimator=StateEstimatorKind.NONE))
    pilot = Pilot(cfg, rng=np.random.default_rng(1))
    records = _drive(pilot, 40)
    steps = [r.step for r in records if r.identification is not None]
    assert steps and all(s % 5 == 0 for s in steps)
    assert steps[0] == 10  # min_samples=10 samples exist from step 10 on
    a, b = paper_matrices()
    np.testing.assert_allclose(pilot.a, a, atol=1e-9)
    np.testing.assert_allclose(pilot.b, b, atol=1e-9)


def test_known_model_never_identifies():
    pilot = Pilot(PilotConfig(model=ModelKind.K), rng=np.random.default_rng(2))
    records = _drive(pilot, 30)
    assert all(r.identification is None for r in records)
    assert records[-1].model_version == 1


def test_rejected_fit_keeps_the_previous_model():
    cfg = _inline(PilotConfig(model=ModelKind.T))
    pilot = Pilot(cfg, rng=np.random.default_rng(3))
    _drive(pilot, 30)
    version, a_before = pilot.model_version, pilot.a.copy()
    # A window of identical samples is rank deficient: the next fit must be refused.
    for _ in range(cfg.identification.window):
        pilot.window.append(np.ones(4), np.ones(2), np.ones(4))
    pilot.n = 35
    _u, rec = pilot.step(np.array([1.0, 1.0, 0.0, 0.0]))
    assert rec.identification is not None and not rec.identification.found
    assert pilot.model_version == version
    np.testing.assert_array_equal(pilot.a, a_before)


def test_kf_records_a_covariance_and_smooths():
    cfg = PilotConfig(model=ModelKind.K, state_estimator=StateEstimatorKind.KF)
    pilot = Pilot(cfg, rng=np.random.default_rng(4))
    records = _drive(pilot, 50, noise=0.1)
    cov = records[-1].covariance
    assert cov is not None and cov.shape == (4, 4)
    assert np.all(np.linalg.eigvalsh(cov) > 0)


@pytest.mark.parametrize("bad", [np.zeros(3), np.array([0.0, np.nan, 0.0, 0.0])])
def test_bad_observations_raise(bad):
    pilot = Pilot(PilotConfig(), rng=np.random.default_rng(0))
    with pytest.raises(ShapeError):
        pilot.step(bad)


def test_timings_are_recorded():
    pilot = Pilot(PilotConfig(model=ModelKind.TFDE), rng=np.random.default_rng(5))
    rec = _drive(pilot, 30)[-1]
    assert set(rec.timing_s) == {
        "estimate", "identify", "control", "total", "total_cpu", "disturbance_fit",
        "disturbance_fit_cpu", "fde", "identification_update", "update_wait",
    }  # fmt: skip
    assert rec.timing_s["total"] >= rec.timing_s["control"] >= 0


def test_heading_and_motors_come_together_or_not_at_all():
    pilot = Pilot(PilotConfig(model=ModelKind.T), rng=np.random.default_rng(5))
    obs = np.zeros(4)
    with pytest.raises(ShapeError, match="heading_rad and motors_pwm_us"):
        pilot.step(obs, heading_rad=0.1)
    with pytest.raises(ShapeError, match=r"motors_pwm_us \(4,\) together"):
        pilot.step(obs, heading_rad=0.1, motors_pwm_us=np.array([1500.0] * 3))
    with pytest.raises(ShapeError, match="must be finite"):
        pilot.step(obs, heading_rad=float("nan"), motors_pwm_us=np.full(4, 1500.0))


def test_the_window_keeps_each_steps_thrust_and_its_starting_heading():
    """Sample n is (s_n, u_n, s_{n+1}): the motors reported with o_{n+1} (their outputs over
    step n) and the heading reported with o_n."""
    from companion.nav.thrust import ThrusterSpec, body_force_n

    pilot = Pilot(PilotConfig(model=ModelKind.T), rng=np.random.default_rng(6))
    pwm = [np.array([1500.0 + 10 * n, 1500.0, 1600.0, 1400.0]) for n in range(4)]
    for n in range(4):
        pilot.step(np.full(4, 0.1 * n), heading_rad=0.2 * n, motors_pwm_us=pwm[n])
    pilot.step(np.full(4, 0.4))  # nothing reported: a sample without thrust
    force, heading = pilot.window.vehicle_arrays()
    assert heading[:3].tolist() == pytest.approx([0.0, 0.2, 0.4])
    for n in range(3):
        assert force[n] == pytest.approx(body_force_n(pwm[n + 1], ThrusterSpec()))
    assert np.all(np.isnan(force[3])) and np.isnan(heading[3])
