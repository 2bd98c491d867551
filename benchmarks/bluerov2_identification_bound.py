"""How well could ANY field identification do on the BlueROV2 windows of ``real-water.yaml``?

An upper bound for issue 21's BlueROV2 detection targets.  It flies the TFDE episodes (P/KF,
through ArduSub's GUIDED) of an experiment file on development seeds (``--seed``, default
990000: no reported grid and no tuning uses them) exactly as ``simbridge sweep`` does, and
records each step's true state, the vehicle's fused estimate (what the companion sees), the
heading and the thrusters' mean horizontal force (``BlueROV2Truth.last_thrust_ned_n``: the
lagged thrust, which no MAVLink message carries).  Then it fits every window (the episode's last
``--window`` steps) with an estimator that knows what the companion cannot: the plant's own
equations and the thrust.  Per body axis i (surge, sway), with ``v_r = R(psi)^T (v - v_c(p))``
the velocity through the water and ``F`` the thrust in the body frame::

    v_{n+1} - v_n = dt R(psi_n) [ beta_i F_i - (d1_i + d2_i |v_r,i|) v_r,i ]

``beta`` (1/mass), ``d1``, ``d2`` (linear and quadratic drag over mass) free per axis, and
``v_c(p)`` the family's water velocity (the shapes of ``companion.nav.model.field_accel`` read
as m/s, as ``simbridge.sim.water`` does), least squares on the velocity increments
(scipy's ``least_squares``, each family from the best three of a θ grid).  That is the
simulator's plant less its Coriolis terms, its turbulence and its sub-steps (one Euler step a
control period).  The statistic is
``N log(RSS_none / RSS_f)`` and the rule the companion's (``select_family``: a field above the
threshold; the constant one unless a three-parameter family beats it by ``--margin``).  The
threshold is set on the SAME no-field episodes, at the lowest that keeps their false-field rate
at or under ``--false-rate``, which flatters the estimator: a bound, not a result; with
``--threshold-seed`` it is set on the no-field episodes of another seed set instead, as a
calibration would set it.

``--states truth`` (default) fits the true states; ``--states observed`` the fused estimate the
companion gets.  Run: ``python benchmarks/bluerov2_identification_bound.py [--episodes 12]
[--states truth|observed]``.  It asserts nothing; ``docs/identification.md`` ("An upper bound
on the BlueROV2", session 15) quotes its output.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from multiprocessing import Pool
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402

from companion.nav.model import DisturbanceKind, field_accel  # noqa: E402
from simbridge.bench_hold import pilot_stepper  # noqa: E402
from simbridge.experiments.backends import _limit_threads  # noqa: E402
from simbridge.experiments.spec import load_experiment  # noqa: E402
from simbridge.experiments.tasks import EpisodeTask, expand  # noqa: E402
from simbridge.sim.episode import EpisodeStepper, episode_config, mpc_box  # noqa: E402
from simbridge.sim.plants.bluerov2 import allocation_matrix, rotation_2d  # noqa: E402
from simbridge.sim.plants.spec import BlueROV2Spec  # noqa: E402
from simbridge.sim.plants.truth import BlueROV2Truth  # noqa: E402
from simbridge.sim.scenario import episode_streams  # noqa: E402
from simbridge.sim.truth import make_pilot  # noqa: E402

#: Thruster lags (s) tried with ``--thrust commanded``.
LAGS_S = (0.0, 0.05, 0.1, 0.2, 0.3)
FIELDS = ("none", "swirl", "hcurrent", "vcurrent", "constant")
THREE = ("swirl", "hcurrent", "vcurrent")


def fly(task: EpisodeTask) -> dict:
    """One episode as ``run_episode`` flies it through GUIDED, with the per-step records."""
    scenario = task.spec.resolve(episode_streams(task.seed), noise_std=task.noise_std)
    streams = episode_streams(task.seed)
    config = episode_config(task.pilot, scenario)
    stepper = EpisodeStepper(
        scenario, noise_rng=streams.noise, wire_float32=False, plant_rng=streams.plant,
        sensor_rng=streams.sensors, box=mpc_box(config),
    )  # fmt: skip  (run_episode's stepper: no float32 wire)
    vehicle = stepper.truth
    if not isinstance(vehicle, BlueROV2Truth):  # main() checks the file first
        raise ValueError(f"{task.spec.name}: this bound is for plant: bluerov2")
    pilot = make_pilot(config, scenario, task.truth, rng=streams.exploration)
    step = pilot_stepper(stepper, pilot, scenario, config, scenario.autopilot or "ideal")
    allocation_xy = allocation_matrix(vehicle.params)[:2]
    true, seen, psi, thrust, command = [vehicle.state.copy()], [], [], [], []
    try:
        while not stepper.done:
            seen.append(stepper.observe())  # the draw the Pilot gets (observe() repeats it)
            psi.append(vehicle.psi_rad)
            step(False)
            true.append(vehicle.state.copy())
            thrust.append(vehicle.last_thrust_ned_n.copy())
            # the motors' command at the step's end, as a SERVO_OUTPUT_RAW sent then carries it
            command.append(
                rotation_2d(vehicle.psi_rad) @ allocation_xy @ vehicle.plant.thrust_command_n
            )
    finally:
        pilot.close()
    seen.append(vehicle.observe())
    psi.append(vehicle.psi_rad)
    return {
        "field": task.disturbance, "dt_s": scenario.dt_s,
        "k": float(scenario.disturbance.params[0]) if scenario.disturbance.params else 0.0,
        "true": np.array(true), "seen": np.array(seen), "psi": np.array(psi),
        "thrust": np.array(thrust), "command": np.array(command),
    }  # fmt: skip


def _body(psi_rad: np.ndarray, ned: np.ndarray) -> np.ndarray:
    """NED vectors ``(n, 2)`` in the body frame of headings ``(n,)``."""
    c, s = np.cos(psi_rad), np.sin(psi_rad)
    return np.column_stack([c * ned[:, 0] + s * ned[:, 1], -s * ned[:, 0] + c * ned[:, 1]])


def _ned(psi_rad: np.ndarray, body: np.ndarray) -> np.ndarray:
    c, s = np.cos(psi_rad), np.sin(psi_rad)
    return np.column_stack([c * body[:, 0] - s * body[:, 1], s * body[:, 0] + c * body[:, 1]])


def water(kind: str, theta: np.ndarray, pos_m: np.ndarray) -> np.ndarray:
    """The family's water velocity ``(n, 2)`` m/s at ``pos_m`` ``(n, 2)``."""
    if kind == "none":
        return np.zeros_like(pos_m)
    if kind == "constant":
        return np.broadcast_to(theta[:2], pos_m.shape)
    return field_accel(DisturbanceKind(kind), theta, pos_m)


def residual(x: np.ndarray, kind: str, w: dict) -> np.ndarray:
    """Velocity increments less the model's ``(2 n,)``; ``x`` = beta, d1, d2 (2 each), θ."""
    beta, d1, d2 = x[0:2], x[2:4], x[4:6]
    vr = _body(w["psi"], w["v"] - water(kind, x[6:], w["p"]))
    acc = _ned(w["psi"], beta * _body(w["psi"], w["F"]) - (d1 + d2 * np.abs(vr)) * vr)
    return (w["dv"] - w["dt"] * acc).ravel()


def fit(kind: str, w: dict, base: np.ndarray) -> float:
    """The family's least RSS from the best three starts of its θ grid."""
    pmin, pmax = w["p"].min(axis=0), w["p"].max(axis=0)
    lo_b, hi_b = [1e-4] * 2 + [0.0] * 4, [1.0] * 2 + [20.0] * 2 + [100.0] * 2
    if kind == "none":
        starts, lo, hi = [[]], [], []
    elif kind == "constant":
        starts, lo, hi = [[0.0, 0.0]], [-1.0, -1.0], [1.0, 1.0]
    elif kind == "swirl":
        g0 = np.linspace(pmin[0] - 5, pmax[0] + 5, 9)
        g1 = np.linspace(pmin[1] - 5, pmax[1] + 5, 9)
        starts = [[k, a, b] for a in g0 for b in g1 for k in (-0.2, 0.2)]
        lo, hi = [-1.0, pmin[0] - 50, pmin[1] - 50], [1.0, pmax[0] + 50, pmax[1] + 50]
    else:
        c = 1 if kind == "hcurrent" else 0
        g = np.linspace(pmin[c] - 5, pmax[c] + 5, 13)
        starts = [[k, a, wd] for a in g for wd in (1.0, 2.5, 5.0, 10.0) for k in (-0.2, 0.2)]
        lo, hi = [-1.0, pmin[c] - 10, 0.25], [1.0, pmax[c] + 10, 20.0]
    lower, upper = np.r_[lo_b, lo], np.r_[hi_b, hi]

    def start_rss(s: list[float]) -> float:
        return float(np.sum(residual(np.r_[base, s], kind, w) ** 2))

    best = math.inf
    for s in sorted(starts, key=start_rss)[:3]:
        x0 = np.clip(np.r_[base, s], lower + 1e-9, upper - 1e-9)
        r = least_squares(residual, x0, bounds=(lower, upper), args=(kind, w))
        best = min(best, 2.0 * float(r.cost))
        if kind == "none":
            base[:] = r.x
    return best


def lagged(force: np.ndarray, dt_s: float, lag_s: float) -> np.ndarray:
    """``force (n, 2)`` through a first-order lag of ``lag_s`` (0: itself), starting at the
    first force (``lagged_controls``' convention)."""
    if lag_s <= 0:
        return force
    phi, out, f = math.exp(-dt_s / lag_s), np.empty_like(force), force[0].copy()
    for i, row in enumerate(force):
        f = phi * f + (1.0 - phi) * row
        out[i] = f
    return out


def statistics(ep: dict, states: str, thrust: str, window: int) -> dict[str, float]:
    """Each field family's LR against "none" on the episode's last ``window`` steps."""
    s = ep["true"] if states == "truth" else ep["seen"]
    n = len(ep["thrust"])
    lo = max(0, n - window)
    w = {
        "p": s[lo:n, :2], "v": s[lo:n, 2:], "dv": s[lo + 1 : n + 1, 2:] - s[lo:n, 2:],
        "psi": ep["psi"][lo:n], "F": ep["thrust"][lo:n], "dt": ep["dt_s"],
    }  # fmt: skip
    base = np.array([0.05, 0.05, 0.7, 0.7, 7.0, 7.0])
    if thrust == "commanded":  # the thrusters' lag chosen for "none" from a grid, then kept
        best = None
        for lag_s in LAGS_S:
            trial = {**w, "F": lagged(ep["command"], ep["dt_s"], lag_s)[lo:n]}
            b = base.copy()
            rss = fit("none", trial, b)
            if math.isfinite(rss) and (best is None or rss < best[0]):
                best = (rss, trial["F"], b)
        if best is None:
            raise ValueError("no thruster lag gave a finite fit of the commanded thrust")
        w["F"], base = best[1], best[2]
    rss_none = fit("none", w, base)
    n_res = 2 * (n - lo)
    return {f: n_res * math.log(rss_none / fit(f, w, base.copy())) for f in FIELDS[1:]}


def select(stats: dict[str, float], threshold: float, margin: float) -> str:
    """The companion's rule (``companion.nav.trajectory.select_family``) on these statistics."""
    top = max(THREE, key=lambda f: stats[f])
    best = top if stats[top] - stats["constant"] > margin else "constant"
    return best if stats[best] > threshold else "none"


def _job(args: tuple[EpisodeTask, str, str, int]) -> tuple[str, float, dict[str, float]]:
    task, states, thrust, window = args
    ep = fly(task)
    return ep["field"], ep["k"], statistics(ep, states, thrust, window)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("experiment", nargs="?", default="config/experiments/real-water.yaml")
    p.add_argument("--episodes", type=int, default=12, help="initial states per field")
    p.add_argument("--seed", type=int, default=990000)
    p.add_argument("--states", choices=("truth", "observed"), default="truth")
    p.add_argument("--thrust", choices=("actual", "commanded"), default="actual")
    p.add_argument("--window", type=int, default=300, help="the last N steps are fitted")
    p.add_argument("--false-rate", type=float, default=0.10)
    p.add_argument("--margin", type=float, default=4.0, help="simpler_margin")
    p.add_argument("--threshold-seed", type=int, default=None,
                   help="set the threshold on the no-field episodes of these seeds instead "
                        "(a calibration set disjoint from --seed's)")  # fmt: skip
    p.add_argument("--workers", type=int, default=2)
    args = p.parse_args()

    def tfde_tasks(seed: int) -> list[EpisodeTask]:
        overrides = {
            "seed": seed, "episodes": args.episodes, "models": ["TFDE"],
            "observations": [["partial", "kf"]], "plants": None,
        }  # fmt: skip
        experiment = load_experiment(args.experiment, overrides=overrides)
        return [t for t in expand(experiment) if t.model == "TFDE"]

    tasks = tfde_tasks(args.seed)
    for t in tasks[:1]:  # checked here: a worker's error would hang the pool
        if t.burn_in_steps:
            raise SystemExit(f"{args.experiment}: this bound flies no burn-in; it asks for one")
        plant = t.spec.resolve(episode_streams(t.seed), noise_std=t.noise_std).plant
        if not isinstance(plant, BlueROV2Spec):
            raise SystemExit(f"{args.experiment}: this bound is for plant: bluerov2")
    calibration = []
    if args.threshold_seed is not None:
        calibration = [t for t in tfde_tasks(args.threshold_seed) if t.disturbance == "none"]
        if not calibration:
            raise SystemExit(f"--threshold-seed: {args.experiment} has no no-field episodes")
        if {t.seed for t in calibration} & {t.seed for t in tasks}:
            raise SystemExit("--threshold-seed: its episodes' seeds overlap --seed's")
    t0 = time.perf_counter()
    with Pool(args.workers, initializer=_limit_threads) as pool:
        rows = pool.map(
            _job, [(t, args.states, args.thrust, args.window) for t in tasks + calibration],
            chunksize=1,
        )  # fmt: skip
    rows, calibration_rows = rows[: len(tasks)], rows[len(tasks) :]
    by_field = {f: [(k, st) for fam, k, st in rows if fam == f] for f in FIELDS}
    print(
        f"{args.experiment}: {len(rows)} TFDE episodes (P/KF), seeds from {args.seed}, "
        f"states {args.states}, thrust {args.thrust}; {time.perf_counter() - t0:.0f} s"
    )
    for f in FIELDS:
        cells = " ".join(
            f"{k:+.2f}:" + ("" if f == "none" else f"{st[f]:.0f}/") + f"{max(st.values()):.0f}"
            for k, st in by_field[f]
        )
        print(f"  {f:9s} k:true/best LR  {cells}")
    null_rows = calibration_rows if calibration else [("none", k, st) for k, st in by_field["none"]]
    nulls = sorted(max(st.values()) for _f, _k, st in null_rows)
    allowed = math.floor(args.false_rate * len(nulls))  # no-field episodes allowed over it
    threshold = nulls[len(nulls) - 1 - allowed] if allowed < len(nulls) else 0.0
    where = (
        f"set on the {len(nulls)} no-field episodes of seeds from {args.threshold_seed}"
        if calibration else "set on these no-field episodes"
    )  # fmt: skip
    shares, found = [], []
    for f in FIELDS:
        picks = [select(st, threshold, args.margin) for _k, st in by_field[f]]
        hits = sum(pk != "none" for pk in picks) if f == "none" else picks.count(f)
        shares.append(f"{'false fields' if f == 'none' else f} {hits}/{len(picks)}")
        if f != "none":
            found.append(f"{f} {sum(pk != 'none' for pk in picks)}/{len(picks)}")
    print(f"  threshold {threshold:.0f} ({where}): " + ", ".join(shares))
    print("  a field of any family found: " + ", ".join(found))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
