"""How far round the goal the exploration orbit goes: the paper plant against the BlueROV2.

For ``config/experiments/ours.yaml`` (the paper plant, acceleration setpoints) and
``config/experiments/real-water.yaml`` (the BlueROV2 behind ArduSub's GUIDED, velocity
setpoints), P/KF, TFDE, on development seeds ``--first-seed`` + i (default 920000: no reported
grid uses them), ``--episodes`` initial states per field, it flies each episode with
``exploration.orbit_sweep_deg`` off (the orbit is ``orbit_steps``) and at ``--sweep`` degrees
(acting with velocity setpoints only), and prints the quartiles over the episodes of the bearing
round the goal that the orbit swept (degrees, net, from the state estimate over the steps the
Pilot orbited), the orbit's steps and the vehicle's median speed over them.

Run: ``python benchmarks/orbit_sweep.py [--episodes 4] [--first-seed 920000] [--sweep 180]``.
It asserts nothing; docs/identification.md ("The orbit in real water") quotes its output.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from simbridge.experiments.spec import load_experiment  # noqa: E402
from simbridge.experiments.tasks import expand  # noqa: E402
from simbridge.sim.episode import run_episode  # noqa: E402
from simbridge.sim.scenario import episode_streams  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
WORLDS = (("ours.yaml", "ideal"), ("real-water.yaml", "ardusub"))


def orbit_sweep_deg(
    estimates: np.ndarray, goal_ne_m: np.ndarray, first: int, steps: int
) -> float:
    """Net bearing (degrees) of the estimates ``(n, 4)`` round ``goal_ne_m (2,)`` swept over
    rows ``first .. first + steps - 1``."""
    seg = estimates[first : first + steps, :2] - np.asarray(goal_ne_m, dtype=float)
    if len(seg) < 2:
        return 0.0
    bearing = np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))
    return float(np.degrees(abs(bearing[-1] - bearing[0])))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=4)
    p.add_argument("--first-seed", type=int, default=920000)
    p.add_argument("--sweep", type=float, default=180.0)
    args = p.parse_args()
    t0 = time.perf_counter()
    for name, autopilot in WORLDS:
        dev = {"name": "orbit-dev", "seed": args.first_seed, "models": ["TFDE"],
               "observations": [["partial", "kf"]], "episodes": args.episodes}  # fmt: skip
        tasks = expand(load_experiment(REPO / "config/experiments" / name, overrides=dev))
        for sweep in (None, args.sweep):
            swept, steps, speeds = [], [], []
            for task in tasks:
                ec = replace(task.pilot.exploration, orbit_sweep_deg=sweep)
                config = task.pilot.replace(exploration=ec)
                scenario = task.spec.resolve(episode_streams(task.seed), noise_std=task.noise_std)
                r = run_episode(
                    scenario, config, seed=task.seed, keep_records=True, autopilot=autopilot
                )
                est = np.array([rec.state_estimate for rec in r.records])
                # the orbit: from exploration.steps while the MPC's goal was the lead point
                # (the Pilot does not record it; its length is the sweep's or orbit_steps)
                n = orbit_length(r.records, ec, scenario.target_ne_m, autopilot != "ideal")
                swept.append(orbit_sweep_deg(est, scenario.target_ne_m, ec.steps, n))
                steps.append(n)
                seg = est[ec.steps : ec.steps + n]
                speeds.append(float(np.median(np.hypot(seg[:, 2], seg[:, 3]))))
            q = np.percentile(swept, [25, 50, 75])
            print(
                f"{name:16s} orbit_sweep_deg {sweep!s:5s}: swept p25/50/75 {q[0]:.0f}/{q[1]:.0f}/"
                f"{q[2]:.0f} deg over {np.median(steps):.0f} steps (median), speed "
                f"{np.median(speeds):.2f} m/s ({len(tasks)} episodes)"
            )
    print(f"{time.perf_counter() - t0:.0f} s")
    return 0


def orbit_length(records, ec, goal_ne_m, velocity_setpoints: bool) -> int:
    """The orbit's steps, replayed from the records with the Pilot's own rule
    (:func:`companion.nav.pilot.orbit_continues`, :func:`companion.nav.pilot.bearing_step_rad`)."""
    from companion.nav.pilot import bearing_step_rad, orbit_continues

    sweep = ec.orbit_sweep_deg if velocity_setpoints else None
    swept, bearing, k = 0.0, None, 0
    for rec in records[ec.steps :]:
        if not orbit_continues(k, swept, ec.orbit_steps, sweep, ec.orbit_max_steps):
            break
        bearing, turned = bearing_step_rad(
            bearing, rec.state_estimate[:2], goal_ne_m, 0.5 * ec.orbit_radius_m
        )
        swept += abs(turned)
        k += 1
    return k


if __name__ == "__main__":
    raise SystemExit(main())
