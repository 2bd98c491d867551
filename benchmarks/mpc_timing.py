"""Timing of :meth:`companion.nav.mpc.MpcController.solve` against reference QP solvers.

Closed-loop episodes with the paper's model (eq. 32-34, dt 0.1 s, k_f 0.5): initial states uniform
in [-10, 10]^2 x [-2, 2]^2, the truth disturbed by a constant current (|d| uniform in
[0, 0.6] m/s^2, random direction) the MPC does not know (the paper's K variant), so the vehicle
works against it and sometimes leaves the state box.  Every visited state is solved by the
controller (PIQP, sparse stage-ordered form) and its exported condensed QP (``export_qp``) by:

* DAQP (every state), also the accuracy reference for ``u_0``;
* PIQP ``DenseSolver`` on the same condensed QP (every state; set up once, ``c`` / ``h_u``
  updated), the formulation the module did not choose;
* scipy SLSQP, the paper's tool (every ``--slsqp-every``-th state: it is slow), on the same soft
  QP and on the paper's hard QP of eq. 15 (``hard_state_box=True``: u only, smaller; skipped where
  infeasible) in four set-ups: as in ``solve_slsqp`` (scaled objective, ftol 1e-7), scipy's
  defaults unscaled (probably the paper's use), ftol 1e-10, and with the Cholesky change of
  variables (``precondition=True``, a best case that makes SLSQP a QP solver); plus DAQP on the
  hard QP.

"ours" is ``MpcResult.solve_time_s`` (PIQP update + solve); "ours, call" the wall time of the whole
``solve()`` call (vector assembly, checks, result).  Speedups are ratios of medians over the same
subsample of states.

Run: ``python benchmarks/mpc_timing.py [--episodes 20 --steps 100 --slsqp-every 10]`` (sets
``OPENBLAS_NUM_THREADS=OMP_NUM_THREADS=1`` itself unless already set).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import piqp  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from companion.nav.model import Disturbance, DisturbanceKind, paper_matrices, step_state  # noqa: E402
from companion.nav.mpc import DenseQP, MpcController, MpcSettings  # noqa: E402
from simbridge.qp_baselines import (  # noqa: E402
    BaselineError,
    solve_daqp,
    solve_slsqp,
)

DT_S = 0.1
#: A tighter SLSQP stopping tolerance, to see what accuracy costs it on the hard QP.
TIGHT_FTOL = 1e-10


def closed_loop(
    ctrl: MpcController, episodes: int, steps: int, seed: int
) -> tuple[list[float], list[float], list[np.ndarray], list[DenseQP], int]:
    """Run the episodes; return solve times, call times, u0s, exported QPs and fallbacks."""
    a, b = paper_matrices(DT_S, 0.5)
    rng = np.random.default_rng(seed)
    solve_s: list[float] = []
    call_s: list[float] = []
    u0s: list[np.ndarray] = []
    qps: list[DenseQP] = []
    fallbacks = 0
    for _ in range(episodes):
        s = np.concatenate([rng.uniform(-10, 10, 2), rng.uniform(-2, 2, 2)])
        dist = Disturbance(
            DisturbanceKind.CONSTANT, (rng.uniform(0.0, 0.6), rng.uniform(0.0, 2 * np.pi))
        )
        ctrl.reset()
        for _ in range(steps):
            t0 = time.perf_counter()
            res = ctrl.solve(s)
            call_s.append(time.perf_counter() - t0)
            solve_s.append(res.solve_time_s)
            fallbacks += not res.found
            u0s.append(res.u0)
            qps.append(ctrl.export_qp())
            s = step_state(a, b, s, res.u0, dist.accel(s[:2]), DT_S)
    return solve_s, call_s, u0s, qps, fallbacks


def timed(fn, *args, **kwargs) -> tuple[float, object]:
    t0 = time.perf_counter()
    out = fn(*args, **kwargs)
    return time.perf_counter() - t0, out


def dense_piqp_times(qps: list[DenseQP], st: MpcSettings) -> tuple[list[float], list[np.ndarray]]:
    """PIQP DenseSolver on the condensed QPs: set up once, then only c and h_u change."""
    solver = piqp.DenseSolver()
    s = solver.settings
    s.max_iter = st.max_iter
    s.eps_abs, s.eps_rel = st.eps_abs, st.eps_rel
    s.eps_duality_gap_abs, s.eps_duality_gap_rel = st.eps_duality_gap_abs, st.eps_duality_gap_rel
    q0 = qps[0]
    p = np.asfortranarray(q0.P)
    g = np.asfortranarray(q0.G)
    solver.setup(p, np.array(q0.c), None, None, g, np.array(q0.h_l), np.array(q0.h_u),
                 np.array(q0.x_l), np.array(q0.x_u))  # fmt: skip
    times, u0s = [], []
    for qp in qps:
        assert np.array_equal(qp.P, q0.P) and np.array_equal(qp.G, q0.G)  # same model
        c, h_u = np.array(qp.c), np.array(qp.h_u)
        t0 = time.perf_counter()
        solver.update(c=c, h_u=h_u)
        status = solver.solve()
        times.append(time.perf_counter() - t0)
        u0s.append(np.array(solver.result.x[:2]) if status == piqp.PIQP_SOLVED else None)
    return times, u0s


def pct(xs: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(xs) * 1e6, q))


def row(name: str, xs: list[float], extra: str = "") -> None:
    if not xs:
        print(f"  {name:<40s} {0:>6d} {'-':>10s} {'-':>10s}  {extra}")
        return
    print(f"  {name:<40s} {len(xs):>6d} {pct(xs, 50):>10.0f} {pct(xs, 99):>10.0f}  {extra}")


def acc(errs: list[float], failed: int, ref: str) -> str:
    """Accuracy of u_0 against ``ref``: median, max, count above 1e-3, failures."""
    if not errs:
        return f"failed {failed}"
    e = np.asarray(errs)
    return (
        f"|u0 - {ref}| p50 {np.median(e):.1e} max {e.max():.1e}, "
        f">1e-3: {int(np.sum(e > 1e-3))}, failed {failed}"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--slsqp-every", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    print(
        f"OPENBLAS_NUM_THREADS={os.environ['OPENBLAS_NUM_THREADS']} "
        f"OMP_NUM_THREADS={os.environ['OMP_NUM_THREADS']}  piqp {piqp.__version__}"
    )
    st = MpcSettings()
    ctrl = MpcController(st)
    a, b = paper_matrices(DT_S, 0.5)
    ctrl.set_model(a, b)
    warm = np.random.default_rng(args.seed + 1)
    for _ in range(50):  # warm caches and the allocator; not measured
        ctrl.solve(np.concatenate([warm.uniform(-10, 10, 2), warm.uniform(-2, 2, 2)]))

    solve_s, call_s, u0s, qps, fallbacks = closed_loop(ctrl, args.episodes, args.steps, args.seed)
    n = len(qps)

    daqp_s, err_ours = [], []
    for qp, u0 in zip(qps, u0s, strict=True):
        t, z = timed(solve_daqp, qp)
        daqp_s.append(t)
        err_ours.append(float(np.max(np.abs(qp.u0(z) - u0))))

    dense_s, dense_u0 = dense_piqp_times(qps, st)
    dense_err = [
        float(np.max(np.abs(d - u))) for d, u in zip(dense_u0, u0s, strict=True) if d is not None
    ]

    sub = list(range(0, n, max(1, args.slsqp_every)))
    slsqp_s, slsqp_err, slsqp_fail = [], [], 0
    hard_slsqp_s, hard_daqp_s, hard_err, hard_fail, hard_infeasible = [], [], [], 0, 0
    pre_s, pre_err, pre_fail = [], [], 0
    tight_s, tight_err, tight_fail = [], [], 0
    naive_s, naive_err, naive_fail = [], [], 0
    for i in sub:
        qp = qps[i]
        try:
            t, z = timed(solve_slsqp, qp)
            slsqp_s.append(t)
            slsqp_err.append(float(np.max(np.abs(qp.u0(z) - u0s[i]))))
        except BaselineError:
            slsqp_fail += 1
        qh = ctrl.export_qp(qp.state0, offset=qp.offset, hard_state_box=True)
        try:
            t, zh = timed(solve_daqp, qh)
        except BaselineError:
            hard_infeasible += 1
            continue
        hard_daqp_s.append(t)
        try:
            t, z = timed(solve_slsqp, qh)
            hard_slsqp_s.append(t)
            hard_err.append(float(np.max(np.abs(qh.u0(z) - qh.u0(zh)))))
        except BaselineError:
            hard_fail += 1
        try:  # scipy's defaults, unscaled objective: probably how the paper used it
            t, z = timed(solve_slsqp, qh, ftol=1e-6, objective_scale=1.0)
            naive_s.append(t)
            naive_err.append(float(np.max(np.abs(qh.u0(z) - qh.u0(zh)))))
        except BaselineError:
            naive_fail += 1
        try:
            t, z = timed(solve_slsqp, qh, ftol=TIGHT_FTOL)
            tight_s.append(t)
            tight_err.append(float(np.max(np.abs(qh.u0(z) - qh.u0(zh)))))
        except BaselineError:
            tight_fail += 1
        try:
            t, z = timed(solve_slsqp, qh, precondition=True)
            pre_s.append(t)
            pre_err.append(float(np.max(np.abs(qh.u0(z) - qh.u0(zh)))))
        except BaselineError:
            pre_fail += 1

    ours_sub = [solve_s[i] for i in sub]
    print(
        f"\n{args.episodes} closed-loop episodes x {args.steps} steps = {n} states "
        f"(MPC fallbacks: {fallbacks}); SLSQP on every {args.slsqp_every}-th ({len(sub)} states)"
    )
    print(f"  {'solver':<40s} {'n':>6s} {'p50 us':>10s} {'p99 us':>10s}  accuracy / notes")
    row("ours: PIQP sparse, update+solve", solve_s, acc(err_ours, 0, "DAQP"))
    row("ours: whole solve() call", call_s)
    row("ours, SLSQP subsample", ours_sub)
    row("DAQP, same soft QP", daqp_s)
    row("PIQP dense condensed, same soft QP", dense_s, acc(dense_err, n - len(dense_err), "ours"))
    row("SLSQP, same soft QP", slsqp_s, acc(slsqp_err, slsqp_fail, "ours"))
    row("DAQP, paper's hard QP (eq. 15)", hard_daqp_s, f"infeasible: {hard_infeasible}")
    row("SLSQP, paper's hard QP (eq. 15)", hard_slsqp_s, acc(hard_err, hard_fail, "DAQP"))
    row("SLSQP, hard QP, scipy defaults, unscaled", naive_s, acc(naive_err, naive_fail, "DAQP"))
    row(f"SLSQP, hard QP, ftol {TIGHT_FTOL:g}", tight_s, acc(tight_err, tight_fail, "DAQP"))
    row("SLSQP, hard QP, Cholesky-preconditioned", pre_s, acc(pre_err, pre_fail, "DAQP"))

    med_ours = float(np.median(ours_sub))
    speed_soft = float(np.median(slsqp_s)) / med_ours
    print(f"\nspeedup vs SLSQP, same soft QP (median/median): {speed_soft:.0f}x")
    if hard_slsqp_s:
        speed_hard = float(np.median(hard_slsqp_s)) / med_ours
        print(f"speedup vs SLSQP on the paper's smaller hard QP: {speed_hard:.0f}x")
    if naive_s:
        speed_naive = float(np.median(naive_s)) / med_ours
        print(f"speedup vs SLSQP on the hard QP with scipy defaults: {speed_naive:.0f}x")
    if tight_s:
        speed_tight = float(np.median(tight_s)) / med_ours
        print(f"speedup vs SLSQP on the hard QP at ftol {TIGHT_FTOL:g}: {speed_tight:.0f}x")
    if pre_s:
        speed_pre = float(np.median(pre_s)) / med_ours
        print(f"speedup vs preconditioned SLSQP on the hard QP (best case): {speed_pre:.0f}x")
    print(f"speedup vs DAQP, same soft QP: {np.median(daqp_s) / np.median(solve_s):.1f}x")
    p50 = pct(solve_s, 50)
    ok_time = p50 <= 500.0
    ok_speed = speed_soft >= 30.0
    print(f"\ntarget median <= 500 us: {'PASS' if ok_time else 'FAIL'} ({p50:.0f} us)")
    print(f"target >= 30x SLSQP (same QP): {'PASS' if ok_speed else 'FAIL'} ({speed_soft:.0f}x)")
    if hard_slsqp_s:
        verdict = "PASS" if speed_hard >= 30.0 else "FAIL"
        print(f"target >= 30x SLSQP (paper's hard QP, eq. 15): {verdict} ({speed_hard:.0f}x)")
    return 0 if ok_time and ok_speed else 1


if __name__ == "__main__":
    raise SystemExit(main())
