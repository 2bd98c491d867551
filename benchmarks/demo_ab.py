"""``simbridge demo`` wall times of two (or more) source trees, interleaved.

    python benchmarks/demo_ab.py 4 base=/tmp/base new=.

Each round runs ``python -m simbridge.cli demo`` once per tree, with ``PYTHONPATH`` (and the
working directory) on that tree, and prints its wall time, the CPU time of all its processes
(``RUSAGE_CHILDREN``) and the load average; then the medians.  A tree must have its own warm
numba cache (``companion warm-up`` run with that ``PYTHONPATH``).
"""

from __future__ import annotations

import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def main(argv: list[str]) -> int:
    rounds = int(argv[0])
    trees = [a.split("=", 1) for a in argv[1:]]
    walls: dict[str, list[float]] = {label: [] for label, _ in trees}
    cpus: dict[str, list[float]] = {label: [] for label, _ in trees}
    loads = []
    for _ in range(rounds):
        for label, path in trees:
            env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", PYTHONPATH=path)
            with tempfile.TemporaryDirectory() as d:
                cpu0, t0 = _cpu_s(), time.perf_counter()
                done = subprocess.run(
                    [sys.executable, "-m", "simbridge.cli", "demo", "--log-dir", d],
                    env=env, cwd=path, capture_output=True, text=True, check=False,
                )  # fmt: skip
                wall, cpu = time.perf_counter() - t0, _cpu_s() - cpu0
            if done.returncode != 0:
                print(done.stdout[-2000:], done.stderr[-2000:], file=sys.stderr)
                return 1
            load = os.getloadavg()[0]
            walls[label].append(wall)
            cpus[label].append(cpu)
            loads.append(load)
            print(f"{label:8s} {wall:6.2f} s wall, {cpu:5.2f} s CPU  load {load:.2f}", flush=True)
    for label, values in walls.items():
        print(
            f"{label:8s} median {statistics.median(values):.2f} s (min {min(values):.2f}, max "
            f"{max(values):.2f}), CPU median {statistics.median(cpus[label]):.2f} s"
        )
    print(f"load average (1 min) over the runs: {min(loads):.2f}-{max(loads):.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
