"""Report of a sweep: ``summary.json`` (data), ``tables.md`` (ours beside the paper's) and
``figures/*.png``.

The paper's numbers (Barreno, Parras, Zazo 2023, Tables 1-3) are transcribed below; every cell of
``tables.md`` reads ``ours (paper)``.  Metric definitions and their ambiguities are documented in
:mod:`simbridge.experiments.metrics`.

Size: the paper's Tables 1-3 are transcribed here (about 70 lines of data) beside the code
that prints ours next to them.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from simbridge.experiments import intervals, metrics
from simbridge.experiments.figures import DISTURBANCE_NAMES as _NAMES
from simbridge.experiments.figures import write_figures
from simbridge.sim.plants.spec import PaperPlantSpec, parse_plant

__all__ = [
    "PAPER_TABLE1",
    "PAPER_TABLE2",
    "PAPER_TABLE3",
    "IDENTIFICATION_TARGETS",
    "NO_FIELD_GAIN_TARGET",
    "PLANT_GAINS",
    "build_plant_summary",
    "build_summary",
    "plant_cells",
    "render_plant_section",
    "render_plant_tables",
    "render_tables",
    "write_report",
]

_D = ("none", "swirl", "hcurrent", "vcurrent", "constant")
_OS = (("T", "N"), ("P", "N"), ("P", "KF"))


def _rows(values: Sequence[Sequence[Any]]) -> dict[tuple[str, str, str], Any]:
    keys = [(o, s, d) for (o, s) in _OS for d in _D]
    return dict(zip(keys, values, strict=True))


#: Table 1: detection [swirl, hcurrent, vcurrent, constant], p error, error, time, steps gains.
PAPER_TABLE1 = _rows(
    [
        ([0.04, 0.01, 0.03, 0.92], 0.00, -0.09, -0.36, 0.00),
        ([0.94, 0.01, 0.01, 0.04], 8.44, 85.51, 44.24, 48.74),
        ([0.00, 0.86, 0.00, 0.14], 8.60, 89.33, 15.81, 43.94),
        ([0.00, 0.00, 0.67, 0.33], 12.09, 87.52, 29.01, 44.73),
        ([0.00, 0.00, 0.00, 1.00], 0.00, 93.31, 34.79, 40.62),
        ([0.00, 0.45, 0.39, 0.16], 3.19, -0.12, -11.47, 0.09),
        ([0.94, 0.02, 0.01, 0.03], 12.59, 3.70, -5.68, 15.81),
        ([0.00, 0.64, 0.15, 0.21], 81.88, 6.90, -2.79, 30.98),
        ([0.00, 0.14, 0.59, 0.27], 118.96, 0.49, -3.70, 22.69),
        ([0.00, 0.03, 0.03, 0.94], 0.51, 7.85, 10.21, 25.98),
        ([0.00, 0.33, 0.23, 0.44], 0.54, 0.04, -6.61, 0.03),
        ([0.93, 0.03, 0.02, 0.02], 30.37, 5.14, 0.42, 15.97),
        ([0.02, 0.59, 0.14, 0.25], 75.99, 6.60, -1.28, 28.97),
        ([0.00, 0.12, 0.62, 0.26], 95.53, -0.28, -11.69, 16.89),
        ([0.00, 0.04, 0.00, 0.96], 1.19, 7.51, -25.41, -1.30),
    ]
)
#: Table 2: error, time, steps gains of TCDE over T.
PAPER_TABLE2 = _rows(
    [
        (-0.12, -1.42, 0.00),
        (-10.77, -26.62, -28.85),
        (53.07, 39.32, 41.14),
        (57.04, 32.91, 32.56),
        (93.31, 52.98, 40.62),
        (-0.03, 0.38, 0.00),
        (-7.58, -37.30, -32.00),
        (6.38, 29.63, 29.67),
        (2.12, 23.15, 20.16),
        (7.86, 31.83, 25.98),
        (0.06, 5.47, 0.00),
        (-8.82, -37.73, -37.74),
        (6.04, 23.72, 21.09),
        (1.61, 3.42, 8.87),
        (7.53, 10.39, -1.30),
    ]
)
#: Table 3: cost gains T/K, TCDE/K, TFDE/K, TCDE/T, TFDE/T.
PAPER_TABLE3 = _rows(
    [
        (0.00, 0.00, 0.00, 0.00, 0.00),
        (-54.33, -149.55, -3.15, -61.70, 33.16),
        (-46.24, -2.85, -1.92, 29.67, 30.30),
        (-59.70, -2.99, -1.71, 35.51, 36.31),
        (-91.37, -0.33, -0.33, 47.57, 47.57),
        (3.60, 3.60, 3.62, -0.00, 0.02),
        (-0.36, -12.38, 1.92, -11.98, 2.27),
        (-2.18, 2.19, 2.36, 4.27, 4.44),
        (-5.92, 3.26, 3.55, 8.67, 8.94),
        (-21.40, 2.85, 2.85, 19.98, 19.98),
        (5.93, 5.93, 5.93, -0.00, 0.00),
        (4.80, -8.85, 9.21, -14.34, 4.64),
        (-0.48, 5.62, 6.40, 6.07, 6.85),
        (0.80, 5.74, 6.52, 4.98, 5.77),
        (-15.17, 10.41, 10.41, 22.21, 22.21),
    ]
)
PAPER_REACHED = 0.98  # "only a 2% of the simulations timed out"



# --------------------------------------------------------------------------- summary


def _clean(value: Any) -> Any:
    """NaN/inf to None (JSON has no NaN), recursively."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    if isinstance(value, np.floating | np.integer):
        return _clean(value.item())
    return value


def _box_by_disturbance(rows: Sequence[dict[str, Any]], *, mpc_only: bool) -> dict[str, Any]:
    by = metrics.box_violations(
        rows, by=lambda r: (r["model"], r["disturbance"]), mpc_only=mpc_only
    )
    return {f"{m}/{d}": v for (m, d), v in by.items()}


def _box_section(summary: dict[str, Any], key: str, title: str) -> list[str]:
    exp = summary["experiment"]
    table = summary.get(key) or {}
    if not table:
        return []
    out = [
        "",
        title,
        "",
        "| Model | Episodes with a violation | Mean steps outside | Share of steps "
        "| Mean max excess | Max excess |",
        "|---|---|---|---|---|---|",
    ]
    for m, b in table.items():
        out.append(
            f"| {m} | {_f(b['fraction'], 3)} | {_f(b['steps_mean'])} | "
            f"{_f(b['steps_share'], 4)} | {_f(b['excess_mean'], 3)} | {_f(b['excess_max'], 3)} |"
        )
    out += [
        "",
        "By disturbance (fraction of episodes with a violation / mean max excess):",
        "",
        "| Model | " + " | ".join(_NAMES.get(d, d) for d in exp["disturbances"]) + " |",
        "|---|" + "---|" * len(exp["disturbances"]),
    ]
    byd = summary.get(key + "_by_disturbance") or {}
    for m in table:
        cells = []
        for d in exp["disturbances"]:
            b = byd.get(f"{m}/{d}")
            cells.append(
                "—" if b is None else f"{_f(b['fraction'], 2)} / {_f(b['excess_mean'], 3)}"
            )
        out.append(f"| {m} | " + " | ".join(cells) + " |")
    by_obs = summary.get(key + "_by_observation") or {}
    if by_obs:
        labels = [f"{o}/{s}" for o, s in exp["observations_short"]]
        out += [
            "",
            "By observation setting (fraction of episodes with a violation / mean max excess):",
            "",
            "| Model | " + " | ".join(labels) + " |",
            "|---|" + "---|" * len(labels),
        ]
        for m in table:
            cells = []
            for label in labels:
                b = by_obs.get(f"{m}/{label}")
                cells.append(
                    "—" if b is None else f"{_f(b['fraction'], 2)} / {_f(b['excess_mean'], 3)}"
                )
            out.append(f"| {m} | " + " | ".join(cells) + " |")
    return out


def _mean_costs(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    out = []
    for cell, by_model in metrics.cells(rows).items():
        out.append(
            {
                "obs": cell[0],
                "state": cell[1],
                "disturbance": cell[2],
                **{m: metrics.mean(r["cost"] for r in rs) for m, rs in by_model.items()},
            }
        )
    return out


_INTERVAL_KEYS = (
    "error_gain_ci",
    "time_gain_ci",
    "steps_gain_ci",
    "steps_gain_both_reached",
    "steps_gain_both_reached_ci",
    "not_reached",
)


def _add_gain_intervals(
    table: list[dict[str, Any]], by_cell: dict[Any, dict[str, list[Any]]], model: str
) -> None:
    """Table 1/2 rows (``model`` against T): the 95 % paired bootstrap interval of each gain
    (:mod:`.intervals`), the steps gain over the initial states both reached, and the episodes
    each side did not reach the target."""
    for r in table:
        by_model = by_cell.get((r["obs"], r["state"], r["disturbance"]), {})
        t, td = by_model.get("T") or [], by_model.get(model) or []
        r["error_gain_ci"] = intervals.bootstrap_gain(t, td, "model_error").ci
        r["time_gain_ci"] = intervals.bootstrap_gain(t, td, "wall_s", population="reached").ci
        r["steps_gain_ci"] = intervals.bootstrap_gain(t, td, "steps", population="reached").ci
        both = intervals.bootstrap_gain(t, td, "steps", population="both")
        r["steps_gain_both_reached"] = both.gain
        r["steps_gain_both_reached_ci"] = both.ci
        r["not_reached"] = {
            "T": intervals.not_reached(t),
            model: intervals.not_reached(td),
        }


def _comparisons(
    by_cell: dict[Any, dict[str, list[Any]]], columns: Sequence[tuple[str, str, str]]
) -> list[dict[str, Any]]:
    """One :func:`intervals.paired_comparison` per cell and Table 3 column."""
    out = []
    for cell, by_model in by_cell.items():
        for _key, first, second in columns:
            a, b = by_model.get(first), by_model.get(second)
            if a and b:
                out.append(
                    {
                        "obs": cell[0],
                        "state": cell[1],
                        "disturbance": cell[2],
                        **intervals.paired_comparison(a, b, first=first, second=second),
                    }
                )
    return out


def _attach_intervals(table: list[dict[str, Any]], comparisons: list[dict[str, Any]]) -> None:
    """Each gain of ``table``'s cells gets its comparison's interval (``<key>_ci``) and whether
    it excludes zero (``<key>_significant``)."""
    for r in table:
        for c in comparisons:
            if (c["obs"], c["state"], c["disturbance"]) == (r["obs"], r["state"], r["disturbance"]):
                key = f"gain_{c['first']}_{c['second']}"
                r[key + "_ci"] = c["gain_ci"]
                r[key + "_significant"] = c["gain_significant"]


def build_summary(
    experiment: Any,
    rows: Sequence[dict[str, Any]],
    *,
    wall_s: float,
    runs: Sequence[dict[str, Any]] = (),
) -> dict[str, Any]:
    """summary.json: the issue's keys first, then what else we measured."""
    t1 = metrics.table1(rows)
    t2 = metrics.table2(rows)
    t3 = metrics.table3(rows)
    by_cell = metrics.cells(rows)
    _add_gain_intervals(t1, by_cell, "TFDE")
    _add_gain_intervals(t2, by_cell, "TCDE")
    columns3 = metrics.table3_columns(rows)
    comparisons = _comparisons(by_cell, columns3)
    _attach_intervals(t3, comparisons)
    ours = metrics.extra_model_gains(rows)
    _attach_intervals(ours, _comparisons(by_cell, metrics.extra_model_columns(rows)))
    summary: dict[str, Any] = {
        "table1": [
            {
                k: r[k]
                for k in (
                    "obs",
                    "state",
                    "disturbance",
                    "detected",
                    "true_family",
                    "true_family_ci",
                    "p_error",
                    "p_error_ci",
                    "error_gain",
                    "time_gain",
                    "steps_gain",
                    *_INTERVAL_KEYS,
                )
            }
            for r in t1
        ],
        "table2": [
            {
                k: r[k]
                for k in (
                    "obs",
                    "state",
                    "disturbance",
                    "error_gain",
                    "time_gain",
                    "steps_gain",
                    *_INTERVAL_KEYS,
                )
            }
            for r in t2
        ],
        "table3": t3,
        "comparisons": comparisons,
        "reached_fraction": metrics.reached_fraction(rows),
        "episodes": len(rows),
        "wall_s": wall_s,
        # beyond the keys
        "experiment": {
            **experiment.resolved(),
            "observations_short": [[o.obs, o.state] for o in experiment.observations],
        },
        "source": experiment.source,
        "pilot_changes": experiment.pilot_changes(),
        "runs": list(runs),
        "outcomes": metrics.outcome_counts(rows),
        "our_models": ours,
        "box_violations": metrics.box_violations(rows),
        "box_violations_by_disturbance": _box_by_disturbance(rows, mpc_only=False),
        "box_violations_mpc": metrics.box_violations(rows, mpc_only=True),
        "box_violations_mpc_by_disturbance": _box_by_disturbance(rows, mpc_only=True),
        "box_violations_mpc_by_observation": {
            f"{m}/{o}": v
            for (m, o), v in metrics.box_violations(
                rows, by=lambda r: (r["model"], f"{r['obs']}/{r['state']}"), mpc_only=True
            ).items()
        },
        "mean_cost": _mean_costs(rows),
        "velocity_violations": metrics.velocity_violations(rows),
        "position_violations": metrics.position_violations(rows),
        "steps_time_paired": [
            {k: r[k] for k in ("obs", "state", "disturbance", "time_gain", "steps_gain")}
            for r in metrics.table1(rows, population="paired")
        ],
        "cells_episodes": {
            f"{r['obs']}/{r['state']}/{r['disturbance']}": r["episodes"] for r in t1
        },
    }
    return _clean(summary)


# --------------------------------------------------------------------------- markdown


def _f(value: Any, digits: int = 2) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "—"
    return f"{value:.{digits}f}"


def _vec(values: Sequence[Any] | None) -> str:
    if values is None:
        return "—"
    return "[" + " ".join(_f(v) for v in values) + "]"


def _pair(ours: str, paper: str | None) -> str:
    return ours if paper is None else f"{ours} ({paper})"


def _settings_lines(summary: dict[str, Any]) -> list[str]:
    exp = summary["experiment"]
    p = exp["pilot"]
    changes = summary["pilot_changes"]
    dist = exp["distributions"]
    fed = (
        "as raw observations (no KF, no identification)"
        if exp.get("burn_in_source") == "raw"
        else "through the Pilot (KF and identification as in flight)"
    )
    lines = [
        f"- experiment file `{summary['source']}` (`{exp['name']}`), seed base {exp['seed']}, "
        f"{exp['episodes']} initial states per disturbance",
        f"- disturbances {', '.join(exp['disturbances'])}; (observation, estimator) "
        f"{', '.join('(' + o + ', ' + s + ')' for o, s in exp['observations'])}; models "
        f"{', '.join(exp['models'])}",
        f"- partial-observation noise std {exp['noise_std']}; parameters k ~ U{dist['k_range']}, "
        f"centres ~ N(0, {dist['center_std']}), width ~ N({dist['width_mean']}, "
        f"{dist['width_std']}); initial states U[-{dist['position_range']}, "
        f"{dist['position_range']}]² × U[-{dist['velocity_range']}, {dist['velocity_range']}]²",
        f"- episode: reach radius {exp['episode']['reach_radius']} m, failure at "
        f"{exp['episode']['fail_distance']} m, at most {exp['episode']['max_steps']} steps",
        f"- burn-in (authors' random-control warm-up, not counted): {exp['burn_in_steps']} steps"
        + (f", fed {fed}" if exp["burn_in_steps"] else ""),
        f"- exploration {p['exploration']['steps']} steps; identification every "
        f"{p['identification']['every']} steps on at most {p['identification']['window']} samples "
        f"(first after {p['identification']['min_samples']}), zero threshold "
        f"{p['identification']['zero_threshold']}, ridge {p['identification']['ridge']}"
        + (
            f", residual model {p['identification']['residual_model']}"
            if "residual_model" in p["identification"]
            else ", residual eq. 22 with the estimated Â, B̂"
        ),
        f"- KF: R = diag({', '.join(_f(v * v, 3) for v in p['kalman']['observation_noise_std'])}), "
        f"Q = {_q_text(p['kalman'])}, "
        f"P0 = diag({', '.join(_f(v * v, 2) for v in p['kalman']['initial_std'])})"
        + (
            "; covariance propagated with the TRUE A (simulation only)"
            if exp.get("kf_covariance") == "true_a"
            else ""
        ),
        f"- MPC: N0 {p['mpc']['horizon']}, |u| <= {p['mpc']['input_bound'][0]}, state box "
        f"{p['mpc']['state_bound']}; FDE on at most {p['fde']['max_samples']} samples, "
        f"bounds ±{p['fde']['param_bound']}",
        "- pilot settings changed from the companion defaults: "
        + (", ".join(f"`{k}={v}`" for k, v in changes.items()) if changes else "none"),
    ]
    return lines


def _q_text(kalman: dict[str, Any]) -> str:
    full = kalman.get("process_noise_covariance")
    if full:
        return "[" + "; ".join(" ".join(_f(v, 3) for v in row) for row in full) + "]"
    return f"diag({', '.join(_f(v * v, 4) for v in kalman['process_noise_std'])})"


def _interval(ci: Sequence[Any] | None, digits: int = 2) -> str:
    """``[lo, hi]`` or — when there is no interval."""
    if not ci or any(v is None or (isinstance(v, float) and math.isnan(v)) for v in ci):
        return "—"
    return f"[{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]"


def _share_ci(share: Any, ci: Sequence[Any] | None) -> str:
    return "—" if share is None else f"{_f(share)} {_interval(ci)}"


def _paired(
    row: dict[str, Any], paper: Sequence[Any] | None, keys: Sequence[str], *, first: int = 0
) -> list[str]:
    """``ours (paper)`` cells for ``keys``; the paper's values start at ``paper[first]``."""
    return [
        _pair(_f(row[k]), _f(paper[first + i]) if paper else None) for i, k in enumerate(keys)
    ]


def _share_table(
    summary: dict[str, Any], models: list[str], key: str, title: str, note: str
) -> list[str]:
    """The per-cell, per-model shares of ``summary[key]`` with their note; nothing if empty."""
    if not _has_values(summary.get(key), models):
        return []
    return [
        *_cell_table(
            title, models, summary[key], lambda r, _pp: [_f(r.get(m), 3) for m in models]
        ),
        note,
        "",
    ]


def _cell_table(
    title: str,
    headers: Sequence[str],
    rows: Sequence[dict[str, Any]],
    cells: Callable[[dict[str, Any], Sequence[Any] | None], list[str]],
    *,
    paper: dict[tuple[str, str, str], Sequence[Any]] | None = None,
) -> list[str]:
    """A markdown table, one line per (obs, state, disturbance) cell: those three columns, then
    ``cells(row, paper_row)`` (``paper_row`` is None where the paper has no value)."""
    out = [
        title,
        "",
        "| Obs | State | Disturbance | " + " | ".join(headers) + " |",
        "|---|---|---|" + "---|" * len(headers),
    ]
    for r in rows:
        pp = (paper or {}).get((r["obs"], r["state"], r["disturbance"]))
        name = _NAMES.get(r["disturbance"], r["disturbance"])
        out.append(f"| {r['obs']} | {r['state']} | {name} | " + " | ".join(cells(r, pp)) + " |")
    return out + [""]


def _has_values(rows: Sequence[dict[str, Any]] | None, models: Sequence[str]) -> bool:
    return any(r.get(m) is not None for r in rows or () for m in models)


def _is_gain(key: str) -> bool:
    return not key.endswith(("_ci", "_significant"))


def _gain_ci(gain: Any, ci: Sequence[Any] | None) -> str:
    """``gain [lo, hi]`` with ``*`` when the interval excludes zero."""
    mark = "*" if intervals.excludes_zero(ci) else ""
    return f"{_f(gain)}{mark} {_interval(ci)}"


def _interval_table(name: str, model: str, rows: Sequence[dict[str, Any]]) -> list[str]:
    """Table 1/2's gains with their 95 % paired bootstrap intervals and reach failures."""
    out = _cell_table(
        f"### {name} — 95 % paired bootstrap intervals ({model} against T)",
        [
            "Error gain",
            "Time gain",
            "Steps gain",
            "Steps gain, both reached",
            f"Not reached T / {model}",
        ],
        rows,
        lambda r, _pp: [
            _gain_ci(r["error_gain"], r.get("error_gain_ci")),
            _gain_ci(r["time_gain"], r.get("time_gain_ci")),
            _gain_ci(r["steps_gain"], r.get("steps_gain_ci")),
            _gain_ci(r.get("steps_gain_both_reached"), r.get("steps_gain_both_reached_ci")),
            " / ".join(str((r.get("not_reached") or {}).get(m, "—")) for m in ("T", model)),
        ],
    )
    return out + [
        "Intervals: 95 % percentile bootstrap over the initial states, both models resampled "
        "together (the common-random-number pairing kept); `*` where the interval excludes "
        "zero. Time and steps gains average each model's episodes that reached the target; "
        "'both reached' keeps only the initial states both reached, so a failure is not dropped "
        "from one side only.",
        "",
    ]


def _comparison_table(comparisons: Sequence[dict[str, Any]]) -> list[str]:
    if not comparisons:
        return []
    out = [
        "### Table 3 — paired comparisons (95 % bootstrap intervals over initial states)",
        "",
        "| Obs | State | Disturbance | A/B | Gain, all episodes | Gain from the first MPC "
        "step | Not reached A / B | Both reached | Gain, both reached |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for c in comparisons:
        name = _NAMES.get(c["disturbance"], c["disturbance"])
        nr = c.get("not_reached") or {}
        out.append(
            f"| {c['obs']} | {c['state']} | {name} | {c['comparison']} | "
            f"{_gain_ci(c['gain'], c.get('gain_ci'))} | "
            f"{_gain_ci(c.get('gain_mpc'), c.get('gain_mpc_ci'))} | "
            f"{nr.get(c['first'], '—')} / {nr.get(c['second'], '—')} | {c['both_reached']} | "
            f"{_gain_ci(c.get('gain_both_reached'), c.get('gain_both_reached_ci'))} |"
        )
    return out + [
        "",
        "Gain A/B = 100 (C_B − C_A) / C_B in %. 'All episodes': the mean total cost over every "
        "episode whatever its outcome (Table 3). 'From the first MPC step': the same on the cost "
        "after the random exploration (column `mpc_cost`; the exploration is the same for "
        "every model with common random numbers, and with it half of the cost). 'Not reached': "
        "episodes that failed (20 m, which stops the cost) or timed out (500 steps of cost). "
        "'Both reached': the gain over the initial states both models reached. `*`: the 95 % "
        "interval excludes zero. `summary.json` key `comparisons`.",
        "",
    ]


def _paper_like(exp: dict[str, Any]) -> bool:
    """The paper's distributions, actuator box, noise and plant: its values are comparable."""
    return (
        exp["distributions"]["k_range"] == [-1.5, 1.5]
        and exp["pilot"]["mpc"]["input_bound"] == [2.0, 2.0]
        and exp["noise_std"] == 0.1
        and _exact_paper_plant(exp.get("plant"))
    )


def _exact_paper_plant(plant: Any) -> bool:
    """``plant:`` absent or the paper's plant with every knob at its default."""
    if plant is None:
        return True
    spec = parse_plant(plant)
    return isinstance(spec, PaperPlantSpec) and spec.is_default


def _runs_listed(summary: dict[str, Any]) -> str:
    """The sweep's runs for the tables' header: episodes, backend and wall time of each."""
    return ", ".join(
        f"{r['episodes_run']} on {r['backend']} in {r['wall_s']:.1f} s"
        for r in summary["runs"]
        if r
    )


def render_tables(summary: dict[str, Any]) -> str:
    """tables.md: every cell ``ours (paper)``; NaN/undefined as —.  A grid with a plant axis:
    :func:`render_plant_tables`."""
    if "by_plant" in summary:
        return render_plant_tables(summary)
    exp = summary["experiment"]
    paper_like = _paper_like(exp)
    out = [
        f"# Sweep `{exp['name']}`",
        "",
        (exp["description"] + "\n") if exp["description"] else "",
        f"**{summary['episodes']} episodes, wall time {summary['wall_s']:.1f} s** "
        f"({len(summary['runs'])} run(s): "
        + _runs_listed(summary)
        + ").",
        "",
        "Every cell reads `ours (paper)`"
        + (
            ""
            if paper_like
            else " — the paper's values are for its own settings, shown for "
            "reference only: this experiment changes them"
        )
        + ". Gains are in %, higher is better "
        "(definitions and ambiguities: `simbridge/metrics.py`). Each cell averages "
        f"{exp['episodes']} initial states.",
        "",
        "## Settings that produced these tables",
        "",
        *_settings_lines(summary),
        "",
    ]
    return "\n".join(out + _table_lines(summary, paper_like))


def _table_lines(summary: dict[str, Any], paper_like: bool) -> list[str]:
    """Tables 1-3, our models, outcomes, box and bound violations, mean costs and figures of
    one plant's summary (:func:`build_summary`)."""
    exp = summary["experiment"]
    out: list[str] = []
    p1 = PAPER_TABLE1 if paper_like else {}
    p2 = PAPER_TABLE2 if paper_like else {}
    p3 = PAPER_TABLE3 if paper_like else {}

    if summary["table1"]:
        out += _cell_table(
            "## Table 1 — FDE (TFDE against T)",
            [
                "Detected [S, H, V, C]",
                "True family [95 % CI]",
                "p error",
                "p error 95 % CI",
                "Error gain",
                "Time gain",
                "Steps gain",
            ],
            summary["table1"],
            lambda r, pp: [
                _pair(_vec(r["detected"]), _vec(pp[0]) if pp else None),
                _share_ci(r.get("true_family"), r.get("true_family_ci")),
                _pair(_f(r["p_error"]), _f(pp[1]) if pp else None),
                _interval(r.get("p_error_ci")),
                *_paired(r, pp, ("error_gain", "time_gain", "steps_gain"), first=2),
            ],
            paper=p1,
        )
        out += [
            "p error: mean relative parameter error in % over the episodes whose last "
            "detection is the true family (row None: mean |k̂| in m/s² over all episodes), with "
            "a 95 % bootstrap interval. True family: share of episodes whose family in use at the "
            "end is the true one (row None: the share that ends with a field, the false-field "
            "rate), with a 95 % Wilson interval. Steps and time gains average each model's "
            "episodes that reached the target.",
            "",
        ]
        out += _interval_table("Table 1", "TFDE", summary["table1"])
    if summary["table2"]:
        out += _cell_table(
            "## Table 2 — CDE (TCDE against T)",
            ["Error gain", "Time gain", "Steps gain"],
            summary["table2"],
            lambda r, pp: _paired(r, pp, ("error_gain", "time_gain", "steps_gain")),
            paper=p2,
        )
        out += _interval_table("Table 2", "TCDE", summary["table2"])
    if summary["table3"]:
        cols3 = [k for k in summary["table3"][0] if k.startswith("gain_") and _is_gain(k)]
        out += _cell_table(
            "## Table 3 — total cost gains",
            [k[5:].replace("_", "/") for k in cols3],
            summary["table3"],
            lambda r, pp: [
                _pair(
                    _f(r[k]) + ("*" if r.get(k + "_significant") else ""),
                    _f(pp[i]) if pp and i < len(pp) else None,
                )
                for i, k in enumerate(cols3)
            ],
            paper=p3,
        )
        out += [
            "`*`: the 95 % paired bootstrap interval of the gain excludes zero (table below); "
            "only those gains are findings. Gain A/B = 100 (C_B − C_A) / C_B over every "
            "episode of the cell, whatever its outcome.",
            "",
        ]
        out += _comparison_table(summary.get("comparisons") or [])
    if summary["our_models"]:
        keys = [k for k in summary["our_models"][0] if k.startswith("gain_") and _is_gain(k)]
        out += _cell_table(
            "## Our models — cost gains (beyond the paper)\n\n"
            "`gain_A_B` = 100 (C_B − C_A) / C_B: positive when A costs less than B; its 95 % "
            "paired bootstrap interval over the initial states, `*` where it excludes zero.",
            [k[5:].replace("_", "/") for k in keys],
            summary["our_models"],
            lambda r, _pp: [
                "—" if _f(r[k]) == "—" else _gain_ci(r[k], r.get(k + "_ci")) for k in keys
            ],
        )
    out += [
        "## Outcomes per model",
        "",
        "| Model | Episodes | Reached | Failed (20 m) | Timed out "
        "| Reached fraction (paper: 0.98 overall) |",
        "|---|---|---|---|---|---|",
    ]
    for m, o in summary["outcomes"].items():
        out.append(
            f"| {m} | {o['episodes']} | {o['reached']} | {o['failed']} | {o['timed_out']} | "
            f"{_f(summary['reached_fraction'][m], 3)} |"
        )
    out += _box_section(
        summary,
        "box_violations_mpc",
        "## True state outside the MPC's state box (|x|, |y| > 10 m or |v| > 2 m/s), MPC steps",
    )
    out += _box_section(
        summary,
        "box_violations",
        "## The same over all counted steps (including the random exploration)",
    )
    out.append("")
    out += _share_table(
        summary,
        exp["models"],
        "velocity_violations",
        "## True velocity above its bound (share of MPC steps with a |v_i| above 1.005 × "
        "the bound)",
        "Of the steps the MPC controlled (the random exploration left out), the share whose "
        "TRUE next state has a velocity component above 1.005 × the MPC's bound (2 m/s): "
        "what the disturbance-aware models (+D) and the oracle K+D (the true field in the "
        "prediction) are for. `summary.json` key `velocity_violations`.",
    )
    out += _share_table(
        summary,
        exp["models"],
        "position_violations",
        "## True position outside its bound (share of MPC steps with |x| or |y| above "
        "the bound)",
        "The position excursions on their own (|x| or |y| above 10 m, the MPC's soft state "
        "box), over the same MPC steps. `summary.json` key `position_violations`.",
    )
    out += _cell_table(
        "## Mean total cost per model",
        exp["models"],
        summary["mean_cost"],
        lambda r, _pp: [_f(r.get(m), 0) for m in exp["models"]],
    )
    figs = summary.get("figures") or []
    if figs:
        out += ["## Figures", ""] + [f"![{Path(f).stem}]({f})" for f in figs] + [""]
    return out


# --------------------------------------------------------------------------- plant axis

#: Issue 21's must-show on held-out mismatch grids, per true family: (comparison, target) of
#: TFDE's share ending with a field ("none": false fields) or on the true family.
IDENTIFICATION_TARGETS: dict[str, tuple[str, float]] = {
    "none": ("<=", 0.10),
    "swirl": (">=", 0.8),
    "hcurrent": (">=", 0.6),
    "vcurrent": (">=", 0.6),
    "constant": (">=", 0.8),
}
#: Issue 21: "TFDE/T cost gain >= -1 % in every no-field cell" (%).
NO_FIELD_GAIN_TARGET = -1.0
#: The cost comparisons against T printed per plant and cell (when the grid has the models).
PLANT_GAINS = (("TFDE", "T"), ("TFDE+D", "T"))


def _meets(value: float | None, op: str, target: float) -> bool | None:
    if value is None or not math.isfinite(value):
        return None
    return value <= target if op == "<=" else value >= target


def plant_cells(rows: Sequence[dict[str, Any]], plants: Sequence[str]) -> list[dict[str, Any]]:
    """One entry per (plant variant, obs, state, disturbance): TFDE's identification share
    (for "none" the share ending with a field, else ending on the true family) with its Wilson
    interval and issue 21's target, and each :data:`PLANT_GAINS` comparison in full
    (:func:`intervals.paired_comparison`, keyed ``"TFDE/T"``)."""
    out = []
    for name in plants:
        mine = [r for r in rows if r.get("plant") == name]
        for cell, by_model in metrics.cells(mine).items():
            entry: dict[str, Any] = {
                "plant": name,
                "obs": cell[0],
                "state": cell[1],
                "disturbance": cell[2],
            }
            fde = by_model.get("TFDE")
            if fde:
                share, ci = metrics.true_family_share(fde)
                op, target = IDENTIFICATION_TARGETS.get(cell[2], (">=", math.nan))
                entry["identification"] = {
                    "share": share,
                    "ci": list(ci),
                    "episodes": len(fde),
                    "measures": "false_fields" if cell[2] == "none" else "true_family",
                    "target": [op, target],
                    "meets_target": _meets(share, op, target),
                }
            gains = {}
            for first, second in PLANT_GAINS:
                a, b = by_model.get(first), by_model.get(second)
                if a and b:
                    c = intervals.paired_comparison(a, b, first=first, second=second)
                    if cell[2] == "none" and (first, second) == ("TFDE", "T"):
                        c["target"] = [">=", NO_FIELD_GAIN_TARGET]
                        c["meets_target"] = _meets(c["gain"], ">=", NO_FIELD_GAIN_TARGET)
                    gains[c["comparison"]] = c
            entry["gains"] = gains
            out.append(entry)
    return out


def build_plant_summary(
    experiment: Any,
    rows: Sequence[dict[str, Any]],
    *,
    wall_s: float,
    runs: Sequence[dict[str, Any]] = (),
) -> dict[str, Any]:
    """summary.json of a grid with a plant axis: ``plant_cells`` (:func:`plant_cells`), and
    ``by_plant``: per variant the whole one-plant summary (:func:`build_summary` of
    :meth:`Experiment.variant` on that variant's rows), every table broken down by plant."""
    names = list(experiment.plant_names)
    by_plant = {
        name: build_summary(
            experiment.variant(name),
            [r for r in rows if r.get("plant") == name],
            wall_s=math.nan,  # the sweep's wall time is not per plant (top-level wall_s)
        )
        for name in names
    }
    return _clean(
        {
            "plants": [v.as_dict() for v in experiment.plants],
            "plant_cells": plant_cells(rows, names),
            "episodes": len(rows),
            "wall_s": wall_s,
            "experiment": {
                **experiment.resolved(),
                "observations_short": [[o.obs, o.state] for o in experiment.observations],
            },
            "source": experiment.source,
            "pilot_changes": experiment.pilot_changes(),
            "runs": list(runs),
            "by_plant": by_plant,
        }
    )


def _plant_text(plant: Any) -> str:
    if isinstance(plant, dict):
        return "{" + ", ".join(f"{k}: {_plant_text(v)}" for k, v in plant.items()) + "}"
    if isinstance(plant, list):
        return "[" + ", ".join(_plant_text(v) for v in plant) + "]"
    return str(plant)


def _mark(meets: bool | None) -> str:
    return " ✗" if meets is False else ""


def render_plant_section(summary: dict[str, Any]) -> list[str]:
    """Markdown of the plant axis: per (observation, estimator) setting, TFDE's identification
    per plant and field with Wilson intervals, and the cost gains of :data:`PLANT_GAINS` with
    their paired intervals (``simbridge sweep`` also prints these lines)."""
    exp = summary["experiment"]
    dists = exp["disturbances"]
    cells = summary["plant_cells"]
    out = [
        "## Plant variants: identification and cost gains",
        "",
        "| Plant | `plant:` |",
        "|---|---|",
        *(f"| {v['name']} | `{_plant_text(v['plant'])}` |" for v in summary["plants"]),
        "",
    ]
    for obs, state in exp["observations_short"]:
        mine = [c for c in cells if (c["obs"], c["state"]) == (obs, state)]
        at = {(c["plant"], c["disturbance"]): c for c in mine}
        head = "| Plant | " + " | ".join(_NAMES.get(d, d) for d in dists) + " |"
        rule = "|---|" + "---|" * len(dists)
        if any("identification" in c for c in mine):
            out += [
                f"### TFDE's identification, {obs}/{state}",
                "",
                head.replace("| None |", "| None (false fields) |", 1),
                rule,
            ]
            for v in summary["plants"]:
                row = []
                for d in dists:
                    ident = (at.get((v["name"], d)) or {}).get("identification")
                    row.append(
                        "—"
                        if ident is None
                        else f"{_share_ci(ident['share'], ident['ci'])} "
                        f"({ident['episodes']}){_mark(ident['meets_target'])}"
                    )
                out.append(f"| {v['name']} | " + " | ".join(row) + " |")
            targets = ", ".join(
                f"{_NAMES.get(d, d)} {op} {t:g}" for d, (op, t) in IDENTIFICATION_TARGETS.items()
            )
            out += [
                "",
                "None: the share of TFDE's no-field episodes that end with a field (false "
                "fields); the other columns: the share that ends on the true family. 95 % Wilson "
                "intervals, (episodes). `✗`: the share misses issue 21's target "
                f"({targets}).",
                "",
            ]
        present = {k for c in mine for k in c["gains"]}
        for comp in (f"{a}/{b}" for a, b in PLANT_GAINS if f"{a}/{b}" in present):
            out += [f"### Cost gain {comp}, {obs}/{state} (%)", "", head, rule]
            for v in summary["plants"]:
                row = []
                for d in dists:
                    g = ((at.get((v["name"], d)) or {}).get("gains") or {}).get(comp)
                    if g is None:
                        row.append("—")
                        continue
                    nr = g["not_reached"]
                    row.append(
                        f"{_gain_ci(g['gain'], g['gain_ci'])}"
                        f"{_mark(g.get('meets_target'))} "
                        f"(not reached {nr[g['first']]}/{nr[g['second']]})"
                    )
                out.append(f"| {v['name']} | " + " | ".join(row) + " |")
            out += [
                "",
                f"Gain {comp} = 100 (C_T − C_{comp.split('/')[0]}) / C_T over every episode of the "
                "cell, with its 95 % paired bootstrap interval over the initial states; `*`: the "
                "interval excludes zero; (not reached: episodes of each model that did not "
                "reach the target)."
                + (
                    f" `✗`: below issue 21's {NO_FIELD_GAIN_TARGET:g} % in a no-field cell."
                    if comp == "TFDE/T"
                    else ""
                ),
                "",
            ]
    return out


def render_plant_tables(summary: dict[str, Any]) -> str:
    """tables.md of a grid with a plant axis: the settings, :func:`render_plant_section`, then
    per plant variant every table of a one-plant sweep (the paper's values beside ours on the
    exact paper plant only)."""
    exp = summary["experiment"]
    out = [
        f"# Sweep `{exp['name']}`",
        "",
        (exp["description"] + "\n") if exp["description"] else "",
        f"**{summary['episodes']} episodes, {len(summary['plants'])} plant variants, wall time "
        f"{summary['wall_s']:.1f} s** ({len(summary['runs'])} run(s): "
        + _runs_listed(summary)
        + ").",
        "",
        "Every plant variant runs the same initial states with the same seeds (common random "
        "numbers across plants as across models). Gains are in %, higher is better. Each "
        f"cell averages {exp['episodes']} initial states. In each plant's own tables a cell "
        "reads `ours (paper)` on the exact paper plant only.",
        "",
        "## Settings that produced these tables",
        "",
        *_settings_lines(summary),
        "- plant variants: "
        + "; ".join(f"{v['name']} `{_plant_text(v['plant'])}`" for v in summary["plants"]),
        "",
        *render_plant_section(summary),
    ]
    for v in summary["plants"]:
        one = summary["by_plant"][v["name"]]
        out += [f"## Plant `{v['name']}`: `{_plant_text(v['plant'])}`", ""]
        out += [
            ("#" + line) if line.startswith("#") else line
            for line in _table_lines(one, _paper_like(one["experiment"]))
        ]
    return "\n".join(out)


def write_report(
    experiment: Any,
    rows: Sequence[dict[str, Any]],
    out_dir: Path,
    *,
    wall_s: float,
    runs: Sequence[dict[str, Any]] = (),
    trajectories: dict[str, dict[str, Any]] | None = None,
    figures: bool = True,
) -> dict[str, Any]:
    """Write summary.json, tables.md and figures/ into ``out_dir``; returns the summary.  A
    grid with a plant axis (:func:`build_plant_summary`): ``trajectories`` is keyed by plant
    variant, and each variant's figures go to ``figures/<variant>/``."""
    out_dir = Path(out_dir)
    if experiment.plants:
        summary = build_plant_summary(experiment, rows, wall_s=wall_s, runs=runs)
        for name in experiment.plant_names if figures else ():
            paths = write_figures(
                experiment.variant(name),
                [r for r in rows if r.get("plant") == name],
                out_dir / "figures" / name,
                (trajectories or {}).get(name),
                label=f"plant {name}",
            )
            summary["by_plant"][name]["figures"] = [str(p.relative_to(out_dir)) for p in paths]
    else:
        summary = build_summary(experiment, rows, wall_s=wall_s, runs=runs)
    if figures and not experiment.plants:
        paths = write_figures(experiment, rows, out_dir / "figures", trajectories)
        summary["figures"] = [str(p.relative_to(out_dir)) for p in paths]
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=1), encoding="utf-8")
    (out_dir / "tables.md").write_text(render_tables(summary), encoding="utf-8")
    return summary


# --------------------------------------------------------------------------- ablations


def _cell_metrics(by_model: dict[str, list[dict[str, Any]]], disturbance: str) -> dict[str, float]:
    def g(a: str, b: str) -> float:
        ra, rb = by_model.get(a), by_model.get(b)
        return metrics.cost_gain(ra, rb) if ra and rb else math.nan

    def frac(model: str, pred) -> float:
        rs = by_model.get(model) or []
        return sum(1 for r in rs if pred(r)) / len(rs) if rs else math.nan

    fde = by_model.get("TFDE") or []
    det = metrics.detection_proportions(fde) if fde else [math.nan] * 4
    true_share = (
        det[metrics.FDE_ORDER.index(disturbance)] if disturbance in metrics.FDE_ORDER else math.nan
    )
    return {
        "T/K": g("T", "K"),
        "TCDE/T": g("TCDE", "T"),
        "TFDE/T": g("TFDE", "T"),
        "TFDE/K": g("TFDE", "K"),
        "T reached": frac("T", lambda r: bool(r["reached"])),
        "TFDE reached": frac("TFDE", lambda r: bool(r["reached"])),
        "TFDE detects true": true_share,
        "T model error": metrics.mean(r["model_error"] for r in by_model.get("T") or []),
    }


def ablation_table(
    runs: dict[str, Sequence[dict[str, Any]]],
    *,
    max_index: int | None = None,
    columns: Sequence[str] = (
        "T/K",
        "TCDE/T",
        "TFDE/T",
        "TFDE/K",
        "T reached",
        "TFDE reached",
        "TFDE detects true",
        "T model error",
    ),
) -> str:
    """Markdown: one row per (run, cell) with Table 3's gains and diagnostics.  ``max_index``
    keeps the initial states ``index < max_index`` (to pair a full run with a 30-state
    ablation: the seeds are shared)."""
    head = "| Run | Cell | " + " | ".join(columns) + " |"
    out = [head, "|---|---|" + "---|" * len(columns)]
    for name, rows in runs.items():
        sel = [r for r in rows if max_index is None or int(r["index"]) < max_index]
        for cell, by_model in metrics.cells(sel).items():
            vals = _cell_metrics(by_model, cell[2])
            label = f"{cell[0]}/{cell[1]} {_NAMES.get(cell[2], cell[2])}"
            cells_txt = []
            for c in columns:
                v = vals[c]
                digits = (
                    4 if c == "T model error" else (2 if "reached" in c or "detects" in c else 1)
                )
                cells_txt.append(_f(v, digits))
            out.append(f"| {name} | {label} | " + " | ".join(cells_txt) + " |")
    return "\n".join(out)
