"""``simbridge bench``: solver and Pilot timings, side by side on the same states, in one run.

1. MPC step: closed-loop episodes of the known-model Pilot (model K) in the shipped scenarios
   give the visited states; each state is solved by our controller (PIQP ``update + solve``,
   ``MpcResult.solve_time_s``) and its exported QP (the very same soft-box QP) by scipy SLSQP,
   the paper's tool, and by DAQP, an exact active-set solver, as the reference.  SLSQP is slow,
   so it sees every k-th state; the speedup is the ratio of medians over that same subsample.
2. Pilot.step for K and TFDE (partial observation, KF) over the shipped scenarios.
3. The disturbance updates: the FDE of Algorithm 1 alone, TFDE's whole field update (that FDE
   seeding the joint fit, plus the joint fit) and TCDE's, and the whole re-estimation step (with
   least squares), from those episodes.

Figures are medians and p99s of wall time on this machine; nothing here asserts a threshold.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from typing import Any

import numpy as np

from companion.argtypes import positive_int

__all__ = ["register", "run_bench"]

#: The companion's default identification worker (companion.cli).
DEFAULT_EXECUTOR = "thread"


def _pct(values_s: list[float], scale: float) -> dict[str, float]:
    arr = np.asarray(values_s, dtype=float) * scale
    return {
        "p50": round(float(np.percentile(arr, 50)), 3),
        "p99": round(float(np.percentile(arr, 99)), 3),
        "n": int(arr.size),
    }


def _versions() -> dict[str, str]:
    from importlib import metadata  # here, not at import: every simbridge command imports us

    out = {}
    for name in ("numpy", "scipy", "numba", "piqp", "daqp", "pymavlink", "mcap"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def _machine() -> dict[str, Any]:
    return {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "processor": platform.machine(),
        "cpus": os.cpu_count(),
        "openblas_num_threads": os.environ.get("OPENBLAS_NUM_THREADS"),
        "load_average_1min": round(os.getloadavg()[0], 2),
    }


def _episodes(
    model: str,
    *,
    seeds: range,
    noise: float,
    estimator: str,
    keep: bool = True,
    executor: str = "inline",
):
    """Episodes of the shipped scenarios.  With a worker ``executor`` the Pilot runs as the
    companion runs it (wait=False: the control step never waits for an update), and between
    steps the loop lets an update in flight finish, as the idle rest of a real 100 ms period
    would; updates are then never late and the episodes equal the inline ones."""
    from companion.nav.config import ModelKind, PilotConfig, StateEstimatorKind
    from companion.nav.updates import make_executor
    from simbridge.sim.episode import run_episode
    from simbridge.sim.scenario import episode_streams, load_scenario, scenario_names

    cfg = PilotConfig(model=ModelKind(model), state_estimator=StateEstimatorKind(estimator))
    worker = make_executor(executor, wait=False)
    idle = None if executor == "inline" else (lambda pilot: pilot.wait_for_update())
    try:
        for name in scenario_names():
            spec = load_scenario(name)
            for seed in seeds:
                scenario = spec.resolve(episode_streams(seed), noise_std=noise)
                yield run_episode(
                    scenario, cfg, seed=seed, keep_records=keep, executor=worker,
                    between_steps=idle,
                )  # fmt: skip
    finally:
        worker.shutdown()


def _mpc_comparison(seeds: range, slsqp_every: int) -> dict[str, Any]:
    from companion.nav.model import paper_matrices
    from companion.nav.mpc import MpcController, MpcSettings
    from simbridge.qp_baselines import BaselineError, solve_daqp, solve_slsqp

    states = [
        rec.state_estimate
        for ep in _episodes("K", seeds=seeds, noise=0.0, estimator="none")
        for rec in ep.records
        if rec.mpc is not None
    ]
    ctrl = MpcController(MpcSettings())
    ctrl.set_model(*paper_matrices())
    ours, daqp_s, slsqp_s, ours_sub, slsqp15_s = [], [], [], [], []
    max_du0_daqp = 0.0
    slsqp_failures = 0
    for i, s0 in enumerate(states):
        res = ctrl.solve(s0)
        ours.append(res.solve_time_s)
        qp = ctrl.export_qp()
        t0 = time.perf_counter()
        z = solve_daqp(qp)
        daqp_s.append(time.perf_counter() - t0)
        if res.found:
            max_du0_daqp = max(max_du0_daqp, float(np.abs(qp.u0(z) - res.u0).max()))
        if i % slsqp_every == 0:
            t0 = time.perf_counter()
            try:
                solve_slsqp(qp)
            except BaselineError:
                slsqp_failures += 1
            slsqp_s.append(time.perf_counter() - t0)
            ours_sub.append(res.solve_time_s)
            # The paper's own, smaller problem: eq. 15 over u only, hard state box.
            t0 = time.perf_counter()
            try:
                solve_slsqp(ctrl.export_qp(hard_state_box=True))
                slsqp15_s.append(time.perf_counter() - t0)
            except BaselineError:
                pass
    speedup = float(np.median(slsqp_s) / np.median(ours_sub))
    return {
        "states": len(states),
        "mpc_step_us": _pct(ours, 1e6),
        "reference_solver": "daqp",
        "reference_step_us": _pct(daqp_s, 1e6),
        "reference_max_abs_u0_diff": max_du0_daqp,
        "slsqp_step_us": _pct(slsqp_s, 1e6),
        "slsqp_failures": slsqp_failures,
        "speedup_vs_slsqp": round(speedup, 1),
        "slsqp_eq15_step_us": _pct(slsqp15_s, 1e6),
        "speedup_vs_slsqp_eq15": round(float(np.median(slsqp15_s) / np.median(ours_sub)), 1),
    }


def run_bench(
    *, seeds: int = 4, slsqp_every: int = 10, executor: str = DEFAULT_EXECUTOR
) -> dict[str, Any]:
    """All figures of ``simbridge bench`` as one JSON-able dict; the Pilot episodes run their
    identification updates on ``executor`` (the companion's default worker)."""
    t_start = time.perf_counter()
    seed_range = range(seeds)
    out: dict[str, Any] = {"machine": _machine(), "versions": _versions()}
    out.update(_mpc_comparison(seed_range, slsqp_every))
    out["executor"] = executor
    records = {
        model: [rec for ep in _episodes(model, seeds=seed_range, noise=0.1, estimator="kf",
                                        executor=executor)
                for rec in ep.records]
        for model in ("K", "TFDE", "TCDE")
    }  # fmt: skip

    def timing(model: str, key: str, scale: float, *, updates_only: bool = True) -> dict:
        """Percentiles of ``timing_s[key]`` over a model's steps (its re-estimation steps)."""
        recs = records[model]
        return _pct(
            [r.timing_s[key] for r in recs if r.disturbance_update or not updates_only], scale
        )

    out["pilot_step_us"] = {m: timing(m, "total", 1e6, updates_only=False) for m in ("K", "TFDE")}
    # CPU time of the calling thread: what the step costs, without the waits for a core that
    # a loaded machine adds to the wall-clock figures.
    out["pilot_step_cpu_us"] = {
        m: timing(m, "total_cpu", 1e6, updates_only=False) for m in ("K", "TFDE")
    }
    out["fde_update_cpu_ms"] = timing("TFDE", "disturbance_fit_cpu", 1e3)
    # The FDE of Algorithm 1 (fits of the four families, warm-started, selection) ...
    out["fde_update_ms"] = timing("TFDE", "fde", 1e3)
    # ... and our default's whole disturbance update: that FDE seeding the joint refinement.
    out["disturbance_update_ms"] = timing("TFDE", "disturbance_fit", 1e3)
    out["cde_update_ms"] = timing("TCDE", "disturbance_fit", 1e3)
    # The whole update (field fits + least squares), measured where it ran: the worker.
    out["identification_update_ms"] = timing("TFDE", "identification_update", 1e3)
    out["reestimation_step_ms"] = {
        m: timing(m, "identification_update", 1e3) for m in ("TFDE", "TCDE")
    }
    # What the control step itself pays for the update: submit (the snapshot) and apply.
    out["identification_step_cost_us"] = timing("TFDE", "identify", 1e6)
    out["wall_s"] = round(time.perf_counter() - t_start, 1)
    return out


def format_bench(r: dict[str, Any]) -> str:
    def row(name: str, d: dict[str, float], unit: str) -> str:
        p50, p99 = f"{d['p50']:>9.1f} {unit}", f"{d['p99']:>9.1f} {unit}"
        return f"  {name:<40s} p50 {p50}   p99 {p99}   (n={d['n']})"

    lines = [
        f"simbridge bench — {r['machine']['platform']}, {r['machine']['cpus']} cpus, "
        f"OPENBLAS_NUM_THREADS={r['machine']['openblas_num_threads']}, "
        f"load average {r['machine']['load_average_1min']}",
        f"MPC step on {r['states']} closed-loop states (same QP for every solver):",
        row("PIQP (ours, update + solve)", r["mpc_step_us"], "µs"),
        row("scipy SLSQP (paper's tool)", r["slsqp_step_us"], "µs"),
        row("scipy SLSQP on eq 15 (hard box, u only)", r["slsqp_eq15_step_us"], "µs"),
        row("DAQP (reference)", r["reference_step_us"], "µs"),
        f"  speedup vs SLSQP (ratio of medians)  {r['speedup_vs_slsqp']}x same QP, "
        f"{r['speedup_vs_slsqp_eq15']}x vs eq 15;"
        f"  max |u0 - u0_daqp| {r['reference_max_abs_u0_diff']:.2e}",
        f"Pilot.step (partial observation, KF; identification on the {r['executor']} worker):",
        row("K", r["pilot_step_us"]["K"], "µs"),
        row("TFDE", r["pilot_step_us"]["TFDE"], "µs"),
        row("K, CPU time", r["pilot_step_cpu_us"]["K"], "µs"),
        row("TFDE, CPU time", r["pilot_step_cpu_us"]["TFDE"], "µs"),
        row("TFDE identification update (worker)", r["identification_update_ms"], "ms"),
        row("TFDE submit + apply in the step", r["identification_step_cost_us"], "µs"),
        "Field fits of one update, and the whole update (identification.method of the config):",
        *(
            [row("FDE of Algorithm 1 (method paper)", r["fde_update_ms"], "ms")]
            if r["fde_update_ms"].get("p99")
            else []
        ),
        row("TFDE field fits", r["disturbance_update_ms"], "ms"),
        row("TFDE field fits, CPU time", r["fde_update_cpu_ms"], "ms"),
        row("TCDE field fits", r["cde_update_ms"], "ms"),
        row("TFDE whole update", r["reestimation_step_ms"]["TFDE"], "ms"),
        row("TCDE whole update", r["reestimation_step_ms"]["TCDE"], "ms"),
        "versions: " + ", ".join(f"{k} {v}" for k, v in r["versions"].items()),
        f"wall {r['wall_s']} s",
    ]
    return "\n".join(lines)


def _bench(args: argparse.Namespace) -> int:
    result = run_bench(seeds=args.seeds, slsqp_every=args.slsqp_every, executor=args.executor)
    print(json.dumps(result) if args.json else format_bench(result))
    return 0


def register(sub: argparse._SubParsersAction, handlers: dict) -> None:
    p = sub.add_parser("bench", help="time the MPC (vs SLSQP and DAQP), Pilot.step and FDE")
    p.add_argument("--seeds", type=positive_int, default=4, help="episodes per shipped scenario")
    p.add_argument(
        "--slsqp-every", type=positive_int, default=10, help="SLSQP solves every k-th state"
    )
    p.add_argument(
        "--executor",
        choices=["inline", "thread", "process"],
        default=DEFAULT_EXECUTOR,
        help=f"where the Pilot's identification updates run (default {DEFAULT_EXECUTOR}, "
        "the companion's)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    handlers["bench"] = _bench
