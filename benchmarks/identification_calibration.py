"""Calibration of the trajectory identification's selection (companion.nav.trajectory).

1. Closed-loop windows: real episodes of the paper's grid (simbridge.sim.episode.EpisodeStepper
   with the companion's Pilot, model K: true A, B, raw observations, noise ``--noise``), the
   paper's distributions, ``--episodes`` initial states per field family, seeds of
   ``simbridge.experiments.tasks.episode_seed`` with an offset (``--seed-offset``, so the
   calibration episodes are not the sweep's).
2. The Pilot's schedule replayed on each episode: an update every 5 samples once 10 are there,
   on the last 300 samples, warm-started from the previous update, with the selection turned off
   (every family's LR statistic against "none" is kept).
3. The selection (``companion.nav.trajectory.select_family``) applied offline for each
   (threshold, simpler_margin) pair: per family the share
   of episodes whose final selection is the true family, and for "none" the share that ends with
   a field (the false-field rate), plus the no-field LR quantiles and the update times.

Run: ``python benchmarks/identification_calibration.py [--episodes 60] [--noise 0.1]
[--thresholds 8,12,16] [--margins 0,2,4] [--kinematics isotropic]``.  It prints figures and
asserts nothing; docs/identification.md quotes its output.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import replace

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import numpy as np  # noqa: E402

from companion.nav.config import ModelKind, PilotConfig, StateEstimatorKind  # noqa: E402
from companion.nav.pilot import Pilot  # noqa: E402
from companion.nav.trajectory import (  # noqa: E402
    Kinematics,
    TrajectoryOptions,
    fit_trajectory,
    select_family,
)
from simbridge.experiments.tasks import episode_seed  # noqa: E402
from simbridge.sim.episode import EpisodeStepper  # noqa: E402
from simbridge.sim.scenario import episode_streams, parse_scenario  # noqa: E402

FAMILIES = ("none", "swirl", "hcurrent", "vcurrent", "constant")


def closed_loop_episode(family: str, seed: int, noise: float) -> dict:
    """Observations ``(n+1, 4)`` and commands ``(n, 2)`` of one K episode of the paper's grid."""
    spec = parse_scenario(
        {
            "disturbance": {"type": family},
            "observation": {"noise_std": noise},
            "episode": {"reach_radius": 1.0, "fail_distance": 20.0, "max_steps": 500},
        },
        source=family,
    )
    streams = episode_streams(seed)
    scenario = spec.resolve(streams)
    stepper = EpisodeStepper(scenario, noise_rng=streams.noise, wire_float32=False)
    pilot = Pilot(
        PilotConfig(model=ModelKind.K, state_estimator=StateEstimatorKind.NONE),
        rng=streams.exploration,
    )
    while not stepper.done:
        command, _record = pilot.step(stepper.observe())
        stepper.advance(command)
    observations = np.vstack([stepper.observations.array(), stepper.observe()])
    return {"family": family, "obs": observations, "u": stepper.commands.array().copy()}


def replay(episode: dict, options: TrajectoryOptions) -> tuple[list[list], list[float]]:
    """Every update of the Pilot's schedule: every family's fit, with its LR statistic."""
    obs, u = episode["obs"], episode["u"]
    previous, updates, times = None, [], []
    for n in range(10, len(u) + 1, 5):
        lo = max(0, n - options.max_samples)
        t0 = time.perf_counter()
        est = fit_trajectory(
            obs[lo:n], u[lo:n], obs[lo + 1 : n + 1], 0.1, options=options, previous=previous
        )
        times.append(time.perf_counter() - t0)
        if est.found:
            previous = est
            updates.append(list(est.fits))
    return updates, times


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=60, help="episodes per family")
    p.add_argument("--noise", type=float, default=0.1)
    p.add_argument("--seed-offset", type=int, default=5000)
    p.add_argument("--thresholds", default="8,12,16,20")
    p.add_argument("--margins", default="0,2,4")
    p.add_argument("--kinematics", default="isotropic", choices=[k.value for k in Kinematics])
    args = p.parse_args()
    options = TrajectoryOptions(kinematics=args.kinematics, threshold=0.0, simpler_margin=0.0)
    t0 = time.perf_counter()
    runs: dict[str, list[list[dict]]] = {f: [] for f in FAMILIES}
    times: list[float] = []
    for family in FAMILIES:
        for i in range(args.episodes):
            seed = episode_seed(0, family, args.seed_offset + i)
            updates, t = replay(closed_loop_episode(family, seed, args.noise), options)
            runs[family].append(updates)
            times += t
    print(
        f"{args.episodes} closed-loop K episodes per family, noise {args.noise}, "
        f"{args.kinematics} kinematics, {len(times)} updates in {time.perf_counter() - t0:.0f} s"
    )
    ms = np.array(times) * 1e3
    print(
        f"update time (all families, warm-started): p50 {np.percentile(ms, 50):.1f} ms, "
        f"p99 {np.percentile(ms, 99):.1f} ms, max {ms.max():.1f} ms"
    )
    best_none = [
        max((f.statistic for f in fits if f.kind.value != "none"), default=0.0)
        for ups in runs["none"]
        for fits in ups
    ]
    q = np.percentile(best_none, [50, 95, 99, 100])
    print(
        "no-field windows, best field's LR over every update: "
        f"p50 {q[0]:.1f}, p95 {q[1]:.1f}, p99 {q[2]:.1f}, max {q[3]:.1f}"
    )
    print("final selection: share correct per family (none: share ending with a field)")
    print(f"{'threshold':>9} {'margin':>6} " + " ".join(f"{f:>9}" for f in FAMILIES))
    for threshold in (float(v) for v in args.thresholds.split(",")):
        for margin in (float(v) for v in args.margins.split(",")):
            rule = replace(options, threshold=threshold, simpler_margin=margin)
            cells = []
            for family in FAMILIES:
                finals = [select_family(ups[-1], rule).kind.value if ups else "none"
                          for ups in runs[family]]  # fmt: skip
                if family == "none":
                    share = np.mean([f != "none" for f in finals])
                else:
                    share = np.mean([f == family for f in finals])
                cells.append(f"{share:9.3f}")
            print(f"{threshold:9.1f} {margin:6.1f} " + " ".join(cells))
    return 0


if __name__ == "__main__":
    sys.exit(main())
