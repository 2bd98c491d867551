"""The paper's metrics (eq. 36-38, Tables 1-3) against hand-computed values."""

from __future__ import annotations

import math

import pytest

from simbridge.experiments import metrics


def row(
    model="T",
    disturbance="constant",
    index=0,
    *,
    obs="T",
    state="N",
    reached=True,
    failed=False,
    steps=10,
    cost=100.0,
    wall_s=1.0,
    model_error=None,
    detected=None,
    box_steps=0,
    excess=0.0,
    **params,
):
    r = {
        "model": model,
        "disturbance": disturbance,
        "index": index,
        "obs": obs,
        "state": state,
        "reached": reached,
        "failed": failed,
        "steps": steps,
        "cost": cost,
        "wall_s": wall_s,
        "model_error": model_error,
        "detected": detected,
        "box_violation_steps": box_steps,
        "max_box_excess": excess,
    }
    for name in ("k", "alpha", "x0", "y0", "width"):
        r[f"true_{name}"] = params.get(f"true_{name}")
        r[f"det_{name}"] = params.get(f"det_{name}")
    return r


def test_relative_gain_edge_cases():
    assert metrics.relative_gain(200.0, 100.0) == pytest.approx(50.0)
    assert metrics.relative_gain(100.0, 150.0) == pytest.approx(-50.0)
    assert metrics.relative_gain(0.0, 0.0) == 0.0
    assert math.isnan(metrics.relative_gain(0.0, 1.0))
    assert math.isnan(metrics.relative_gain(math.nan, 1.0))


def test_cost_gain_is_table3_orientation():
    # Gain T/K = 100 (C_K - C_T) / C_K: T costs twice K on average -> -100 %.
    t = [row("T", index=0, cost=100.0), row("T", index=1, cost=300.0)]
    k = [row("K", index=0, cost=100.0), row("K", index=1, cost=100.0)]
    assert metrics.cost_gain(t, k) == pytest.approx(-100.0)
    assert metrics.cost_gain(k, t) == pytest.approx(50.0)


def test_steps_and_time_gain_populations():
    t = [
        row("T", index=0, steps=10, wall_s=1.0),
        row("T", index=1, steps=30, wall_s=3.0),
        row("T", index=2, steps=500, reached=False, wall_s=50.0),
    ]
    td = [
        row("TFDE", index=0, steps=10, wall_s=2.0),
        row("TFDE", index=1, steps=10, wall_s=2.0),
        row("TFDE", index=2, steps=20, wall_s=2.0),
    ]
    # reached (default): L_T = 20, L_TD = 40/3 -> 33.33 %
    assert metrics.steps_gain(t, td) == pytest.approx(100 * (20 - 40 / 3) / 20)
    # paired: indices 0 and 1 only: 20 vs 10 -> 50 %
    assert metrics.steps_gain(t, td, population="paired") == pytest.approx(50.0)
    # all: 180 vs 40/3
    assert metrics.steps_gain(t, td, population="all") == pytest.approx(100 * (180 - 40 / 3) / 180)
    # time, reached: t_T = 2, t_TD = 2 -> 0 %
    assert metrics.time_gain(t, td) == pytest.approx(0.0)
    with pytest.raises(ValueError, match="population"):
        metrics.steps_gain(t, td, population="some")


def test_error_gain_eq36_ratio_of_means_ignores_missing():
    t = [row("T", model_error=0.4), row("T", index=1, model_error=0.2)]
    td = [row("TFDE", model_error=0.03), row("TFDE", index=1, model_error=None)]
    assert metrics.error_gain(t, td) == pytest.approx(100 * (0.3 - 0.03) / 0.3)


def test_parameter_error_constant_is_canonical_and_wraps_the_angle():
    # true (k=-1, alpha=0) is (1, pi); estimate (1.1, -pi + 0.1) is (1.1, pi + 0.1)
    r = row(
        "TFDE",
        "constant",
        detected="constant",
        true_k=-1.0,
        true_alpha=0.0,
        det_k=1.1,
        det_alpha=-math.pi + 0.1,
    )
    expected = 100 * math.hypot(0.1, 0.1) / math.hypot(1.0, math.pi)
    assert metrics.parameter_error(r) == pytest.approx(expected)
    # an angle just below 2 pi against a true angle just above 0: the wrapped difference
    r = row(
        "TFDE",
        "constant",
        detected="constant",
        true_k=1.0,
        true_alpha=0.05,
        det_k=1.0,
        det_alpha=2 * math.pi - 0.05,
    )
    assert metrics.parameter_error(r) == pytest.approx(100 * 0.1 / math.hypot(1.0, 0.05))


def test_parameter_error_swirl_current_wrong_family_and_none():
    sw = row(
        "TFDE",
        "swirl",
        detected="swirl",
        true_k=1.0,
        true_x0=3.0,
        true_y0=4.0,
        det_k=1.0,
        det_x0=3.0,
        det_y0=4.5,
    )
    assert metrics.parameter_error(sw) == pytest.approx(100 * 0.5 / math.sqrt(26.0))
    # a current's width sign is irrelevant (the field depends on width^2)
    hc = row(
        "TFDE",
        "hcurrent",
        detected="hcurrent",
        true_k=1.0,
        true_y0=0.0,
        true_width=5.0,
        det_k=1.0,
        det_y0=0.0,
        det_width=-5.0,
    )
    assert metrics.parameter_error(hc) == pytest.approx(0.0)
    wrong = row(
        "TFDE",
        "swirl",
        detected="constant",
        true_k=1.0,
        true_x0=0.0,
        true_y0=0.0,
        det_k=0.3,
        det_alpha=1.0,
    )
    assert metrics.parameter_error(wrong) is None
    # no true disturbance: |k| of whatever was detected, in m/s^2
    none = row("TFDE", "none", detected="hcurrent", det_k=-0.25, det_y0=1.0, det_width=3.0)
    assert metrics.parameter_error(none) == pytest.approx(0.25)
    assert metrics.parameter_error(row("TFDE", "none", detected="none")) is None
    assert metrics.p_error([sw, wrong]) == pytest.approx(100 * 0.5 / math.sqrt(26.0))


def test_detection_proportions_in_table1_order():
    rows = [row("TFDE", detected=d) for d in ("swirl", "swirl", "constant", "none")]
    assert metrics.detection_proportions(rows) == [0.5, 0.0, 0.0, 0.25]
    assert all(math.isnan(v) for v in metrics.detection_proportions([]))


def _cell_rows():
    rows = []
    for i, (ck, ct, ccde, cfde) in enumerate([(100, 200, 150, 110), (100, 400, 250, 90)]):
        rows += [
            row("K", index=i, cost=ck, steps=10),
            row("T", index=i, cost=ct, steps=20, model_error=0.5, wall_s=2.0),
            row("TCDE", index=i, cost=ccde, steps=15, model_error=0.25, wall_s=1.0),
            row(
                "TFDE",
                index=i,
                cost=cfde,
                steps=10,
                model_error=0.05,
                wall_s=4.0,
                detected="constant",
                true_k=1.0,
                true_alpha=0.0,
                det_k=1.0,
                det_alpha=0.0,
            ),
            row("TFDE+D", index=i, cost=50, steps=8),
        ]
    return rows


def test_tables_on_one_cell():
    rows = _cell_rows()
    (t1,) = metrics.table1(rows)
    assert (t1["obs"], t1["state"], t1["disturbance"]) == ("T", "N", "constant")
    assert t1["detected"] == [0.0, 0.0, 0.0, 1.0]
    assert t1["p_error"] == pytest.approx(0.0)
    assert t1["error_gain"] == pytest.approx(90.0)
    assert t1["time_gain"] == pytest.approx(-100.0)
    assert t1["steps_gain"] == pytest.approx(50.0)
    (t2,) = metrics.table2(rows)
    assert t2["error_gain"] == pytest.approx(50.0)
    assert t2["time_gain"] == pytest.approx(50.0)
    assert t2["steps_gain"] == pytest.approx(25.0)
    (t3,) = metrics.table3(rows)
    # means: K 100, T 300, TCDE 200, TFDE 100
    assert t3["gain_T_K"] == pytest.approx(-200.0)
    assert t3["gain_TCDE_K"] == pytest.approx(-100.0)
    assert t3["gain_TFDE_K"] == pytest.approx(0.0)
    assert t3["gain_TCDE_T"] == pytest.approx(100 / 3)
    assert t3["gain_TFDE_T"] == pytest.approx(200 / 3)
    (ours,) = metrics.extra_model_gains(rows)
    assert ours["gain_TFDE+D_K"] == pytest.approx(50.0)
    assert ours["gain_TFDE+D_T"] == pytest.approx(100 * (300 - 50) / 300)
    assert ours["gain_TFDE+D_TFDE"] == pytest.approx(50.0)


def test_cells_follow_the_papers_row_order():
    rows = [
        row("T", d, obs=o, state=s)
        for (o, s) in (("P", "KF"), ("T", "N"), ("P", "N"))
        for d in ("constant", "none", "swirl")
    ]
    keys = list(metrics.cells(rows))
    assert keys[0] == ("T", "N", "none") and keys[-1] == ("P", "KF", "constant")
    assert keys[1] == ("T", "N", "swirl")


def test_reached_fraction_outcomes_and_box_violations():
    rows = [
        row("K", reached=True),
        row("K", index=1, reached=False, failed=True),
        row("T", reached=False, steps=500, box_steps=5, excess=0.5),
        row("T", index=1, steps=100, box_steps=0, excess=0.0),
    ]
    assert metrics.reached_fraction(rows) == {"K": 0.5, "T": 0.0 + 0.5}
    assert metrics.outcome_counts(rows)["K"] == {
        "episodes": 2,
        "reached": 1,
        "failed": 1,
        "timed_out": 0,
    }
    assert metrics.outcome_counts(rows)["T"]["timed_out"] == 1
    box = metrics.box_violations(rows)["T"]
    assert box["fraction"] == 0.5 and box["steps_mean"] == 2.5
    assert box["steps_share"] == pytest.approx(5 / 600)
    assert box["excess_mean"] == 0.25 and box["excess_max"] == 0.5


def test_csv_strings_are_accepted_for_booleans():
    rows = [row("K", reached="true"), row("K", index=1, reached="false")]
    assert metrics.reached_fraction(rows) == {"K": 0.5}


def test_wilson_interval_is_honest_at_zero_and_one():
    lo, hi = metrics.wilson_interval(0, 20)
    assert lo == 0.0 and 0.1 < hi < 0.2
    lo, hi = metrics.wilson_interval(20, 20)
    assert 0.8 < lo < 0.9 and hi == 1.0
    lo, hi = metrics.wilson_interval(10, 20)
    assert lo < 0.5 < hi
    assert all(math.isnan(v) for v in metrics.wilson_interval(0, 0))


def test_bootstrap_interval_covers_the_mean_and_is_reproducible():
    values = [1.0, 2.0, 3.0, 4.0, None, float("nan"), 5.0]
    lo, hi = metrics.bootstrap_mean_interval(values)
    assert lo < 3.0 < hi
    assert (lo, hi) == metrics.bootstrap_mean_interval(values)
    assert all(math.isnan(v) for v in metrics.bootstrap_mean_interval([1.0]))


def test_true_family_share_counts_false_fields_on_the_none_row():
    rows = [
        {"disturbance": "none", "detected": "none"},
        {"disturbance": "none", "detected": "swirl"},
        {"disturbance": "none", "detected": None},
        {"disturbance": "none", "detected": "none"},
    ]
    share, (lo, hi) = metrics.true_family_share(rows)
    assert share == 0.25 and lo < 0.25 < hi
    swirl = [
        {"disturbance": "swirl", "detected": "swirl"},
        {"disturbance": "swirl", "detected": "none"},
    ]
    share, _ci = metrics.true_family_share(swirl)
    assert share == 0.5


def test_velocity_violation_share_pools_the_mpc_steps_of_a_cell():
    rows = [
        {"obs": "T", "state": "N", "disturbance": "swirl", "model": "K", "mpc_steps": 30,
         "velocity_violation_steps": 3},
        {"obs": "T", "state": "N", "disturbance": "swirl", "model": "K", "mpc_steps": 10,
         "velocity_violation_steps": 1},
        {"obs": "T", "state": "N", "disturbance": "swirl", "model": "T", "mpc_steps": None,
         "velocity_violation_steps": None},
    ]  # fmt: skip
    (cell,) = metrics.velocity_violations(rows)
    assert cell["obs"] == "T" and cell["disturbance"] == "swirl"
    assert cell["K"] == 0.1
    assert math.isnan(cell["T"])


def test_our_models_gains_carry_their_paired_intervals():
    from simbridge.experiments import report

    rows = _cell_rows()
    ours = metrics.extra_model_gains(rows)
    report._attach_intervals(
        ours, report._comparisons(metrics.cells(rows), metrics.extra_model_columns(rows))
    )
    (cell,) = ours
    for key in ("gain_TFDE+D_K", "gain_TFDE+D_T", "gain_TFDE+D_TFDE"):
        lo, hi = cell[key + "_ci"]
        assert lo <= cell[key] <= hi and cell[key + "_significant"] is True
