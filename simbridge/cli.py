"""``simbridge``: the software-in-the-loop side.

Subcommands: ``episode`` (one in-process episode), ``bench`` (solver and Pilot timings); the
MAVLink vehicle (``run``, ``demo``) and the Monte Carlo grid (``sweep``) register here too.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Callable, Sequence

# Before numpy is imported anywhere: many small BLAS calls get slower with threads.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

from companion.argtypes import non_negative_int
from companion.errors import CompanionError
from simbridge import bench, bench_hold, bench_mission
from simbridge.errors import SimbridgeError
from simbridge.experiments import cli as experiments_cli
from simbridge.vehicle import cli as vehicle_cli

__all__ = ["main", "build_parser"]

Handler = Callable[[argparse.Namespace], int]


def _episode(args: argparse.Namespace) -> int:
    from companion.nav.config import ModelKind, StateEstimatorKind, load_pilot_config
    from simbridge.sim.episode import run_episode
    from simbridge.sim.scenario import episode_streams, load_scenario, observation_noise

    spec = load_scenario(args.scenario)
    noise = observation_noise(spec, args.observation)
    scenario = spec.resolve(episode_streams(args.seed), noise_std=noise)
    config = load_pilot_config(
        args.config,
        model=ModelKind(args.model),
        state_estimator=StateEstimatorKind(args.state_estimator),
    )
    autopilot = args.autopilot or scenario.autopilot or "ideal"
    result = run_episode(
        scenario, config, seed=args.seed, burn_in_steps=args.burn_in, wire_float32=args.float32,
        autopilot=autopilot,
    )
    summary = result.summary()
    if args.json:
        print(json.dumps(summary))
    else:
        print(format_episode(summary))
    return 0


def format_episode(s: dict) -> str:
    mpc = s["mpc_solve_us"]
    outcome = "reached the target" if s["reached"] else ("FAILED" if s["failed"] else "timed out")
    lines = [
        f"episode {s['scenario']} seed {s['seed']}: model {s['model']}, state estimator "
        f"{s['state_estimator']}, observation noise std {s['observation_noise_std']}",
        f"  true disturbance : {s['true_disturbance']} {_fmt_params(s['true_params'])}",
        f"  outcome          : {outcome} after {s['steps']} steps, cost {s['cost']:.1f}",
    ]
    if s["disturbance_detected"] is not None:
        lines.append(
            f"  detected         : {s['disturbance_detected']} "
            f"{_fmt_params(s['disturbance_params'] or {})}"
        )
    if s["model_error"] is not None:
        lines.append(f"  model error      : {s['model_error']:.3g} (||A-Â||² + ||B-B̂||²)")
    if mpc["p50"] is not None:
        lines.append(
            f"  MPC solve        : p50 {mpc['p50']:.0f} µs, p99 {mpc['p99']:.0f} µs, "
            f"max {mpc['max']:.0f} µs"
        )
    lines.append(
        f"  fallbacks {s['fallbacks']}, deadline misses {s['deadline_misses']}, "
        f"wall {s['wall_s']:.2f} s"
    )
    return "\n".join(lines)


def _fmt_params(params: dict) -> str:
    return "(" + ", ".join(f"{k}={v:.3f}" for k, v in params.items()) + ")"


def build_parser() -> tuple[argparse.ArgumentParser, dict[str, Handler]]:
    parser = argparse.ArgumentParser(
        prog="simbridge", description="SITL simulator of the disturbed AUV (Barreno et al. 2023)."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    handlers: dict[str, Handler] = {}

    ep = sub.add_parser("episode", help="run one closed-loop episode in-process")
    ep.add_argument(
        "--scenario", default="default", help="scenario name or YAML file (default: embedded swirl)"
    )
    ep.add_argument(
        "--model", default="TFDE", choices=["K", "T", "TCDE", "TFDE", "TCDE+D", "TFDE+D"]
    )
    ep.add_argument(
        "--observation",
        choices=["total", "partial"],
        default=None,
        help="total: no noise (bluerov2: the exact state); partial: the file's noise_std (0.1 "
        "if unset; bluerov2: the vehicle's fused sensor estimate)",
    )
    ep.add_argument(
        "--autopilot",
        choices=["ideal", "ardusub"],
        default=None,
        help="what flies the Pilot's commands (default: the scenario's autopilot:, else ideal)",
    )
    ep.add_argument("--state-estimator", choices=["none", "kf"], default="none")
    ep.add_argument("--seed", type=int, default=0)
    ep.add_argument("--config", default=None, help="companion config YAML (default: built-in)")
    ep.add_argument(
        "--burn-in",
        type=non_negative_int,
        default=0,
        help="authors' random-control burn-in steps before the episode (default 0)",
    )
    ep.add_argument(
        "--float32",
        action="store_true",
        help="quantise observations and commands to float32 as the MAVLink wire does",
    )
    ep.add_argument("--json", action="store_true", help="print one JSON object")
    handlers["episode"] = _episode

    for module in (bench, bench_hold, bench_mission, vehicle_cli, experiments_cli):
        module.register(sub, handlers)
    return parser, handlers


def main(argv: Sequence[str] | None = None) -> int:
    parser, handlers = build_parser()
    args = parser.parse_args(argv)
    try:
        return handlers[args.command](args)
    except (SimbridgeError, CompanionError) as exc:
        print(f"simbridge {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


def entry() -> None:
    """The ``simbridge`` command: :func:`main`, then the exit without the interpreter's
    teardown (``companion.shutdown``: every log and child is closed when main returns)."""
    from companion.shutdown import exit_now

    exit_now(main())


if __name__ == "__main__":
    entry()
