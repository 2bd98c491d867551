"""``companion``: the onboard computer.

``companion --udp HOST:PORT [...]`` binds HOST:PORT (udpin), finds the vehicle that sends there,
does the handshake and flies it with the Pilot (see :mod:`companion.runner`).
``companion inspect ...`` hands over to :func:`companion.log.inspect.main`.
``companion warm-up`` compiles the identification's kernels into numba's on-disk cache (after
install, for images and CI), so the first run loads them instead of compiling.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

# Before numpy is imported anywhere: many small BLAS calls get slower with threads.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

from companion.argtypes import positive_int
from companion.errors import CompanionError, HandshakeTimeout

__all__ = ["main", "build_parser"]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="companion",
        description="MAVLink companion computer running the identification + MPC Pilot "
        "(Barreno et al. 2023).  'companion inspect LOG' summarises a log; 'companion warm-up' "
        "compiles the identification's kernels into the cache (once after install).",
    )
    where = p.add_mutually_exclusive_group()
    where.add_argument(
        "--udp",
        metavar="HOST:PORT",
        default=None,
        help="bind HOST:PORT and serve the vehicle that sends there (default 127.0.0.1:14550)",
    )
    where.add_argument(
        "--serial", metavar="DEVICE", default=None, help="talk to real hardware on a serial device"
    )
    p.add_argument(
        "--baud", type=positive_int, default=115200, help="serial baud rate (default 115200)"
    )
    p.add_argument("--config", default=None, help="companion YAML (default: built-in defaults)")
    p.add_argument("--log-dir", default="logs", help="where the MCAP log goes (default logs/)")
    p.add_argument("--no-log", action="store_true", help="do not write an MCAP log")
    p.add_argument(
        "--log-writer",
        choices=["thread", "process"],
        default="thread",
        help="where the MCAP log is encoded and written: a thread of the companion (default; "
        "about 35 MB and a pickle per step less than a child process) or a child process "
        "(its JSON building then holds another interpreter's GIL)",
    )
    p.add_argument(
        "--signing-key",
        metavar="FILE",
        default=None,
        help="MAVLink 2 signing: 64 hex characters, or a passphrase (SHA-256)",
    )
    p.add_argument(
        "--setpoint",
        choices=["velocity", "accel"],
        default="velocity",
        help="velocity v̂+a·dt (type_mask 0x0DC7, what ArduSub follows in GUIDED; the "
        "default) or acceleration (0x0C3F: only 'simbridge run --autopilot ideal' takes it)",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=None,
        help="exploration seed: the Pilot draws what 'simbridge episode --seed N' draws",
    )
    p.add_argument(
        "--goal",
        metavar="N,E",
        default=None,
        help="go to and hold north N, east E (metres, the vehicle's local NED frame; default "
        "the config's navigation.goal, the origin); it must be inside navigation.area",
    )
    p.add_argument("--target-system", type=int, default=1, help="vehicle system id (default 1)")
    p.add_argument(
        "--time-budget",
        type=float,
        default=None,
        help="observation-to-setpoint budget in s (default: the config's mpc budget)",
    )
    p.add_argument("--heartbeat-period", type=float, default=1.0, help="s between heartbeats")
    p.add_argument(
        "--link-timeout",
        type=float,
        default=1.0,
        help="telemetry silence (s) that counts as a lost link (default 1.0)",
    )
    p.add_argument("--ack-timeout", type=float, default=0.5, help="s to wait for each ack")
    p.add_argument("--retries", type=int, default=5, help="tries per handshake step")
    p.add_argument(
        "--max-handshake-failures",
        type=int,
        default=None,
        help="exit with status 3 after this many failed handshakes (default: never)",
    )
    p.add_argument(
        "--lockstep",
        action="store_true",
        help="the vehicle integrates only on our setpoints: wait for each identification "
        "update at its due step, so the run is deterministic (default: real time, never wait)",
    )
    p.add_argument(
        "--executor",
        choices=["thread", "process", "inline"],
        default="thread",
        help="where identification updates run: one worker thread (default), one child "
        "process, or inline in the control step",
    )
    p.add_argument(
        "--summary-json",
        metavar="FILE",
        default=None,
        help="write the run's counters and timings here on exit",
    )
    return p


def _inspect(argv: list[str]) -> int:
    import importlib

    return int(importlib.import_module("companion.log.inspect").main(argv) or 0)


def _log_path(args: argparse.Namespace) -> Path | None:
    """DIR/companion-<UTC time>.mcap (issue item 1); a bad --log-dir raises RecorderError."""
    if args.no_log:
        return None
    from companion.log.recorder import companion_log_path

    return companion_log_path(args.log_dir)


#: In lockstep a full log queue holds the loop this long before a record is dropped: the vehicle
#: waits for our setpoint anyway, and a lockstep run's log should hold every step.
LOCKSTEP_LOG_WAIT_S = 10.0


def _recorder(
    path: Path | None,
    *,
    metadata: dict[str, str],
    attachments: dict[str, bytes],
    lockstep: bool,
    writer: str = "thread",
) -> Any:
    if path is None:
        return None
    from companion.log.recorder import McapRecorder

    wait = LOCKSTEP_LOG_WAIT_S if lockstep else 0.0
    return McapRecorder(
        path, metadata=metadata, attachments=attachments, full_wait_s=wait, writer=writer
    )


def _run(args: argparse.Namespace) -> int:
    from companion.nav.config import load_pilot_config
    from companion.nav.navigation import NavigationConfig, parse_goal
    from companion.outputs import check_output_file

    logging.basicConfig(level=logging.WARNING, format="companion: %(levelname)s: %(message)s")
    if args.summary_json:
        check_output_file(args.summary_json, "--summary-json")  # now, not after the run
    config = load_pilot_config(args.config)
    if args.goal is not None:
        goal = parse_goal(args.goal)
        try:
            navigation = NavigationConfig(area=config.navigation.area, goal=goal)
        except CompanionError as exc:
            raise type(exc)(f"--goal {args.goal}: {exc}") from None
        config = config.replace(navigation=navigation)
    # As early as the config allows: the kernels load (or compile) while the rest starts.
    kernels = _kernel_gate(config, args)

    from companion.mavlink.link import load_signing_key
    from companion.mavlink.transport import SerialTransport, open_transport, parse_endpoint
    from companion.nav.pilot import Pilot
    from companion.nav.updates import make_executor
    from companion.runner import (
        LinkSettings,
        Runner,
        SetpointMode,
        companion_link,
        exploration_rng,
    )

    settings = LinkSettings(
        heartbeat_period_s=args.heartbeat_period,
        link_loss_timeout_s=args.link_timeout,
        ack_timeout_s=args.ack_timeout,
        retries=args.retries,
        time_budget_s=(
            args.time_budget if args.time_budget is not None else config.mpc.time_budget_s
        ),
        setpoint_mode=SetpointMode(args.setpoint),
        velocity_lead_s=config.velocity_lead_s,
        target_system=args.target_system,
        max_handshake_failures=args.max_handshake_failures,
        vehicle_report=config.trajectory.thrust.enabled and config.model.estimates_transition,
    )
    key = load_signing_key(args.signing_key) if args.signing_key else None
    log_path = _log_path(args)  # before the link is opened: a bad --log-dir fails fast
    if args.serial:
        transport: Any = SerialTransport(args.serial, args.baud)
        where = f"serial {args.serial} at {args.baud} baud"
    else:
        endpoint = parse_endpoint(args.udp or "127.0.0.1:14550", default_kind="udpin")
        transport = open_transport([endpoint])
        where = str(endpoint)
    link = companion_link(transport, signing_key=key, vehicle_report=settings.vehicle_report)
    executor = make_executor(args.executor, wait=args.lockstep)
    pilot = Pilot(
        config, rng=exploration_rng(args.seed), executor=executor, kernels=kernels
    )
    metadata = {
        "role": "companion",
        "link": where,
        "config": str(args.config or "built-in defaults"),
        "model": config.model.value,
        "goal_ne_m": ",".join(f"{v:g}" for v in config.navigation.goal),
        "state_estimator": config.state_estimator.value,
        "seed": "" if args.seed is None else str(args.seed),
        "setpoint_mode": settings.setpoint_mode.value,
        "lockstep": "on" if args.lockstep else "off",
        "executor": args.executor,
        "signing": "on" if key else "off",
    }
    attachments = {"companion.yaml": Path(args.config).read_bytes()} if args.config else {}
    recorder = _recorder(
        log_path,
        metadata=metadata,
        attachments=attachments,
        lockstep=args.lockstep,
        writer=args.log_writer,
    )
    from companion.navigator import MissionNavigator

    navigator = MissionNavigator(
        set_goal=pilot.set_goal,
        set_leg=pilot.set_leg,
        target_system=settings.target_system,
        target_component=settings.target_component,
        say=lambda level, text: runner.say(level, text),
    )
    runner = Runner(
        link,
        pilot,
        dt_s=config.dt_s,
        settings=settings,
        recorder=recorder,
        navigator=navigator,
        # lockstep: listen and do the handshake while the kernels load or compile, arm once
        # they are ready (the vehicle is disarmed meanwhile: no failsafe of its can fire)
        arm_gate=kernels if args.lockstep else None,
    )
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: runner.request_stop())
    runner.say(
        "info",
        f"listening on {where} (model {config.model.value}, "
        f"{settings.setpoint_mode.value} setpoints, signing {metadata['signing']})",
    )
    code = 0
    try:
        runner.run()
    except HandshakeTimeout as exc:
        print(f"companion: error: {exc}", file=sys.stderr)
        code = 3
    finally:
        pilot.close()  # the identification worker: joined, or its child process stopped
    summary = runner.summary() | {
        "log_file": str(log_path) if log_path else None,
        "executor": args.executor,
        "lockstep": args.lockstep,
        "kernels": None if kernels is None else kernels.status(),
    }
    lat = summary["latency_us"]
    print(
        f"companion: stopped after {summary['steps']} steps; latency p50 "
        f"{_us(lat['p50'])} p99 {_us(lat['p99'])}, deadline misses {summary['deadline_misses']},"
        f" link losses {summary['link_losses']}, link {summary['link']}",
        file=sys.stderr,
    )
    if args.summary_json:
        from companion.outputs import write_or_say

        text = json.dumps(summary, indent=1)
        if not write_or_say(Path(args.summary_json), text, "--summary-json", "companion"):
            return code or 1
    return code


def _say(level: str, text: str) -> None:
    print(
        f"companion: {text}" if level == "info" else f"companion: {level}: {text}",
        file=sys.stderr,
        flush=True,
    )


def _kernel_gate(config: Any, args: argparse.Namespace) -> Any:
    """The identification's compiled kernels, prepared in the background (None when this
    config does not use them).  On a cold cache, one line says what is compiled, about how
    long it takes and that it happens once."""
    from companion.nav.config import IdentificationMethod

    if not (
        config.identification.method is IdentificationMethod.TRAJECTORY
        and config.model.estimates_transition
    ):
        return None
    from companion.nav.kernels import KernelGate

    if args.executor == "process":  # its child loads (or compiles) them before we go on
        return KernelGate(cold=False, needed=False)
    then = (
        "lockstep: listening and doing the handshake meanwhile, arming waits for them"
        if args.lockstep
        else "listening and flying meanwhile, identification starts when they are ready"
    )

    def compile_line() -> None:  # in the gate's thread, once it has read the cache
        from companion.nav import filters

        _say(
            "info",
            f"compiling the trajectory identification's {len(filters.kernel_names())} numba "
            f"kernels into {filters.cache_dir() or 'numba cache'}: about "
            f"{filters.COLD_COMPILE_ESTIMATE_S:.0f} s on a 2-core x86 (longer on a Raspberry "
            f"Pi), once after install or upgrade ('companion warm-up' does it ahead); {then}",
        )

    return KernelGate(on_cold=compile_line, say=_say).start()


def _warm_up(argv: list[str]) -> int:
    """``companion warm-up [--json]``: compile the kernels into the cache, or load them."""
    p = argparse.ArgumentParser(
        prog="companion warm-up",
        description="Compile the trajectory identification's numba kernels into the on-disk "
        "cache (once after install or upgrade; for images and CI), so that the companion's "
        "first run loads them in about a second instead of compiling for tens of seconds.",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args(argv)
    from companion.nav import filters

    cold = not filters.cache_is_warm()
    if cold and not args.json:
        _say(
            "info",
            f"warm-up: compiling {len(filters.kernel_names())} numba kernels into "
            f"{filters.cache_dir()} (about {filters.COLD_COMPILE_ESTIMATE_S:.0f} s here)",
        )
    try:
        seconds = filters.warm_up()
    except Exception as exc:  # noqa: BLE001 - a broken numba or cache: say it, exit non-zero
        print(f"companion warm-up: error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    warm_after = filters.cache_is_warm()
    result = {
        "compiled": cold,
        "seconds": seconds,
        "kernels": filters.kernel_names(),
        "cache_dir": filters.cache_dir(),
        "cache_warm": warm_after,
    }
    if args.json:
        print(json.dumps(result))
    elif cold:
        print(
            f"companion warm-up: compiled {len(result['kernels'])} kernels in {seconds:.1f} s "
            f"into {result['cache_dir']}"
            + ("" if warm_after else " (but the cache is not readable afterwards: the next run "
               "compiles again; check that the directory is writable or set NUMBA_CACHE_DIR)")
        )
    else:
        print(
            f"companion warm-up: the {len(result['kernels'])} kernels were already in "
            f"{result['cache_dir']}; loaded in {seconds:.2f} s"
        )
    return 0 if warm_after else 1


def _us(value: float | None) -> str:
    return "-" if value is None else f"{value:.0f} µs"


def main(argv: Sequence[str] | None = None) -> int:
    args_list = list(sys.argv[1:] if argv is None else argv)
    if args_list and args_list[0] == "inspect":
        return _inspect(args_list[1:])
    if args_list and args_list[0] == "warm-up":
        return _warm_up(args_list[1:])
    args = build_parser().parse_args(args_list)
    try:
        return _run(args)  # everything is closed and written when it returns
    except CompanionError as exc:
        print(f"companion: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


def entry() -> None:
    """The ``companion`` command: :func:`main`, then the exit without the interpreter's
    teardown (:mod:`companion.shutdown`)."""
    from companion.shutdown import exit_now

    exit_now(main())


if __name__ == "__main__":
    entry()
