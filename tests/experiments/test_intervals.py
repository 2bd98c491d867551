"""Paired bootstrap intervals and reach pairing (simbridge.experiments.intervals)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from simbridge.experiments import metrics
from simbridge.experiments.intervals import (
    bootstrap_gain,
    excludes_zero,
    not_reached,
    paired_comparison,
)


def _rows(model, costs, reached=None, mpc=None):
    reached = reached if reached is not None else [True] * len(costs)
    return [
        {
            "model": model,
            "index": i,
            "cost": c,
            "mpc_cost": (mpc[i] if mpc is not None else c / 2),
            "reached": r,
            "steps": 10 + i,
        }
        for i, (c, r) in enumerate(zip(costs, reached, strict=True))
    ]


def test_excludes_zero():
    assert excludes_zero([0.5, 2.0]) and excludes_zero([-3.0, -0.1])
    assert not excludes_zero([-0.1, 0.2]) and not excludes_zero([0.0, 1.0])
    assert not excludes_zero([math.nan, 1.0]) and not excludes_zero(None)
    assert not excludes_zero([None, None])


def test_point_estimate_is_the_tables_gain_and_the_interval_contains_it():
    rng = np.random.default_rng(3)
    ref = _rows("T", list(rng.uniform(100, 200, 40)))
    cand = _rows("TFDE", [r["cost"] * rng.uniform(0.85, 0.95) for r in ref])
    g = bootstrap_gain(ref, cand, "cost")
    assert g.gain == pytest.approx(metrics.cost_gain(cand, ref))
    assert g.lo < g.gain < g.hi
    assert g.significant and g.lo > 0  # every pair 5-15 % cheaper


def test_pairing_over_initial_states_narrows_the_interval():
    """A common offset per initial state cancels in a paired resample: the interval of a 1 %
    gain stays tight although the costs themselves spread by a factor of ten."""
    base = list(np.geomspace(100, 1000, 30))
    ref = _rows("K", base)
    cand = _rows("T", [c * 0.99 for c in base])
    g = bootstrap_gain(ref, cand, "cost")
    assert g.gain == pytest.approx(1.0)
    assert g.hi - g.lo < 1e-9


def test_noise_gain_is_not_significant():
    rng = np.random.default_rng(0)
    base = rng.uniform(100, 200, 30)
    ref = _rows("K", list(base + rng.normal(0, 5, 30)))
    cand = _rows("T", list(base + rng.normal(0, 5, 30)))
    g = bootstrap_gain(ref, cand, "cost")
    assert g.lo < 0 < g.hi and not g.significant


def test_reach_failures_are_paired_not_dropped_from_one_side():
    ref = _rows("K", [100.0] * 4, reached=[True, True, True, True])
    cand = _rows("T", [50.0, 100.0, 100.0, 100.0], reached=[False, True, True, True])
    c = paired_comparison(cand, ref, first="T", second="K")
    assert c["not_reached"] == {"T": 1, "K": 0} and c["both_reached"] == 3
    assert c["gain"] == pytest.approx(12.5)  # the cheap failure counts in 'all'
    assert c["gain_both_reached"] == pytest.approx(0.0)  # and not once it is paired away
    assert c["gain_mpc"] == pytest.approx(12.5)
    assert not_reached(cand) == 1
    # the 'reached' population of eq. 37/38 drops it from T only; 'both' from both sides
    steps_reached = bootstrap_gain(ref, cand, "steps", population="reached").gain
    steps_both = bootstrap_gain(ref, cand, "steps", population="both").gain
    assert steps_reached == pytest.approx(metrics.steps_gain(ref, cand))
    assert steps_both == pytest.approx(metrics.steps_gain(ref, cand, population="paired"))


def test_undefined_and_bad_population():
    assert math.isnan(bootstrap_gain([], _rows("T", [1.0]), "cost").gain)
    one = bootstrap_gain(_rows("K", [2.0]), _rows("T", [1.0]), "cost")
    assert one.gain == pytest.approx(50.0) and math.isnan(one.lo)
    with pytest.raises(ValueError, match="population"):
        bootstrap_gain(_rows("K", [2.0]), _rows("T", [1.0]), "cost", population="some")
