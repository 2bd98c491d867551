"""Footprint of the companion at 10 Hz in real time: resident memory, CPU share, start-up.

    python benchmarks/footprint.py                    # 60 s, TFDE (the defaults), logging on
    python benchmarks/footprint.py --duration 600 --json

Starts ``simbridge run`` (real time, 10 Hz, the embedded default scenario, ``--until never``,
``--autopilot ideal`` by default: the ideal vehicle echoes every accepted setpoint, ArduSub's
does not, and the companion's work per step is the same) and, once the vehicle streams,
``companion --udp`` as real processes on loopback, the way the README's two-terminal SITL loop
runs them.  The script is a third MAVLink endpoint (a second
``--out`` of the vehicle): it sees the vehicle's echo of each accepted setpoint
(POSITION_TARGET_LOCAL_NED), so it times the companion from its ``exec`` to the first setpoint
the vehicle accepted.  Every ``--sample-s`` it reads from /proc, for the companion, its log
writer (the child process), the vehicle and the vehicle's truth-log writer: the resident
memory (``VmRSS``) and the CPU time (``utime + stime``, all threads), and the CPU time of each
of the companion's threads (main, the log writer, the identification worker).

Printed (``--json``: one object): time to the first setpoint; per process the median and the
maximum RSS over the samples after ``--warmup-s`` (from the first setpoint), and the CPU share
of one core over that window (CPU seconds / wall seconds); the companion's own counters from
its ``--summary-json``.  The companion's figure the targets are about is "companion + writer".
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from companion.mavlink.link import MavlinkLink
from companion.mavlink.messages import LocalPositionNed, PositionTargetLocalNed
from companion.mavlink.transport import UdpServerTransport
from simbridge.vehicle.cli import free_udp_port

_TICK = os.sysconf("SC_CLK_TCK")
PROCESSES = ("companion", "companion_writer", "vehicle", "vehicle_writer")


def _children(pid: int) -> list[int]:
    out: list[int] = []
    try:
        for task in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{task}/children", encoding="ascii") as f:
                out.extend(int(c) for c in f.read().split())
    except (FileNotFoundError, ProcessLookupError, PermissionError):
        pass
    return out


def proc_sample(pid: int | None) -> tuple[float, float] | None:
    """(RSS MB, CPU s) of one process, or None when it is gone."""
    if pid is None:
        return None
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as f:
            rss_kb = next(int(line.split()[1]) for line in f if line.startswith("VmRSS:"))
        with open(f"/proc/{pid}/stat", encoding="ascii") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        cpu = (int(fields[11]) + int(fields[12])) / _TICK  # utime, stime (fields 14, 15)
    except (FileNotFoundError, ProcessLookupError, StopIteration, PermissionError):
        return None
    return rss_kb / 1024.0, cpu


def thread_cpu(pid: int | None, names: dict[int, str] | None = None) -> dict[int, float]:
    """CPU seconds (``utime + stime``) of each thread of ``pid``, by thread id; ``names``, if
    given, gets each thread's OS name (``comm``: the companion names its threads,
    ``companion.osthread``)."""
    out: dict[int, float] = {}
    if pid is None:
        return out
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except (FileNotFoundError, ProcessLookupError, PermissionError):
        return out
    for task in tasks:
        try:
            with open(f"/proc/{pid}/task/{task}/stat", encoding="utf-8", errors="replace") as f:
                text = f.read()
        except (FileNotFoundError, ProcessLookupError, PermissionError):
            continue
        head, tail = text.rsplit(")", 1)
        fields = tail.split()
        out[int(task)] = (int(fields[11]) + int(fields[12])) / _TICK
        if names is not None:
            names[int(task)] = head.split("(", 1)[1]
    return out


def _writer(pid: int) -> int | None:
    """The log writer: the child that runs ``companion.log.engine.child_main`` (a cold cache's
    compiling child and multiprocessing's helpers are children too, and not counted)."""
    for c in _children(pid):
        try:
            with open(f"/proc/{c}/cmdline", "rb") as f:
                if b"child_main" in f.read():
                    return c
        except (FileNotFoundError, ProcessLookupError, PermissionError):
            continue
    return None


def _exit_on_sigterm(signum: int, frame: Any) -> None:
    raise SystemExit(f"footprint: stopped by signal {signum}")


def run(args: argparse.Namespace) -> dict[str, Any]:
    signal.signal(signal.SIGTERM, _exit_on_sigterm)
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    work = Path(args.workdir or tempfile.mkdtemp(prefix="footprint-"))
    logs = work / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    port = free_udp_port()
    watch = MavlinkLink(UdpServerTransport("127.0.0.1", 0), system_id=255, component_id=190)
    watch_port = watch.transport.address[1]
    cjson, vjson = work / "companion.json", work / "vehicle.json"
    clog = ["--no-log"] if args.no_log else ["--log-dir", str(logs)]
    vlog = ["--log-dir", str(logs)] if args.vehicle_log else ["--no-log"]
    ccmd = [
        sys.executable, "-m", "companion.cli", "--udp", f"127.0.0.1:{port}",
        "--seed", str(args.seed), *clog, "--summary-json", str(cjson),
        *(["--config", args.config] if args.config else []), *args.companion_arg,
    ]  # fmt: skip
    vcmd = [
        sys.executable, "-m", "simbridge.cli", "run", "--scenario", args.scenario,
        "--seed", str(args.seed), "--until", "never", "--autopilot", args.autopilot,
        "--out", f"udpout:127.0.0.1:{port}", "--out", f"udpout:127.0.0.1:{watch_port}",
        *vlog, "--summary-json", str(vjson),
    ]  # fmt: skip
    samples: list[dict[str, Any]] = []
    thread_names: dict[int, str] = {}  # tid -> the OS name (companion.osthread)
    t_first: float | None = None
    setpoints = 0
    with open(work / "companion.log", "wb") as cout, open(work / "vehicle.log", "wb") as vout:
        veh = subprocess.Popen(vcmd, stdout=vout, stderr=subprocess.STDOUT, env=env)
        comp = None
        try:
            deadline = time.monotonic() + 60.0
            streaming = False
            while not streaming and time.monotonic() < deadline and veh.poll() is None:
                streaming = any(
                    isinstance(i.message, LocalPositionNed) for i in watch.recv(0.1)
                )
            t_start = time.monotonic()
            comp = subprocess.Popen(ccmd, stdout=cout, stderr=subprocess.STDOUT, env=env)
            pids: dict[str, int | None] = {"companion": comp.pid, "vehicle": veh.pid}
            next_sample = t_start
            end = None
            while veh.poll() is None and comp.poll() is None:
                for item in watch.recv(0.05):
                    if isinstance(item.message, PositionTargetLocalNed):
                        setpoints += 1
                        if t_first is None:
                            t_first = time.monotonic()
                            end = t_first + args.warmup_s + args.duration
                now = time.monotonic()
                if now >= next_sample:
                    pids["companion_writer"] = _writer(comp.pid)
                    pids["vehicle_writer"] = _writer(veh.pid)
                    samples.append(
                        {"t": now, "threads": thread_cpu(comp.pid, thread_names)}
                        | {k: proc_sample(pids.get(k)) for k in PROCESSES}
                    )
                    next_sample = now + args.sample_s
                if end is not None and now >= end:
                    break
                if t_first is None and now - t_start > args.start_timeout_s:
                    raise SystemExit(
                        f"footprint: no setpoint {args.start_timeout_s:.0f} s after the "
                        f"companion started; see {work / 'companion.log'}"
                    )
        finally:
            for p in (comp, veh):
                if p is not None and p.poll() is None:
                    p.send_signal(signal.SIGINT)
            for p in (comp, veh):
                if p is None:
                    continue
                try:
                    p.wait(30)
                except subprocess.TimeoutExpired:
                    p.kill()
            watch.close()
    assert t_first is not None and comp is not None
    steady = [s for s in samples if s["t"] >= t_first + args.warmup_s]
    out: dict[str, Any] = {
        "duration_s": args.duration,
        "warmup_s": args.warmup_s,
        "samples": len(steady),
        "first_setpoint_s": t_first - t_start,
        "setpoints_seen": setpoints,
        "load_average": os.getloadavg(),
        "rss_mb": {},
        "cpu_percent": {},
    }
    for k in PROCESSES:
        got = [s[k] for s in steady if s[k] is not None]
        if len(got) < 2:
            out["rss_mb"][k] = None
            out["cpu_percent"][k] = None
            continue
        rss = [g[0] for g in got]
        t_of = [s["t"] for s in steady if s[k] is not None]
        out["rss_mb"][k] = {"median": statistics.median(rss), "max": max(rss)}
        out["cpu_percent"][k] = 100.0 * (got[-1][1] - got[0][1]) / (t_of[-1] - t_of[0])

    # each companion thread's share over the window, by its OS name (the main thread: "main";
    # a name twice, or none: with its thread id)
    out["companion_threads_cpu_percent"] = {}
    if len(steady) >= 2:
        first, last = steady[0], steady[-1]
        span = last["t"] - first["t"]
        for tid, cpu_s in sorted(last["threads"].items()):  # a thread started since: from 0
            if span > 0:
                name = "main" if tid == comp.pid else thread_names.get(tid) or str(tid)
                if name in out["companion_threads_cpu_percent"]:
                    name = f"{name} {tid}"
                share = 100.0 * (cpu_s - first["threads"].get(tid, 0.0)) / span
                out["companion_threads_cpu_percent"][name] = share

    def _sum(a: str, b: str, d: dict[str, Any], key: str | None) -> float | None:
        x, y = d.get(a), d.get(b)
        if x is None:
            return None
        if key is not None:
            return x[key] + (y[key] if y else 0.0)
        return x + (y or 0.0)

    out["companion_total"] = {
        "rss_mb_median": _sum("companion", "companion_writer", out["rss_mb"], "median"),
        "rss_mb_max": _sum("companion", "companion_writer", out["rss_mb"], "max"),
        "cpu_percent": _sum("companion", "companion_writer", out["cpu_percent"], None),
    }
    if cjson.is_file():
        cs = json.loads(cjson.read_text(encoding="utf-8"))
        out["companion"] = {
            k: cs.get(k)
            for k in (
                "steps", "deadline_misses", "latency_us", "late_updates", "skipped_updates",
                "failed_updates", "updates_deferred_compiling", "kernels",
            )
        }  # fmt: skip
    out["workdir"] = str(work)
    return out


def format_result(r: dict[str, Any]) -> str:
    lines = [
        f"footprint: {r['duration_s']:.0f} s at 10 Hz in real time after {r['warmup_s']:.0f} s "
        f"of warm-up, {r['samples']} samples, load average "
        + " ".join(f"{x:.2f}" for x in r["load_average"]),
        f"  first setpoint    : {r['first_setpoint_s']:.2f} s after the companion started",
    ]
    for k in PROCESSES:
        m, c = r["rss_mb"][k], r["cpu_percent"][k]
        if m is None:
            lines.append(f"  {k:17s} : (not running)")
            continue
        lines.append(
            f"  {k:17s} : RSS median {m['median']:6.1f} MB, max {m['max']:6.1f} MB, "
            f"CPU {c:5.2f} % of one core"
        )
    t = r["companion_total"]
    lines.append(
        f"  companion + writer: RSS median {t['rss_mb_median']:6.1f} MB, max "
        f"{t['rss_mb_max']:6.1f} MB, CPU {t['cpu_percent']:5.2f} %"
    )
    threads = r.get("companion_threads_cpu_percent") or {}
    if threads:
        lines.append(
            "  companion threads : "
            + ", ".join(f"{k} {v:.2f} %" for k, v in threads.items())
            + " (CPU of one core, by thread)"
        )
    if "companion" in r:
        lines.append(f"  companion summary : {json.dumps(r['companion'])}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--duration", type=float, default=60.0, help="measured seconds (default 60)")
    p.add_argument(
        "--warmup-s", type=float, default=10.0, help="seconds after the first setpoint not counted"
    )
    p.add_argument("--sample-s", type=float, default=1.0, help="seconds between samples")
    p.add_argument("--scenario", default="default")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--autopilot",
        choices=("ideal", "ardusub"),
        default="ideal",
        help="the vehicle (default ideal: it echoes the setpoints this script times; with "
        "ardusub no first setpoint is seen)",
    )
    p.add_argument("--config", default=None, help="companion YAML")
    p.add_argument("--no-log", action="store_true", help="companion without its MCAP log")
    p.add_argument("--vehicle-log", action="store_true", help="the vehicle's truth log too")
    p.add_argument(
        "--companion-arg", action="append", default=[], help="one more companion argument"
    )
    p.add_argument("--start-timeout-s", type=float, default=120.0)
    p.add_argument("--workdir", default=None)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args(argv)
    result = run(args)
    print(json.dumps(result) if args.json else format_result(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
