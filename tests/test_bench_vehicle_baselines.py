"""ArduSub's own controllers as baselines: ``bench-hold``'s ``ardusub-poshold`` and
``bench-mission``'s ``ardusub-auto`` beside the companion (in-process, short runs)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from simbridge.bench_hold import HoldResult, hold_comparisons, hold_run
from simbridge.bench_mission import cross_track_m, mission_run
from simbridge.cli import main


def test_cross_track_is_the_distance_to_the_segment():
    a, b = np.array([0.0, 0.0]), np.array([10.0, 0.0])
    assert cross_track_m(np.array([5.0, 2.0]), a, b) == pytest.approx(2.0)
    assert cross_track_m(np.array([-3.0, 4.0]), a, b) == pytest.approx(5.0)  # before the start
    assert cross_track_m(np.array([13.0, -4.0]), a, b) == pytest.approx(5.0)  # past the end
    assert cross_track_m(np.array([1.0, 1.0]), a, a) == pytest.approx(np.sqrt(2.0))


def test_the_vehicles_own_auto_flies_the_mission_at_wpnav_speed():
    r = mission_run("none", "ardusub-auto", 0, observation="total")
    assert r.completed and r.items_reached == 3
    assert 0.5 < r.mean_speed_m_s <= 1.05  # WPNAV_SPEED 1 m/s (ArduSub/Parameters.h)
    assert r.cross_track_rms_m < 0.5  # straight legs
    assert r.new_goal_orbits is None and r.detected is None  # no companion flew it


def test_poshold_holds_its_entry_point_after_guided_took_it_there():
    r = hold_run("none", "ardusub-poshold", "total", 0, settle_s=2.0, window_s=5.0)
    assert r.reached and r.rms_m is not None
    assert r.rms_m < 1.0  # the point where it crossed the 1 m reach radius, held


def test_bench_hold_prints_both_rows(capsys):
    code = main(
        ["bench-hold", "--models", "TFDE+D", "ardusub-poshold", "--fields", "none", "--seeds",
         "1", "--observations", "total", "--settle", "1", "--window", "2", "--json"]
    )  # fmt: skip
    assert code == 0
    rows = json.loads(capsys.readouterr().out)["rows"]
    assert [(r["model"], r["autopilot"]) for r in rows] == [
        ("TFDE+D", "ardusub"),
        ("ardusub-poshold", "ardusub"),
    ]
    assert all(r["reached"] == 1 and r["rms_m"] is not None for r in rows)


def test_bench_mission_on_bluerov2_prints_both_models_and_the_paired_ratio(capsys):
    code = main(
        ["bench-mission", "--plant", "bluerov2", "--fields", "hcurrent", "--seeds", "2",
         "--first-seed", "900", "--models", "TFDE+D", "ardusub-auto", "--json"]
    )  # fmt: skip
    assert code == 0
    result = json.loads(capsys.readouterr().out)
    assert result["plant"] == "bluerov2" and result["first_seed"] == 900
    assert [r["model"] for r in result["rows"]] == ["TFDE+D", "ardusub-auto"]
    assert all(r["completed"] == 2 for r in result["rows"])
    (cmp,) = result["comparisons"]
    assert cmp["pairs"] == 2 and np.isfinite(cmp["ratio"])
    lo, hi = cmp["ratio_ci"]
    assert lo <= cmp["ratio"] <= hi
    runs = {(r["model"], r["seed"]): r for r in result["runs"]}
    assert len(runs[("TFDE+D", 900)]["cross_track_by_leg_m"]) == 3


def test_path_following_holds_the_line_better_than_each_item_as_a_goal():
    follow = mission_run("hcurrent", "TFDE+D", 901, plant="bluerov2", legs="follow")
    goal = mission_run("hcurrent", "TFDE+D", 901, plant="bluerov2", legs="goal")
    assert follow.completed and goal.completed
    assert follow.cross_track_rms_m < 0.5 * goal.cross_track_rms_m
    assert follow.new_goal_orbits == 0  # no orbit on a leg (navigation.legs.orbit: false)
    assert goal.detected in {"none", "swirl", "hcurrent", "vcurrent", "constant"}


def _hold(field: str, model: str, seed: int, rms: float | None) -> HoldResult:
    return HoldResult(field, model, "partial", seed, rms is not None, 10 if rms else None,
                      rms, rms, rms)  # fmt: skip


def test_hold_comparisons_pair_by_field_and_seed_and_pool_the_varying_fields():
    runs = {}
    for field, (ours, theirs) in {"swirl": (0.1, 0.4), "hcurrent": (0.2, 0.4),
                                  "constant": (0.3, 0.3)}.items():  # fmt: skip
        runs[(field, "partial", "TFDE+D")] = [_hold(field, "TFDE+D", s, ours) for s in range(4)]
        runs[(field, "partial", "ardusub-poshold")] = [
            _hold(field, "ardusub-poshold", s, theirs) for s in range(4)
        ]
    out = {c["fields"]: c for c in hold_comparisons(runs)}
    assert set(out) == {"swirl", "hcurrent", "constant", "swirl+hcurrent"}
    assert out["swirl"]["ratio"] == pytest.approx(0.25)
    assert out["constant"]["ratio"] == pytest.approx(1.0)
    assert out["swirl+hcurrent"]["ratio"] == pytest.approx(0.3 / 0.8)
    assert out["swirl+hcurrent"]["pairs"] == 8
    lo, hi = out["swirl+hcurrent"]["ratio_ci"]
    assert lo <= out["swirl+hcurrent"]["ratio"] <= hi
