"""`simbridge bench --json` prints the issue's keys (figures themselves are not asserted)."""

from __future__ import annotations

import json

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
