"""Paired comparisons of two models on one cell: bootstrap intervals and reach failures.

Pure functions on episode rows (:mod:`simbridge.experiments.metrics`), no I/O.

Pairing.  Every model of a cell runs the same initial states with common random numbers (the
same field, initial state, noise and exploration per ``index``), so two models are compared on
the initial states both ran, and the bootstrap resamples *initial states*: one draw of indices
(with replacement) is applied to both models at once, which keeps the CRN pairing inside every
resample.  The gain of every resample is the same ratio of means as the point estimate
(``100 (m_B - m_A) / m_B``), with each side's mean over the episodes that count for it in that
resample, and the interval is the 2.5 / 97.5 % percentiles of the resampled gains (seeded: a
report is reproducible).

Populations (which episodes of the paired initial states count):

* ``all`` — every episode whatever its outcome (Table 3's cost, eq. 36's model error);
* ``reached`` — each side its own episodes that reached the target (the paper's eq. 37-38);
* ``both`` — only the initial states both models reached.

Reach failures.  A failed episode (20 m) stops accumulating cost, a timed-out one carries 500
steps of it; a cost mean over ``all`` therefore mixes outcomes.  :func:`paired_comparison`
reports beside it the number of episodes each side did NOT reach the target and the gain over
the initial states both reached (``both``), so a failure is never dropped from one side only.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from simbridge.experiments.metrics import Row, relative_gain

__all__ = [
    "POPULATIONS",
    "GainInterval",
    "excludes_zero",
    "not_reached",
    "bootstrap_gain",
    "paired_comparison",
]

POPULATIONS = ("all", "reached", "both")
#: Bootstrap resamples per interval and the seed of their draws.
N_BOOT = 2000
SEED = 0


@dataclass(frozen=True)
class GainInterval:
    """A gain (%) and its 95 % paired bootstrap interval (NaNs when undefined)."""

    gain: float
    lo: float
    hi: float

    @property
    def ci(self) -> list[float]:
        return [self.lo, self.hi]

    @property
    def significant(self) -> bool:
        """The interval excludes zero (:func:`excludes_zero`)."""
        return excludes_zero(self.ci)


def excludes_zero(ci: Sequence[float | None] | None) -> bool:
    """True when the interval ``[lo, hi]`` lies entirely above or entirely below 0: the only
    case in which a gain is claimed as a finding.  False for a missing or NaN interval."""
    if not ci or len(ci) != 2:
        return False
    lo, hi = ci
    if lo is None or hi is None or math.isnan(lo) or math.isnan(hi):
        return False
    return lo > 0.0 or hi < 0.0


def _value(row: Row, key: str) -> float:
    v = row.get(key)
    if v is None or v == "":
        return math.nan
    return float(v)


def _reached(row: Row) -> bool:
    v = row.get("reached")
    if isinstance(v, str):
        return v.strip().lower() in ("true", "1", "yes")
    return bool(v)


def not_reached(rows: Sequence[Row]) -> int:
    """Episodes of ``rows`` that did not reach the target (failed or timed out)."""
    return sum(not _reached(r) for r in rows)


def _paired(
    ref_rows: Sequence[Row], cand_rows: Sequence[Row], key: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Values ``(n,)`` and reached flags ``(n,)`` of both sides on the shared indices."""
    ref = {int(r["index"]): r for r in ref_rows}
    cand = {int(r["index"]): r for r in cand_rows}
    shared = sorted(set(ref) & set(cand))
    v_ref = np.array([_value(ref[i], key) for i in shared], dtype=float)
    v_cand = np.array([_value(cand[i], key) for i in shared], dtype=float)
    r_ref = np.array([_reached(ref[i]) for i in shared], dtype=bool)
    r_cand = np.array([_reached(cand[i]) for i in shared], dtype=bool)
    return v_ref, v_cand, r_ref, r_cand


def _masks(
    v_ref: np.ndarray, v_cand: np.ndarray, r_ref: np.ndarray, r_cand: np.ndarray, population: str
) -> tuple[np.ndarray, np.ndarray]:
    if population not in POPULATIONS:
        raise ValueError(f"population: expected one of {POPULATIONS}, got {population!r}")
    m_ref, m_cand = np.isfinite(v_ref), np.isfinite(v_cand)
    if population == "reached":
        m_ref, m_cand = m_ref & r_ref, m_cand & r_cand
    elif population == "both":
        both = r_ref & r_cand
        m_ref, m_cand = m_ref & both, m_cand & both
    return m_ref, m_cand


def _gains(
    v_ref: np.ndarray, v_cand: np.ndarray, m_ref: np.ndarray, m_cand: np.ndarray, idx: np.ndarray
) -> np.ndarray:
    """Ratio-of-means gains for each row of resampled indices ``idx (B, n)``."""
    w_ref, w_cand = np.where(m_ref, v_ref, 0.0), np.where(m_cand, v_cand, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_ref = w_ref[idx].sum(axis=1) / m_ref[idx].sum(axis=1)
        mean_cand = w_cand[idx].sum(axis=1) / m_cand[idx].sum(axis=1)
        gains = 100.0 * (mean_ref - mean_cand) / mean_ref
    both_zero = (mean_ref == 0) & (mean_cand == 0)
    return np.where(both_zero, 0.0, gains)


def bootstrap_gain(
    ref_rows: Sequence[Row],
    cand_rows: Sequence[Row],
    key: str,
    *,
    population: str = "all",
    n_boot: int = N_BOOT,
    seed: int = SEED,
) -> GainInterval:
    """Gain of the candidate over the reference on ``key`` (positive: the candidate's mean is
    smaller) with its 95 % paired bootstrap interval over initial states (module docstring)."""
    v_ref, v_cand, r_ref, r_cand = _paired(ref_rows, cand_rows, key)
    m_ref, m_cand = _masks(v_ref, v_cand, r_ref, r_cand, population)
    n = v_ref.size
    if n == 0 or not m_ref.any() or not m_cand.any():
        return GainInterval(math.nan, math.nan, math.nan)
    point = relative_gain(float(v_ref[m_ref].mean()), float(v_cand[m_cand].mean()))
    if n < 2:
        return GainInterval(point, math.nan, math.nan)
    idx = np.random.default_rng(seed).integers(0, n, (n_boot, n))
    gains = _gains(v_ref, v_cand, m_ref, m_cand, idx)
    gains = gains[np.isfinite(gains)]
    if gains.size < 0.5 * n_boot:  # most resamples undefined (e.g. almost nothing reached)
        return GainInterval(point, math.nan, math.nan)
    lo, hi = np.percentile(gains, [2.5, 97.5])
    return GainInterval(point, float(lo), float(hi))


def ratio_of_means(
    ref_rows: Sequence[Row], cand_rows: Sequence[Row], key: str
) -> dict[str, float | int | list[float]]:
    """The candidate's mean of ``key`` over the reference's, rows paired by ``index``, with the
    95 % paired bootstrap interval of :func:`bootstrap_gain` over every row (population
    ``all``; the gain there is ``100 (1 - ratio)``): ``{"pairs", "ratio", "ratio_ci"}``."""
    g = bootstrap_gain(ref_rows, cand_rows, key, population="all")
    pairs = {r["index"] for r in ref_rows} & {r["index"] for r in cand_rows}
    return {
        "pairs": len(pairs),
        "ratio": 1.0 - g.gain / 100.0,
        "ratio_ci": [1.0 - g.hi / 100.0, 1.0 - g.lo / 100.0],
    }


def paired_comparison(
    first_rows: Sequence[Row], second_rows: Sequence[Row], *, first: str, second: str
) -> dict[str, Any]:
    """Cost gain of ``first`` over ``second`` (Table 3's "first/second") in full:

    ``gain`` over every episode and ``gain_mpc`` on the cost from the first MPC step (column
    ``mpc_cost``; the exploration every model shares left out), each with its interval
    (``*_ci``) and :func:`excludes_zero` (``*_significant``); ``not_reached`` per model,
    ``both_reached`` initial states, and ``gain_both_reached`` (+ interval) over those."""
    g = bootstrap_gain(second_rows, first_rows, "cost", population="all")
    g_mpc = bootstrap_gain(second_rows, first_rows, "mpc_cost", population="all")
    g_both = bootstrap_gain(second_rows, first_rows, "cost", population="both")
    _v1, _v2, r_second, r_first = _paired(second_rows, first_rows, "cost")
    return {
        "comparison": f"{first}/{second}",
        "first": first,
        "second": second,
        "episodes": int(r_first.size),
        "gain": g.gain,
        "gain_ci": g.ci,
        "gain_significant": g.significant,
        "gain_mpc": g_mpc.gain,
        "gain_mpc_ci": g_mpc.ci,
        "gain_mpc_significant": g_mpc.significant,
        "not_reached": {first: int((~r_first).sum()), second: int((~r_second).sum())},
        "both_reached": int((r_first & r_second).sum()),
        "gain_both_reached": g_both.gain,
        "gain_both_reached_ci": g_both.ci,
        "gain_both_reached_significant": g_both.significant,
    }
