"""A timeline of one ``simbridge demo`` pair: what each process does when, from the two ``exec``.

    python benchmarks/demo_trace.py

Starts ``companion --lockstep`` and ``simbridge run --lockstep`` (logging on, the default
scenario) as ``run_pair`` does, each under ``benchmarks/demo_trace_wrapper.py``, stops them as
``run_pair`` does (the companion once the vehicle says the episode is over, then the vehicle),
and prints every timestamped mark and output line in order, with the companion's ``kernels``
summary.  Absolute times depend on the load: compare runs made back to back.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from simbridge.vehicle.cli import EPISODE_OVER, free_udp_port

WRAPPER = str(Path(__file__).with_name("demo_trace_wrapper.py"))


def main() -> int:
    port = free_udp_port()
    d = Path(tempfile.mkdtemp(prefix="demo-trace-"))
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    ccmd = [
        sys.executable, WRAPPER, "-m", "companion.cli", "--udp", f"127.0.0.1:{port}",
        "--seed", "0", "--lockstep", "--log-dir", str(d), "--summary-json", str(d / "c.json"),
    ]  # fmt: skip
    vcmd = [
        sys.executable, WRAPPER, "-m", "simbridge.cli", "run", "--scenario", "default",
        "--seed", "0", "--out", f"udpout:127.0.0.1:{port}", "--lockstep", "--log-dir", str(d),
        "--summary-json", str(d / "v.json"),
    ]  # fmt: skip
    lines: list[tuple[float, str, str]] = []
    over = threading.Event()
    t0 = time.time()

    def pump(proc: subprocess.Popen[bytes], tag: str) -> None:
        assert proc.stdout is not None
        for raw in proc.stdout:
            text = raw.decode(errors="replace").rstrip()
            if text.startswith("T "):
                _, when, who, event = text.split(" ", 3)
                lines.append((float(when), who, event))
            else:
                lines.append((time.time(), tag, "| " + text[:110]))
                if tag == "V" and EPISODE_OVER in text:
                    over.set()
        over.set()

    comp = subprocess.Popen(
        ccmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=dict(env, TRACE_TAG="C")
    )
    veh = subprocess.Popen(
        vcmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=dict(env, TRACE_TAG="V")
    )
    pumps = [threading.Thread(target=pump, args=pair) for pair in ((comp, "C"), (veh, "V"))]
    for t in pumps:
        t.start()
    over.wait(300)
    comp.terminate()
    comp.wait(60)
    lines.append((time.time(), "P", "companion reaped"))
    veh.terminate()
    veh.wait(60)
    lines.append((time.time(), "P", "vehicle reaped"))
    for t in pumps:
        t.join()
    for when, who, event in sorted(lines):
        print(f"{when - t0:7.3f} {who} {event}")
    print(json.loads((d / "c.json").read_text(encoding="utf-8")).get("kernels"))
    print(f"load average {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
