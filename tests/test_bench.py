"""`simbridge bench --json` prints the issue's keys (figures themselves are not asserted)."""

from __future__ import annotations

import json
from pathlib import Path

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
    """One real lockstep pair over UDP loopback: steps/s and where a step goes; with
    ``--baseline-k`` a second pair runs model K on the same seed, for the ratio to K's step."""
    assert simbridge_main(["bench-loop", "--json", "--seeds", "1", "--baseline-k"]) == 0
    out = json.loads(capsys.readouterr().out)
    k = out["baseline_k"]
    assert k["steps"] == k["runs"][0]["steps"] > 0 and k["runs"][0]["seed"] == 0
    assert k["runs"][0]["update_wait_s_total"] == 0.0  # K runs no identification
    assert out["step_over_k_step"] == pytest.approx(out["step_us"] / k["step_us"])
    assert out["step_over_pilot_p50"] == pytest.approx(
        out["step_us"] / out["pilot_step_us_p50_median"]
    )
    assert out["episodes"] == 1 and out["steps"] == out["runs"][0]["steps"] > 0
    # counted, not required to be 0: a step over the 50 ms budget is a machine's speed (12 of
    # 96 steps under qemu's emulated Cortex-A72, .ci/portability.sh aarch64), not a bug
    assert 0 <= out["deadline_misses"] <= out["steps"] and out["executor"] == "thread"
    assert out["step_us"] == pytest.approx(1e6 / out["steps_per_s"])
    assert 0 < out["mpc_solve_us_p50_median"] < out["pilot_step_us_p50_median"]
    assert out["pilot_step_us_p50_median"] < out["answer_latency_us_p50_median"]
    assert out["solve_bound_steps_per_s"] == 1e6 / out["mpc_solve_us_p50_median"]
    assert out["update_wait_us_per_step"] >= 0.0


def test_bench_loop_baseline_k_config_errors_name_the_file(tmp_path):
    from companion.errors import ConfigError
    from simbridge.errors import SimbridgeError
    from simbridge.vehicle.cli import _k_config

    with pytest.raises(ConfigError, match="missing.yaml: cannot read"):  # read_yaml's own
        _k_config(str(tmp_path / "missing.yaml"), tmp_path)
    listed = tmp_path / "list.yaml"
    listed.write_text("- model\n- TFDE\n")
    with pytest.raises(SimbridgeError, match="list.yaml: expected a mapping, got list"):
        _k_config(str(listed), tmp_path)
    own = tmp_path / "own.yaml"
    own.write_text("model: TFDE\nmpc: {horizon: 12}\n")
    import yaml

    data = yaml.safe_load(Path(_k_config(str(own), tmp_path)).read_text())
    assert data == {"model": "K", "mpc": {"horizon": 12}}
