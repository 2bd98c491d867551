"""Run ``-m MODULE ARGS`` with timestamps: ``T <unix time> <TAG> <event> [<thread>]`` on stderr.

Used by ``benchmarks/demo_trace.py`` (``TRACE_TAG`` C: the companion, V: the vehicle).  Marks
the interpreter's start, the first import of a few named modules, and entry and exit of a few
named functions (the kernel gate's check, compile, load and release; the MCAP writer child's
start and the logs' close; the Pilot's constructor; the vehicle's close and episode start).
"""

from __future__ import annotations

import atexit
import functools
import importlib.abc
import os
import runpy
import sys
import threading
import time
from typing import Any

TAG = os.environ.get("TRACE_TAG", "?")
MODULES = (
    "numba",
    "scipy.sparse",
    "scipy.linalg",
    "piqp",
    "pymavlink.dialects.v20.ardupilotmega",
    "companion.nav.filters",
    "companion.nav.pilot",
    "companion.runner",
    "companion.log.recorder",
    "simbridge.sim.scenario",
    "simbridge.vehicle.autopilot",
)


def mark(event: str) -> None:
    sys.stderr.write(f"T {time.time():.4f} {TAG} {event} [{threading.current_thread().name}]\n")
    sys.stderr.flush()


def wrap(owner: Any, name: str, label: str | None = None) -> None:
    inner = getattr(owner, name)

    @functools.wraps(inner)
    def traced(*args: Any, **kwargs: Any) -> Any:
        mark(f"{label or name}>")
        try:
            return inner(*args, **kwargs)
        finally:
            mark(f"{label or name}<")

    setattr(owner, name, traced)


class _ImportMarks(importlib.abc.MetaPathFinder):
    seen: set[str] = set()

    def find_spec(self, fullname: str, path: Any, target: Any = None) -> None:
        if fullname in MODULES and fullname not in self.seen:
            self.seen.add(fullname)
            mark(f"import {fullname}")


def main() -> None:
    mark("start")
    atexit.register(lambda: mark("atexit"))
    sys.meta_path.insert(0, _ImportMarks())
    module = sys.argv[2]
    sys.argv = [module, *sys.argv[3:]]
    import companion.log.writer as writer

    wrap(writer.McapJsonLog, "_start_child")
    wrap(writer.McapJsonLog, "close", "log.close")
    if TAG == "C":
        import companion.cli as cli
        import companion.nav.kernels as kernels
        import companion.nav.pilot as pilot

        prepare = kernels.KernelGate._prepare

        def traced_prepare(gate: Any) -> None:
            for name in ("check_fn", "compile_fn", "load_fn", "release_fn"):
                wrap(gate, name)
            prepare(gate)

        kernels.KernelGate._prepare = traced_prepare
        wrap(pilot.Pilot, "__init__", "Pilot")
        wrap(cli, "_recorder")
    if TAG == "V":
        import simbridge.vehicle.autopilot as autopilot

        wrap(autopilot.Vehicle, "close")
        wrap(autopilot.Vehicle, "_start")
    try:
        runpy.run_module(module, run_name="__main__", alter_sys=True)
    finally:
        mark("end")


if __name__ == "__main__":
    main()
