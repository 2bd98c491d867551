"""Test helper process: replays a real in-process episode's StepRecords through McapRecorder (and
the truth through TruthRecorder) in real time, to be interrupted or killed by the tests.

    python tests/log/recorder_kill_helper.py OUT.mcap [--truth SIM.mcap] [--rate 10] [--steps 600]

Prints ``ready`` once the recorders are open, then ``recorded N`` after each step's
``record_step`` returns; ``closed`` after a clean close (SIGINT → KeyboardInterrupt, SIGTERM →
SystemExit via ``finish_on_signals``). Step n is logged at ``T0 + n * dt`` on a fixed epoch.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import replace

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))

from companion.log.recorder import McapRecorder, finish_on_signals  # noqa: E402
from companion.nav.config import load_pilot_config  # noqa: E402
from simbridge.sim.episode import run_episode  # noqa: E402
from simbridge.sim.scenario import episode_streams, load_scenario  # noqa: E402
from simbridge.vehicle.truthlog import TruthRecorder  # noqa: E402

EPOCH_NS = 1_750_000_000_000_000_000


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("out")
    p.add_argument("--truth")
    p.add_argument("--rate", type=float, default=10.0)
    p.add_argument("--steps", type=int, default=600)
    p.add_argument("--seed", type=int, default=3)
    args = p.parse_args()
    finish_on_signals()

    scenario = load_scenario("swirl").resolve(episode_streams(args.seed))
    result = run_episode(scenario, load_pilot_config(None), seed=args.seed, keep_records=True)
    records = result.records
    rec = McapRecorder(args.out, metadata={"scenario": scenario.name, "reach_radius_m": "1.0"},
                       attachments={"scenario.yaml": b"disturbance: {type: swirl}\n"})
    truth = None
    if args.truth:
        truth = TruthRecorder(args.truth, metadata={"scenario": scenario.name}, attachments={},
                              disturbance=scenario.disturbance)
    dt_ns = int(1e9 / args.rate)
    print("ready", flush=True)
    try:
        t_next = time.monotonic()
        for n in range(args.steps):
            k = n % len(records)
            t_ns = EPOCH_NS + n * dt_ns
            rec.record_step(replace(records[k], step=n), log_time_ns=t_ns)
            if truth is not None:
                truth.record(n, log_time_ns=t_ns, state=result.states[k],
                             field_accel=scenario.disturbance.accel(result.states[k][:2]),
                             command=result.commands[k],
                             noise=result.observations[k] - result.states[k])
            print(f"recorded {n}", flush=True)
            t_next += 1.0 / args.rate
            time.sleep(max(0.0, t_next - time.monotonic()))
    finally:
        rec.close()
        if truth is not None:
            truth.close()
        print("closed", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
