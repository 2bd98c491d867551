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

``--mismatch``: the false-field rate of the companion as shipped (its default config: TFDE, the
KF, partial observation) in no-field worlds that are not its model (:data:`MISMATCH_WORLDS`:
the paper plant with process noise 0.05 and 0.1 m/s^2, drag anisotropy 1:2 and 1:3, a first-order
actuator lag of 0.15 and 0.3 s, and the BlueROV2 behind ArduSub's GUIDED with turbulence and
realistic sensors, ``config/scenarios/bluerov2-none.yaml``), closed-loop, ``--episodes`` each, on
seeds ``--seed-offset`` + i (default 900000: disjoint from every grid the project reports, whose
seeds are small).  It prints each world's rate and the overall rate with Wilson 95 % intervals,
and exits 1 when the overall rate is above ``--target`` (default 0.05, the issue's): the
calibration of a selection that admits its mismatch must make it pass.  The companion's
defaults since 2026-12-21 (structure chosen from the data, an AR(2) residual model, threshold
80) were calibrated on these worlds and seeds (docs/identification.md, "When the world is not
the model"); the held-out check is ``simbridge sweep config/experiments/mismatch.yaml``.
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

#: (name, scenario mapping or shipped name, autopilot): the no-field worlds of ``--mismatch``
_PAPER = {"model": "paper"}
MISMATCH_WORLDS = (
    ("paper, process noise 0.05", {"plant": _PAPER | {"process_noise_std": 0.05}}, "ideal"),
    ("paper, process noise 0.1", {"plant": _PAPER | {"process_noise_std": 0.1}}, "ideal"),
    ("paper, drag 0.3/0.6", {"plant": {"model": "paper", "drag": [0.3, 0.6]}}, "ideal"),
    ("paper, drag 0.3/0.9", {"plant": {"model": "paper", "drag": [0.3, 0.9]}}, "ideal"),
    ("paper, lag 0.15 s", {"plant": {"model": "paper", "actuator_lag_s": 0.15}}, "ideal"),
    ("paper, lag 0.3 s", {"plant": {"model": "paper", "actuator_lag_s": 0.3}}, "ideal"),
    ("bluerov2, turbulence + sensors", "bluerov2-none", "ardusub"),
)


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a rate k/n."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


def mismatch_calibration(
    episodes: int, seed_offset: int, target: float, config_file: str | None = None
) -> int:
    """See the module docstring (``--mismatch``); returns the exit code."""
    from companion.nav.config import load_pilot_config
    from simbridge.sim.episode import run_episode
    from simbridge.sim.scenario import load_scenario

    config = load_pilot_config(config_file)  # None: the companion as shipped
    t0 = time.perf_counter()
    total = falses = 0
    print(f"false fields of the companion ({config_file or 'default config'}: "
          f"{config.model.value}, {config.state_estimator.value}, {config.trajectory.kinematics}"
          f" kinematics), {episodes} no-field episodes per world, seeds "
          f"{seed_offset}..{seed_offset + episodes - 1}")  # fmt: skip
    for name, world, autopilot in MISMATCH_WORLDS:
        if isinstance(world, str):
            spec = load_scenario(world)
        else:
            data = {"disturbance": {"type": "none"}, "observation": {"noise_std": 0.1}} | world
            spec = parse_scenario(data, source=name)
        found: dict[str, int] = {}
        for i in range(episodes):
            seed = seed_offset + i
            scenario = spec.resolve(episode_streams(seed))
            r = run_episode(scenario, config, seed=seed, autopilot=autopilot)
            kind = r.disturbance_detected or "none"
            if kind != "none":
                found[kind] = found.get(kind, 0) + 1
        k = sum(found.values())
        lo, hi = wilson(k, episodes)
        total, falses = total + episodes, falses + k
        print(f"  {name:34s} {k:3d}/{episodes} = {k / episodes:.2f} [{lo:.2f}, {hi:.2f}]  {found}")
    lo, hi = wilson(falses, total)
    rate = falses / total
    print(f"overall false-field rate {falses}/{total} = {rate:.3f}, 95 % interval [{lo:.3f}, "
          f"{hi:.3f}]; target <= {target:.2f}; {time.perf_counter() - t0:.0f} s")  # fmt: skip
    if rate > target:
        print(f"FAILED: the false-field rate {rate:.3f} is above the target {target:.2f}")
        return 1
    print("passed")
    return 0


#: The experiment whose no-field world ``--thrust`` calibrates on (its own seeds are not used).
THRUST_EXPERIMENT = "config/experiments/real-water.yaml"


def _final_thrust_lr(task) -> tuple[float | None, str]:
    """One no-field episode as ``simbridge sweep`` flies it: the best field's thrust statistic
    at the last accepted update (None if no update had the thrust) and the final detection."""
    from simbridge.experiments.backends import _limit_threads
    from simbridge.sim.episode import run_episode

    _limit_threads()
    scenario = task.spec.resolve(episode_streams(task.seed), noise_std=task.noise_std)
    last: dict = {}

    def keep(pilot: Pilot) -> None:
        last["est"] = pilot.trajectory_estimate

    r = run_episode(scenario, task.pilot, seed=task.seed, truth=task.truth, between_steps=keep,
                    autopilot=scenario.autopilot or "ideal")  # fmt: skip
    est = last.get("est")
    lrs = [v for k, v in (est.meta if est is not None else {}).items()
           if k.startswith("thrust_lr_")]  # fmt: skip
    return (max(lrs) if lrs else None), (r.disturbance_detected or "none")


def thrust_calibration(episodes: int, seed_offset: int, target: float, workers: int) -> int:
    """``--thrust``: the thrusters' selection threshold (``trajectory.thrust.threshold``) on
    the no-field world of :data:`THRUST_EXPERIMENT` (the BlueROV2 behind GUIDED, turbulence,
    realistic sensors; TFDE, P/KF, its own initial-state distributions), ``episodes`` initial
    states on the experiment seed ``seed_offset`` (default 940000: no reported grid's).  Prints
    the best field's statistic at the final update per episode, the lowest threshold whose
    false-field share is at most ``target``, and the shipped threshold's share with a Wilson
    interval; exits 1 when the shipped threshold's final false-field share is above
    ``target``."""
    from multiprocessing import Pool

    from simbridge.experiments.spec import load_experiment
    from simbridge.experiments.tasks import expand

    overrides = {"seed": seed_offset, "episodes": episodes, "models": ["TFDE"],
                 "observations": [["partial", "kf"]]}  # fmt: skip
    tasks = [t for t in expand(load_experiment(THRUST_EXPERIMENT, overrides=overrides))
             if t.disturbance == "none"]  # fmt: skip
    shipped = tasks[0].pilot.trajectory.thrust.threshold
    t0 = time.perf_counter()
    with Pool(workers) as pool:
        rows = pool.map(_final_thrust_lr, tasks, chunksize=1)
    lrs = sorted(v for v, _ in rows if v is not None)
    n = len(rows)
    print(f"{THRUST_EXPERIMENT}, no field: {n} TFDE episodes (P/KF), experiment seed "
          f"{seed_offset}; {len(lrs)} with the thrust at the final update; "
          f"{time.perf_counter() - t0:.0f} s")  # fmt: skip
    if not lrs:
        print("FAILED: no episode had the thrusters' outputs")
        return 1
    q = np.percentile(lrs, [50, 90, 95, 100])
    print(f"best field's thrust LR at the final update: p50 {q[0]:.1f}, p90 {q[1]:.1f}, "
          f"p95 {q[2]:.1f}, max {q[3]:.1f}")  # fmt: skip
    allowed = int(np.floor(target * n))
    lowest = lrs[len(lrs) - 1 - allowed] if allowed < len(lrs) else 0.0
    print(f"lowest threshold with at most {allowed}/{n} above it (<= {target:.2f}): {lowest:.1f}")
    falses = sum(1 for _v, kind in rows if kind != "none")
    lo, hi = wilson(falses, n)
    print(f"shipped threshold {shipped:g}: final false fields {falses}/{n} = {falses / n:.3f} "
          f"[{lo:.3f}, {hi:.3f}]; target <= {target:.2f}")  # fmt: skip
    if falses / n > target:
        print(f"FAILED: the false-field share {falses / n:.3f} is above the target {target:.2f}")
        return 1
    print("passed")
    return 0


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
    p.add_argument("--mismatch", action="store_true", help="false fields in mismatched worlds")
    p.add_argument("--target", type=float, default=0.05, help="--mismatch: the rate to meet")
    p.add_argument("--config", default=None, help="--mismatch: a companion YAML (default: none)")
    p.add_argument("--thrust", action="store_true",
                   help="the thrusters' selection threshold on the BlueROV2's no-field world")
    p.add_argument("--workers", type=int, default=2, help="--thrust: processes")
    args = p.parse_args()
    if args.thrust:
        offset = args.seed_offset if args.seed_offset != 5000 else 940_000
        return thrust_calibration(args.episodes, offset, args.target, args.workers)
    if args.mismatch:
        offset = args.seed_offset if args.seed_offset != 5000 else 900_000
        return mismatch_calibration(min(args.episodes, 60), offset, args.target, args.config)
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
