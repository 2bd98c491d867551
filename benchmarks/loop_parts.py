"""Parts of a lockstep step that ``simbridge bench-loop`` cannot separate, measured in-process.

    python benchmarks/loop_parts.py [--solves 400] [--repeat 2000]

Prints:

* the MPC's QP solve with each of PIQP's builds (AVX-512, AVX2, plain; those this CPU can run)
  on the same random states of the box, p50 and iterations;
* PIQP and the GIL: how fast a Python thread counts while the main thread is idle and while it
  solves back to back (PIQP's binding does not release the GIL in ``solve``, so the thread
  executor's worker stops for every solve);
* the identification worker's ``MpcController.prepare_model`` (the next model's QP), thread CPU
  time p50 over ``--prepares`` calls, both ways: a fresh solver (equality matrix, PIQP setup and
  first solve: the first model, or no spare) and the spare refilled (equality matrix and
  ``update(A=)``: every model after the second, the solvers being double-buffered): all of it
  holds the GIL;
* the MAVLink side of a step: encoding the vehicle's four messages of a step
  (LOCAL_POSITION_NED, ODOMETRY, SIM_STATE, the setpoint echo) and parsing that datagram in a
  link that decodes everything and in the companion's (which skips ODOMETRY and SIM_STATE),
  against LOCAL_POSITION_NED alone (``MemoryTransport``, no sockets).

Sets ``OPENBLAS_NUM_THREADS=OMP_NUM_THREADS=1`` unless already set.
"""

from __future__ import annotations

import argparse
import importlib
import os
import threading
import time
import timeit

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import piqp  # noqa: E402

from companion.mavlink.link import MavlinkLink  # noqa: E402
from companion.mavlink.messages import (  # noqa: E402
    LocalPositionNed,
    Odometry,
    PositionTargetLocalNed,
    SimState,
)
from companion.mavlink.transport import MemoryTransport  # noqa: E402
from companion.nav.model import paper_matrices  # noqa: E402
from companion.nav.mpc import MpcController  # noqa: E402
from companion.runner import companion_link  # noqa: E402

_BUILDS = (
    ("piqp_python_avx512", "avx512f"),
    ("piqp_python_avx2", "avx2"),
    ("piqp_python", None),
)


def _controller() -> MpcController:
    ctrl = MpcController()
    ctrl.set_model(*paper_matrices(0.1, 0.5))
    ctrl.set_goal((0.0, 0.0))
    return ctrl


def _states(n: int) -> np.ndarray:
    rng = np.random.default_rng(0)
    return rng.uniform([-10.0, -10.0, -1.0, -1.0], [10.0, 10.0, 1.0, 1.0], (n, 4))


def solve_by_build(n: int) -> list[tuple[str, float, float]]:
    """(build, solve p50 in us, iterations p50) for each PIQP build this CPU can run."""
    from piqp import instruction_set

    out = []
    for module_name, flag in _BUILDS:
        if flag is not None and not getattr(instruction_set, flag, False):
            continue
        try:
            module = importlib.import_module("piqp." + module_name)
        except ModuleNotFoundError:
            continue
        saved = dict(vars(piqp))
        vars(piqp).update({k: v for k, v in vars(module).items() if not k.startswith("__")})
        try:
            ctrl = _controller()
            results = [ctrl.solve(s) for s in _states(n)]
        finally:
            vars(piqp).update(saved)
        out.append((
            module_name,
            float(np.median([r.solve_time_s for r in results]) * 1e6),
            float(np.median([r.iterations for r in results])),
        ))  # fmt: skip
    return out


def gil_share(seconds: float = 2.0) -> tuple[float, float, int]:
    """(counts/s idle, counts/s while the main thread solves, solves): a counting thread."""
    ctrl = _controller()
    ctrl.solve(np.array([5.0, 5.0, 0.0, 0.0]))
    solver = ctrl._solver  # the set-up PIQP solver: solve() alone, nothing in Python between
    rates = []
    solves = 0
    for busy in (False, True):
        stop, counted = threading.Event(), []

        def count(stop: threading.Event = stop, counted: list[int] = counted) -> None:
            n = 0
            while not stop.is_set():
                n += 1
            counted.append(n)

        thread = threading.Thread(target=count)
        thread.start()
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            if busy:
                solver.solve()
                solves += 1
            else:
                time.sleep(0.001)
        stop.set()
        thread.join()
        rates.append(counted[0] / seconds)
    return rates[0], rates[1], solves


def codec(repeat: int) -> dict[str, float]:
    """Microseconds per call: encode a step's four messages; parse them; encode + parse one."""
    vehicle_end, companion_end = MemoryTransport.pair()
    vehicle = MavlinkLink(vehicle_end, system_id=1, component_id=1)
    companion = MavlinkLink(companion_end, system_id=255, component_id=190)
    skipping_end, skipping_in = MemoryTransport.pair()
    skipping = companion_link(skipping_in)  # the companion's own: unread ids undecoded
    cov = (0.01,) + (0.0,) * 20
    step = [
        LocalPositionNed(100, 1.0, 2.0, 0.0, 0.1, 0.2, 0.0),
        Odometry(100_000, (1.0, 2.0, 0.0), (0.1, 0.2, 0.0), cov, cov),
        SimState(1.0, 2.0, 0.1, 0.2, 0.0, 0.0),
        PositionTargetLocalNed(100, 1, 0x0C3F, (0.0,) * 3, (0.0,) * 3, (0.1, 0.2, 0.0)),
    ]
    datagram = vehicle.encode(*step)

    def parse_four() -> None:
        companion_end.inject(datagram, "vehicle")
        companion.recv(0.0)

    def parse_four_skipping() -> None:
        skipping_in.inject(datagram, "vehicle")
        skipping.recv(0.0)

    def one() -> None:
        companion_end.inject(vehicle.encode(step[0]), "vehicle")
        companion.recv(0.0)

    def per_call(fn) -> float:
        return min(timeit.repeat(fn, number=repeat, repeat=5)) / repeat * 1e6

    out = {
        "encode the 4 messages": per_call(lambda: vehicle.encode(*step)),
        "parse the 4-message datagram": per_call(parse_four),
        "the same, ODOMETRY and SIM_STATE skipped": per_call(parse_four_skipping),
        "encode + parse LOCAL_POSITION_NED alone": per_call(one),
    }
    c = companion.counters
    assert c.bad_data == 0 and c.handler_errors == 0, c.as_dict()
    assert skipping.counters.skipped > 0 and skipping.counters.bad_data == 0
    return out


def prepare_cpu(n: int) -> tuple[float, float]:
    """``prepare_model`` on the paper's model, thread CPU time p50 in µs: ``(fresh, refill)``.
    Fresh: prepared and never installed, so there is no spare; refill: each one installed, so
    the next refills the solver it replaced."""
    ctrl = _controller()
    a, b = paper_matrices(0.1, 0.5)
    fresh, refill = [], []
    for _ in range(n):
        t0 = time.thread_time()
        ctrl.prepare_model(a, b)
        fresh.append(time.thread_time() - t0)
    ctrl.install(ctrl.prepare_model(a, b))
    for _ in range(n):
        t0 = time.thread_time()
        prepared = ctrl.prepare_model(a, b)
        refill.append(time.thread_time() - t0)
        ctrl.install(prepared)
    return 1e6 * float(np.median(fresh)), 1e6 * float(np.median(refill))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--solves", type=int, default=400, help="random states per PIQP build")
    p.add_argument("--repeat", type=int, default=2000, help="calls per codec timing")
    p.add_argument("--prepares", type=int, default=50, help="prepare_model calls timed")
    args = p.parse_args()
    print(f"PIQP {piqp.__version__}: the MPC's QP on {args.solves} random states of the box")
    for name, p50, iters in solve_by_build(args.solves):
        print(f"  {name:20s} solve p50 {p50:7.0f} us, {iters:.0f} iterations")
    idle, busy, solves = gil_share()
    print(f"a counting thread: {idle:.3g}/s with the main thread idle, {busy:.3g}/s while it "
          f"solves back to back ({solves} solves): {100 * busy / idle:.0f} %")
    fresh, refill = prepare_cpu(args.prepares)
    print(f"prepare_model (the worker's next QP), CPU p50: a fresh solver {fresh:.0f} us, "
          f"the spare refilled {refill:.0f} us")
    print("MAVLink, in-process (MemoryTransport):")
    for name, us in codec(args.repeat).items():
        print(f"  {name:40s} {us:6.0f} us")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
