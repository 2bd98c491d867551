"""``simbridge run`` (the MAVLink vehicle), ``simbridge demo`` (vehicle + companion as two
processes, one lockstep episode) and ``simbridge bench-loop`` (loop figures over UDP loopback).

Registered into :mod:`simbridge.cli` through :func:`register`.

Size: the three commands share :func:`run_pair` (both processes on a free port, their summaries)
and the run's flags; split apart, each would re-import and re-document that plumbing.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from companion.argtypes import non_negative_int, positive_float, positive_int
from simbridge.errors import SimbridgeError

__all__ = ["register", "free_udp_port", "run_pair", "format_run"]

Handler = Callable[[argparse.Namespace], int]


# --------------------------------------------------------------------------- run


def _add_run(sub: Any) -> None:
    p = sub.add_parser("run", help="be the MAVLink vehicle (ArduSub-like) for a companion")
    p.add_argument(
        "--scenario", default="default", help="scenario name or YAML file (default: embedded swirl)"
    )
    p.add_argument(
        "--out",
        action="append",
        default=None,
        metavar="udpout:HOST:PORT",
        help="where to send (repeatable; default udpout:127.0.0.1:14550); commands "
        "are accepted from any of them",
    )
    p.add_argument(
        "--lockstep",
        action="store_true",
        help="integrate step n only after the setpoint echoing state n (deterministic)",
    )
    p.add_argument("--seed", type=int, default=0, help="episode seed (scenario, noise)")
    p.add_argument(
        "--observation",
        choices=["total", "partial"],
        default=None,
        help="total: no noise; partial: the file's noise_std (0.1 if unset)",
    )
    p.add_argument(
        "--signing-key",
        metavar="FILE",
        default=None,
        help="MAVLink 2 signing: 64 hex characters, or a passphrase (SHA-256)",
    )
    p.add_argument("--log-dir", default="logs", help="where the truth MCAP goes (default logs/)")
    p.add_argument("--no-log", action="store_true", help="do not write a truth log")
    p.add_argument("--summary-json", metavar="FILE", default=None, help="write the summary here")
    p.add_argument(
        "--setpoint-timeout",
        type=float,
        default=1.0,
        help="ideal vehicle: s without a valid setpoint before zero thrust (default 1.0; "
        "ArduSub has no such failsafe, its velocity targets time out after 3 s)",
    )
    p.add_argument(
        "--heartbeat-timeout",
        type=float,
        default=5.0,
        help="ideal vehicle: s without a companion heartbeat before disarming (default 5.0; "
        "ArduSub's FS_GCS watches the ground station's heartbeats, 5 s)",
    )
    p.add_argument(
        "--gcs-sysid",
        type=int,
        default=255,
        help="the ground station's system id (default 255): ardusub's MAV_GCS_SYSID, whose "
        "heartbeats FS_GCS watches (any id is accepted); ideal: the only one accepted besides "
        "our own",
    )
    p.add_argument(
        "--linger",
        type=float,
        default=0.3,
        help="s to keep answering after the episode ends (default 0.3)",
    )
    p.add_argument(
        "--speedup",
        type=float,
        default=1.0,
        help="lockstep: in the modes the vehicle flies itself (AUTO, POSHOLD), where no "
        "setpoint paces it, run SPEEDUP times faster than the wall clock (default 1)",
    )
    p.add_argument(
        "--until",
        choices=["reached", "mission", "never"],
        default="reached",
        help="reached: end within the scenario's reach radius of its target, or on failure "
        "(default); mission: end when the uploaded mission is complete; never: run until "
        "stopped (SIGINT/SIGTERM); reached and mission also end at the step cap",
    )
    p.add_argument(
        "--max-steps",
        type=int,
        default=None,
        help="step cap (default: the scenario's episode.max_steps, 500)",
    )
    p.add_argument(
        "--config",
        default=None,
        help="companion YAML whose navigation.area bounds uploaded missions and, with "
        "mpc.state_bound's speeds, the box the summary counts violations of (default +-10 m, "
        "2 m/s)",
    )
    p.add_argument(
        "--autopilot",
        choices=["ardusub", "ideal"],
        default=None,
        help="ardusub: behave as ArduSub 4.5 does (GUIDED position/velocity targets, AUTO by "
        "its own waypoint navigation, FS_GCS; the default); ideal: the paper's vehicle that "
        "applies acceleration setpoints as they are (default: the scenario's autopilot key, "
        "else ardusub)",
    )
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")


def resolve_autopilot(flag: str | None, scenario: Any, default: str = "ardusub") -> str:
    """The flag, else the scenario file's ``autopilot:``, else ``default``."""
    return flag or scenario.autopilot or default


def _truth_recorder(
    args: argparse.Namespace,
    *,
    metadata: dict[str, str],
    attachments: dict[str, bytes],
    scenario: Any,
) -> tuple[Any, Path | None]:
    if args.no_log:
        return None, None
    from simbridge.vehicle.truthlog import TruthRecorder, truth_log_path

    path = truth_log_path(args.log_dir)  # DIR/simbridge-<UTC time>.mcap (issue item 2)
    recorder = TruthRecorder(
        path,
        metadata=metadata,
        attachments=attachments,
        disturbance=scenario.disturbance,
        reach_radius_m=scenario.reach_radius_m,
        target_ne_m=scenario.target_ne_m,
    )
    return recorder, path


def _run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    import yaml

    from companion.mavlink.link import MavlinkLink, load_signing_key
    from companion.mavlink.messages import SIM_ORIGIN_DEG
    from companion.mavlink.transport import open_transport, parse_endpoint
    from companion.nav.config import load_pilot_config
    from companion.outputs import check_output_file, write_or_say
    from simbridge.sim.episode import Until, mpc_box
    from simbridge.sim.scenario import episode_streams, load_scenario, observation_noise
    from simbridge.vehicle.autopilot import EpisodeStepper, Vehicle, VehicleSettings
    from simbridge.vehicle.mission import MissionStore

    if args.summary_json:
        check_output_file(args.summary_json, "--summary-json")  # now, not after the episode

    if args.speedup != 1.0 and not args.lockstep:
        raise SimbridgeError(
            f"--speedup {args.speedup:g}: only with --lockstep (in real time the vehicle's "
            "failsafes and the companion run on the wall clock)"
        )
    spec = load_scenario(args.scenario)
    noise = observation_noise(spec, args.observation)
    streams = episode_streams(args.seed)
    scenario = spec.resolve(streams, noise_std=noise)
    if args.max_steps is not None:
        if args.max_steps < 1:
            raise SimbridgeError(f"--max-steps: expected an integer >= 1, got {args.max_steps}")
        scenario = replace(scenario, max_steps=args.max_steps)
    autopilot = resolve_autopilot(args.autopilot, scenario)
    companion_config = load_pilot_config(args.config)
    area = companion_config.navigation.area
    mission = MissionStore(
        home_deg=SIM_ORIGIN_DEG,
        area=area,
        system_id=1,
        component_id=1,
        nav_guided=autopilot == "ardusub",
    )
    settings = VehicleSettings(
        lockstep=args.lockstep,
        setpoint_timeout_s=args.setpoint_timeout,
        heartbeat_timeout_s=args.heartbeat_timeout,
        gcs_system_id=args.gcs_sysid,
        linger_s=args.linger,
        speedup=args.speedup,
    )
    endpoints = [parse_endpoint(o) for o in (args.out or ["udpout:127.0.0.1:14550"])]
    if any(e.kind != "udpout" for e in endpoints):
        raise SimbridgeError("--out: only udpout:HOST:PORT endpoints are supported")
    key = load_signing_key(args.signing_key) if args.signing_key else None
    link = MavlinkLink(
        open_transport(endpoints),
        system_id=settings.system_id,
        component_id=settings.component_id,
        signing_key=key,
        signing_link_id=0,
    )
    epoch_us = int(time.time() * 1000) * 1000
    metadata = {
        "role": "simbridge",
        "scenario": scenario.name,
        "seed": str(args.seed),
        "mode": "lockstep" if args.lockstep else "realtime",
        "epoch_unix_us": str(epoch_us),
        "reach_radius_m": str(scenario.reach_radius_m),
        "target_ne_m": ",".join(f"{v!r}" for v in scenario.target_ne_m),
        "outputs": ", ".join(map(str, endpoints)),
        "signing": "on" if key else "off",
        "until": args.until,
        "autopilot": autopilot,
        "position_source": scenario.position_source,
    }
    attachments = {"scenario.yaml": yaml.safe_dump(scenario.as_dict()).encode("utf-8")}
    recorder, log_path = _truth_recorder(
        args, metadata=metadata, attachments=attachments, scenario=scenario
    )
    stepper = EpisodeStepper(  # box violations against the companion's box, as in-process
        scenario, noise_rng=streams.noise, until=Until(args.until),
        plant_rng=streams.plant, sensor_rng=streams.sensors, box=mpc_box(companion_config),
    )
    common = dict(settings=settings, recorder=recorder, epoch_unix_us=epoch_us, mission=mission)
    if autopilot == "ardusub":
        from simbridge.sim.profiles import ArduSubProfile
        from simbridge.vehicle.ardusub import ArduSubVehicle

        profile = ArduSubProfile(scenario.dt_s, accel_limit_m_s2=settings.actuator_limit_m_s2)
        vehicle: Vehicle = ArduSubVehicle(
            link, stepper, profile=profile, position_source=scenario.position_source, **common
        )
    else:
        vehicle = Vehicle(link, stepper, **common)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, _frame: vehicle.request_stop(signal.Signals(signum).name))
    print(
        f"simbridge: vehicle {scenario.name} seed {args.seed} ({autopilot}, "
        f"{metadata['mode']}, signing {metadata['signing']}) -> {metadata['outputs']}",
        flush=True,
    )
    if scenario.target_ne_m != (0.0, 0.0):  # the companion flies to its own --goal (the origin)
        north, east = scenario.target_ne_m
        print(
            f"simbridge: the scenario's target is north {north:g} m, east {east:g} m: start "
            f"the companion with {goal_flag(scenario.target_ne_m)} (simbridge demo does)",
            flush=True,
        )
    summary = vehicle.run()
    summary |= {
        "seed": args.seed,
        "noise_std": scenario.noise_std,
        "log_file": str(log_path) if log_path else None,
    }
    written = True
    if args.summary_json:
        written = write_or_say(
            Path(args.summary_json), json.dumps(summary), "--summary-json", "simbridge run"
        )
    if args.json:
        print(json.dumps({k: v for k, v in summary.items() if k not in ("states", "commands")}))
    else:
        print(format_run(summary), flush=True)
    return 0 if written else 1


def format_run(s: dict[str, Any]) -> str:
    outcome = (
        "reached the target"
        if s["reached"]
        else "FAILED"
        if s["failed"]
        else f"stopped ({s['end_reason']})"
    )
    link = s["link"]
    rate = f", {s['steps_per_s']:.0f} steps/s" if s.get("steps_per_s") else ""
    m = s.get("mission") or {}
    if s.get("until") in ("mission", "never"):
        outcome = f"stopped ({s['end_reason']})"
    if s.get("until") in ("mission", "never") or m.get("items"):
        done = "complete" if m.get("complete") else "not complete"
        outcome += f"; mission {done}, {m.get('reached_items', 0)} of {m.get('items', 0)} items"
    return "\n".join(
        [
            f"run {s['scenario']} ({s['mode']}): {outcome} after {s['steps']} steps, "
            f"cost {s['cost']:.1f}",
            f"  setpoints applied {s['setpoints_applied']}, late {s['late_setpoints']}, missing "
            f"{s['missing_setpoints']}, ignored {s['setpoints_ignored']}; failsafes "
            f"{s['failsafes']} {s['failsafe_counts']}",
            f"  link: received {link['received']}, bad data {link['bad_data']}, unknown ids "
            f"{link['unknown_id']}, rejected signature {link['rejected_signature']}, foreign "
            f"{link['ignored_foreign']}, rejected setpoints {link['rejected_setpoint']}",
            f"  wall {s['wall_s']:.2f} s{rate}; truth log {s.get('log_file') or '-'}",
        ]
    )


# --------------------------------------------------------------------------- two processes


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port on ``host`` nobody is bound to right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def _child_env() -> dict[str, str]:
    env = dict(os.environ)
    env.update(OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    return env


def _stop(proc: subprocess.Popen[bytes], timeout_s: float = 5.0) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _tee(stream: Any, out: Any, echo: Callable[[str], None], eof: threading.Event) -> None:
    try:
        for line in stream:
            out.write(line)
            echo(line.decode(errors="replace").rstrip("\n"))
    finally:
        eof.set()


#: What the vehicle prints when its episode ends (``Vehicle._end``): run_pair then stops the
#: companion, while the vehicle lingers and answers its disarm, and then the vehicle.
EPISODE_OVER = "] episode over: "


def run_pair(
    *,
    scenario: str,
    seed: int,
    workdir: Path,
    lockstep: bool = True,
    log_dir: str | None = None,
    config: str | None = None,
    signing_key: str | None = None,
    timeout_s: float = 300.0,
    extra_vehicle: list[str] | None = None,
    extra_companion: list[str] | None = None,
    echo: Callable[[str], None] | None = None,
    echo_vehicle: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Start the companion then the vehicle on a free loopback port, wait for the episode,
    stop both; returns both summaries and the output files.  The scenario's ``target`` is the
    companion's ``--goal``, and its ``dynamics.dt`` the companion's ``dt_s`` (a copy of
    ``config`` with it, when they differ).  ``echo`` (optional) is handed each line of the
    companion's output as it comes (the demo shows the compile line of a cold cache),
    ``echo_vehicle`` the vehicle's (``benchmarks/demo_time.py`` timestamps both).

    The end: once the vehicle says its episode is over (or exits), the companion is stopped
    (SIGTERM: it disarms the vehicle unless it saw it disarm, writes its log and summary)
    while the vehicle still lingers (``--linger``, 0.3 s) and answers; then the vehicle, whose
    linger has no one left to answer.  Waiting for the vehicle's own exit first cost the
    linger and its log's close on top of the companion's exit."""
    from companion.nav.config import load_pilot_config
    from simbridge.sim.scenario import load_scenario

    loaded = load_scenario(scenario)
    target = loaded.target_ne_m
    port = free_udp_port()
    workdir.mkdir(parents=True, exist_ok=True)
    if load_pilot_config(config).dt_s != loaded.dt_s:  # the companion steps with the vehicle
        config = config_with(config, workdir / "companion-period.yaml", dt_s=loaded.dt_s)
    vjson, cjson = workdir / "vehicle.json", workdir / "companion.json"
    logs = ["--log-dir", log_dir] if log_dir else ["--no-log"]
    key = ["--signing-key", signing_key] if signing_key else []
    ccmd = [
        sys.executable,
        "-m",
        "companion.cli",
        "--udp",
        f"127.0.0.1:{port}",
        "--seed",
        str(seed),
        "--summary-json",
        str(cjson),
        *logs,
        *key,
        *(["--config", config] if config else []),
        *(["--lockstep"] if lockstep else []),  # wait for updates: the run stays deterministic
        *([goal_flag(target)] if target != (0.0, 0.0) else []),
        *(extra_companion or []),
    ]
    vcmd = [
        sys.executable,
        "-m",
        "simbridge.cli",
        "run",
        "--scenario",
        scenario,
        "--seed",
        str(seed),
        "--out",
        f"udpout:127.0.0.1:{port}",
        "--summary-json",
        str(vjson),
        *logs,
        *key,
        *(["--lockstep"] if lockstep else []),
        *(["--config", config] if config else []),
        *(extra_vehicle or []),
    ]
    env = _child_env()
    over = threading.Event()  # the vehicle said "episode over", or its output ended

    def watch(line: str) -> None:
        if echo_vehicle is not None:
            echo_vehicle(line)
        if EPISODE_OVER in line:
            over.set()

    tees: list[threading.Thread] = []
    with open(workdir / "companion.log", "wb") as cout, open(workdir / "vehicle.log", "wb") as vout:
        pipe = subprocess.PIPE if echo is not None else cout
        comp = subprocess.Popen(ccmd, stdout=pipe, stderr=subprocess.STDOUT, env=env)
        if echo is not None:
            args = (comp.stdout, cout, echo, threading.Event())
            tees.append(threading.Thread(target=_tee, args=args, daemon=True))
            tees[-1].start()
        veh = None
        try:
            veh = subprocess.Popen(vcmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env)
            tees.append(
                threading.Thread(target=_tee, args=(veh.stdout, vout, watch, over), daemon=True)
            )
            tees[-1].start()
            deadline = time.monotonic() + timeout_s
            # a companion that exits (a bad flag, a bad config) ends the wait: the vehicle
            # alone would linger until the timeout for a peer that never comes
            while not over.wait(0.2):
                if comp.poll() is not None or time.monotonic() >= deadline:
                    break
            companion_quit = comp.poll() is not None and not over.is_set()
            timed_out = not over.is_set() and not companion_quit
        finally:
            _stop(comp)
            if veh is not None:
                _stop(veh)
            for tee in tees:
                tee.join(5.0)
            for proc in (comp, veh):
                if proc is not None and proc.stdout is not None:
                    proc.stdout.close()
    out: dict[str, Any] = {
        "port": port,
        "vehicle_log": str(workdir / "vehicle.log"),
        "companion_log": str(workdir / "companion.log"),
    }
    procs = {"companion": comp, "vehicle": veh}
    summaries = {"vehicle": vjson, "companion": cjson}

    def failed(name: str) -> bool:  # by itself: an exit code > 0, not our SIGTERM
        proc = procs[name]
        return proc is not None and proc.returncode is not None and proc.returncode > 0

    if timed_out and not any(failed(n) for n in procs):
        raise SimbridgeError(
            f"the episode did not end within {timeout_s:g} s; the end of the companion's "
            f"output:\n{_tail(Path(out['companion_log']))}\nand of the vehicle's:\n"
            f"{_tail(Path(out['vehicle_log']))}"
        )
    for name in sorted(procs, key=lambda n: not failed(n)):  # who failed by itself first
        # no summary; or an error exit with one (the companion's handshake timeout, exit 3,
        # writes its summary of 0 steps; so does a companion that quit before the episode)
        quit_early = name == "companion" and companion_quit
        if not summaries[name].is_file() or failed(name) or quit_early:
            proc = procs[name]
            code = "" if proc is None or proc.returncode is None else f", exit {proc.returncode}"
            what = "wrote no summary" if not summaries[name].is_file() else "failed"
            if quit_early and not failed(name) and summaries[name].is_file():
                what = "stopped before the episode ended"
            log = Path(out[name + "_log"])
            raise SimbridgeError(
                f"the {name} {what}{code}; the end of its output ({log}):\n{_tail(log)}"
            )
    for name, path in (("vehicle", vjson), ("companion", cjson)):
        out[name] = json.loads(path.read_text(encoding="utf-8"))
    return out


def goal_flag(target_ne_m: tuple[float, float]) -> str:
    """The companion's ``--goal=N,E`` for a target: one word, since after a separate
    ``--goal`` a negative north ("-3.0,2.0") would read as a flag."""
    return f"--goal={target_ne_m[0]!r},{target_ne_m[1]!r}"


def _tail(path: Path, lines: int = 8) -> str:
    """The last ``lines`` lines of a child's log, indented (the log itself may be in a
    temporary directory that is gone by the time the user reads the error)."""
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        return f"  (cannot read it: {exc})"
    return "\n".join("  " + line for line in text.rstrip().splitlines()[-lines:]) or "  (empty)"


def _add_demo(sub: Any) -> None:
    p = sub.add_parser("demo", help="vehicle (lockstep) + companion as two processes, one episode")
    p.add_argument(
        "--scenario", default="default", help="scenario name or YAML file (default: embedded swirl)"
    )
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--config", default=None, help="companion YAML (default: built-in)")
    p.add_argument("--log-dir", default="logs", help="MCAP logs of both sides (default logs/)")
    p.add_argument(
        "--timeout", type=positive_float, default=300.0, help="give up after this many s"
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")


def _demo(args: argparse.Namespace) -> int:
    with tempfile.TemporaryDirectory(prefix="simbridge-demo-") as tmp:
        res = run_pair(
            scenario=args.scenario,
            seed=args.seed,
            workdir=Path(tmp),
            log_dir=args.log_dir,
            config=args.config,
            timeout_s=args.timeout,
            echo=_demo_echo,
        )
        v, c = res["vehicle"], res["companion"]
        if not v["reached"]:
            sys.stderr.write(Path(res["companion_log"]).read_text(errors="replace")[-3000:])
            sys.stderr.write(Path(res["vehicle_log"]).read_text(errors="replace")[-3000:])
    summary = {
        "scenario": v["scenario"],
        "seed": args.seed,
        "port": res["port"],
        "reached": v["reached"],
        "steps": v["steps"],
        "cost": v["cost"],
        "mpc_solve_us": c["mpc_solve_us"],
        "latency_us": c["latency_us"],
        "deadline_misses": c["deadline_misses"],
        "steps_per_s": v["steps_per_s"],
        "setpoints_applied": v["setpoints_applied"],
        "failsafes": v["failsafes"],
        "log_files": [f for f in (v.get("log_file"), c.get("log_file")) if f],
    }
    if args.json:
        print(json.dumps(summary))
    else:
        m, lat = c["mpc_solve_us"], c["latency_us"]
        outcome = "reached the target" if v["reached"] else f"did NOT reach ({v['end_reason']})"
        port = res["port"]
        print(
            "\n".join(
                [
                    f"demo {v['scenario']} seed {args.seed}: lockstep over UDP 127.0.0.1:{port}",
                    f"  outcome          : {outcome} after {v['steps']} steps, "
                    f"cost {v['cost']:.1f}",
                    f"  MPC solve        : p50 {_us(m['p50'])}, p99 {_us(m['p99'])}",
                    f"  obs -> setpoint  : p50 {_us(lat['p50'])}, p99 {_us(lat['p99'])}",
                    f"  deadline misses {c['deadline_misses']}, setpoints applied "
                    f"{v['setpoints_applied']}, failsafes {v['failsafes']}, "
                    f"{v['steps_per_s'] or 0:.0f} steps/s",
                    f"  logs             : {', '.join(summary['log_files']) or '(none)'}",
                ]
            )
        )
    return 0 if v["reached"] else 1


def _demo_echo(line: str) -> None:
    """The companion's lines about compiling its kernels (a cold cache) and about waiting for
    them before arming, as they come."""
    if line.startswith(
        ("companion: compiling", "companion: kernels compiled", "companion: lockstep:")
    ):
        print(line, file=sys.stderr, flush=True)


def _us(value: float | None) -> str:
    return "-" if value is None else f"{value:.0f} µs"


def _add_bench(sub: Any) -> None:
    p = sub.add_parser("bench-loop", help="lockstep steps/s and companion latency over UDP")
    p.add_argument("--scenario", default="default")
    p.add_argument(
        "--seeds", type=positive_int, default=3, help="episodes, seeds 0..N-1 (default 3)"
    )
    p.add_argument("--config", default=None, help="companion YAML (default: built-in, TFDE)")
    p.add_argument("--log-dir", default=None, help="also write MCAP logs (default: no logs)")
    p.add_argument(
        "--executor",
        choices=("thread", "process"),
        default=None,
        help="the companion's --executor (default: the companion's own, thread)",
    )
    p.add_argument(
        "--autopilot",
        choices=("ardusub", "ideal"),
        default="ideal",
        help="the vehicle's --autopilot (default ideal: the loop and its MAVLink, without "
        "ArduSub's inner controllers, which cost the vehicle about 0.7-1 ms of Python a step; "
        "docs/performance.md)",
    )
    p.add_argument(
        "--baseline-k",
        action="store_true",
        help="also run model K (the same config otherwise, no identification) on the same "
        "seeds, interleaved, and print the step against K's measured in the same run",
    )
    p.add_argument("--json", action="store_true")


def _bench_row(args: argparse.Namespace, seed: int, workdir: Path, config: str | None) -> dict:
    res = run_pair(
        scenario=args.scenario,
        seed=seed,
        workdir=workdir,
        log_dir=args.log_dir,
        config=config,
        extra_companion=["--executor", args.executor] if args.executor else None,
        extra_vehicle=["--autopilot", args.autopilot],
    )
    v, c = res["vehicle"], res["companion"]
    return {
        "seed": seed,
        "steps": v["steps"],
        "reached": v["reached"],
        "steps_per_s": v["steps_per_s"],
        "latency_us": c["latency_us"],
        "mpc_solve_us": c["mpc_solve_us"],
        "pilot_step_us": c["pilot_step_us"],
        "deadline_misses": c["deadline_misses"],
        "answer_latency_us": v["answer_latency_us"],
        "update_wait_s_total": c["update_wait_s_total"],
    }


def _k_config(config: str | None, tmp: Path) -> str:
    """A copy of the companion config ``config`` (None: the built-in one) with ``model: K``."""
    return config_with(config, tmp / "baseline-k.yaml", model="K")


def config_with(config: str | None, path: Path, **keys: Any) -> str:
    """A copy of the companion config ``config`` (None: the built-in one) with the top-level
    ``keys`` set, written to ``path``; returns its name."""
    import yaml

    from companion.nav.config import read_yaml

    data: dict[str, Any] = {}
    if config is not None:
        data = read_yaml(config) or {}  # a ConfigError names the file
        if not isinstance(data, dict):
            kind = type(data).__name__
            raise SimbridgeError(f"--config {config}: expected a mapping, got {kind}")
    data.update(keys)
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return str(path)


def _ratio(num: float | None, den: float | None) -> float | None:
    """``num / den``, or None when either is missing or zero (a run with no steps)."""
    return num / den if num and den else None


def _fmt_ratio(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}"


def _step_us(rows: list[dict[str, Any]]) -> float | None:
    steps = sum(r["steps"] for r in rows)
    wall = sum(r["steps"] / r["steps_per_s"] for r in rows if r["steps_per_s"])
    return 1e6 * wall / steps if steps and wall else None


def _bench(args: argparse.Namespace) -> int:
    rows: list[dict[str, Any]] = []
    k_rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="simbridge-bench-") as tmp:
        k_config = _k_config(args.config, Path(tmp)) if args.baseline_k else None
        for seed in range(args.seeds):
            rows.append(_bench_row(args, seed, Path(tmp) / str(seed), args.config))
            if k_config is not None:
                k_rows.append(_bench_row(args, seed, Path(tmp) / f"k{seed}", k_config))
    steps = sum(r["steps"] for r in rows)
    step_us = _step_us(rows)
    mpc_p50 = _median_of(rows, "mpc_solve_us")
    result = {
        "scenario": args.scenario,
        "executor": args.executor or "thread",
        "autopilot": args.autopilot,
        "episodes": len(rows),
        "steps": steps,
        "steps_per_s": 1e6 / step_us if step_us else None,
        "latency_p50_us_median": float(np.median([r["latency_us"]["p50"] for r in rows])),
        "latency_p99_us_worst": float(max(r["latency_us"]["p99"] for r in rows)),
        "deadline_misses": sum(r["deadline_misses"] for r in rows),
        # where a step goes: the vehicle's wait for the answer, the companion's parts of it
        "step_us": step_us,
        "answer_latency_us_p50_median": _median_of(rows, "answer_latency_us"),
        "pilot_step_us_p50_median": _median_of(rows, "pilot_step_us"),
        "mpc_solve_us_p50_median": mpc_p50,
        "update_wait_us_per_step": (
            1e6 * sum(r["update_wait_s_total"] for r in rows) / steps if steps else None
        ),
        "solve_bound_steps_per_s": 1e6 / mpc_p50 if mpc_p50 else None,
        "runs": rows,
    }
    result["step_over_pilot_p50"] = _ratio(step_us, result["pilot_step_us_p50_median"])
    if k_rows:
        k_step, k_pilot = _step_us(k_rows), _median_of(k_rows, "pilot_step_us")
        result["baseline_k"] = {
            "steps": sum(r["steps"] for r in k_rows),
            "step_us": k_step,
            "pilot_step_us_p50_median": k_pilot,
            "step_over_pilot_p50": _ratio(k_step, k_pilot),
            "runs": k_rows,
        }
        result["step_over_k_step"] = _ratio(step_us, k_step)
    if args.json:
        print(json.dumps(result))
    else:
        for r in rows:
            outcome = "reached" if r["reached"] else "not reached"
            print(
                f"seed {r['seed']}: {r['steps']} steps ({outcome}), "
                f"{r['steps_per_s']:.0f} steps/s, latency p50 {_us(r['latency_us']['p50'])} "
                f"p99 {_us(r['latency_us']['p99'])}, Pilot p99 {_us(r['pilot_step_us']['p99'])}"
            )
        print(
            f"lockstep over UDP loopback: {result['steps_per_s']:.0f} steps/s over {steps} steps;"
            f" latency p50 {_us(result['latency_p50_us_median'])} (median of runs), p99 "
            f"{_us(result['latency_p99_us_worst'])} (worst run); deadline misses "
            f"{result['deadline_misses']}; executor {result['executor']}, autopilot "
            f"{result['autopilot']}"
        )
        if steps:
            bound = result["solve_bound_steps_per_s"]
            print(
                f"a step: {_us(result['step_us'])}; the vehicle waits "
                f"{_us(result['answer_latency_us_p50_median'])} for the answer (p50), Pilot.step "
                f"{_us(result['pilot_step_us_p50_median'])} (p50), of which the MPC solve "
                f"{_us(result['mpc_solve_us_p50_median'])} (p50: alone it allows at most "
                f"{'-' if bound is None else f'{bound:.0f}'} steps/s); waits for due updates "
                f"{_us(result['update_wait_us_per_step'])} a step; the step over Pilot.step's "
                f"p50: {_fmt_ratio(result['step_over_pilot_p50'])}"
            )
        k = result.get("baseline_k")
        if k and k["step_us"]:
            print(
                f"model K on the same seeds, interleaved: a step {_us(k['step_us'])}, Pilot.step "
                f"{_us(k['pilot_step_us_p50_median'])} (p50), the step over it "
                f"{_fmt_ratio(k['step_over_pilot_p50'])}; this config's step over K's "
                f"{_fmt_ratio(result['step_over_k_step'])}"
            )
    return 0


def _median_of(rows: list[dict[str, Any]], key: str) -> float | None:
    """The median over runs of each run's p50 of ``key`` (None if no run has one)."""
    values = [r[key]["p50"] for r in rows if r[key]["p50"] is not None]
    return float(np.median(values)) if values else None


def register(sub: Any, handlers: dict[str, Handler]) -> None:
    """Add ``run``, ``demo`` and ``bench-loop`` to the ``simbridge`` parser."""
    _add_run(sub)
    handlers["run"] = _run
    _add_demo(sub)
    handlers["demo"] = _demo
    _add_bench(sub)
    handlers["bench-loop"] = _bench
