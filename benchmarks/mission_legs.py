"""Two measurements behind docs/missions.md.

``timing``: the MPC solve with a leg reference against the goal's, back to back in one run
(the paper's model, 400 states x 3 repeats each; prints medians and p99 in ms, and the load).

``trace STEP0 STEP1 FIELD SEED MODEL [CONVERGENCE_S]``: one bench-mission run on bluerov2; prints
the Pilot's state estimate and command every other step between STEP0 and STEP1 (the limit
cycle across the line that ``navigation.legs.convergence_s: 0`` shows).

    python benchmarks/mission_legs.py timing
    python benchmarks/mission_legs.py trace 400 480 vcurrent 100 T 0
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np


def timing() -> None:
    from companion.nav.guidance import leg_reference
    from companion.nav.model import paper_matrices
    from companion.nav.mpc import MpcController, MpcSettings

    mpc = MpcController(MpcSettings())
    mpc.set_model(*paper_matrices(0.1, 0.5))
    mpc.set_goal((0.0, 8.0))
    rng = np.random.default_rng(0)
    states = np.column_stack(
        [rng.uniform(-3, 3, 400), rng.uniform(-8, 8, 400), rng.uniform(-1, 1, (400, 2))]
    )
    start, end = np.array([0.0, -8.0]), np.array([0.0, 8.0])
    times: dict[str, list[float]] = {"goal": [], "leg": []}
    for _ in range(3):
        for mode in ("goal", "leg"):
            for s in states:
                t0 = time.perf_counter()
                ref = None
                if mode == "leg":
                    ref = leg_reference(s[:2], start, end, speed_m_s=1.0, dt_s=0.1, horizon=20)
                mpc.solve(s, reference=ref)
                times[mode].append(time.perf_counter() - t0)
    print(f"load average {os.getloadavg()}")
    for mode, values in times.items():
        v = np.array(values) * 1e3
        med, p99 = np.median(v), np.percentile(v, 99)
        print(f"{mode}: median {med:.2f} ms, p99 {p99:.2f} ms (n={v.size})")


def trace(step0: int, step1: int, field: str, seed: int, model: str, conv: float | None) -> None:
    import simbridge.bench_mission as bm
    from companion.nav import pilot

    log: list[tuple[np.ndarray, np.ndarray]] = []
    step = pilot.Pilot.step

    def logged(self: pilot.Pilot, obs: np.ndarray):  # type: ignore[no-untyped-def]
        u, rec = step(self, obs)
        log.append((rec.state_estimate.copy(), u.copy()))
        return u, rec

    pilot.Pilot.step = logged  # type: ignore[method-assign]
    r = bm.mission_run(field, model, seed, plant="bluerov2", convergence_s=conv)
    print(f"time by leg s {r.time_by_leg_s}, cross-track by leg m {r.cross_track_by_leg_m}")
    np.set_printoptions(precision=2, suppress=True)
    for i in range(step0, min(step1, len(log)), 2):
        est, u = log[i]
        print(i, "estimate", est, "command", u)


if __name__ == "__main__":
    if sys.argv[1:2] == ["timing"]:
        timing()
    elif sys.argv[1:2] == ["trace"] and len(sys.argv) in (7, 8):
        a = sys.argv[2:]
        trace(int(a[0]), int(a[1]), a[2], int(a[3]), a[4], float(a[5]) if len(a) > 5 else None)
    else:
        sys.exit(__doc__)
