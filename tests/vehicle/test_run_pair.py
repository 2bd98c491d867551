"""simbridge.vehicle.cli.run_pair (what ``simbridge demo`` and ``bench-loop`` run): the
companion and the vehicle as real processes on loopback, and what a user sees when one fails."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from simbridge.errors import SimbridgeError
from simbridge.vehicle.cli import run_pair


def test_a_target_with_a_negative_north_reaches_the_companion(tmp_path: Path):
    """The goal goes over as ``--goal=N,E``: after a separate ``--goal``, "-3.0,2.0" would read
    as a flag and the companion would refuse its command line."""
    scenario = tmp_path / "negative-north.yaml"
    scenario.write_text(
        "disturbance: {type: none}\ninitial_state: [5.0, 5.0, 0.0, 0.0]\ntarget: [-3.0, 2.0]\n",
        encoding="utf-8",
    )
    res = run_pair(scenario=str(scenario), seed=0, workdir=tmp_path / "run", timeout_s=120.0)
    assert res["vehicle"]["reached"], Path(res["companion_log"]).read_text()
    assert res["companion"]["steps"] > 0
    # simbridge run says it, for the two-terminal loop where no one passes --goal
    assert "start the companion with --goal=-3.0,2.0" in Path(res["vehicle_log"]).read_text()


def test_a_companion_that_refuses_its_goal_ends_the_run_with_its_own_error(tmp_path: Path):
    """The wait ends when the companion exits (not at the timeout), and the error quotes the
    end of its output: the log's directory may be gone when the user reads it."""
    timeout_s = 120.0
    t0 = time.monotonic()
    with pytest.raises(SimbridgeError) as err:
        run_pair(
            scenario="default", seed=0, workdir=tmp_path / "run", timeout_s=timeout_s,
            extra_companion=["--goal=99,99"],  # outside the operating area: refused
        )  # fmt: skip
    waited = time.monotonic() - t0
    text = str(err.value)
    assert "the companion wrote no summary, exit 2" in text
    assert "--goal 99,99" in text and "outside" in text  # the companion's own line, quoted
    assert waited < timeout_s / 2  # it did not sit out the timeout


def test_a_config_that_does_not_load_is_refused_before_anything_starts(tmp_path: Path):
    from companion.errors import ConfigError

    bad = tmp_path / "bad.yaml"
    bad.write_text("model: 3\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"bad.yaml: model: expected one of"):
        run_pair(scenario="default", seed=0, workdir=tmp_path / "run", config=str(bad))
    assert not (tmp_path / "run" / "companion.log").exists()


def test_a_vehicle_that_refuses_its_arguments_is_the_one_reported(tmp_path: Path):
    """The companion, stopped by us while it waited, exits on SIGTERM without a summary; the
    vehicle, which failed by itself (exit 2), is the one the error names."""
    with pytest.raises(SimbridgeError, match=r"the vehicle wrote no summary, exit 2") as err:
        run_pair(
            scenario="default", seed=0, workdir=tmp_path / "run", timeout_s=120.0,
            extra_vehicle=["--autopilot", "nonsense"],
        )  # fmt: skip
    assert "--autopilot" in str(err.value)


def test_the_companion_steps_at_the_scenarios_period(tmp_path: Path):
    """A scenario stepping at 0.2 s: the companion is given dt_s 0.2 (a copy of its config),
    so it does not warn that the vehicle's position comes at another period than its own."""
    scenario = tmp_path / "slow.yaml"
    scenario.write_text(
        "disturbance: {type: none}\ninitial_state: [5.0, 5.0, 0.0, 0.0]\ndynamics: {dt: 0.2}\n",
        encoding="utf-8",
    )
    res = run_pair(scenario=str(scenario), seed=0, workdir=tmp_path / "run", timeout_s=120.0)
    log = Path(res["companion_log"]).read_text()
    assert res["companion"]["steps"] > 20
    assert "position comes every" not in log
    assert "dt_s: 0.2" in (tmp_path / "run" / "companion-period.yaml").read_text()


def test_an_episode_that_never_starts_is_an_error_at_the_timeout(tmp_path: Path):
    """A signed companion and an unsigned vehicle never shake hands: at the timeout the run
    is an error quoting both sides, not a summary of 0 steps."""
    key = tmp_path / "key"
    key.write_text("aa" * 32, encoding="utf-8")
    with pytest.raises(SimbridgeError, match=r"the episode did not end within 6 s") as err:
        run_pair(
            scenario="default", seed=0, workdir=tmp_path / "run", timeout_s=6.0,
            extra_companion=["--signing-key", str(key)],
        )  # fmt: skip
    assert "the companion's output" in str(err.value) and "the vehicle's" in str(err.value)
