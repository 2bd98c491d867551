"""The BlueROV2 plant wired into episodes: both autopilots reach, sensors feed the estimate."""

from __future__ import annotations

import numpy as np
import pytest

from companion.nav.config import load_pilot_config
from simbridge.sim.episode import run_episode
from simbridge.sim.plants.truth import BlueROV2Truth, make_truth
from simbridge.sim.scenario import episode_streams, parse_scenario

DATA = {
    "disturbance": {"type": "constant", "k": 0.2, "alpha": 1.0},
    "initial_state": [3.0, -2.0, 0.0, 0.0],
    "plant": {"model": "bluerov2", "turbulence": {"intensity": 0.05, "time_constant": 5.0}},
    "observation": {"noise_std": 0.1},
    "episode": {"reach_radius": 0.5, "max_steps": 300},
}


def _scenario(noise: float | None = None, **extra):
    return parse_scenario({**DATA, **extra}, source="rov").resolve(
        episode_streams(0), noise_std=noise
    )


@pytest.mark.parametrize("autopilot", ["ideal", "ardusub"])
def test_a_short_bluerov2_episode_reaches(autopilot):
    result = run_episode(_scenario(), load_pilot_config(None), seed=0, autopilot=autopilot)
    assert result.reached and not result.failed
    # the observations are the vehicle's fused estimate: close to, but not, the truth
    err = np.abs(result.observations[:, :2] - result.states[:-1, :2])
    assert 0 < err.max() < 1.5


def test_total_observation_on_bluerov2_is_the_exact_state():
    s = _scenario(noise=0.0)
    truth = make_truth(s, noise_rng=np.random.default_rng(0), plant_rng=np.random.default_rng(1))
    assert isinstance(truth, BlueROV2Truth) and truth.sensors is None
    truth.step(np.array([1.0, 0.0]))
    np.testing.assert_array_equal(truth.observe(), truth.state)
    assert truth.last_field.shape == (2,)  # the water velocity, m/s


def test_the_ideal_bluerov2_holds_its_heading():
    truth = make_truth(
        _scenario(noise=0.0),
        noise_rng=np.random.default_rng(0),
        plant_rng=np.random.default_rng(1),
    )
    for _ in range(100):
        truth.step(np.array([0.5, 0.5]))
    # a PD with no integrator: the Munk moment (X_ud - Y_vd) u_r v_r leaves a few degrees
    assert abs(truth.psi_rad) < 0.1


def test_plant_paper_with_default_knobs_is_the_paper_plant_bit_for_bit():
    base = {
        "disturbance": {"type": "swirl", "k": 1.2, "x0": 2.0, "y0": -3.0},
        "initial_state": [5.0, 4.0, 0.0, 0.0],
        "observation": {"noise_std": 0.1},
        "episode": {"max_steps": 60},
    }
    config = load_pilot_config(None)

    def run(**extra):
        sc = parse_scenario({**base, **extra}, source="p").resolve(episode_streams(3))
        return run_episode(sc, config, seed=3)

    plain, paper = run(), run(plant="paper")
    np.testing.assert_array_equal(plain.states, paper.states)
    knobs = run(plant={"model": "paper", "drag": [0.4, 0.8], "process_noise_std": 0.05})
    assert not np.array_equal(plain.states, knobs.states)
    np.testing.assert_array_equal(knobs.states[0], plain.states[0])


def test_the_step_mean_thrust_balances_the_drag_at_a_steady_speed():
    # still water, heading 1 rad, the ideal autopilot holding 0.3 m/s^2 north until the speed
    # settles: the thrust then does nothing but fight the drag, per body axis
    # (X_u + X_uu |u|) u and (Y_v + Y_vv |v|) v, rotated back to NED (R(psi), not R(psi)^T)
    from simbridge.sim.plants.bluerov2 import rotation_2d

    s = _scenario(
        noise=0.0, disturbance={"type": "none"}, plant={"model": "bluerov2", "heading": 1.0}
    )
    truth = make_truth(s, noise_rng=np.random.default_rng(0), plant_rng=np.random.default_rng(1))
    np.testing.assert_array_equal(truth.last_thrust_ned_n, np.zeros(2))
    for _ in range(300):
        truth.step(np.array([0.3, 0.0]))
    p, psi = truth.params, truth.psi_rad
    u, v = rotation_2d(psi).T @ truth.state[2:]
    drag_body = [
        (p.x_u_n_s_m + p.x_uu_n_s2_m2 * abs(u)) * u,
        (p.y_v_n_s_m + p.y_vv_n_s2_m2 * abs(v)) * v,
    ]
    assert truth.state[2] > 0.1 and abs(psi - 1.0) < 0.1  # steady, with a sway component
    np.testing.assert_allclose(
        truth.last_thrust_ned_n, rotation_2d(psi) @ drag_body, rtol=0.01, atol=0.05
    )
    truth.reset()
    np.testing.assert_array_equal(truth.last_thrust_ned_n, np.zeros(2))
