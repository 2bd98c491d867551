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
