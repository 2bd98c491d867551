"""Speed of the trajectory identification's update (companion.nav.trajectory.fit_trajectory).

Replays the Pilot's schedule (an update every 5 samples once 10 are there, on the last 300
samples, warm-started from the previous accepted update) on closed-loop K episodes of the
paper's grid (``benchmarks/identification_calibration.py``'s episodes, noise ``--noise``) and
prints the update times.  With ``--against FILE`` (a ``trajectory.py`` of another code version,
e.g. ``git show REV:companion/nav/trajectory.py > /tmp/trajectory_rev.py``; it must import with
this tree's other modules), both versions replay every episode, interleaved per episode, and the
script prints both, their ratio and how many selections differ.

``--thrust``: the whole update (``companion.nav.updates.identify``) on the BlueROV2's windows
instead, with the thrusters' field selection on (``trajectory.thrust``) and off, on the same
snapshots, interleaved: the TFDE episodes (P/KF) of ``config/experiments/real-water.yaml``,
``--episodes`` per field on experiment seed ``--seed-offset`` (default 997000: development
seeds, no grid reports them), every update's snapshot kept as the Pilot made it.

Run: ``python benchmarks/identification_speed.py [--episodes 4] [--against FILE] [--thrust]``.
It prints figures and asserts nothing; docs/performance.md quotes its output.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import numpy as np  # noqa: E402
from identification_calibration import FAMILIES, closed_loop_episode  # noqa: E402

import companion.nav.trajectory as current  # noqa: E402
from companion.nav import filters  # noqa: E402


def _load(path: str):
    spec = importlib.util.spec_from_file_location("trajectory_against", path)
    if spec is None or spec.loader is None:
        raise SystemExit(f"--against: cannot import {path}")
    module = importlib.util.module_from_spec(spec)
    sys.modules["trajectory_against"] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def replay(module, episode: dict) -> tuple[list[float], list[str | None]]:
    """Every update of the Pilot's schedule on one episode: times (s) and selected families."""
    opts = module.TrajectoryOptions()
    obs, u = episode["obs"], episode["u"]
    previous, times, selected = None, [], []
    for n in range(10, len(u) + 1, 5):
        lo = max(0, n - opts.max_samples)
        t0 = time.perf_counter()
        est = module.fit_trajectory(
            obs[lo:n], u[lo:n], obs[lo + 1 : n + 1], 0.1, options=opts, previous=previous
        )
        times.append(time.perf_counter() - t0)
        if est.found:
            previous = est
        selected.append(est.selected.kind.value if est.selected is not None else None)
    return times, selected


def _line(name: str, t: np.ndarray) -> str:
    return (
        f"  {name:<10} p50 {np.median(t) * 1e3:7.1f} ms   p99 {np.percentile(t, 99) * 1e3:7.1f} ms"
        f"   total {t.sum():7.2f} s   (n={t.size})"
    )


def thrust_speed(episodes: int, seed: int) -> int:
    """``--thrust``: see the module docstring."""
    from dataclasses import replace

    import companion.nav.updates as updates
    from simbridge.experiments.backends import run_task
    from simbridge.experiments.spec import load_experiment
    from simbridge.experiments.tasks import expand

    overrides = {"seed": seed, "episodes": episodes, "models": ["TFDE"],
                 "observations": [["partial", "kf"]]}  # fmt: skip
    tasks = expand(load_experiment("config/experiments/real-water.yaml", overrides=overrides))
    snapshots = []
    run_update = updates.run_update

    def keep(fn, snapshot, config, prepare=None):
        snapshots.append((snapshot, config))
        return run_update(fn, snapshot, config, prepare)

    updates.run_update = keep  # the episodes' own updates, in the Pilot's executor
    try:
        for task in tasks:
            run_task(task)
    finally:
        updates.run_update = run_update
    on, off, fit = [], [], []
    for snapshot, config in snapshots:
        no = config.replace(trajectory=replace(config.trajectory, thrust=replace(
            config.trajectory.thrust, enabled=False)))  # fmt: skip
        for cfg, out in ((config, on), (no, off)):
            t0 = time.thread_time()
            update = updates.identify(snapshot, cfg)
            out.append(time.thread_time() - t0)
            if cfg is config and update.previous is not None:
                fit.append(update.previous.meta.get("thrust_fit_s", np.nan))
    load = os.getloadavg()[0]
    print(f"{len(tasks)} TFDE episodes (P/KF) of real-water.yaml, experiment seed {seed}: "
          f"{len(snapshots)} updates, CPU time of each, load average {load:.2f}")  # fmt: skip
    print(_line("thrust on", np.asarray(on)))
    print(_line("thrust off", np.asarray(off)))
    f = np.asarray([v for v in fit if np.isfinite(v)])
    print(f"  the thrusters' fit alone: p50 {np.median(f) * 1e3:.1f} ms, p99 "
          f"{np.percentile(f, 99) * 1e3:.1f} ms (n={f.size}); ratio of medians on/off "
          f"{np.median(on) / np.median(off):.2f}x")  # fmt: skip
    return 0


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=4, help="episodes per field family")
    p.add_argument("--noise", type=float, default=0.1)
    p.add_argument("--seed-offset", type=int, default=9000)
    p.add_argument("--against", default=None, help="another version's trajectory.py")
    p.add_argument("--thrust", action="store_true", help="the BlueROV2's updates, thrust on/off")
    args = p.parse_args()
    if args.thrust:
        return thrust_speed(args.episodes, args.seed_offset if args.seed_offset != 9000 else 997000)
    other = _load(args.against) if args.against else None
    print(f"kernels compiled or loaded in {filters.warm_up():.2f} s")
    episodes = [
        closed_loop_episode(family, args.seed_offset + 10 * i + e, args.noise)
        for i, family in enumerate(FAMILIES)
        for e in range(args.episodes)
    ]
    if other is not None:  # a first replay outside the timing (imports, caches)
        replay(other, episodes[0])
    replay(current, episodes[0])
    t_cur, t_oth, differ = [], [], 0
    for ep in episodes:
        if other is not None:
            t, sel_other = replay(other, ep)
            t_oth += t
        t, sel = replay(current, ep)
        t_cur += t
        if other is not None:
            differ += sum(a != b for a, b in zip(sel, sel_other, strict=True))
    load = os.getloadavg()[0]
    print(
        f"{len(episodes)} closed-loop K episodes, noise {args.noise}, {len(t_cur)} updates, "
        f"load average {load:.2f}"
    )
    cur = np.asarray(t_cur)
    print(_line("this tree", cur))
    if other is not None:
        oth = np.asarray(t_oth)
        print(_line("against", oth))
        print(
            f"  ratio of totals {oth.sum() / cur.sum():.2f}x, of medians "
            f"{np.median(oth) / np.median(cur):.2f}x; selections differing {differ}/{cur.size}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
