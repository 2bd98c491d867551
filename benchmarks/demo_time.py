"""Where the time of ``simbridge demo`` goes, measured.

    python benchmarks/demo_time.py                 # 3 rounds
    python benchmarks/demo_time.py --rounds 5 --json

Each round runs ``simbridge demo`` as the user does (wall time from ``exec`` to its exit, and
the CPU time of all its processes), then the same two processes through the demo's own
:func:`simbridge.vehicle.cli.run_pair` (``companion --udp ... --lockstep`` and ``simbridge run
--lockstep``, logging on, the default scenario) with every output line timestamped, and splits
that run into:

* ``start``: from the two ``exec`` to the companion's "listening" (Python, imports, config,
  link, the log's writer child, the Pilot); the vehicle starts alongside;
* ``kernels``: the companion's kernel load (or compile) in its background thread, from its
  ``--summary-json`` (``kernels``), overlapped with the rest; ``kernel_wait_s`` is how long the
  handshake's arming step was held for them (lockstep);
* ``handshake``: "vehicle ... is there" to "handshake done" (stream interval, SYSTEM_TIME,
  GUIDED, then arming once the kernels are ready);
* ``episode``: "handshake done" to the vehicle's "episode over";
* ``shutdown``: "episode over" to both processes' exit (the companion stopped first, its log
  and summary; then the vehicle, its truth log and summary).

``demo_wall_s - total_s`` is the demo process's own share (Python, its imports, the scenario,
before it starts the two; the summary it prints after).  Once per run, the import times of
each process's start-up and the kernel load in fresh interpreters (wall, minus a bare
``python -c pass``) say what the start is made of.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from simbridge.vehicle.cli import run_pair

MARKS = {
    "listening": ("C", "companion: listening on"),
    "vehicle_there": ("C", "is there (type"),
    "handshake_done": ("C", "companion: handshake done"),
    "episode_over": ("V", "episode over"),
}

#: What each process imports before it is ready (fresh interpreters, measured once per run).
IMPORTS = {
    "demo process: simbridge.cli + the scenario": (
        "import simbridge.cli; from simbridge.sim.scenario import load_scenario"
    ),
    "companion: its imports before 'listening'": (
        "import companion.cli, companion.nav.config, companion.mavlink.link, "
        "companion.mavlink.transport, companion.nav.pilot, companion.nav.updates, "
        "companion.runner, companion.log.recorder, companion.navigator, scipy.sparse"
    ),
    "companion: numba + the kernels from the cache": (
        "from companion.nav import filters; filters.warm_up()"
    ),
    "vehicle: simbridge run's imports": (
        "import simbridge.cli, simbridge.vehicle.autopilot, simbridge.vehicle.ardusub, "
        "simbridge.vehicle.truthlog, yaml"
    ),
    "MCAP writer child (each process has one)": (
        "import companion.log.engine, companion.log.topics, simbridge.vehicle.truthlog"
    ),
}


def _env() -> dict[str, str]:
    return dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1")


def _children_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def demo_wall_s() -> tuple[float, float]:
    """``simbridge demo``'s wall time and the CPU time of all its processes."""
    cpu0 = _children_cpu_s()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as d:
        subprocess.run(
            [sys.executable, "-m", "simbridge.cli", "demo", "--log-dir", d],
            env=_env(),
            check=True,
            capture_output=True,
        )
    return time.perf_counter() - t0, _children_cpu_s() - cpu0


def split_run() -> dict[str, Any]:
    marks: dict[str, float] = {}
    t0 = time.perf_counter()

    def echo(tag: str) -> Any:
        def seen(line: str) -> None:
            now = time.perf_counter() - t0
            for name, (side, text) in MARKS.items():
                if side == tag and text in line and name not in marks:
                    marks[name] = now

        return seen

    with tempfile.TemporaryDirectory(prefix="demo-time-") as d:
        res = run_pair(
            scenario="default",
            seed=0,
            workdir=Path(d) / "work",
            log_dir=str(Path(d) / "logs"),
            echo=echo("C"),
            echo_vehicle=echo("V"),
        )
    end = time.perf_counter() - t0
    kernels = res["companion"].get("kernels") or {}
    return {
        "start_s": marks.get("listening"),
        "handshake_s": marks["handshake_done"] - marks["vehicle_there"],
        "episode_s": marks["episode_over"] - marks["handshake_done"],
        "shutdown_s": end - marks["episode_over"],
        "total_s": end,
        "kernel_ready_after_s": kernels.get("ready_after_s"),
        "kernel_load_s": kernels.get("load_s"),
        "kernel_wait_s": kernels.get("waited_s"),
        "kernels_cold": kernels.get("cold_cache"),
    }


def import_times() -> dict[str, float]:
    """Wall seconds of each start-up's imports in a fresh interpreter, minus ``python -c pass``
    (median of 3)."""

    def run(code: str) -> float:
        walls = []
        for _ in range(3):
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-c", code], env=_env(), check=True)
            walls.append(time.perf_counter() - t0)
        return statistics.median(walls)

    bare = run("pass")
    return {name: run(code) - bare for name, code in IMPORTS.items()} | {"python -c pass": bare}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--no-imports", action="store_true", help="skip the import times")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    rounds = []
    for _ in range(args.rounds):
        wall, cpu = demo_wall_s()
        rounds.append({"demo_wall_s": wall, "demo_cpu_s": cpu, **split_run()})
    keys = list(rounds[0])
    med = {
        k: statistics.median([r[k] for r in rounds if isinstance(r[k], (int, float))] or [0.0])
        for k in keys
        if k != "kernels_cold"
    }
    imports = {} if args.no_imports else import_times()
    out = {"rounds": rounds, "median": med, "imports_s": imports, "load_average": os.getloadavg()}
    if args.json:
        print(json.dumps(out))
    else:
        print(f"simbridge demo, {args.rounds} rounds, load average {os.getloadavg()}")
        for k in med:
            vals = " / ".join("-" if r[k] is None else f"{r[k]:.2f}" for r in rounds)
            print(f"  {k:22s} median {med[k]:6.2f} s   ({vals})")
        if imports:
            print("imports in a fresh interpreter (wall, minus 'python -c pass'):")
            for k, v in imports.items():
                print(f"  {k:48s} {v:6.3f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
