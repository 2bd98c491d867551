"""End to end on the BlueROV2 plant: ``simbridge run --lockstep`` with a bluerov2 scenario
(water velocity, turbulence, fused sensors) against ``companion --udp`` equals
``run_episode(..., wire_float32=True, autopilot="ardusub")`` bit for bit (float32 wire)."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

from simbridge.vehicle.cli import free_udp_port

pytestmark = pytest.mark.e2e

SCENARIO = """disturbance: {type: swirl, k: 0.3, x0: 2.0, y0: -3.0}
initial_state: [4.0, 3.0, 0.0, 0.0]
plant: {model: bluerov2, turbulence: {intensity: 0.05, time_constant: 5.0}}
sensors: {fix: {noise_std: 0.3, latency_s: 0.5}}
observation: {noise_std: 0.1}
episode: {reach_radius: 0.5, max_steps: 400}
"""


def test_bluerov2_lockstep_equals_the_in_process_ardusub_episode(procs, tmp_path):
    from companion.nav.config import load_pilot_config
    from simbridge.sim.episode import run_episode
    from simbridge.sim.scenario import episode_streams, load_scenario

    path = tmp_path / "rov.yaml"
    path.write_text(SCENARIO, encoding="utf-8")
    port = free_udp_port()
    comp = procs.start(
        "companion", "--udp", f"127.0.0.1:{port}", "--seed", "0", "--lockstep",
        "--log-dir", str(tmp_path / "logs"), "--summary-json", "c.json",
    )  # fmt: skip
    veh = procs.start(
        "simbridge", "run", "--scenario", str(path), "--seed", "0", "--lockstep",
        "--out", f"udpout:127.0.0.1:{port}", "--no-log", "--summary-json", "v.json",
    )  # fmt: skip
    try:
        assert veh.wait(90) == 0
    except subprocess.TimeoutExpired:
        raise AssertionError(f"vehicle still running\n{procs.text()}") from None
    assert procs.stop(comp) == 0
    v = json.loads((tmp_path / "v.json").read_text())
    sc = load_scenario(str(path)).resolve(episode_streams(0))
    ref = run_episode(sc, load_pilot_config(None), seed=0, wire_float32=True, autopilot="ardusub")
    assert ref.reached and v["reached"] and v["steps"] == ref.steps
    np.testing.assert_array_equal(np.array(v["states"]), ref.states)
    assert v["failsafes"] == 0
    # the thrusters' field selection ran on what the vehicle reported: its heading and motors
    # came with every observation, o_0's included (asked during the handshake)
    c = json.loads((tmp_path / "c.json").read_text())
    assert c["vehicle_reports"] == c["steps"] == ref.steps
