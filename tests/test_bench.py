"""`simbridge bench --json` prints the issue's keys (figures themselves are not asserted)."""

from __future__ import annotations

import json

import pytest

from simbridge.cli import main as simbridge_main


def test_bench_json_keys(capsys):
    assert simbridge_main(["bench", "--json", "--seeds", "1", "--slsqp-every", "40"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("mpc_step_us", "slsqp_step_us", "reference_step_us"):
        assert set(out[key]) >= {"p50", "p99"}
    assert out["speedup_vs_slsqp"] > 0
    assert set(out["pilot_step_us"]) == {"K", "TFDE"}
    assert set(out["pilot_step_us"]["TFDE"]) >= {"p50", "p99"}
    assert set(out["fde_update_ms"]) >= {"p50", "p99"}
    assert set(out["identification_update_ms"]) >= {"p50", "p99"}
    assert set(out["pilot_step_cpu_us"]) == {"K", "TFDE"}
    assert out["executor"] == "thread"  # the companion's default worker
    assert out["versions"]["piqp"] and out["machine"]["cpus"]
    assert out["reference_max_abs_u0_diff"] < 1e-5


def test_bench_loop_json_has_the_step_breakdown(capsys):
    """One real lockstep pair over UDP loopback: steps/s and where a step goes."""
    assert simbridge_main(["bench-loop", "--json", "--seeds", "1"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["episodes"] == 1 and out["steps"] == out["runs"][0]["steps"] > 0
    assert out["deadline_misses"] == 0 and out["executor"] == "thread"
    assert out["step_us"] == pytest.approx(1e6 / out["steps_per_s"])
    assert 0 < out["mpc_solve_us_p50_median"] < out["pilot_step_us_p50_median"]
    assert out["pilot_step_us_p50_median"] < out["answer_latency_us_p50_median"]
    assert out["solve_bound_steps_per_s"] == 1e6 / out["mpc_solve_us_p50_median"]
    assert out["update_wait_us_per_step"] >= 0.0
