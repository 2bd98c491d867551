"""``simbridge sweep``: run every episode of an experiment and write ``DIR/episodes.csv``,
``summary.json``, ``tables.md`` and ``figures/``.

The experiment file is parsed by :mod:`.spec` and expanded into tasks by :mod:`.tasks`; the
episodes run on a backend of :mod:`.backends`.  Every episode is
:func:`simbridge.sim.episode.run_episode` (the code behind ``simbridge episode``); rows are
appended to ``episodes.csv`` as they finish (so an interrupted sweep keeps its work and
``--resume`` skips it), then the file is rewritten in grid order, so its content does not depend
on the number of workers or the backend (except the timing columns,
:data:`simbridge.experiments.tasks.TIMING_COLUMNS`).  ``sweep.json`` keeps the code fingerprint,
so a resume refuses rows made by other code.
"""


from __future__ import annotations

import csv
import hashlib
import json
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.nav.config import StateEstimatorKind
from simbridge.errors import ExperimentError
from simbridge.experiments.backends import (
    run_task_result,
    run_tasks,
)
from simbridge.experiments.progress import (
    Progress,
)
from simbridge.experiments.spec import (
    Experiment,
)
from simbridge.experiments.tasks import (
    EpisodeTask,
    csv_line,
    episode_seed,
    expand,
    grid_order,
    read_rows,
    row_key,
    write_rows,
)

__all__ = [
    "SweepResult",
    "code_files",
    "code_fingerprint",
    "run_sweep",
    "trajectory_results",
]

# --------------------------------------------------------------------------- the sweep


@dataclass
class SweepResult:
    experiment: Experiment
    rows: list[dict[str, Any]]
    ran: int
    skipped: int
    wall_s: float  # this invocation
    total_wall_s: float  # summed over resumed invocations
    out_dir: Path
    summary: dict[str, Any] | None = None  # summary.json's content (None: no report)


#: Source files whose content determines an episode's row (hashed into sweep.json).
#: What an episode's row depends on: the companion, the whole simulation (plants, water,
#: sensors, ArduSub's controllers, profiles, the episode loop) and the row's own making.
_CODE_TREES = ("companion", "simbridge/sim")
_CODE_FILES = ("simbridge/experiments/backends.py", "simbridge/experiments/tasks.py")


def code_files(root: Path | None = None) -> list[Path]:
    """The source files :func:`code_fingerprint` hashes, under ``root`` (default: this
    checkout)."""
    root = root if root is not None else Path(__file__).resolve().parents[2]
    files = [f for tree in _CODE_TREES for f in sorted((root / tree).rglob("*.py"))]
    return files + [root / f for f in _CODE_FILES if (root / f).is_file()]


def code_fingerprint(root: Path | None = None) -> str:
    """Hash of :func:`code_files` (paths and contents): a resumed sweep must run the same code
    as the rows it keeps, and ``sweep --all`` records the one code version of its pages.
    (Before 2026-12-21 it hashed three simulation modules only, so a change of the BlueROV2
    plant, the water, the sensors or ArduSub's controllers kept the fingerprint.)"""
    root = root if root is not None else Path(__file__).resolve().parents[2]
    h = hashlib.sha256()
    for f in code_files(root):
        h.update(f.relative_to(root).as_posix().encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def make_out_dir(out: Path) -> None:
    """``--out``: the folder, made if need be; an ExperimentError naming it when it cannot be
    (a file of that name, no permission)."""
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        what = "is a file, not a folder" if out.is_file() else f"cannot be made: {exc.strerror}"
        raise ExperimentError(f"--out {out}: {what}") from None


def _state_path(out_dir: Path) -> Path:
    return out_dir / "sweep.json"


def run_sweep(
    experiment: Experiment,
    out_dir: str | Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    resume: bool = False,
    progress: Progress | None = None,
    report: bool = True,
    figures: bool = True,
    log: Callable[[str], None] | None = None,
) -> SweepResult:
    """Run (or resume) the grid into ``out_dir`` and write the report there."""
    import simbridge.sim.episode  # noqa: F401  (the parent runs the figure episodes: load the
    # companion now, with the same sources as the workers, not at the end)

    out = Path(out_dir)
    workers = workers if workers is not None else (os.cpu_count() or 1)
    if workers < 1:
        raise ExperimentError(f"--workers: expected an integer >= 1, got {workers}")
    make_out_dir(out)
    csv_path = out / "episodes.csv"
    state_path = _state_path(out)
    fingerprint = experiment.fingerprint()
    code = code_fingerprint()
    previous_runs: list[dict[str, Any]] = []
    existing: list[dict[str, Any]] = []
    if csv_path.exists():
        if not resume:
            raise ExperimentError(
                f"{csv_path} exists: pass --resume to continue it, or choose another --out"
            )
        if state_path.exists():
            state = json.loads(state_path.read_text(encoding="utf-8"))
            if state.get("fingerprint") != fingerprint:
                raise ExperimentError(
                    f"{out}: holds a sweep of different settings (fingerprint "
                    f"{state.get('fingerprint')} != {fingerprint}); choose another --out"
                )
            if state.get("code") not in (None, code):
                raise ExperimentError(
                    f"{out}: its episodes were run by other code (companion/simbridge sources "
                    f"changed: {state.get('code')} != {code}); choose another --out"
                )
            previous_runs = list(state.get("runs", []))
        existing = read_rows(csv_path)
    tasks = expand(experiment)
    wanted = {t.key for t in tasks}
    done_keys = {row_key(r) for r in existing}
    todo = [t for t in tasks if t.key not in done_keys]
    keep = [r for r in existing if row_key(r) in wanted]
    extra = [r for r in existing if row_key(r) not in wanted]  # e.g. more initial states before

    axis = bool(experiment.plants)
    # rewrite cleanly (drops a truncated last line), then append as episodes finish
    write_rows(csv_path, existing, plant=axis)
    backend = f"dask {scheduler}" if scheduler else f"local x{workers}"
    if log:
        log(
            f"sweep {experiment.name}: {len(tasks)} episodes ("
            + (f"{len(experiment.plants)} plant variants x " if axis else "")
            + f"{experiment.episodes} initial states x "
            f"{len(experiment.disturbances)} disturbances x {len(experiment.observations)} "
            f"observation settings x {len(experiment.models)} models), {len(tasks) - len(todo)} "
            f"already done, {len(todo)} to run on {backend}"
        )
    progress = progress or Progress(len(todo))
    new_rows: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    _write_state(state_path, experiment, fingerprint, code, previous_runs, None)
    with csv_path.open("a", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh, lineterminator="\n")

        def on_row(row: dict[str, Any]) -> None:
            writer.writerow(csv_line(row, plant=axis))
            fh.flush()
            new_rows.append(row)
            progress.update()

        try:
            run_tasks(todo, on_row, workers=workers, scheduler=scheduler)
        finally:
            progress.close()
            wall = time.perf_counter() - t0
            run_info = {
                "started_unix": time.time() - wall,
                "wall_s": wall,
                "episodes_run": len(new_rows),
                "backend": backend,
                "complete": len(new_rows) == len(todo),
            }
            _write_state(state_path, experiment, fingerprint, code, previous_runs, run_info)
    rows = sorted(keep + new_rows, key=grid_order(experiment))
    write_rows(csv_path, rows + sorted(extra, key=grid_order(experiment)), plant=axis)
    total_wall = sum(r["wall_s"] for r in previous_runs) + wall
    result = SweepResult(
        experiment, rows, len(new_rows), len(tasks) - len(todo), wall, total_wall, out
    )
    if report:
        from simbridge.experiments import report as report_mod

        trajectories = None
        if figures and axis:
            trajectories = {
                name: trajectory_results(experiment.variant(name))
                for name in experiment.plant_names
            }
        elif figures:
            trajectories = trajectory_results(experiment)
        result.summary = report_mod.write_report(
            experiment,
            rows,
            out,
            wall_s=total_wall,
            runs=[*previous_runs, run_info],
            trajectories=trajectories,
            figures=figures,
        )
    return result


def _write_state(
    path: Path,
    experiment: Experiment,
    fingerprint: str,
    code: str,
    previous: list[dict[str, Any]],
    current: dict[str, Any] | None,
) -> None:
    runs = [*previous, current] if current is not None else previous
    state = {
        "fingerprint": fingerprint,
        "code": code,
        "experiment": experiment.resolved(),
        "runs": runs,
    }
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(state, indent=1, default=str), encoding="utf-8")
    os.replace(tmp, path)


def trajectory_results(
    experiment: Experiment, *, models: Sequence[str] = ("TCDE", "TFDE")
) -> dict[str, dict[str, Any]]:
    """For each disturbance, the full results (trajectories) of ``models`` on the figure's
    initial state, re-run deterministically with the same seed as the grid (paper Figure 2:
    partial observation with a KF when the grid has it).  One plant: a grid with a plant axis
    gives each :meth:`Experiment.variant` its own."""
    setting = next(
        (
            o
            for o in experiment.observations
            if (o.observation, o.state_estimator) == ("partial", StateEstimatorKind.KF)
        ),
        experiment.observations[-1],
    )
    labels = [m.value for m in experiment.models]
    available = [m for m in models if m in labels]
    if not available:
        available = [experiment.models[-1].value]
    out: dict[str, dict[str, Any]] = {}
    from simbridge.sim.scenario import episode_streams

    for dist in experiment.disturbances:
        spec = experiment.scenario_spec(dist, setting.observation)
        index = experiment.figure_index
        if index is None:  # like the paper's Figure 2: a start well away from the target
            index = 0
            for i in range(experiment.episodes):
                s0 = spec.resolve(episode_streams(episode_seed(experiment.seed, dist, i)))
                if (
                    math.hypot(*s0.initial_state[:2])
                    >= 0.8 * experiment.distributions.position_range
                ):
                    index = i
                    break
        seed = episode_seed(experiment.seed, dist, index)
        out[dist] = {"setting": setting.label, "index": index, "models": {}}
        for m in available:
            task = EpisodeTask(
                experiment=experiment.name,
                disturbance=dist,
                index=index,
                obs=setting.obs,
                state=setting.state,
                model=m,
                seed=seed,
                noise_std=spec.noise_std or 0.0,
                burn_in_steps=experiment.burn_in_steps,
                spec=spec,
                pilot=experiment.pilot_for(experiment.model(m), setting),
                burn_in_source=experiment.burn_in_source,
                truth=experiment.truth_for(experiment.model(m)),
            )
            out[dist]["models"][m] = run_task_result(task)
    return out
