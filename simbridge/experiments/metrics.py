"""The paper's metrics (Barreno, Parras, Zazo 2023, Section 4.2-4.3) from episode rows.

Pure functions, no I/O.  An *episode row* is a mapping with (at least) these keys, as written to
``episodes.csv`` by :mod:`simbridge.experiments.sweep`:

==========================  ================================================================
key                         meaning
==========================  ================================================================
``disturbance``             true family: ``none|swirl|hcurrent|vcurrent|constant``
``index``                   initial-state index (episodes sharing it share the common randoms)
``obs``, ``state``          ``T|P`` (total/partial observation), ``N|KF`` (state estimator)
``model``                   ``K|T|TCDE|TFDE|TCDE+D|TFDE+D``, and the oracle ``K+D``
``reached``, ``failed``     outcome (bool); neither means the 500-step timeout
``steps``                   counted steps (burn-in excluded)
``cost``                    total cost sum_n s_{n+1}^T Q s_{n+1} + u_n^T R u_n (eq. 8, 35)
``mpc_cost``                the same from the first MPC step on (exploration left out)
``wall_s``                  wall time of the counted episode (s)
``model_error``             ||A - Â||_F^2 + ||B - B̂||_F^2 of the last model (None for K)
``detected``                last selected family (``none`` when no fit was ever accepted)
``true_<p>``, ``det_<p>``   true / last estimated parameters, ``<p>`` in k, alpha, x0, y0, width
``box_violation_steps``     steps whose TRUE state left the MPC's box: the operating area
                            (``navigation.area``, the paper's |x|,|y| <= 10) and its speed
                            bound (``mpc.state_bound``, the paper's |v| <= 2)
``max_box_excess``          the largest excess over that box (m or m/s)
``mpc_box_violation_steps`` the same over the steps the MPC controlled (no exploration);
``mpc_max_box_excess``      None in files written before these columns existed
``mpc_steps``               steps the MPC controlled; of those
``velocity_violation_steps`` true |v_x| or |v_y| above 1.005 x the MPC's bound, and
``position_violation_steps`` true x or y outside the operating area (the MPC's bound)
==========================  ================================================================

Definitions, and how we resolved what the paper leaves open
-----------------------------------------------------------
* **Gain of A over B** (Table 3, and eq. 36-38 with B = T, A = TD): ``100 (m_B - m_A) / m_B``
  where ``m`` is a mean over the episodes of one (observation, state estimator, disturbance)
  cell.  Positive means A is better ("higher is better").  A ratio of *means*, not a mean of
  per-episode ratios: eq. 37-38 define L_T and t_T as averages, and eq. 36 is read the same way.
  If ``m_B == 0``: 0 when ``m_A == 0`` too, NaN otherwise.
* **Cost gains (Table 3)**: the mean total cost over *all* the cell's episodes (every initial
  state, whatever the outcome: a timed-out episode carries 500 steps of cost, a failed one stops
  accumulating at the failure distance; ``failed`` episodes are reported separately).
* **Steps gain (37)** and **time gain (38)**: the paper says "average number of steps (time)
  that took ... to reach the origin", so by default each model's mean runs over *its own*
  episodes that reached the target (``population="reached"``).  ``population="paired"`` uses the
  initial states both models reached, ``"all"`` every episode (timeouts count 500 steps).
* **Error gain (36)**: the squared Frobenius errors of the *last* model of each episode, averaged
  over the cell's episodes that have a model (``model_error`` not None).
* **Detection proportions (Table 1)**: over the cell's TFDE episodes, the fraction whose last
  selected family is swirl, hcurrent, vcurrent, constant (in the paper's order).  An episode
  that never accepted a fit ("none") counts in none of the four, so the four may sum to < 1.
* **p error (Table 1)**: over the TFDE episodes whose last selected family is the true one, the
  mean relative error ``100 ||p̂ - p||_2 / ||p||_2`` in %, both vectors in the canonical form of
  :func:`companion.nav.disturbance.canonical_params` (constant: k >= 0, alpha in [0, 2π); currents:
  width > 0) and the angle difference wrapped to (-π, π].  The paper does not say how a vector
  relative error is formed; a per-component mean would blow up for centres near 0 (x0, y0 ~
  N(0, 3)).  With *no* true disturbance the paper uses "the absolute value of the k parameter
  estimated": we report the mean |k̂| in m/s^2 (not %) over every TFDE episode with a fit.
* **Reached fraction**: per model, over every episode of the experiment.
* **Intervals and reach pairing** of every gain: :mod:`simbridge.experiments.intervals`.

Size: the paper's metrics and the bound-violation statistics beside them (one module of small
functions on the same rows); the interval machinery lives in :mod:`.intervals`.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from companion.nav.disturbance import canonical_params
from companion.nav.model import PARAM_NAMES, DisturbanceKind

__all__ = [
    "Row",
    "PAPER_MODELS",
    "FDE_ORDER",
    "TRUE_DISTURBANCES",
    "relative_gain",
    "gain",
    "mean",
    "parameter_error",
    "detection_proportions",
    "wilson_interval",
    "bootstrap_mean_interval",
    "true_family_share",
    "p_error",
    "error_gain",
    "steps_gain",
    "time_gain",
    "cost_gain",
    "cells",
    "table1",
    "table2",
    "table3",
    "table3_columns",
    "TABLE3_COLUMNS",
    "ORACLE_COLUMNS",
    "extra_model_gains",
    "position_violations",
    "reached_fraction",
    "box_violations",
    "velocity_violation_share",
    "velocity_violations",
    "outcome_counts",
]

Row = Mapping[str, Any]

PAPER_MODELS = ("K", "T", "TCDE", "TFDE")
#: Table 1's order of the detection proportions.
FDE_ORDER = ("swirl", "hcurrent", "vcurrent", "constant")
#: The paper's row order of the disturbances.
TRUE_DISTURBANCES = ("none", "swirl", "hcurrent", "vcurrent", "constant")
#: The paper's row order of (observation, state estimator).
OBS_STATE_ORDER = (("T", "N"), ("P", "N"), ("P", "KF"))
_POPULATIONS = ("reached", "paired", "all")


# --------------------------------------------------------------------------- scalar helpers


def relative_gain(reference: float, candidate: float) -> float:
    """``100 (reference - candidate) / reference`` (positive: the candidate is smaller/better).

    0 when both are 0; NaN when only the reference is 0 or either is NaN.
    """
    if math.isnan(reference) or math.isnan(candidate):
        return math.nan
    if reference == 0:
        return 0.0 if candidate == 0 else math.nan
    return 100.0 * (reference - candidate) / reference


def mean(values: Iterable[float | None]) -> float:
    """Mean of the non-None values; NaN when there are none."""
    vals = [float(v) for v in values if v is not None and not _isnan(v)]
    return float(np.mean(vals)) if vals else math.nan


def _isnan(v: Any) -> bool:
    return isinstance(v, float) and math.isnan(v)


def _truthy(v: Any) -> bool:
    if isinstance(v, str):
        return v.strip().lower() in ("true", "1", "yes")
    return bool(v)


# --------------------------------------------------------------------------- per episode


def _params(row: Row, prefix: str, kind: DisturbanceKind) -> tuple[float, ...] | None:
    out = []
    for name in PARAM_NAMES[kind]:
        v = row.get(f"{prefix}{name}")
        if v is None or v == "" or _isnan(v):
            return None
        out.append(float(v))
    return tuple(out)


def parameter_error(row: Row) -> float | None:
    """p error of one FDE episode (module docstring); None when it does not count.

    True disturbance ``none``: |k̂| (m/s^2) of whatever family was detected (None without a
    fit).  Otherwise: ``100 ||p̂ - p|| / ||p||`` (%) when the detected family is the true one,
    else None.
    """
    true = DisturbanceKind(row["disturbance"])
    detected = row.get("detected")
    if detected in (None, "", DisturbanceKind.NONE.value):
        return None
    det_kind = DisturbanceKind(detected)
    est = _params(row, "det_", det_kind)
    if est is None:
        return None
    if true is DisturbanceKind.NONE:
        return abs(est[0])
    if det_kind is not true:
        return None
    truth = _params(row, "true_", true)
    if truth is None:
        return None
    p = np.array(canonical_params(true, truth))
    q = np.array(canonical_params(true, est))
    diff = q - p
    if true is DisturbanceKind.CONSTANT:
        diff[1] = math.remainder(diff[1], 2.0 * math.pi)
    norm = float(np.linalg.norm(p))
    if norm == 0:
        return math.nan
    return 100.0 * float(np.linalg.norm(diff)) / norm


# --------------------------------------------------------------------------- per cell


def detection_proportions(rows: Sequence[Row]) -> list[float]:
    """Fractions of ``rows`` whose ``detected`` is each of :data:`FDE_ORDER` (NaNs if empty)."""
    if not rows:
        return [math.nan] * len(FDE_ORDER)
    n = len(rows)
    return [sum(1 for r in rows if r.get("detected") == kind) / n for kind in FDE_ORDER]


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a proportion (NaNs when n = 0): honest at 0 and 1, where
    the normal approximation collapses to a point."""
    if n == 0:
        return (math.nan, math.nan)
    phat = successes / n
    denom = 1.0 + z * z / n
    centre = (phat + z * z / (2 * n)) / denom
    half = z * math.sqrt(phat * (1 - phat) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def bootstrap_mean_interval(
    values: Iterable[float | None], *, n_boot: int = 2000, seed: int = 0
) -> tuple[float, float]:
    """95 % percentile-bootstrap interval of the mean of the finite ``values`` (NaNs if fewer
    than two); seeded, so a report is reproducible."""
    arr = np.array([v for v in values if v is not None and not _isnan(v)], dtype=float)
    if arr.size < 2:
        return (math.nan, math.nan)
    rng = np.random.default_rng(seed)
    means = arr[rng.integers(0, arr.size, (n_boot, arr.size))].mean(axis=1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return (float(lo), float(hi))


def true_family_share(rows: Sequence[Row]) -> tuple[float, tuple[float, float]]:
    """Share of episodes whose family in use at the end is the true one, with its Wilson
    interval; for the "none" disturbance the share that ends with a field (false fields)."""
    n = len(rows)
    if n == 0:
        return math.nan, (math.nan, math.nan)
    hits = 0
    for r in rows:
        detected = r.get("detected") or DisturbanceKind.NONE.value
        if r["disturbance"] == DisturbanceKind.NONE.value:
            hits += detected != DisturbanceKind.NONE.value
        else:
            hits += detected == r["disturbance"]
    return hits / n, wilson_interval(hits, n)


def p_error(rows: Sequence[Row]) -> float:
    """Mean :func:`parameter_error` over the rows where it counts (NaN if none)."""
    return mean(parameter_error(r) for r in rows)


def _select(rows: Sequence[Row], population: str, other: Sequence[Row]) -> list[Row]:
    if population not in _POPULATIONS:
        raise ValueError(f"population: expected one of {_POPULATIONS}, got {population!r}")
    if population == "all":
        return list(rows)
    if population == "reached":
        return [r for r in rows if _truthy(r["reached"])]
    both = {int(r["index"]) for r in other if _truthy(r["reached"])}
    return [r for r in rows if _truthy(r["reached"]) and int(r["index"]) in both]


def gain(
    reference_rows: Sequence[Row],
    candidate_rows: Sequence[Row],
    key: str,
    *,
    population: str = "all",
) -> float:
    """:func:`relative_gain` of the mean ``key`` of candidate over reference rows."""
    ref = _select(reference_rows, population, candidate_rows)
    cand = _select(candidate_rows, population, reference_rows)
    return relative_gain(mean(r[key] for r in ref), mean(r[key] for r in cand))


def error_gain(t_rows: Sequence[Row], td_rows: Sequence[Row]) -> float:
    """Eq. 36: model-error gain of TD (TCDE/TFDE) over T, in %."""
    return gain(t_rows, td_rows, "model_error", population="all")


def steps_gain(
    t_rows: Sequence[Row], td_rows: Sequence[Row], *, population: str = "reached"
) -> float:
    """Eq. 37: ``100 (L_T - L_TD) / L_T`` with L the mean steps to reach the origin."""
    return gain(t_rows, td_rows, "steps", population=population)


def time_gain(
    t_rows: Sequence[Row], td_rows: Sequence[Row], *, population: str = "reached"
) -> float:
    """Eq. 38: ``100 (t_T - t_TD) / t_T`` with t the mean wall time to reach the origin."""
    return gain(t_rows, td_rows, "wall_s", population=population)


def cost_gain(first_rows: Sequence[Row], second_rows: Sequence[Row]) -> float:
    """Table 3's "Gain first/second": ``100 (C_second - C_first) / C_second`` (mean costs)."""
    return gain(second_rows, first_rows, "cost", population="all")


# --------------------------------------------------------------------------- tables

Cell = tuple[str, str, str]  # (obs, state, disturbance)


def cells(rows: Iterable[Row]) -> dict[Cell, dict[str, list[Row]]]:
    """Rows grouped by (obs, state, disturbance), then by model; the paper's order first."""
    grouped: dict[Cell, dict[str, list[Row]]] = defaultdict(lambda: defaultdict(list))
    for r in rows:
        grouped[(r["obs"], r["state"], r["disturbance"])][r["model"]].append(r)

    def order(cell: Cell) -> tuple:
        obs_state = (cell[0], cell[1])
        i = OBS_STATE_ORDER.index(obs_state) if obs_state in OBS_STATE_ORDER else 99
        j = TRUE_DISTURBANCES.index(cell[2]) if cell[2] in TRUE_DISTURBANCES else 99
        return (i, obs_state, j, cell[2])

    return {c: dict(grouped[c]) for c in sorted(grouped, key=order)}


def _head(cell: Cell) -> dict[str, str]:
    return {"obs": cell[0], "state": cell[1], "disturbance": cell[2]}


def table1(rows: Iterable[Row], *, population: str = "reached") -> list[dict[str, Any]]:
    """Table 1 (FDE) rows: detection proportions, p error, error/time/steps gains of TFDE vs T."""
    out = []
    for cell, by_model in cells(rows).items():
        fde, t = by_model.get("TFDE"), by_model.get("T")
        if not fde:
            continue
        t = t or []
        share, share_ci = true_family_share(fde)
        out.append(
            {
                **_head(cell),
                "detected": detection_proportions(fde),
                "true_family": share,
                "true_family_ci": list(share_ci),
                "p_error": p_error(fde),
                "p_error_ci": list(bootstrap_mean_interval(parameter_error(r) for r in fde)),
                "error_gain": error_gain(t, fde),
                "time_gain": time_gain(t, fde, population=population),
                "steps_gain": steps_gain(t, fde, population=population),
                "episodes": len(fde),
            }
        )
    return out


def table2(rows: Iterable[Row], *, population: str = "reached") -> list[dict[str, Any]]:
    """Table 2 (CDE) rows: error/time/steps gains of TCDE vs T."""
    out = []
    for cell, by_model in cells(rows).items():
        cde, t = by_model.get("TCDE"), by_model.get("T")
        if not cde:
            continue
        t = t or []
        out.append(
            {
                **_head(cell),
                "error_gain": error_gain(t, cde),
                "time_gain": time_gain(t, cde, population=population),
                "steps_gain": steps_gain(t, cde, population=population),
                "episodes": len(cde),
            }
        )
    return out


#: Table 3's columns: (key, first model, second model).
TABLE3_COLUMNS = (
    ("gain_T_K", "T", "K"),
    ("gain_TCDE_K", "TCDE", "K"),
    ("gain_TFDE_K", "TFDE", "K"),
    ("gain_TCDE_T", "TCDE", "T"),
    ("gain_TFDE_T", "TFDE", "T"),
)


def _cost_table(
    rows: Iterable[Row], columns: Sequence[tuple[str, str, str]]
) -> list[dict[str, Any]]:
    out = []
    for cell, by_model in cells(rows).items():
        entry: dict[str, Any] = _head(cell)
        any_value = False
        for key, first, second in columns:
            a, b = by_model.get(first), by_model.get(second)
            entry[key] = cost_gain(a, b) if a and b else math.nan
            any_value = any_value or bool(a and b)
        if any_value:
            out.append(entry)
    return out


#: Table 3's oracle columns, when the grid has the oracle K+D (simbridge.sim.truth).
ORACLE_COLUMNS = (("gain_K+D_K", "K+D", "K"), ("gain_K+D_T", "K+D", "T"))


def table3_columns(rows: Iterable[Row]) -> tuple[tuple[str, str, str], ...]:
    """Table 3's columns for these rows: the paper's five, and the oracle's when it ran."""
    has_oracle = any(r["model"] == "K+D" for r in rows)
    return TABLE3_COLUMNS + (ORACLE_COLUMNS if has_oracle else ())


def table3(rows: Iterable[Row]) -> list[dict[str, Any]]:
    """Table 3 rows: cost gains T/K, TCDE/K, TFDE/K, TCDE/T, TFDE/T per cell (and K+D/K,
    K+D/T when the grid has the oracle)."""
    rows = list(rows)
    return _cost_table(rows, table3_columns(rows))


def _base_model(model: str) -> str | None:
    return model[: -len("+D")] if model.endswith("+D") else None


def extra_model_columns(rows: Sequence[Row]) -> list[tuple[str, str, str]]:
    """``(gain_<model>_<other>, model, other)`` for every model beyond the paper's four against
    K, T and its base model (``TFDE+D`` against ``TFDE``)."""
    models = sorted({r["model"] for r in rows} - set(PAPER_MODELS))
    columns: list[tuple[str, str, str]] = []
    for m in models:
        for other in dict.fromkeys(("K", "T", _base_model(m))):
            if other is not None and other != m:
                columns.append((f"gain_{m}_{other}", m, other))
    return columns


def extra_model_gains(rows: Sequence[Row]) -> list[dict[str, Any]]:
    """Cost gains of :func:`extra_model_columns`, keyed ``gain_<model>_<other>``."""
    columns = extra_model_columns(rows)
    return _cost_table(rows, columns) if columns else []


def _by(rows: Iterable[Row], key: Callable[[Row], Any]) -> dict[Any, list[Row]]:
    out: dict[Any, list[Row]] = defaultdict(list)
    for r in rows:
        out[key(r)].append(r)
    return dict(out)


def reached_fraction(rows: Iterable[Row]) -> dict[str, float]:
    """Per model, the fraction of its episodes that reached the target."""
    return {
        m: sum(_truthy(r["reached"]) for r in rs) / len(rs)
        for m, rs in sorted(_by(rows, lambda r: r["model"]).items())
    }


def outcome_counts(rows: Iterable[Row]) -> dict[str, dict[str, int]]:
    """Per model: episodes, reached, failed (distance limit) and timed out."""
    out = {}
    for m, rs in sorted(_by(rows, lambda r: r["model"]).items()):
        reached = sum(_truthy(r["reached"]) for r in rs)
        failed = sum(_truthy(r["failed"]) for r in rs)
        out[m] = {
            "episodes": len(rs),
            "reached": reached,
            "failed": failed,
            "timed_out": len(rs) - reached - failed,
        }
    return out


def velocity_violation_share(rows: Sequence[Row]) -> float:
    """Of the MPC-controlled steps of ``rows``, the share whose true velocity has a component
    above 1.005 x the MPC's bound (NaN when no row has the columns or no MPC step)."""
    counted = [r for r in rows if r.get("mpc_steps") not in (None, "")]
    steps = sum(int(r["mpc_steps"]) for r in counted)
    if steps == 0:
        return math.nan
    return sum(int(r["velocity_violation_steps"]) for r in counted) / steps


def velocity_violations(rows: Iterable[Row]) -> list[dict[str, Any]]:
    """One row per (observation, estimator, disturbance) cell: ``{"obs", "state",
    "disturbance", "<MODEL>": share}`` (:func:`velocity_violation_share`)."""
    return [
        {**_head(cell), **{m: velocity_violation_share(rs) for m, rs in by_model.items()}}
        for cell, by_model in cells(rows).items()
    ]


def position_violations(rows: Iterable[Row]) -> list[dict[str, Any]]:
    """Per cell and model, the share of MPC steps whose TRUE position has |x| or |y| above
    the MPC's bound (columns ``position_violation_steps``, ``mpc_steps``), apart from the
    velocity: ``{"obs", "state", "disturbance", "<MODEL>": share}``."""
    out = []
    for cell, by_model in cells(rows).items():
        entry: dict[str, Any] = _head(cell)
        for m, rs in by_model.items():
            counted = [r for r in rs if r.get("position_violation_steps") not in (None, "")]
            steps = sum(int(r["mpc_steps"]) for r in counted)
            entry[m] = (
                sum(int(r["position_violation_steps"]) for r in counted) / steps
                if steps
                else math.nan
            )
        out.append(entry)
    return out


def box_violations(
    rows: Iterable[Row],
    *,
    by: Callable[[Row], Any] = lambda r: r["model"],
    mpc_only: bool = False,
) -> dict[Any, dict[str, float]]:
    """How often and by how much the TRUE state leaves the MPC's state box, per group.

    ``fraction``: of episodes with at least one step outside; ``steps_mean``: mean steps outside
    per episode; ``steps_share``: steps outside / all counted steps; ``excess_mean`` and
    ``excess_max``: mean and max over episodes of the largest excess (0 when never outside).
    ``mpc_only``: count only the steps the MPC controlled (columns ``mpc_box_violation_steps``,
    ``mpc_max_box_excess``; rows without them are skipped), not the random exploration.
    """
    steps_key = "mpc_box_violation_steps" if mpc_only else "box_violation_steps"
    excess_key = "mpc_max_box_excess" if mpc_only else "max_box_excess"
    rows = [r for r in rows if r.get(steps_key) is not None]
    out = {}
    for key, rs in sorted(_by(rows, by).items(), key=lambda kv: str(kv[0])):
        steps_out = np.array([float(r[steps_key]) for r in rs])
        excess = np.array([float(r[excess_key]) for r in rs])
        total_steps = float(sum(float(r["steps"]) for r in rs))
        out[key] = {
            "episodes": len(rs),
            "fraction": float(np.mean(steps_out > 0)),
            "steps_mean": float(steps_out.mean()),
            "steps_share": float(steps_out.sum() / total_steps) if total_steps else math.nan,
            "excess_mean": float(excess.mean()),
            "excess_max": float(excess.max()),
        }
    return out
