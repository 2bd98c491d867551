"""Cost of the MCAP recorder inside the control loop, and bytes per step.

The loop is the companion's: ``Pilot.step`` on the truth vehicle's observation, then
``McapRecorder.record_step`` (episodes of the swirl scenario, TFDE + KF, one after the other,
each restarted when it reaches the target or fails). It runs twice with the same seeds, with and
without a recorder, in two pacings:

* ``realtime``: 10 Hz wall clock (sleep to the next tick), as the companion flies;
* ``free``: back to back, as fast as possible (lockstep SITL), the writer thread competing.

Reported per pacing: ``record_step`` call time p50/p99/max (the hot-path cost; wall clock, and
the calling thread's CPU time, which a loaded machine's preemptions do not inflate); the Pilot step
time with and without the recorder (the writer thread holds the GIL while it converts: this is
where it could hurt the loop); the writer's conversion CPU per step (JSON building, measured
separately in the main thread); file bytes per step; drops.

Run: ``OPENBLAS_NUM_THREADS=1 python benchmarks/recorder_timing.py [--realtime-steps 300]
[--free-steps 2000] [--json]``
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import numpy as np  # noqa: E402

from companion.log.recorder import McapRecorder  # noqa: E402
from companion.nav.config import load_pilot_config  # noqa: E402
from companion.nav.pilot import Pilot  # noqa: E402
from simbridge.sim.physics import TruthVehicle  # noqa: E402
from simbridge.sim.scenario import episode_streams, load_scenario  # noqa: E402

EPOCH_NS = 1_750_000_000_000_000_000
DT_NS = 100_000_000


def pct(values: list[float]) -> dict[str, float]:
    arr = np.asarray(values) * 1e6
    return {"p50": float(np.percentile(arr, 50)), "p99": float(np.percentile(arr, 99)),
            "max": float(arr.max())}


def run_loop(steps: int, *, rate_hz: float | None, recorder: McapRecorder | None) -> dict:
    spec = load_scenario("swirl")
    config = load_pilot_config(None)
    pilot_s: list[float] = []
    record_s: list[float] = []
    record_cpu_s: list[float] = []
    seed = 0
    n_global = 0
    t_next = time.monotonic()
    while n_global < steps:
        streams = episode_streams(seed)
        scenario = spec.resolve(streams)
        vehicle = TruthVehicle(scenario, noise_rng=streams.noise)
        pilot = Pilot(config, rng=streams.exploration)
        for _ in range(scenario.max_steps):
            if n_global >= steps:
                break
            t0 = time.perf_counter()
            u, rec = pilot.step(vehicle.observe())
            vehicle.step(u)
            t1 = time.perf_counter()
            c1 = time.thread_time()
            if recorder is not None:
                recorder.record_step(rec, log_time_ns=EPOCH_NS + n_global * DT_NS)
            t2 = time.perf_counter()
            record_cpu_s.append(time.thread_time() - c1)
            pilot_s.append(t1 - t0)
            record_s.append(t2 - t1)
            n_global += 1
            if rate_hz is not None:
                t_next += 1.0 / rate_hz
                time.sleep(max(0.0, t_next - time.monotonic()))
            if not 1.0 <= vehicle.distance_m < 20.0:
                break
        seed += 1
    return {"pilot_s": pilot_s, "record_s": record_s, "record_cpu_s": record_cpu_s,
            "episodes": seed}


def conversion_cost(path: Path, steps: int) -> dict[str, float]:
    """Writer-side CPU per step (packing, ``CompanionConverter.convert`` and JSON encoding),
    timed in the main thread."""
    from companion.log.recorder import CompanionConverter, dumps

    rec = McapRecorder(path, metadata={}, attachments={}, writer="thread")
    converter = CompanionConverter()
    spec = load_scenario("swirl")
    streams = episode_streams(0)
    scenario = spec.resolve(streams)
    vehicle = TruthVehicle(scenario, noise_rng=streams.noise)
    pilot = Pilot(load_pilot_config(None), rng=streams.exploration)
    times = []
    for n in range(steps):
        u, record = pilot.step(vehicle.observe())
        vehicle.step(u)
        item = ("step", record, record.mpc, EPOCH_NS + n * DT_NS, None)
        t0 = time.perf_counter()
        for _topic, _t, payload in converter.convert(rec._pack(item), 0):
            dumps(payload)
        times.append(time.perf_counter() - t0)
        if not 1.0 <= vehicle.distance_m < 20.0:
            break
    rec.close()
    return pct(times)


def bench(pacing: str, steps: int, folder: Path, writer: str, base: dict | None = None) -> dict:
    rate = 10.0 if pacing == "realtime" else None
    if base is None:
        base = run_loop(steps, rate_hz=rate, recorder=None)
    path = folder / f"bench-{pacing}-{writer}.mcap"
    rec = McapRecorder(path, metadata={"bench": pacing}, attachments={}, writer=writer)
    with_rec = run_loop(steps, rate_hz=rate, recorder=rec)
    rec.close()
    stats = rec.stats
    size = path.stat().st_size
    return {
        "base": base,
        "writer": writer,
        "pacing": pacing,
        "steps": steps,
        "episodes": with_rec["episodes"],
        "record_step_us": pct(with_rec["record_s"]),
        "record_step_cpu_us": pct(with_rec["record_cpu_s"]),
        "pilot_step_us_without_recorder": pct(base["pilot_s"]),
        "pilot_step_us_with_recorder": pct(with_rec["pilot_s"]),
        "loop_cost_us_with_recorder": pct(
            [a + b for a, b in zip(with_rec["pilot_s"], with_rec["record_s"], strict=True)]),
        "dropped": stats["dropped"],
        "file_bytes": size,
        "bytes_per_step": size / steps,
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--realtime-steps", type=int, default=300)
    p.add_argument("--free-steps", type=int, default=2000)
    p.add_argument("--writers", default="process,thread", help="comma-separated writer modes")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    writers = [w for w in args.writers.split(",") if w]
    results: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        results["conversion_us_per_step"] = conversion_cost(folder / "conv.mcap", 500)
        for pacing, steps in (("free", args.free_steps), ("realtime", args.realtime_steps)):
            if steps <= 0:
                continue
            base = None
            for writer in writers:
                r = bench(pacing, steps, folder, writer, base)
                base = r.pop("base")
                results[f"{pacing}/{writer}"] = r
    if args.json:
        print(json.dumps(results, indent=2))
        return 0
    c = results["conversion_us_per_step"]
    print(f"writer-side conversion per step: p50 {c['p50']:.0f} us, p99 {c['p99']:.0f} us")
    for key, r in results.items():
        if key == "conversion_us_per_step":
            continue
        print(f"{key}: {r['steps']} steps, {r['episodes']} episodes, dropped {r['dropped']}, "
              f"{r['bytes_per_step']:.0f} bytes/step")
        for name in ("record_step_us", "record_step_cpu_us", "pilot_step_us_without_recorder",
                     "pilot_step_us_with_recorder", "loop_cost_us_with_recorder"):
            v = r[name]
            print(f"  {name:34s} p50 {v['p50']:8.1f}  p99 {v['p99']:8.1f}  max {v['max']:8.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
