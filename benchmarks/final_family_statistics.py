"""Each episode's last identification, family by family: how far the fields stand from "none".

For the TFDE episodes (P/KF) of an experiment file, on development seeds ``--seed`` (default
940000: no reported grid uses them) with ``--episodes`` initial states per field, it flies each
episode as ``simbridge sweep`` does and keeps the last update that found a model.  It prints,
per field, each episode's likelihood-ratio statistic against "none" of the true family, of the
best plausible field and of the constant field (``true/best-family LR/constant LR``; ``-`` when
that fit is not plausible); then the share ending on the true family (no field: ending on a
field) when that last update's fits are selected again with each ``--margins`` value of
``trajectory.simpler_margin`` (``companion.nav.trajectory.select_family``, the threshold as
configured).  The first margin's line should match the episodes' own families (printed beside
it): the family in use is the last update's selection.

Run: ``python benchmarks/final_family_statistics.py [config/experiments/real-water.yaml]
[--episodes 16] [--seed 940000] [--margins 4,10,20,40,80] [--workers 2]``.  It asserts nothing;
docs/identification.md ("Two more levers") quotes its output.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import replace
from multiprocessing import Pool
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from companion.nav.disturbance import DisturbanceKind  # noqa: E402
from companion.nav.trajectory import TrajectoryEstimate, select_family  # noqa: E402
from companion.nav.updates import InlineExecutor, identify  # noqa: E402
from simbridge.experiments.spec import load_experiment  # noqa: E402
from simbridge.experiments.tasks import EpisodeTask, expand  # noqa: E402
from simbridge.sim.episode import run_episode  # noqa: E402
from simbridge.sim.scenario import episode_streams  # noqa: E402

FIELDS = ("none", "swirl", "hcurrent", "vcurrent", "constant")


def last_estimate(task: EpisodeTask) -> tuple[str, TrajectoryEstimate | None]:
    """The episode's final family and the last update's estimate that found a model."""
    last: list[TrajectoryEstimate] = []

    def keep(snapshot, config):
        update = identify(snapshot, config)
        if update.found and isinstance(update.previous, TrajectoryEstimate):
            last[:] = [update.previous]
        return update

    scenario = task.spec.resolve(episode_streams(task.seed), noise_std=task.noise_std)
    result = run_episode(
        scenario, task.pilot, seed=task.seed, burn_in_steps=task.burn_in_steps,
        burn_in_source=task.burn_in_source, truth=task.truth, executor=InlineExecutor(keep),
        autopilot=scenario.autopilot or "ideal",
    )  # fmt: skip
    return result.summary()["disturbance_detected"] or "none", (last[0] if last else None)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("experiment", nargs="?", default="config/experiments/real-water.yaml")
    p.add_argument("--episodes", type=int, default=16)
    p.add_argument("--seed", type=int, default=940000)
    p.add_argument("--margins", default="4,10,20,40,80")
    p.add_argument("--workers", type=int, default=2)
    args = p.parse_args()
    margins = [float(m) for m in args.margins.split(",")]
    overrides = {
        "seed": args.seed, "episodes": args.episodes, "models": ["TFDE"],
        "observations": [["partial", "kf"]], "plants": None,
    }  # fmt: skip
    experiment = load_experiment(args.experiment, overrides=overrides)
    tasks = [t for t in expand(experiment) if t.model == "TFDE"]
    t0 = time.perf_counter()
    with Pool(args.workers) as pool:
        results = pool.map(last_estimate, tasks, chunksize=1)
    opts = tasks[0].pilot.trajectory
    print(
        f"{args.experiment}: {len(tasks)} TFDE episodes (P/KF), seeds from {args.seed}, "
        f"threshold {opts.threshold:g}; {time.perf_counter() - t0:.0f} s"
    )
    by_field = {f: [(t, r) for t, r in zip(tasks, results, strict=True) if t.disturbance == f]
                for f in FIELDS}  # fmt: skip
    for name, rows in by_field.items():
        cells = []
        for _task, (_family, est) in rows:
            if est is None:
                cells.append("no-model")
                continue
            stats = {f.kind.value: f.statistic for f in est.fits if f.plausible}
            fields = {k: v for k, v in stats.items() if k != DisturbanceKind.NONE.value}
            best = max(fields.items(), key=lambda kv: kv[1]) if fields else ("-", float("nan"))
            true = "-" if name == "none" or name not in fields else f"{fields[name]:.0f}"
            const = fields.get(DisturbanceKind.CONSTANT.value)
            co = "-" if const is None else f"{const:.0f}"
            cells.append(f"{true}/{best[0][:2]}{best[1]:.0f}/{co}")
        print(f"  {name:9s} true/best/constant LR: {' '.join(cells)}")
    for i, margin in enumerate(margins):
        shares = []
        for name, rows in by_field.items():
            hits = 0
            for _task, (_family, est) in rows:
                if est is None:
                    continue
                pick = select_family(list(est.fits), replace(opts, simpler_margin=margin))
                hits += (pick.kind.value != "none") if name == "none" else (pick.kind.value == name)
            shares.append(f"{name} {hits}/{len(rows)}")
        line = f"  simpler_margin {margin:g}: " + "  ".join(shares)
        if i == 0:
            own = []
            for name, rows in by_field.items():
                hits = sum(
                    (fam != "none") if name == "none" else (fam == name) for _t, (fam, _e) in rows
                )
                own.append(f"{name} {hits}/{len(rows)}")
            line += "\n  the episodes' own families:  " + "  ".join(own)
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
