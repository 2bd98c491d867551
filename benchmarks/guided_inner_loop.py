"""What ArduSub's GUIDED makes of the companion's velocity setpoints on the BlueROV2, and what the
identification gets from taking that as its input (companion/nav/inner_loop.py).

The worlds of ``config/experiments/real-water.yaml`` (BlueROV2 Heavy behind ArduSub's GUIDED,
water-velocity fields up to 0.4 m/s, turbulence, the vehicle's fused sensors), P/KF, TFDE, on
development seeds ``--first-seed`` + i (default 910000: no reported grid uses them), ``--episodes``
initial states per field.  For ``inner_loop.model`` none (identify on the MPC's u) and
ardusub_guided (on the thrust share GUIDED makes of v_sp) with ``drag`` linear and quadratic
(its signed square root), it prints:

* the loop (first model only, from the vehicle's own controller state): the share of MPC steps
  with a command on its bound, the share of steps whose demand is on the vector limit
  g·tan(ANGLE_MAX), the integrator's quantiles, and the RMS difference between the vehicle's
  throttle and u or the companion's replica (frame none: before the motor mix), in u units;
* per field the final family in use (the false-field rate for no field).

Run: ``python benchmarks/guided_inner_loop.py [--episodes 24] [--first-seed 910000]``.  It
asserts nothing; docs/identification.md ("What it gives") quotes its output.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections import Counter, defaultdict
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

import simbridge.sim.profiles as profiles  # noqa: E402
from companion.nav.inner_loop import (  # noqa: E402
    GuidedInput,
    InnerLoopConfig,
    InnerLoopDrag,
    InnerLoopFrame,
    InnerLoopKind,
)
from simbridge.experiments.spec import load_experiment  # noqa: E402
from simbridge.experiments.tasks import expand  # noqa: E402
from simbridge.sim.episode import run_episode  # noqa: E402
from simbridge.sim.scenario import episode_streams  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
_LOG: list[dict] = []
_advance = profiles.ArduSubProfile.advance


def _logged_advance(self, plant, t_s):
    """ArduSubProfile.advance, recording the step's mean demand, integrator and throttle."""
    demands = []
    inner = self._accel

    def accel(state, t, dt):
        d = inner(state, t, dt)
        demands.append(d)
        return d

    self._accel = accel
    try:
        out = _advance(self, plant, t_s)
    finally:
        del self._accel
    _LOG.append(
        {"demand": np.mean(demands, axis=0), "integ": self.pos.integrator_m_s2, "applied": out}
    )
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=24)
    p.add_argument("--first-seed", type=int, default=910000)
    args = p.parse_args()
    dev = {"name": "guided-dev", "seed": args.first_seed, "models": ["TFDE"],
           "observations": [["partial", "kf"]], "episodes": args.episodes}  # fmt: skip
    tasks = expand(load_experiment(REPO / "config/experiments/real-water.yaml", overrides=dev))
    profiles.ArduSubProfile.advance = _logged_advance
    t0 = time.perf_counter()
    variants = [
        (InnerLoopKind.NONE, InnerLoopDrag.QUADRATIC),
        (InnerLoopKind.ARDUSUB_GUIDED, InnerLoopDrag.LINEAR),
        (InnerLoopKind.ARDUSUB_GUIDED, InnerLoopDrag.QUADRATIC),
    ]
    for kind, drag in variants:
        finals: dict[str, Counter] = defaultdict(Counter)
        bound = limit = steps = 0
        integ, err_u, err_w = [], [], []
        for task in tasks:
            _LOG.clear()
            config = task.pilot.replace(
                inner_loop=replace(task.pilot.inner_loop, model=kind, drag=drag)
            )
            scenario = task.spec.resolve(episode_streams(task.seed), noise_std=task.noise_std)
            r = run_episode(
                scenario, config, seed=task.seed, keep_records=True, autopilot="ardusub"
            )
            finals[task.disturbance][r.disturbance_detected or "none"] += 1
            if kind is not InnerLoopKind.NONE:
                continue
            replica = GuidedInput(
                InnerLoopConfig(frame=InnerLoopFrame.NONE, drag=InnerLoopDrag.LINEAR),
                dt_s=config.dt_s,
                lead_s=config.velocity_lead_s,
            )
            for rec, log in zip(r.records, _LOG, strict=False):
                u = rec.command
                w = replica.step(
                    rec.state_estimate[2:4] + u * config.velocity_lead_s, rec.observation[2:4]
                )
                thr = log["applied"] / 2.0 * replica.scale  # throttle x limit 2 -> u units
                err_u.append(np.sum((u - thr) ** 2))
                err_w.append(np.sum((w - thr) ** 2))
                integ.append(float(np.hypot(*log["integ"])))
                if rec.mpc is not None:
                    steps += 1
                    bound += int(np.any(np.abs(u) >= 0.999 * config.mpc.input_bound[0]))
                    limit += int(np.hypot(*log["demand"]) >= 0.999 * replica.accel_max)
        if kind is InnerLoopKind.NONE:
            q = np.quantile(integ, [0.5, 0.9, 0.99])
            print(f"loop ({len(tasks)} episodes, {steps} MPC steps): command on its bound "
                  f"{bound / steps:.2f}, demand on the vector limit {limit / steps:.2f}; "
                  f"|integrator| p50/p90/p99 {q[0]:.2f}/{q[1]:.2f}/{q[2]:.2f} m/s^2; vehicle's "
                  f"throttle vs u RMS {np.sqrt(np.mean(err_u) / 2):.3f}, vs the replica "
                  f"{np.sqrt(np.mean(err_w) / 2):.3f} (u units)")  # fmt: skip
        print(
            f"inner_loop.model {kind.value}"
            + (f", drag {drag.value}:" if kind.value != "none" else ":")
        )
        for field, c in finals.items():
            n = sum(c.values())
            hit = n - c["none"] if field == "none" else c[field]
            what = "false fields" if field == "none" else "true family"
            print(f"  {field:9s} {what} {hit}/{n}  {dict(c)}")
    print(f"{time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
