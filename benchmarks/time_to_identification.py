"""Time to identification: how many steps of data the companion needs before the field family
it uses is the true one and stays so, per field family and observation noise.

Every episode is ``simbridge.sim.episode.run_episode`` with the companion's defaults (model
TFDE, the trajectory identification, KF on partial observation), on the paper's distributions
(``config/experiments/ours.yaml``) and its seeds (``episode_seed``), at each noise level of
``--noise``.  An episode counts as identified at step n when the family in use from step n to
its end is the true one (``EpisodeResult.identified_step``); never identified episodes count at
infinity.  Prints, per family and noise, the share identified by the end and the median and p90
steps of those identified, and writes the cumulative curves to ``--figure`` (matplotlib).

Run: ``python benchmarks/time_to_identification.py [--episodes 40] [--noise 0.05,0.1,0.2]
[--figure docs/figures/identification/time_to_identification.png]``.  It asserts nothing.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

FAMILIES = ("swirl", "hcurrent", "vcurrent", "constant")


def one(task: tuple[str, int, float]) -> tuple[str, float, int | None, int]:
    """(family, noise, identified_step or None, steps) of one TFDE episode of ours.yaml."""
    from companion.nav.config import StateEstimatorKind
    from simbridge.experiments.spec import ObservationSetting, load_experiment
    from simbridge.experiments.tasks import episode_seed
    from simbridge.sim.episode import run_episode
    from simbridge.sim.scenario import episode_streams

    family, index, noise = task
    exp = load_experiment(ROOT / "config" / "experiments" / "ours.yaml")
    seed = episode_seed(exp.seed, family, index)
    spec = exp.scenario_spec(family, "partial")
    scenario = spec.resolve(episode_streams(seed), noise_std=noise)
    setting = ObservationSetting("partial", StateEstimatorKind.KF)
    result = run_episode(scenario, exp.pilot_for(exp.model("TFDE"), setting), seed=seed)
    return family, noise, result.identified_step, result.steps


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=40, help="initial states per family")
    p.add_argument("--noise", default="0.05,0.1,0.2")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    p.add_argument("--figure", default=None, help="PNG of the cumulative curves")
    args = p.parse_args()
    noises = [float(v) for v in args.noise.split(",")]
    tasks = [(f, i, s) for s in noises for f in FAMILIES for i in range(args.episodes)]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        results = list(pool.map(one, tasks, chunksize=4))
    print(
        f"time to identification: {len(results)} TFDE episodes (companion defaults, partial "
        f"observation, KF), {args.episodes} initial states per family, in "
        f"{time.perf_counter() - t0:.0f} s"
    )
    print(f"{'noise':>6} {'family':>9} {'identified':>10} {'median steps':>12} {'p90 steps':>9}")
    curves: dict[tuple[str, float], np.ndarray] = {}
    for noise in noises:
        for family in FAMILIES:
            steps = [r[2] for r in results if r[0] == family and r[1] == noise]
            found = np.array([s for s in steps if s is not None], dtype=float)
            curves[(family, noise)] = np.sort(found)
            share = len(found) / len(steps)
            med = f"{np.median(found):.0f}" if found.size else "—"
            p90 = f"{np.percentile(found, 90):.0f}" if found.size else "—"
            print(f"{noise:6.2f} {family:>9} {share:10.2f} {med:>12} {p90:>9}")
    if args.figure:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, len(FAMILIES), figsize=(4 * len(FAMILIES), 3.4), sharey=True)
        for ax, family in zip(axes, FAMILIES, strict=True):
            for noise in noises:
                found = curves[(family, noise)]
                x = np.r_[0.0, found, 200.0]
                y = np.r_[0.0, np.arange(1, found.size + 1), found.size] / args.episodes
                ax.step(x, y, where="post", label=f"noise {noise:g}")
            ax.set(title=family, xlabel="steps of data", xlim=(0, 200), ylim=(0, 1))
            ax.grid(alpha=0.3)
        axes[0].set_ylabel("share identified (and staying so)")
        axes[0].legend(loc="upper left", fontsize=8)
        fig.suptitle("Time to identification, TFDE with the companion's defaults", fontsize=10)
        fig.tight_layout()
        out = Path(args.figure)
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, dpi=110)
        print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
