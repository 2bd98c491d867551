"""``simbridge bench-mission``: a waypoint mission, flown by the companion and by ArduSub's AUTO.

For each shipped field (``config/scenarios/<field>.yaml``: its field and initial state), each
model and each seed, the vehicle flies the mission's waypoints in order (default: home + the
three waypoints of ``config/missions/three-waypoints.txt``, north/east in metres, each with its
acceptance radius and hold time):

* a companion model (default TFDE+D): the Pilot flies the leg to the current item
  (``Pilot.set_leg`` from the previous item, or from the start: with ``--legs follow``, the
  default, along the leg's line at ``navigation.legs.speed_m_s``, :mod:`companion.nav.guidance`;
  with ``--legs goal`` the item is a goal, the paper's cost); inside the item's acceptance
  radius for its hold time the item is reached and the leg moves on (what the companion's
  mission navigator does over MAVLink, ``companion/navigator.py``; the last item is held by
  the Pilot here, where over MAVLink ArduSub's AUTO holds it to complete the mission).  Its
  inputs go through ArduSub's GUIDED as velocity setpoints (``--autopilot ardusub``, the
  default) or to the paper's vehicle (``ideal``);
* ``ardusub-auto``: the vehicle's own AUTO (:class:`simbridge.sim.profiles.ArduSubProfile`):
  each leg by its waypoint navigator, reached when the navigator's target has finished the leg
  and the vehicle is within WPNAV_RADIUS (2 m), then held for the item's hold time.

Figures per run: completed (all items within ``max_steps``), the time to complete, the
cross-track error (the distance from the straight leg being flown, from the start or the
previous waypoint to the current one) as an RMS over every step of the mission, and the mean
speed (path length over time).  Each row is the median over the seeds (and the means, which
the ratio uses).  ``comparisons``: the companion's cross-track RMS over ardusub-auto's, the
ratio of the means over the seeds, with a 95 % paired bootstrap interval (seeds resampled
jointly, :mod:`simbridge.experiments.intervals`), per field and pooled over the spatially
varying currents (swirl, H. and V. current).  ``--plant bluerov2`` flies the BlueROV2 scenarios
(``config/scenarios/bluerov2-<field>.yaml``: water-velocity currents with turbulence; partial
observation = the vehicle's fused DVL and position fix, what ArduSub's own controllers see
too).  ``--first-seed`` moves the seeds, so that the seeds a setting was tuned on are never the
ones reported (docs/missions.md lists both).  In-process, no MAVLink, the same Pilot, profiles
and physics as ``simbridge episode``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.argtypes import non_negative_int, positive_int
from simbridge.bench_hold import FIELDS, VARYING, ratio_table

__all__ = ["MissionResult", "mission_run", "cross_track_m", "register", "DEFAULT_MISSION"]

MODELS = ("TFDE+D", "ardusub-auto")
#: (north m, east m, acceptance radius m, hold s): config/missions/three-waypoints.txt
DEFAULT_MISSION = ((5.0, 5.0, 1.0, 1.0), (-5.0, 6.0, 0.8, 1.0), (-4.0, -6.0, 1.0, 2.0))


@dataclass(frozen=True)
class MissionResult:
    field: str
    model: str
    seed: int
    completed: bool
    items_reached: int
    time_s: float | None
    cross_track_rms_m: float
    mean_speed_m_s: float
    #: the cross-track RMS of each leg flown (steps on that leg), m
    cross_track_by_leg_m: tuple[float, ...] = ()
    #: the time on each leg (from the previous item reached to this one), s
    time_by_leg_s: tuple[float, ...] = ()
    #: a companion model's exploration orbits at a new item (``exploration.at_new_goal``) and
    #: its field family at the end (None: ardusub-auto)
    new_goal_orbits: int | None = None
    detected: str | None = None


def cross_track_m(position_ne_m: np.ndarray, start_ne_m: np.ndarray, end_ne_m: np.ndarray) -> float:
    """Distance ``m`` from ``position (2,)`` to the segment ``start (2,)``-``end (2,)`` (the
    companion's own guidance function: the figure is the error its path following reduces)."""
    from companion.nav.guidance import cross_track_m as distance

    return distance(position_ne_m, start_ne_m, end_ne_m)


def mission_run(
    field: str,
    model: str,
    seed: int,
    *,
    mission: tuple[tuple[float, float, float, float], ...] = DEFAULT_MISSION,
    autopilot: str = "ardusub",
    observation: str = "partial",
    max_steps: int = 3000,
    plant: str = "paper",
    legs: str = "follow",
    leg_speed_m_s: float | None = None,
    lookahead_m: float | None = None,
    config_path: str | None = None,
    convergence_s: float | None = None,
) -> MissionResult:
    """One mission; see the module docstring.  ``legs`` ``follow`` flies each leg with the
    companion's path following (``navigation.legs``, :mod:`companion.nav.guidance`), ``goal``
    each item as a goal (the paper's cost); ``leg_speed_m_s`` / ``lookahead_m`` override the
    config's ``navigation.legs`` values."""
    from simbridge.bench_hold import pilot_stepper, scenario_name
    from simbridge.sim.ardusub.modes import ModeNumber
    from simbridge.sim.episode import EpisodeStepper, Until, guided_profile
    from simbridge.sim.scenario import episode_streams, load_scenario, observation_noise

    spec = load_scenario(scenario_name(field, plant))
    streams = episode_streams(seed)
    scenario = spec.resolve(streams, noise_std=observation_noise(spec, observation))
    stepper = EpisodeStepper(
        scenario, noise_rng=streams.noise, wire_float32=False, until=Until.NEVER,
        plant_rng=streams.plant, sensor_rng=streams.sensors,
    )  # fmt: skip
    dt = scenario.dt_s
    wps = [np.array(w[:2]) for w in mission]
    item, arrived_s, close, pilot = 0, None, None, None
    leg_start = stepper.truth.state[:2].copy()
    if model == "ardusub-auto":
        profile = guided_profile("ardusub", scenario, stepper.truth)
        # the vehicle's own estimate (the truth on the paper plant, the fused sensors on
        # bluerov2 with partial observation): what ArduSub's navigator sees
        profile.enter_mode(ModeNumber.AUTO, stepper.truth.nav_state(), 0.0)
        profile.start_leg(leg_start, wps[0])

        def step() -> None:
            stepper.advance_autopilot(profile)

        def inside() -> bool:
            return profile.leg_reached(stepper.truth.nav_state()[:2])

        def next_item(i: int) -> None:
            profile.start_leg(wps[i - 1], wps[i])
    else:
        from companion.nav.config import ModelKind, load_pilot_config
        from companion.nav.pilot import Pilot

        config = load_pilot_config(config_path, model=ModelKind(model))
        over = {"follow": legs == "follow"}
        if leg_speed_m_s is not None:
            over["speed_m_s"] = leg_speed_m_s
        if lookahead_m is not None:
            over["lookahead_m"] = lookahead_m
        if convergence_s is not None:
            over["convergence_s"] = convergence_s
        nav = config.navigation
        config = config.replace(
            navigation=dataclasses.replace(nav, legs=dataclasses.replace(nav.legs, **over))
        )
        pilot = Pilot(config, rng=streams.exploration)
        pilot.set_leg(leg_start, wps[0])  # what the mission navigator does at each item
        close = pilot.close
        advance = pilot_stepper(stepper, pilot, scenario, config, autopilot)

        def step() -> None:
            advance(False)

        def inside() -> bool:  # the navigator's test, on the Pilot's estimate (o_n here)
            est = stepper.observations[-1][:2]
            return float(np.hypot(*(est - wps[item]))) <= mission[item][2]

        def next_item(i: int) -> None:
            pilot.set_leg(wps[i - 1], wps[i])

    errors: list[float] = []
    legs_of_steps: list[int] = []
    try:
        while stepper.n < max_steps and item < len(wps):
            step()
            t = stepper.n * dt
            errors.append(cross_track_m(stepper.truth.state[:2], leg_start, wps[item]))
            legs_of_steps.append(item)
            if not inside():
                if model != "ardusub-auto":
                    arrived_s = None
                continue
            if arrived_s is None:
                arrived_s = t
            if t - arrived_s + 1e-9 < mission[item][3]:
                continue
            leg_start, item, arrived_s = wps[item], item + 1, None
            if item < len(wps):
                next_item(item)
    finally:
        if close is not None:
            close()
    states = stepper.states.array()
    path = float(np.sum(np.hypot(*np.diff(states[:, :2], axis=0).T)))
    duration = stepper.n * dt
    done = item == len(wps)
    orbits = detected = None
    if pilot is not None:
        orbits = pilot.new_goal_orbits
        detected = "none" if pilot.disturbance is None else pilot.disturbance.kind.value
    return MissionResult(
        field,
        model,
        seed,
        done,
        item,
        duration if done else None,
        float(np.sqrt(np.mean(np.square(errors)))) if errors else 0.0,
        path / duration if duration > 0 else 0.0,
        tuple(
            float(np.sqrt(np.mean(np.square(np.asarray(errors)[np.asarray(legs_of_steps) == i]))))
            for i in sorted(set(legs_of_steps))
        ),
        tuple(
            float(np.sum(np.asarray(legs_of_steps) == i) * dt) for i in sorted(set(legs_of_steps))
        ),
        orbits,
        detected,
    )


def _median(values: list[float | None]) -> float | None:
    vals = [v for v in values if v is not None]
    return float(np.median(vals)) if vals else None


def cross_track_ratio(
    auto: list[MissionResult], companion: list[MissionResult]
) -> dict[str, Any]:
    """The companion's cross-track RMS over the vehicle's AUTO's, paired by seed (and field):
    :func:`simbridge.experiments.intervals.ratio_of_means`."""
    from simbridge.experiments.intervals import ratio_of_means

    def rows(results: list[MissionResult]) -> list[dict[str, Any]]:
        return [
            {"index": FIELDS.index(r.field) * 1_000_000 + r.seed, "reached": True,
             "xt": r.cross_track_rms_m}
            for r in results
        ]  # fmt: skip

    return ratio_of_means(rows(auto), rows(companion), "xt")


def run_bench_mission(
    *,
    seeds: int,
    fields: tuple[str, ...] = FIELDS,
    models: tuple[str, ...] = MODELS,
    autopilot: str = "ardusub",
    observation: str = "partial",
    plant: str = "paper",
    first_seed: int = 0,
    legs: str = "follow",
    leg_speed_m_s: float | None = None,
    lookahead_m: float | None = None,
    config_path: str | None = None,
    convergence_s: float | None = None,
) -> dict[str, Any]:
    t0 = time.perf_counter()
    rows = []
    seed_list = list(range(first_seed, first_seed + seeds))
    by_cell: dict[tuple[str, str], list[MissionResult]] = {}
    for field in fields:
        for model in models:
            runs = [
                mission_run(
                    field, model, s, autopilot=autopilot, observation=observation, plant=plant,
                    legs=legs, leg_speed_m_s=leg_speed_m_s, lookahead_m=lookahead_m,
                    config_path=config_path, convergence_s=convergence_s,
                )
                for s in seed_list
            ]  # fmt: skip
            by_cell[(field, model)] = runs
            rows.append(
                {
                    "field": field,
                    "model": model,
                    "autopilot": "ardusub" if model == "ardusub-auto" else autopilot,
                    "runs": len(runs),
                    "completed": sum(r.completed for r in runs),
                    "time_s": _median([r.time_s for r in runs]),
                    "cross_track_rms_m": _median([r.cross_track_rms_m for r in runs]),
                    "mean_speed_m_s": _median([r.mean_speed_m_s for r in runs]),
                    "cross_track_rms_mean_m": float(
                        np.mean([r.cross_track_rms_m for r in runs])
                    ),
                    "mean_speed_mean_m_s": float(np.mean([r.mean_speed_m_s for r in runs])),
                }
            )
    comparisons = []
    for model in models:
        if model == "ardusub-auto" or "ardusub-auto" not in models:
            continue
        groups = [(f, (f,)) for f in fields]
        varying = tuple(f for f in fields if f in VARYING)
        if len(varying) > 1:
            groups.append(("varying: " + "+".join(varying), varying))
        for name, group in groups:
            auto = [r for f in group for r in by_cell[(f, "ardusub-auto")]]
            ours = [r for f in group for r in by_cell[(f, model)]]
            comparisons.append({"fields": name, "model": model, **cross_track_ratio(auto, ours)})
    return {
        "plant": plant,
        "seeds": seeds,
        "first_seed": first_seed,
        "legs": legs,
        "leg_speed_m_s": leg_speed_m_s,
        "lookahead_m": lookahead_m,
        "convergence_s": convergence_s,
        "config": config_path,
        "observation": observation,
        "mission": [list(w) for w in DEFAULT_MISSION],
        "wall_s": time.perf_counter() - t0,
        "rows": rows,
        "comparisons": comparisons,
        "runs": [dataclasses.asdict(r) for cell in by_cell.values() for r in cell],
    }


def _fmt(value: float | None, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def format_table(result: dict[str, Any]) -> str:
    first = result.get("first_seed", 0)
    seeds = f"seeds {first}..{first + result['seeds'] - 1}"
    lines = [
        f"missions ({result.get('plant', 'paper')} plant, companion legs: "
        f"{result.get('legs', 'goal')}): medians over {seeds} ({result['observation']} "
        "observation), home + 3 waypoints (config/missions/three-waypoints.txt)",
        "",
        "| field | model | autopilot | completed | time s | cross-track RMS m | mean speed m/s |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in result["rows"]:
        lines.append(
            f"| {r['field']} | {r['model']} | {r['autopilot']} | {r['completed']}/{r['runs']} | "
            f"{_fmt(r['time_s'], '.1f')} | {_fmt(r['cross_track_rms_m'], '.3f')} | "
            f"{_fmt(r['mean_speed_m_s'], '.2f')} |"
        )
    lines += ratio_table(
        "cross-track RMS, companion / ardusub-auto",
        result.get("comparisons") or [],
        ("fields", "model"),
    )
    lines += ["", f"wall {result['wall_s']:.0f} s"]
    return "\n".join(lines)


def _bench_mission(args: argparse.Namespace) -> int:
    result = run_bench_mission(
        seeds=args.seeds,
        fields=tuple(args.fields),
        models=tuple(args.models),
        autopilot=args.autopilot,
        observation=args.observation,
        plant=args.plant,
        first_seed=args.first_seed,
        legs=args.legs,
        leg_speed_m_s=args.leg_speed,
        lookahead_m=args.lookahead,
        config_path=args.config,
        convergence_s=args.convergence,
    )
    print(json.dumps(result) if args.json else format_table(result))
    return 0


def register(sub: Any, handlers: dict) -> None:
    p = sub.add_parser(
        "bench-mission",
        help="a waypoint mission: the companion against ArduSub's own AUTO (completion, time, "
        "cross-track error, speed)",
    )
    p.add_argument("--seeds", type=positive_int, default=3, help="runs per cell (default 3)")
    p.add_argument(
        "--first-seed", type=non_negative_int, default=0,
        help="the seeds are first-seed .. first-seed + seeds - 1 (default 0); keep the seeds "
        "a setting was tuned on apart from the ones reported",
    )  # fmt: skip
    p.add_argument(
        "--plant", choices=["paper", "bluerov2"], default="paper",
        help="paper: config/scenarios/<field>.yaml; bluerov2: config/scenarios/bluerov2-<field>"
        ".yaml (water-velocity currents, turbulence, the vehicle's fused sensors)",
    )  # fmt: skip
    p.add_argument(
        "--legs", choices=["follow", "goal"], default="follow",
        help="the companion flies each leg along its line (follow: navigation.legs, the "
        "default) or each item as a goal (the paper's cost)",
    )  # fmt: skip
    p.add_argument("--leg-speed", type=float, default=None,
                   help="m/s, overrides navigation.legs.speed_m_s (default 1.0: WPNAV_SPEED)")
    p.add_argument("--lookahead", type=float, default=None,
                   help="m, overrides navigation.legs.lookahead_m (default 0)")
    p.add_argument("--convergence", type=float, default=None,
                   help="s, overrides navigation.legs.convergence_s")
    p.add_argument("--config", default=None,
                   help="the companion's config file (default: the built-in defaults, those of "
                   "config/companion.yaml)")
    p.add_argument("--fields", nargs="+", default=list(FIELDS), choices=FIELDS)
    p.add_argument(
        "--models", nargs="+", default=list(MODELS),
        choices=["K", "T", "TCDE", "TFDE", "TCDE+D", "TFDE+D", "ardusub-auto"],
    )  # fmt: skip
    p.add_argument(
        "--autopilot", choices=["ardusub", "ideal"], default="ardusub",
        help="the vehicle the companion's models fly (ardusub-auto is always ArduSub)",
    )  # fmt: skip
    p.add_argument("--observation", choices=["total", "partial"], default="partial")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    handlers["bench-mission"] = _bench_mission
