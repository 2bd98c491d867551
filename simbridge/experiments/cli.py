"""``simbridge sweep EXPERIMENT.yaml --out DIR``: the paper's Monte Carlo grid in one command.

Registered by :func:`simbridge.cli.build_parser` through :func:`register`.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable

from companion.argtypes import positive_int

__all__ = ["register", "sweep_main"]


def register(
    sub: argparse._SubParsersAction, handlers: dict[str, Callable[[argparse.Namespace], int]]
) -> None:
    p = sub.add_parser(
        "sweep",
        help="run an experiment grid (paper Section 4) and write tables and figures",
        description=(
            "Run every episode of EXPERIMENT.yaml (the same Pilot and physics as `simbridge "
            "episode`) and write DIR/episodes.csv, summary.json, tables.md and figures/. A grid "
            "with a plant axis (plants:) also prints its identification and cost-gain tables "
            "per plant variant."
        ),
    )
    p.add_argument(
        "experiment", nargs="?", help="experiment file, e.g. config/experiments/paper.yaml"
    )
    p.add_argument(
        "--all",
        metavar="DIR",
        default=None,
        help="run every experiment file DIR/*.yaml into OUT/<file stem>/, all from one code "
        "version (recorded in OUT/regenerate.json)",
    )
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument(
        "--episodes",
        type=positive_int,
        default=None,
        help="initial states per disturbance (default: the file's, 100 in paper.yaml)",
    )
    p.add_argument(
        "--workers",
        type=positive_int,
        default=None,
        help=f"local worker processes (default: number of cores, {os.cpu_count()})",
    )
    p.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="run on a Dask distributed cluster, e.g. tcp://HOST:8786 (needs the 'dask' extra)",
    )
    p.add_argument(
        "--resume", action="store_true", help="skip the episodes already in DIR/episodes.csv"
    )
    p.add_argument("--no-figures", action="store_true", help="skip figures/*.png")
    handlers["sweep"] = sweep_main


def sweep_main(args: argparse.Namespace) -> int:
    from simbridge.errors import ExperimentError
    from simbridge.experiments.spec import load_experiment
    from simbridge.experiments.sweep import run_sweep

    if args.scheduler is not None and args.workers is not None:
        raise ExperimentError("--workers and --scheduler exclude each other (Dask sizes itself)")
    if (args.experiment is None) == (args.all is None):
        raise ExperimentError("sweep: give either EXPERIMENT.yaml or --all DIR (one of them)")

    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    if args.all is not None:
        from simbridge.experiments.regenerate import INDEX_NAME, run_all

        results = run_all(
            args.all,
            args.out,
            episodes=args.episodes,
            resume=args.resume,
            log=log,
            workers=args.workers,
            scheduler=args.scheduler,
            figures=not args.no_figures,
        )
        for r in results:
            print(
                f"sweep {r.experiment.name}: {len(r.rows)} episodes ({r.ran} run now, "
                f"{r.skipped} reused) in {r.wall_s:.1f} s wall -> {r.out_dir}"
            )
        print(f"wrote {args.out}/{INDEX_NAME} (one code fingerprint for all {len(results)} runs)")
        return 0
    experiment = load_experiment(args.experiment)
    if args.episodes is not None:
        experiment = experiment.with_episodes(args.episodes)

    result = run_sweep(
        experiment,
        args.out,
        workers=args.workers,
        scheduler=args.scheduler,
        resume=args.resume,
        figures=not args.no_figures,
        log=log,
    )
    n = len(result.rows)
    per = result.wall_s / result.ran if result.ran else float("nan")
    print(
        f"sweep {experiment.name}: {n} episodes ({result.ran} run now, {result.skipped} resumed) "
        f"in {result.wall_s:.1f} s wall ({per:.3f} s per episode overall; all runs "
        f"{result.total_wall_s:.1f} s)"
    )
    print(
        f"wrote {result.out_dir}/episodes.csv, summary.json, tables.md"
        + ("" if args.no_figures else ", figures/")
    )
    if experiment.plants and result.summary is not None:  # the plant axis's headline tables
        from simbridge.experiments.report import render_plant_section

        print("\n".join(["", *render_plant_section(result.summary)]))
    return 0
