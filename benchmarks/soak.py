"""Soak: ``simbridge run --lockstep`` against ``companion --lockstep`` for many steps.

    python benchmarks/soak.py                      # 10^5 steps, swirl, TFDE, logging on
    python benchmarks/soak.py --steps 20000 --json

The episode never ends by itself (reach radius 0, the step cap at ``--steps``), in the embedded
swirl with observation noise, the companion's defaults (TFDE, trajectory identification) and both
MCAP logs on.  The script is a third MAVLink endpoint: the vehicle also streams to it (a second
``--out``), and it reads the step from LOCAL_POSITION_NED's ``time_boot_ms`` as a ground station
would.  Every ``--sample-s`` it reads the resident memory (``VmRSS``) of each process together with
its children (the companion's log writer).  At the end it prints:

* steps, wall time, steps/s;
* each side's resident memory at the first sample at or after ``--warmup`` steps and at the last
  sample taken while the episode ran, and the growth between (target: 20 MB or less from 10^4
  to 10^5 steps); then the last sample of all, taken while the processes shut down;
* the companion's deadline misses and late updates, with the log's own counters (records
  dropped, write errors) beside them: a miss caused by the log shows as a dropped record or a
  write error, and the log's writer runs in its own process;
* ``companion inspect`` of both MCAP files: the steps each holds, against the steps run.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from companion.mavlink.link import MavlinkLink
from companion.mavlink.messages import LocalPositionNed
from companion.mavlink.transport import UdpServerTransport
from simbridge.vehicle.cli import free_udp_port

SOAK_SCENARIO = """\
# the embedded swirl, an episode that never ends by itself (benchmarks/soak.py)
disturbance: {{type: swirl, k: 1.2, x0: 2.0, y0: -3.0}}
initial_state: [7.0, 6.0, 0.0, -0.5]
observation: {{noise_std: 0.1}}
episode: {{reach_radius: 0.0, fail_distance: 1000.0, max_steps: {steps}}}
"""


def rss_tree_kb(pid: int) -> tuple[int, int]:
    """Resident memory (kB) of ``pid`` and of all its descendants (its log writer); (0, 0) once
    it is gone."""
    own, children = 0, 0
    stack = [pid]
    while stack:
        p = stack.pop()
        try:
            with open(f"/proc/{p}/status", encoding="ascii") as f:
                for line in f:
                    if line.startswith("VmRSS:"):
                        if p == pid:
                            own = int(line.split()[1])
                        else:
                            children += int(line.split()[1])
                        break
            for task in os.listdir(f"/proc/{p}/task"):
                with open(f"/proc/{p}/task/{task}/children", encoding="ascii") as f:
                    stack.extend(int(c) for c in f.read().split())
        except (FileNotFoundError, ProcessLookupError, PermissionError):
            continue
    return own, children


def _first_at_or_after(samples: list[tuple[int, ...]], step: int) -> tuple[int, ...]:
    for s in samples:
        if s[0] >= step:
            return s
    return samples[-1]


def _growth(start_kb: int, end_kb: int) -> list[float]:
    return [start_kb / 1024, end_kb / 1024, (end_kb - start_kb) / 1024]


def _inspect(path: str) -> dict[str, Any]:
    out = subprocess.run(
        [sys.executable, "-m", "companion.cli", "inspect", path, "--json"],
        capture_output=True,
        text=True,
        check=False,
    )
    if out.returncode != 0:
        return {"error": (out.stderr or out.stdout).strip()[-500:]}
    return json.loads(out.stdout)


def _exit_on_sigterm(signum: int, frame: Any) -> None:
    raise SystemExit(f"soak: stopped by signal {signum}")  # the finally below stops both


def run(args: argparse.Namespace) -> dict[str, Any]:
    signal.signal(signal.SIGTERM, _exit_on_sigterm)
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    work = Path(args.workdir or tempfile.mkdtemp(prefix="soak-"))
    work.mkdir(parents=True, exist_ok=True)
    logs = work / "logs"
    logs.mkdir(exist_ok=True)
    scenario = work / "soak.yaml"
    scenario.write_text(SOAK_SCENARIO.format(steps=args.steps), encoding="utf-8")
    port = free_udp_port()
    log_args = ["--no-log"] if args.no_log else ["--log-dir", str(logs)]
    watch = MavlinkLink(UdpServerTransport("127.0.0.1", 0), system_id=255, component_id=190)
    watch_port = watch.transport.address[1]
    cjson, vjson = work / "companion.json", work / "vehicle.json"
    ccmd = [
        sys.executable, "-m", "companion.cli", "--udp", f"127.0.0.1:{port}", "--lockstep",
        "--seed", str(args.seed), *log_args, "--summary-json", str(cjson),
        *(["--config", args.config] if args.config else []),
    ]  # fmt: skip
    vcmd = [
        sys.executable, "-m", "simbridge.cli", "run", "--lockstep", "--scenario", str(scenario),
        "--seed", str(args.seed), "--out", f"udpout:127.0.0.1:{port}",
        "--out", f"udpout:127.0.0.1:{watch_port}", *log_args,
        "--summary-json", str(vjson),
    ]  # fmt: skip
    # (step, companion kB, its writer kB, vehicle kB, its writer kB)
    samples: list[tuple[int, int, int, int, int]] = []
    step = 0
    with open(work / "companion.log", "wb") as cout, open(work / "vehicle.log", "wb") as vout:
        comp = subprocess.Popen(ccmd, stdout=cout, stderr=subprocess.STDOUT, env=env)
        veh = subprocess.Popen(vcmd, stdout=vout, stderr=subprocess.STDOUT, env=env)
        t0 = time.monotonic()
        next_sample = next_progress = t0
        try:
            while veh.poll() is None:
                for item in watch.recv(0.2):
                    if isinstance(item.message, LocalPositionNed):
                        step = max(step, round(item.message.time_boot_ms / 100))
                now = time.monotonic()
                if now >= next_sample:
                    samples.append((step, *rss_tree_kb(comp.pid), *rss_tree_kb(veh.pid)))
                    if args.progress_s and now >= next_progress:
                        print(f"soak: step {step}, RSS kB {samples[-1][1:]}", file=sys.stderr)
                        next_progress = now + args.progress_s
                    next_sample = now + args.sample_s
                if now - t0 > args.timeout_s:
                    veh.send_signal(signal.SIGINT)
                    veh.wait(30)
                    break
            wall = time.monotonic() - t0
        finally:
            if veh.poll() is None:
                veh.send_signal(signal.SIGINT)
            comp.send_signal(signal.SIGINT)
            try:
                comp.wait(60)
            except subprocess.TimeoutExpired:
                comp.kill()
            if veh.poll() is None:
                veh.kill()
            watch.close()
    vs = json.loads(vjson.read_text(encoding="utf-8"))
    cs = json.loads(cjson.read_text(encoding="utf-8"))
    warm = _first_at_or_after(samples, args.warmup)
    alive = [s for s in samples if s[1] and s[3]]
    # The end is the last sample taken while the episode ran: once the final step is reached
    # the vehicle closes its log (its writer exits) and builds its summary (every state of
    # the episode, for the end-to-end checks), which is shutdown, not steady state.  The
    # last sample of all is reported beside it.
    running = [s for s in alive if s[0] < alive[-1][0]] or alive
    end, last = running[-1], alive[-1]
    mcaps = sorted(str(p) for p in logs.glob("*.mcap"))
    inspected = {Path(p).name: _inspect(p) for p in mcaps}
    return {
        "steps": vs["steps"],
        "wall_s": wall,
        "steps_per_s": vs["steps_per_s"],
        "end_reason": vs["end_reason"],
        "rss_mb": {
            "warmup_step": warm[0],
            "end_step": end[0],
            # [at warm-up, at the end, growth] in MB, for the process and for its log writer
            "companion": _growth(warm[1], end[1]),
            "companion_writer": _growth(warm[2], end[2]),
            "vehicle": _growth(warm[3], end[3]),
            "vehicle_writer": _growth(warm[4], end[4]),
            "at_shutdown_step": last[0],
            "at_shutdown": {
                side: last[i] / 1024.0
                for i, side in enumerate(
                    ("companion", "companion_writer", "vehicle", "vehicle_writer"), start=1
                )
            },
        },
        "companion": {
            key: cs.get(key)
            for key in (
                "steps",
                "deadline_misses",
                "late_updates",
                "failed_updates",
                "skipped_updates",
                "recorder",
                "link",
                "latency_us",
            )
        },
        "vehicle_link": vs.get("link"),
        "vehicle_handler_errors": vs.get("handler_errors"),
        # steps each log holds: the companion's /companion/* steps, the truth log's
        # /simbridge/truth records (one per step and the terminal state)
        "logs": {
            name: {
                "steps": info.get("steps"),
                "truth_records": (info.get("messages") or {}).get("/simbridge/truth"),
                "error": info.get("error"),
            }
            for name, info in inspected.items()
        },
        "samples": samples,
        "workdir": str(work),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--steps", type=int, default=100_000)
    p.add_argument("--warmup", type=int, default=10_000, help="memory growth is measured from here")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--config", default=None, help="companion YAML (default: built-in, TFDE)")
    p.add_argument("--sample-s", type=float, default=2.0)
    p.add_argument("--progress-s", type=float, default=60.0, help="a progress line on stderr")
    p.add_argument("--timeout-s", type=float, default=4 * 3600.0)
    p.add_argument("--workdir", default=None, help="keep logs and summaries here")
    p.add_argument("--no-log", action="store_true", help="no MCAP logs (to attribute growth)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    r = run(args)
    if args.json:
        print(json.dumps(r))
        return 0
    m = r["rss_mb"]
    print(f"soak: {r['steps']} steps ({r['end_reason']}) in {r['wall_s']:.0f} s, "
          f"{r['steps_per_s']:.0f} steps/s")  # fmt: skip
    for side in ("companion", "companion_writer", "vehicle", "vehicle_writer"):
        a, b, g = m[side]
        print(f"  {side:16s} RSS at step {m['warmup_step']}: {a:6.1f} MB, at step "
              f"{m['end_step']}: {b:6.1f} MB, growth {g:+.1f} MB")  # fmt: skip
    shut = ", ".join(f"{k} {v:.1f} MB" for k, v in m["at_shutdown"].items())
    print(f"  at shutdown (the last sample, step {m['at_shutdown_step']}): {shut}")
    c = r["companion"]
    print(f"  companion: {c['steps']} steps, deadline misses {c['deadline_misses']}, late updates "
          f"{c['late_updates']}, failed {c['failed_updates']}, log {c['recorder']}")  # fmt: skip
    print(f"  links: companion {c['link']}, vehicle {r['vehicle_link']}")
    for name, info in r["logs"].items():
        print(f"  {name}: {info}")
    print(f"  workdir: {r['workdir']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
