"""Closed-loop episodes in-process: the Pilot against the truth vehicle."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from companion.nav.config import ModelKind, PilotConfig, StateEstimatorKind
from companion.nav.model import DisturbanceKind
from simbridge.cli import main as simbridge_main
from simbridge.sim.episode import run_episode
from simbridge.sim.scenario import episode_streams, load_scenario

DISTURBED = ["constant", "hcurrent", "vcurrent", "swirl"]


def _run(name, model, *, seed=0, noise=0.0, estimator=StateEstimatorKind.NONE, **kw):
    spec = load_scenario(name)
    scenario = spec.resolve(episode_streams(seed), noise_std=noise)
    cfg = PilotConfig(model=model, state_estimator=estimator)
    return run_episode(scenario, cfg, seed=seed, **kw)


def _relative_errors(true: dict, estimated: dict) -> dict:
    out = {}
    for key, value in true.items():
        est = estimated[key]
        if key == "alpha":
            diff = math.remainder(est - value, 2 * math.pi)
            out[key] = abs(diff) / (2 * math.pi)
        else:
            out[key] = abs(est - value) / max(abs(value), 1e-9)
    return out


@pytest.mark.parametrize("name", DISTURBED)
def test_tfde_total_observation_reaches_detects_and_recovers(name):
    result = _run(name, ModelKind.TFDE)
    summary = result.summary()
    assert summary["reached"], summary
    assert summary["disturbance_detected"] == name
    errors = _relative_errors(summary["true_params"], summary["disturbance_params"])
    assert max(errors.values()) < 0.10, errors


@pytest.mark.parametrize("model", list(ModelKind))
def test_every_model_reaches_the_target_without_noise(model):
    assert _run("constant", model).reached


def test_same_seed_same_trajectory_and_commands():
    a = _run("swirl", ModelKind.TFDE, seed=3, noise=0.1, estimator=StateEstimatorKind.KF)
    b = _run("swirl", ModelKind.TFDE, seed=3, noise=0.1, estimator=StateEstimatorKind.KF)
    np.testing.assert_array_equal(a.states, b.states)
    np.testing.assert_array_equal(a.commands, b.commands)
    c = _run("swirl", ModelKind.TFDE, seed=4, noise=0.1, estimator=StateEstimatorKind.KF)
    assert not np.array_equal(a.observations[:5], c.observations[:5])


def test_common_random_numbers_across_models():
    k = _run("hcurrent", ModelKind.K, seed=5, noise=0.1)
    t = _run("hcurrent", ModelKind.T, seed=5, noise=0.1)
    assert k.scenario == t.scenario
    # Exploration controls and observation noise are the same draws for every model.
    e = PilotConfig().exploration.steps
    np.testing.assert_array_equal(k.commands[:e], t.commands[:e])
    np.testing.assert_array_equal(k.observations[:e], t.observations[:e])


def test_known_model_reports_no_detection_and_no_model_error():
    s = _run("none", ModelKind.K).summary()
    assert s["disturbance_detected"] is None and s["model_error"] is None
    assert s["true_disturbance"] == DisturbanceKind.NONE.value


def test_burn_in_is_not_counted():
    plain = _run("constant", ModelKind.TFDE, seed=1)
    burned = _run("constant", ModelKind.TFDE, seed=1, burn_in_steps=100)
    assert burned.reached
    np.testing.assert_array_equal(burned.states[0], plain.states[0])
    assert burned.steps < plain.steps  # no exploration inside the counted episode


def test_cli_episode_json_has_the_issue_keys(capsys):
    code = simbridge_main(
        [
            "episode",
            "--scenario",
            "swirl",
            "--model",
            "TFDE",
            "--observation",
            "partial",
            "--state-estimator",
            "kf",
            "--seed",
            "2",
            "--json",
        ]
    )
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    for key in (
        "reached",
        "steps",
        "cost",
        "disturbance_detected",
        "disturbance_params",
        "model_error",
        "mpc_solve_us",
        "fallbacks",
        "deadline_misses",
    ):
        assert key in out
    assert set(out["mpc_solve_us"]) >= {"p50", "p99"}
    assert out["observation_noise_std"] == 0.1


def test_cli_episode_readable_and_errors(capsys, tmp_path):
    assert simbridge_main(["episode", "--scenario", "constant", "--model", "K"]) == 0
    assert "reached the target" in capsys.readouterr().out
    bad = tmp_path / "bad.yaml"
    bad.write_text("disturbance: {type: swirl, q: 1}\n")
    assert simbridge_main(["episode", "--scenario", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "disturbance.q: unknown key" in err and str(bad) in err


def test_episode_reports_time_to_identification_and_velocity_violations():
    """identified_step: the step from which the family in use is the true one to the end;
    the MPC steps and, of those, the ones whose true velocity left the bound."""
    ep = _run("swirl", ModelKind.TFDE, keep_records=True)
    assert ep.disturbance_detected == "swirl"
    kinds = [None if r.disturbance is None else r.disturbance.kind for r in ep.records]
    n0 = ep.identified_step
    assert n0 is not None and 0 < n0 < ep.steps
    assert all(k is DisturbanceKind.SWIRL for k in kinds[n0:])
    assert kinds[n0 - 1] is not DisturbanceKind.SWIRL
    assert ep.mpc_steps == sum(r.phase == "mpc" for r in ep.records)
    assert 0 <= ep.velocity_violation_steps <= ep.mpc_steps
    assert _run("swirl", ModelKind.K).identified_step is None
    assert _run("none", ModelKind.TFDE).identified_step is None


def test_row_buffer_grows_and_reads_like_the_list_it_replaces():
    from simbridge.sim.episode import RowBuffer

    rows = [np.arange(4.0) + k for k in range(200)]  # past two doublings of 64
    buf = RowBuffer(4, rows[:1])
    for r in rows[1:]:
        buf.append(r)
    assert len(buf) == 200 and bool(buf)
    np.testing.assert_array_equal(np.array(buf), np.array(rows))
    np.testing.assert_array_equal(buf[-1], rows[-1])
    np.testing.assert_array_equal(buf[5:7], np.array(rows[5:7]))
    assert [list(r) for r in buf][3] == list(rows[3])
    assert len(RowBuffer(2)) == 0 and not RowBuffer(2)


# --------------------------------------------------------------------------- simbridge-only


def _scenario(data, seed=0, noise=0.0):
    from simbridge.sim.scenario import parse_scenario

    return parse_scenario(data, source="test").resolve(episode_streams(seed), noise_std=noise)


STRONG_CONSTANT = {
    "disturbance": {"type": "constant", "k": 1.8, "alpha": 0.3},
    "initial_state": [-9.0, -6.0, 0.0, 0.0],
}


def test_oracle_gets_the_true_field_in_its_prediction_and_keeps_its_velocity():
    """K+D: model K with the true field in the MPC prediction cuts K's true-velocity
    violations under a field close to the actuator limit."""
    from simbridge.sim.truth import TruthAccess

    scenario = _scenario(STRONG_CONSTANT)
    cfg = PilotConfig(model=ModelKind.K, state_estimator=StateEstimatorKind.NONE)
    k = run_episode(scenario, cfg, seed=0)
    oracle = run_episode(
        scenario, cfg, seed=0, truth=TruthAccess(field_in_prediction=True), keep_records=True
    )
    assert k.reached and oracle.reached
    assert k.velocity_violation_steps >= 10
    assert oracle.velocity_violation_steps * 10 <= k.velocity_violation_steps
    field = oracle.records[-1].disturbance
    assert field.kind is DisturbanceKind.CONSTANT and field.params == pytest.approx((1.8, 0.3))
    assert oracle.disturbance_detected is None and oracle.model_error is None  # still model K


def test_truth_is_refused_to_an_estimating_model_and_bad_burn_in_source():
    from simbridge.errors import SimbridgeError
    from simbridge.sim.truth import TruthAccess

    scenario = _scenario(STRONG_CONSTANT)
    cfg = PilotConfig(model=ModelKind.TFDE, state_estimator=StateEstimatorKind.NONE)
    with pytest.raises(SimbridgeError, match="known model K only"):
        run_episode(scenario, cfg, seed=0, truth=TruthAccess(field_in_prediction=True))
    with pytest.raises(SimbridgeError, match="burn_in_source: expected one of pilot, raw"):
        run_episode(scenario, cfg, seed=0, burn_in_steps=5, burn_in_source="filtered")


def test_kf_covariance_on_the_true_a():
    """kf_covariance: the KF's P follows the TRUE A, whatever model the state follows."""
    from companion.nav.model import paper_matrices
    from simbridge.sim.truth import TruthAccess, make_pilot

    scenario = _scenario(STRONG_CONSTANT, noise=0.1)
    cfg = PilotConfig(model=ModelKind.T, state_estimator=StateEstimatorKind.KF)
    rng = np.random.default_rng(0)
    plain = make_pilot(cfg, scenario, TruthAccess(), rng=rng)
    assert plain.kf.covariance_a is None
    pilot = make_pilot(cfg, scenario, TruthAccess(kf_covariance_true_a=True), rng=rng)
    a_true, _ = paper_matrices(scenario.dt_s, scenario.friction_per_s)
    np.testing.assert_array_equal(pilot.kf.covariance_a, a_true)
    ep = run_episode(
        scenario, cfg, seed=0, burn_in_steps=100, truth=TruthAccess(kf_covariance_true_a=True)
    )
    assert ep.reached


def test_raw_burn_in_fills_the_window_with_observations_and_runs_no_filter():
    """burn_in_source=raw (the authors' experiment.py): the burn-in's samples are raw
    observations, no KF step and no identification until the counted episode."""
    from simbridge.sim.episode import _raw_burn_in
    from simbridge.sim.physics import TruthVehicle
    from simbridge.sim.truth import TruthAccess, make_pilot

    scenario = _scenario(STRONG_CONSTANT, noise=0.1)
    cfg = PilotConfig(model=ModelKind.TFDE, state_estimator=StateEstimatorKind.KF)
    streams = episode_streams(0)
    vehicle = TruthVehicle(scenario, noise_rng=streams.noise)
    pilot = make_pilot(cfg, scenario, TruthAccess(), rng=streams.exploration)
    _raw_burn_in(pilot, vehicle, 40, lambda x: np.asarray(x, dtype=float))
    s, u, s_next = pilot.window.arrays()
    assert s.shape == (40, 4) and np.all(np.abs(u) <= 2.0)
    np.testing.assert_array_equal(s[1:], s_next[:-1])  # one chain of observations
    assert np.max(np.abs(s_next[-1] - vehicle.state)) > 0  # noisy: observations, not states
    assert pilot.started_updates == 0 and pilot.kf.x is None and pilot.a is None
    # the first model comes from the counted episode's first update: applied at once (d = 0)
    from dataclasses import replace

    cfg = cfg.replace(identification=replace(cfg.identification, apply_delay_steps=0))
    raw = run_episode(scenario, cfg, seed=0, burn_in_steps=100, burn_in_source="raw")
    piloted = run_episode(scenario, cfg, seed=0, burn_in_steps=100)
    assert raw.reached and piloted.reached
    assert raw.exploration_steps == 0 and raw.mpc_cost == pytest.approx(raw.cost)
    assert raw.update_counters["started_updates"] < piloted.update_counters["started_updates"]


def test_mpc_cost_and_position_excursions():
    ep = _run("constant", ModelKind.T)
    assert ep.exploration_steps == 20
    assert ep.mpc_cost + ep.exploration_cost == pytest.approx(ep.cost)
    assert 0 <= ep.position_violation_steps <= ep.mpc_steps
    assert (ep.max_position_excess > 0) == (ep.position_violation_steps > 0)


# --------------------------------------------------------------------------- targets


def test_an_episode_flies_to_the_scenario_target_and_costs_relative_to_it(tmp_path, capsys):
    import yaml

    from companion.errors import ConfigError
    from simbridge.sim.physics import stage_cost
    from simbridge.sim.scenario import parse_scenario

    data = {
        "disturbance": {"type": "constant", "k": 0.5, "alpha": 1.0},
        "initial_state": [-6.0, 6.0, 0.0, 0.0],
        "target": [7.0, -5.0],
    }
    scenario = parse_scenario(data, source="t.yaml").resolve(episode_streams(3))
    result = run_episode(scenario, PilotConfig(model=ModelKind.TFDE), seed=3)
    assert result.reached and not result.failed
    end = result.states[-1]
    assert np.hypot(end[0] - 7.0, end[1] - -5.0) < 1.0
    ref = np.array([7.0, -5.0, 0.0, 0.0])
    cost = sum(
        stage_cost(s, u, ref) for s, u in zip(result.states[1:], result.commands, strict=True)
    )
    assert result.cost == pytest.approx(cost, rel=1e-12)
    assert result.summary()["target"] == [7.0, -5.0]

    outside = parse_scenario({**data, "target": [12.0, 0.0]}, source="t.yaml")
    with pytest.raises(ConfigError, match=r"goal \(north 12 m, east 0 m\) is outside"):
        run_episode(outside.resolve(episode_streams(0)), PilotConfig(), seed=0)

    path = tmp_path / "target.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    assert simbridge_main(["episode", "--scenario", str(path), "--seed", "3", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["target"] == [7.0, -5.0] and summary["reached"]


def test_until_decides_when_an_episode_ends():
    from simbridge.sim.episode import EpisodeStepper, Until
    from simbridge.sim.scenario import parse_scenario

    spec = parse_scenario(
        {
            "disturbance": {"type": "none"},
            "initial_state": [0.5, 0.0, 0.0, 0.0],
            "episode": {"max_steps": 3},
        },
        source="u.yaml",
    )
    scenario = spec.resolve(episode_streams(0))

    def stepper(until):
        return EpisodeStepper(scenario, noise_rng=np.random.default_rng(0), until=until)

    reached = stepper(Until.REACHED)
    reached.advance(np.zeros(2))  # starts inside the reach radius
    assert reached.done and reached.end_reason == "reached"
    mission = stepper(Until.MISSION)
    mission.advance(np.zeros(2))
    assert not mission.done and mission.reached  # reaching the target does not end a mission
    mission.complete_mission()
    assert mission.done and mission.end_reason == "mission_complete"
    capped = stepper(Until.MISSION)
    for _ in range(3):
        capped.advance(np.zeros(2))
    assert capped.end_reason == "step_cap"
    never = stepper(Until.NEVER)
    for _ in range(10):  # past the step cap
        never.advance(np.full(2, 2.0))
    assert not never.done and never.end_reason is None


def test_the_pilot_steps_at_the_scenarios_period(monkeypatch):
    """A scenario with ``dynamics.dt: 0.2``: the Pilot's dt_s is 0.2 whatever the config says
    (one Pilot step per plant step), as its goal is the scenario's target."""
    import dataclasses

    import simbridge.sim.episode as episode

    seen = []
    real = episode.make_pilot

    def spy(config, scenario, truth, **kw):
        seen.append(config)
        return real(config, scenario, truth, **kw)

    monkeypatch.setattr(episode, "make_pilot", spy)
    base = load_scenario("swirl").resolve(episode_streams(0))
    scenario = dataclasses.replace(base, dt_s=0.2, target_ne_m=(1.0, -1.0))
    run_episode(scenario, PilotConfig(model=ModelKind.T), seed=0)
    assert seen[0].dt_s == 0.2 and seen[0].navigation.goal == (1.0, -1.0)


def test_the_box_excess_is_the_papers_with_its_box_and_follows_a_shifted_area():
    from simbridge.sim.episode import PAPER_BOX, STATE_BOX, box_excess

    rng = np.random.default_rng(5)
    for s in rng.uniform(-14.0, 14.0, size=(200, 4)):
        assert box_excess(s, *PAPER_BOX) == float(np.max(np.abs(s) - STATE_BOX))
    area = (np.array([0.0, 0.0]), np.array([30.0, 30.0]), np.array([2.0, 2.0]))
    assert box_excess(np.array([27.0, 26.0, 0.0, 0.0]), *area) < 0  # inside the area
    assert box_excess(np.array([-1.0, 5.0, 0.0, 0.0]), *area) == 1.0
    assert box_excess(np.array([5.0, 5.0, 0.0, -2.5]), *area) == 0.5


def test_an_episode_in_a_shifted_area_counts_no_box_violation_inside_it():
    """The audit's case: area north/east [0, 30], target (20, 20), start (27, 26): the state
    never leaves the area, and no step is counted outside the box."""
    import dataclasses

    from companion.nav.config import load_mapping

    cfg = load_mapping(PilotConfig, {
        "model": "T", "navigation": {"area": {"north": [0, 30], "east": [0, 30]}, "goal": [20, 20]},
    }, source="test")  # fmt: skip
    base = load_scenario("constant").resolve(episode_streams(1))
    scenario = dataclasses.replace(
        base, initial_state=(27.0, 26.0, 0.0, 0.0), target_ne_m=(20.0, 20.0)
    )
    from simbridge.sim.episode import PAPER_BOX, box_excess

    result = run_episode(scenario, cfg, seed=1)
    states = np.asarray(result.states)
    inside = np.all((states[:, :2] >= 0) & (states[:, :2] <= 30))
    assert result.reached and inside and result.position_violation_steps == 0
    area_box = (np.zeros(2), np.full(2, 30.0), np.full(2, 2.0))
    counted = sum(box_excess(s, *area_box) > 0 for s in states[1:])  # speeds above 2 m/s only
    assert result.box_violation_steps == counted
    assert sum(box_excess(s, *PAPER_BOX) > 0 for s in states[1:]) > counted  # the old count
