"""``simbridge bench-hold``: station keeping, measured.

For each shipped field type (``config/scenarios/<type>.yaml``: its field, initial state and
target), each model (default K, T, TFDE, TFDE+D) and each observation (total: no noise;
partial: the file's noise, 0.1 m and m/s), the companion's default Pilot (KF, trajectory
identification, updates applied 5 steps after they start, computed inline so runs are
deterministic) flies from the initial state to the target; once within the reach radius it
keeps flying for ``settle_s + window_s`` and the hold error is the true distance to the target
over the last ``window_s`` (15 s): its RMS, its maximum, and the norm of its mean (the steady
offset).  A run that does not reach within ``max_steps`` counts as not reached.  Each figure is
the median over the seeds (noise and exploration streams of ``episode_streams(seed)``).

In-process (no MAVLink), the same Pilot and physics as ``simbridge episode``.  With
``autopilot`` ``ardusub`` the Pilot's inputs go through ArduSub's GUIDED as velocity setpoints
(:mod:`simbridge.sim.profiles`), and the model ``ardusub-poshold`` is the vehicle's own
controllers with no companion at all: GUIDED to the target by its waypoint navigator
(guided_set_destination), then POSHOLD from the moment it is first within the reach radius
(it holds the point where it entered POSHOLD, as a pilot's switch does).  Its controllers see
the vehicle's own estimate (the truth on the paper plant), so its two observation rows agree.

``--plant bluerov2`` flies the BlueROV2 scenarios instead (``config/scenarios/bluerov2-<type>``:
the fields as water velocity with turbulence; partial observation is the vehicle's fused
sensors, total the exact state), through the same code path as ``simbridge episode``; by
default through ArduSub (``--autopilot ardusub``) and with ``ardusub-poshold`` among the models.
There ArduSub's own controllers see the fused estimate, so its two observation rows differ.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.argtypes import non_negative_float, positive_float, positive_int

__all__ = ["HoldResult", "hold_run", "register"]

FIELDS = ("none", "swirl", "hcurrent", "vcurrent", "constant")
MODELS = ("K", "T", "TFDE", "TFDE+D")
#: the vehicle's own controllers, no companion (ArduSub profile only)
VEHICLE_MODELS = ("ardusub-poshold",)
OBSERVATIONS = ("total", "partial")
PLANTS = ("paper", "bluerov2")


def scenario_name(field: str, plant: str = "paper") -> str:
    """The shipped scenario of ``field`` for ``plant`` (``bluerov2-<field>`` on bluerov2)."""
    return f"bluerov2-{field}" if plant == "bluerov2" else field


@dataclass(frozen=True)
class HoldResult:
    field: str
    model: str
    observation: str
    seed: int
    reached: bool
    reach_step: int | None
    rms_m: float | None  # over the window
    max_m: float | None
    offset_m: float | None  # |mean(position - target)| over the window


def hold_error_stats(positions_ne_m: np.ndarray, target_ne_m: np.ndarray) -> tuple[float, ...]:
    """``(rms, max, |mean|)`` of the error ``positions (k, 2) - target (2,)`` in metres."""
    err = np.asarray(positions_ne_m, dtype=float) - np.asarray(target_ne_m, dtype=float)
    dist = np.hypot(err[:, 0], err[:, 1])
    return (
        float(np.sqrt(np.mean(dist**2))),
        float(np.max(dist)),
        float(np.hypot(*np.mean(err, axis=0))),
    )


def hold_run(
    field: str,
    model: str,
    observation: str,
    seed: int,
    *,
    settle_s: float = 15.0,
    window_s: float = 15.0,
    max_steps: int | None = None,
    autopilot: str = "ideal",
    plant: str = "paper",
) -> HoldResult:
    """One station-keeping run; see the module docstring."""
    from companion.nav.config import ModelKind, load_pilot_config
    from companion.nav.pilot import Pilot
    from simbridge.sim.episode import EpisodeStepper, Until
    from simbridge.sim.scenario import episode_streams, load_scenario, observation_noise

    spec = load_scenario(scenario_name(field, plant))
    streams = episode_streams(seed)
    scenario = spec.resolve(streams, noise_std=observation_noise(spec, observation))
    if max_steps is None:
        max_steps = scenario.max_steps
    stepper = EpisodeStepper(
        scenario, noise_rng=streams.noise, wire_float32=False, until=Until.NEVER,
        plant_rng=streams.plant, sensor_rng=streams.sensors,
    )
    dt = scenario.dt_s
    hold_steps = int(round((settle_s + window_s) / dt))
    window = int(round(window_s / dt))
    reach_step = None
    if model in VEHICLE_MODELS:
        step = _poshold_stepper(stepper, scenario)
        close = None
    else:
        config = load_pilot_config(None, model=ModelKind(model))
        pilot = Pilot(config, rng=streams.exploration)
        pilot.set_goal(scenario.target_ne_m)
        step = pilot_stepper(stepper, pilot, scenario, config, autopilot)
        close = pilot.close
    try:
        while True:
            step(reach_step is not None)
            if reach_step is None:
                if stepper.truth.distance_m < scenario.reach_radius_m:
                    reach_step = stepper.n
                elif stepper.n >= max_steps:
                    break
            elif stepper.n - reach_step >= hold_steps:
                break
    finally:
        if close is not None:
            close()
    if reach_step is None:
        return HoldResult(field, model, observation, seed, False, None, None, None, None)
    positions = np.asarray(stepper.states[-window:])[:, :2]
    rms, peak, offset = hold_error_stats(positions, np.asarray(scenario.target_ne_m))
    return HoldResult(field, model, observation, seed, True, reach_step, rms, peak, offset)


def pilot_stepper(stepper: Any, pilot: Any, scenario: Any, config: Any, autopilot: str) -> Any:
    """One step of the companion's Pilot, through the vehicle named by ``autopilot``."""
    from companion.nav.navigation import velocity_setpoint
    from simbridge.sim.episode import guided_profile

    profile = guided_profile(autopilot, scenario, stepper.truth)

    def step(_holding: bool) -> None:
        u, rec = pilot.step(stepper.observe(), **stepper.vehicle_report(autopilot))
        if profile is None:
            stepper.advance(u)
        else:
            v = velocity_setpoint(rec.state_estimate, u, config.velocity_lead_s)
            stepper.advance_velocity(profile, v)

    return step


def _poshold_stepper(stepper: Any, scenario: Any) -> Any:
    """ArduSub's own: GUIDED to the target (its waypoint navigator), POSHOLD once inside the
    reach radius (the caller's ``holding``)."""
    from simbridge.sim.ardusub.modes import ModeNumber
    from simbridge.sim.episode import guided_profile
    from simbridge.sim.profiles import Setpoint, SetpointKind

    profile = guided_profile("ardusub", scenario, stepper.truth)
    target = Setpoint(0, SetpointKind.POSITION, position_m=tuple(scenario.target_ne_m))
    profile.guided(target, stepper.truth.nav_state(), 0.0)

    def step(holding: bool) -> None:
        if holding and profile.mode != ModeNumber.POSHOLD:
            profile.enter_mode(
                ModeNumber.POSHOLD, stepper.truth.nav_state(), stepper.n * scenario.dt_s
            )
        stepper.advance_autopilot(profile)

    return step


def _median(values: list[float | None]) -> float | None:
    vals = [v for v in values if v is not None]
    return float(np.median(vals)) if vals else None


def run_bench_hold(
    *,
    seeds: int,
    fields: tuple[str, ...] = FIELDS,
    models: tuple[str, ...] = MODELS,
    observations: tuple[str, ...] = OBSERVATIONS,
    settle_s: float = 15.0,
    window_s: float = 15.0,
    autopilot: str = "ideal",
    plant: str = "paper",
) -> dict[str, Any]:
    t0 = time.perf_counter()
    rows = []
    all_runs: dict[tuple[str, str, str], list[HoldResult]] = {}
    for field in fields:
        for obs in observations:
            for model in models:
                vehicle = "ardusub" if model in VEHICLE_MODELS else autopilot
                runs = [
                    hold_run(
                        field, model, obs, seed, settle_s=settle_s, window_s=window_s,
                        autopilot=vehicle, plant=plant,
                    )
                    for seed in range(seeds)
                ]  # fmt: skip
                all_runs[(field, obs, model)] = runs
                rows.append(
                    {
                        "field": field,
                        "observation": obs,
                        "model": model,
                        "autopilot": vehicle,
                        "runs": len(runs),
                        "reached": sum(r.reached for r in runs),
                        "rms_m": _median([r.rms_m for r in runs]),
                        "max_m": _median([r.max_m for r in runs]),
                        "offset_m": _median([r.offset_m for r in runs]),
                        "worst_max_m": max((r.max_m for r in runs if r.max_m is not None),
                                           default=None),
                    }
                )  # fmt: skip
    return {
        "plant": plant,
        "seeds": seeds,
        "settle_s": settle_s,
        "window_s": window_s,
        "wall_s": time.perf_counter() - t0,
        "rows": rows,
        "comparisons": hold_comparisons(all_runs),
    }


#: the fields whose current varies in space (the must-show's "spatially varying currents")
VARYING = ("swirl", "hcurrent", "vcurrent")


def rms_ratio(baseline: list[HoldResult], candidate: list[HoldResult]) -> dict[str, Any]:
    """The candidate's RMS hold error over the baseline's, paired by (field, seed):
    :func:`simbridge.experiments.intervals.ratio_of_means` (a run that did not reach counts as
    not reached on its side)."""
    from simbridge.experiments.intervals import ratio_of_means

    def rows(results: list[HoldResult]) -> list[dict[str, Any]]:
        return [
            {"index": FIELDS.index(r.field) * 1_000_000 + r.seed,
             "reached": r.reached and r.rms_m is not None,
             "rms": math.nan if r.rms_m is None else r.rms_m}
            for r in results
        ]  # fmt: skip

    return ratio_of_means(rows(baseline), rows(candidate), "rms")


def hold_comparisons(runs: dict[tuple[str, str, str], list[HoldResult]]) -> list[dict[str, Any]]:
    """Every companion model against ``ardusub-poshold`` (when both ran), per field and
    observation, and pooled over the spatially varying fields (:data:`VARYING`)."""
    out = []
    base = VEHICLE_MODELS[0]
    keys = sorted({(f, o) for f, o, m in runs if m == base})
    models = sorted({m for _f, _o, m in runs if m != base})
    for obs in sorted({o for _f, o in keys}):
        for model in models:
            groups = [(f, [f]) for f, o in keys if o == obs]
            varying = [f for f in VARYING if (f, obs) in keys]
            if len(varying) > 1:
                groups.append(("+".join(varying), varying))
            for name, fields in groups:
                if not all((f, obs, model) in runs for f in fields):
                    continue
                baseline = [r for f in fields for r in runs[(f, obs, base)]]
                candidate = [r for f in fields for r in runs[(f, obs, model)]]
                out.append({"fields": name, "observation": obs, "model": model,
                            **rms_ratio(baseline, candidate)})  # fmt: skip
    return out


def ratio_table(what: str, comparisons: list[dict[str, Any]], keys: tuple[str, ...]) -> list[str]:
    """Markdown lines of paired ratios (:func:`simbridge.experiments.intervals.ratio_of_means`
    results with the ``keys`` columns first), headed by ``what``; none without comparisons.
    bench-hold's and bench-mission's tables."""
    if not comparisons:
        return []

    def num(value: float | None) -> str:
        return "-" if value is None else f"{value:.2f}"

    lines = [
        "",
        f"{what}: ratio of the means over the seeds, 95 % paired bootstrap interval",
        "",
        "| " + " | ".join(keys) + " | pairs | ratio | 95 % interval |",
        "|" + "---|" * (len(keys) + 3),
    ]
    for c in comparisons:
        lo, hi = c["ratio_ci"]
        cells = [str(c[k]) for k in keys] + [str(c["pairs"]), num(c["ratio"])]
        lines.append("| " + " | ".join(cells) + f" | [{num(lo)}, {num(hi)}] |")
    return lines


def _mm(value: float | None) -> str:
    return "-" if value is None else f"{value * 1000:.1f}"


def format_table(result: dict[str, Any]) -> str:
    lines = [
        f"station keeping ({result.get('plant', 'paper')} plant): medians over "
        f"{result['seeds']} seeds of the true hold error over the "
        f"last {result['window_s']:g} s ({result['settle_s']:g} s after first reaching the "
        "target), in mm",
        "",
        "| field | observation | model | autopilot | reached | RMS | max | offset | worst max |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in result["rows"]:
        lines.append(
            f"| {r['field']} | {r['observation']} | {r['model']} | {r['autopilot']} | "
            f"{r['reached']}/{r['runs']} | "
            f"{_mm(r['rms_m'])} | {_mm(r['max_m'])} | {_mm(r['offset_m'])} | "
            f"{_mm(r['worst_max_m'])} |"
        )
    lines += ratio_table(
        "RMS hold error, companion / ardusub-poshold",
        result.get("comparisons") or [],
        ("fields", "observation", "model"),
    )
    lines.append("")
    lines.append(f"wall {result['wall_s']:.0f} s")
    return "\n".join(lines)


def _bench_hold(args: argparse.Namespace) -> int:
    models = args.models
    if models is None:
        models = [*MODELS, *VEHICLE_MODELS] if args.plant == "bluerov2" else list(MODELS)
    result = run_bench_hold(
        seeds=args.seeds,
        fields=tuple(args.fields),
        models=tuple(models),
        observations=tuple(args.observations),
        settle_s=args.settle,
        window_s=args.window,
        autopilot=args.autopilot
        or (
            "ardusub"
            if args.plant == "bluerov2" or set(models) & set(VEHICLE_MODELS)
            else "ideal"
        ),
        plant=args.plant,
    )
    print(json.dumps(result) if args.json else format_table(result))
    return 0


def register(sub: Any, handlers: dict) -> None:
    p = sub.add_parser(
        "bench-hold", help="station keeping: RMS and max hold error per field, model, observation"
    )
    p.add_argument(
        "--seeds", type=positive_int, default=3, help="runs per cell, seeds 0..N-1 (default 3)"
    )
    p.add_argument("--fields", nargs="+", default=list(FIELDS), choices=FIELDS)
    p.add_argument(
        "--models", nargs="+", default=None,
        choices=["K", "T", "TCDE", "TFDE", "TCDE+D", "TFDE+D", *VEHICLE_MODELS],
    )  # fmt: skip
    p.add_argument(
        "--autopilot",
        choices=["ideal", "ardusub"],
        default=None,
        help="the vehicle the companion's models fly: ideal (acceleration setpoints, the "
        "paper's) or ardusub (velocity setpoints through ArduSub's GUIDED); default ardusub "
        "when an ArduSub model (ardusub-poshold, always on ardusub) is asked, else ideal",
    )
    p.add_argument(
        "--plant",
        choices=PLANTS,
        default="paper",
        help="paper: config/scenarios/<field>.yaml; bluerov2: config/scenarios/bluerov2-<field>"
        ".yaml (default models then include ardusub-poshold, default autopilot ardusub)",
    )
    p.add_argument("--observations", nargs="+", default=list(OBSERVATIONS), choices=OBSERVATIONS)
    p.add_argument(
        "--settle", type=non_negative_float, default=15.0, help="s after reaching, not measured"
    )
    p.add_argument("--window", type=positive_float, default=15.0, help="s measured (default 15)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    handlers["bench-hold"] = _bench_hold
