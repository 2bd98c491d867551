"""``companion warm-up`` and the companion's first run on a cold kernel cache."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from companion import cli
from companion.nav import filters

ROOT = Path(__file__).resolve().parents[1]


def _env(cache_dir: Path) -> dict[str, str]:
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env["NUMBA_CACHE_DIR"] = str(cache_dir)  # numba's user-provided locator wins: a cold cache
    return env


def test_warm_up_on_a_cold_cache_says_it_compiles(monkeypatch, capsys):
    states = iter([False, True])  # cold before, warm after
    monkeypatch.setattr(filters, "cache_is_warm", lambda: next(states))
    monkeypatch.setattr(filters, "warm_up", lambda: 12.5)
    assert cli.main(["warm-up"]) == 0
    out = capsys.readouterr()
    assert "compiling" in out.err and "numba kernels" in out.err
    assert "compiled" in out.out and "12.5 s" in out.out


def test_warm_up_on_a_warm_cache_only_loads(monkeypatch, capsys):
    monkeypatch.setattr(filters, "cache_is_warm", lambda: True)
    monkeypatch.setattr(filters, "warm_up", lambda: 0.4)
    assert cli.main(["warm-up", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["compiled"] is False and result["cache_warm"] is True
    assert set(result["kernels"]) >= {"refine_grid", "levenberg_marquardt"}


def test_warm_up_fails_when_the_cache_stays_cold(monkeypatch, capsys):
    monkeypatch.setattr(filters, "cache_is_warm", lambda: False)
    monkeypatch.setattr(filters, "warm_up", lambda: 1.0)
    assert cli.main(["warm-up"]) == 1
    assert "NUMBA_CACHE_DIR" in capsys.readouterr().out


def test_the_flag_only_invocation_still_parses():
    """``companion --udp ...`` stays as it was: the subcommands are words before any flag."""
    args = cli.build_parser().parse_args(["--udp", "127.0.0.1:14550", "--lockstep"])
    assert args.udp == "127.0.0.1:14550" and args.lockstep
    with pytest.raises(SystemExit):
        cli.build_parser().parse_args(["warm-up"])  # only main() knows the subcommand


@pytest.mark.e2e
def test_a_cold_lockstep_companion_does_the_handshake_while_compiling_and_arms_after(tmp_path):
    """A real lockstep companion on an empty cache, against simbridge's ideal vehicle (whose 1 s
    setpoint failsafe runs on the wall clock once it is armed in GUIDED): the compile line
    first; "listening" and the handshake up to arming (GUIDED set) while the kernels compile;
    the hold said; arming and control once they are ready; the episode reached with no
    failsafe.  ``companion warm-up`` afterwards finds them in the cache.  (The suite's one cold
    compile: some 30 s on the 2-core machine.  Real time's updates deferred meanwhile:
    tests/nav/test_kernels.py.)"""
    from simbridge.vehicle.cli import free_udp_port

    cache = tmp_path / "numba-cache"
    clog, vlog = tmp_path / "companion.log", tmp_path / "vehicle.log"
    port = free_udp_port()
    env = _env(cache)
    with open(clog, "wb") as cout, open(vlog, "wb") as vout:
        comp = subprocess.Popen(
            [sys.executable, "-m", "companion.cli", "--udp", f"127.0.0.1:{port}", "--no-log",
             "--lockstep", "--setpoint", "accel", "--seed", "0",
             "--summary-json", str(tmp_path / "c.json")],
            stdout=cout, stderr=subprocess.STDOUT, env=env, cwd=tmp_path,
        )  # fmt: skip
        veh = subprocess.Popen(
            [sys.executable, "-m", "simbridge.cli", "run", "--lockstep", "--autopilot", "ideal",
             "--seed", "0", "--out", f"udpout:127.0.0.1:{port}", "--no-log",
             "--summary-json", str(tmp_path / "v.json")],
            stdout=vout, stderr=subprocess.STDOUT, env=env, cwd=tmp_path,
        )  # fmt: skip
    try:
        assert veh.wait(300) == 0, vlog.read_text() + clog.read_text()
    finally:
        for proc in (veh, comp):
            if proc.poll() is None:
                proc.terminate()
            proc.wait(30)
    lines = clog.read_text().splitlines()

    def first(text: str) -> int:
        found = [i for i, line in enumerate(lines) if text in line]
        assert found, (text, lines)
        return found[0]

    compiling = [line for line in lines if "companion: compiling" in line]
    assert len(compiling) == 1 and "once" in compiling[0] and "about" in compiling[0], lines
    ready = first("kernels compiled and loaded")
    assert first("companion: listening") < ready  # it listened while the kernels compiled
    assert first("vehicle says: mode GUIDED") < ready  # and did the handshake up to arming
    assert first("lockstep: handshake done up to arming") < ready  # and said it waits
    assert ready < first("handshake done: GUIDED and armed, control starts")
    v = json.loads((tmp_path / "v.json").read_text())
    assert v["reached"] and v["failsafes"] == 0, v["failsafe_counts"]
    summary = json.loads((tmp_path / "c.json").read_text())
    k = summary["kernels"]
    assert k["cold_cache"] is True and k["error"] is None and k["waited_s"] > 0.0
    assert summary["updates_deferred_compiling"] == 0 and summary["steps"] == v["steps"]
    done = subprocess.run(
        [sys.executable, "-m", "companion.cli", "warm-up", "--json"],
        capture_output=True, text=True, env=_env(cache), cwd=tmp_path, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    assert result["compiled"] is False and result["cache_warm"] is True
    assert result["cache_dir"].startswith(str(cache))
