"""Timing of :func:`companion.nav.disturbance.fde_fit` on sliding windows of a simulated trajectory.

For every FDE family a trajectory is simulated with the paper's model (eq. 32-34, dt 0.1 s,
k_f 0.5) under a random disturbance of that family (parameters drawn as in Section 4.1.1) and a
waypoint-following PD controller with random excitation (keeps the vehicle in [-10, 10]^2).
Residuals (eq. 22) are computed with the true (A, B) from (a) the true states (noiseless) and
(b) observations with N(0, 0.1^2) noise on every state component (noisy).  ``fde_fit`` is called
on windows of ``max_samples`` samples sliding by 5 steps, each call warm-started from the
previous estimate; cold starts (no ``previous``) on every 10th window are timed separately.

Run: ``OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 python benchmarks/fde_timing.py [--calls 500]``
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from companion.nav.disturbance import FdeOptions, fde_fit, residual_accel  # noqa: E402
from companion.nav.model import (  # noqa: E402
    FDE_FAMILIES,
    Disturbance,
    DisturbanceKind,
    paper_matrices,
    step_state,
)

DT_S = 0.1
STRIDE = 5


def random_disturbance(kind: DisturbanceKind, rng: np.random.Generator) -> Disturbance:
    k = rng.uniform(0.3, 1.5) * rng.choice([-1.0, 1.0])
    if kind is DisturbanceKind.CONSTANT:
        return Disturbance(kind, (k, rng.uniform(0.0, 2 * np.pi)))
    if kind is DisturbanceKind.SWIRL:
        return Disturbance(kind, (k, rng.normal(0, 3), rng.normal(0, 3)))
    return Disturbance(kind, (k, rng.normal(0, 3), max(rng.normal(5, 1), 1.0)))


def simulate(dist: Disturbance, n_steps: int, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """States ``(n+1, 4)`` and controls ``(n, 2)`` of a waypoint-following run."""
    a, b = paper_matrices(DT_S, 0.5)
    s = np.concatenate([rng.uniform(-8, 8, 2), rng.uniform(-1, 1, 2)])
    states, controls = [s], []
    goal = rng.uniform(-8, 8, 2)
    for n in range(n_steps):
        if n % 100 == 0:
            goal = rng.uniform(-8, 8, 2)
        u = -0.4 * (s[:2] - goal) - 1.0 * s[2:] + rng.normal(0, 0.7, 2)
        u = np.clip(u, -2.0, 2.0)
        s = step_state(a, b, s, u, dist.accel(s[:2]), DT_S)
        states.append(s)
        controls.append(u)
    return np.array(states), np.array(controls)


def run(calls: int, noise_std: float, seed: int, opts: FdeOptions) -> tuple[list, ...]:
    a, b = paper_matrices(DT_S, 0.5)
    warm_ms: list[float] = []
    warm_cpu_ms: list[float] = []
    cold_ms: list[float] = []
    correct = 0
    total = 0
    per_family = max(1, calls // len(FDE_FAMILIES))
    for i, kind in enumerate(FDE_FAMILIES):
        rng = np.random.default_rng(seed + i)
        dist = random_disturbance(kind, rng)
        n_steps = opts.max_samples + STRIDE * per_family + 1
        states, controls = simulate(dist, n_steps, rng)
        obs = states + rng.normal(0.0, noise_std, states.shape) if noise_std > 0 else states
        acc = residual_accel(obs[:-1], controls, obs[1:], a, b, DT_S)
        pos = obs[:-1, :2]
        previous = None
        for j in range(per_family + 1):
            end = opts.max_samples + j * STRIDE
            start = end - opts.max_samples
            t0, c0 = time.perf_counter(), time.process_time()
            est = fde_fit(pos[start:end], acc[start:end], previous=previous, options=opts)
            elapsed = (time.perf_counter() - t0) * 1e3
            (cold_ms if previous is None else warm_ms).append(elapsed)
            if previous is not None:
                warm_cpu_ms.append((time.process_time() - c0) * 1e3)
            if previous is not None and j % 10 == 0:  # also time a cold start on this window
                t0 = time.perf_counter()
                fde_fit(pos[start:end], acc[start:end], options=opts)
                cold_ms.append((time.perf_counter() - t0) * 1e3)
            if previous is not None:
                total += 1
                correct += int(est.found and est.selected.kind is kind)
            previous = est
    return warm_ms, warm_cpu_ms, cold_ms, [correct, total]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=500, help="warm calls per noise level")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--max-samples", type=int, default=300)
    args = parser.parse_args()
    opts = FdeOptions(max_samples=args.max_samples)
    print(
        f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')} "
        f"max_samples={opts.max_samples} max_iter={opts.max_iter} stride={STRIDE}"
    )
    fde_fit(np.zeros((20, 2)) + np.arange(20)[:, None], np.ones((20, 2)))  # import/JIT warm-up
    for label, noise in (("noiseless", 0.0), ("noisy 0.1", 0.1)):
        warm, warm_cpu, cold, (ok, total) = run(args.calls, noise, args.seed, opts)
        w = np.array(warm)
        print(
            f"{label:>10}: warm n={w.size} p50={np.percentile(w, 50):.2f} ms "
            f"p90={np.percentile(w, 90):.2f} ms p99={np.percentile(w, 99):.2f} ms "
            f"max={w.max():.2f} ms (CPU p99={np.percentile(warm_cpu, 99):.2f} ms) | "
            f"cold n={len(cold)} p50={np.percentile(cold, 50):.2f} ms "
            f"max={max(cold):.2f} ms | "
            f"right family {ok}/{total}"
        )


if __name__ == "__main__":
    main()
