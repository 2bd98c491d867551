"""``simbridge sweep --all DIR --out OUT``: every experiment file of DIR, one code version.

Each ``DIR/*.yaml`` runs into ``OUT/<file stem>/`` exactly as ``simbridge sweep FILE --out
OUT/<stem>`` would (same flags), in file-name order.  ``OUT/regenerate.json`` records the ONE
code fingerprint (:func:`simbridge.experiments.sweep.code_fingerprint`) all of them were run
with, and per experiment its directory, episodes and wall time; the sources are hashed again at
the end, and a change in between (someone edited the code during the run) is an error, since
the runs would no longer come from one version.

Experiments whose per-episode settings are identical (``Experiment.fingerprint``, e.g.
``paper.yaml`` and ``paper-ours.yaml``) share their common episodes: the later one starts from
the earlier one's rows of its own grid (as ``--resume`` would) instead of re-running them.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from simbridge.errors import ExperimentError
from simbridge.experiments.spec import Experiment, load_experiment
from simbridge.experiments.sweep import SweepResult, code_fingerprint, make_out_dir, run_sweep
from simbridge.experiments.tasks import expand, read_rows, row_key, write_rows

__all__ = ["INDEX_NAME", "experiment_files", "run_all"]

INDEX_NAME = "regenerate.json"


def experiment_files(directory: str | Path) -> list[Path]:
    """The experiment files of ``directory`` (``*.yaml``), in name order."""
    d = Path(directory)
    if not d.is_dir():
        raise ExperimentError(f"--all: {d} is not a directory")
    files = sorted(p for p in d.glob("*.yaml") if p.is_file())
    if not files:
        raise ExperimentError(f"--all: no experiment files (*.yaml) in {d}")
    return files


def _seed_from(source: Path, target: Path, experiment: Experiment) -> int:
    """Copy into ``target`` the rows of ``source``'s sweep that belong to ``experiment``'s grid
    (same per-episode settings), with its sweep.json; returns how many rows."""
    wanted = {t.key for t in expand(experiment)}
    rows = [r for r in read_rows(source / "episodes.csv") if row_key(r) in wanted]
    target.mkdir(parents=True, exist_ok=True)
    write_rows(target / "episodes.csv", rows, plant=bool(experiment.plants))
    state = json.loads((source / "sweep.json").read_text(encoding="utf-8"))
    state["runs"] = []  # this directory's own runs start now
    (target / "sweep.json").write_text(json.dumps(state, indent=1, default=str), encoding="utf-8")
    return len(rows)


def run_all(
    directory: str | Path,
    out_dir: str | Path,
    *,
    episodes: int | None = None,
    resume: bool = False,
    log: Callable[[str], None] | None = None,
    **sweep_kwargs: Any,
) -> list[SweepResult]:
    """Run every experiment file of ``directory`` into ``out_dir/<stem>`` (module docstring)."""
    files = experiment_files(directory)
    experiments = []
    for f in files:  # validate them all before running any
        exp = load_experiment(f)
        experiments.append(exp.with_episodes(episodes) if episodes is not None else exp)
    out = Path(out_dir)
    make_out_dir(out)
    index_path = out / INDEX_NAME
    code = code_fingerprint()
    if index_path.exists() and resume:
        previous = json.loads(index_path.read_text(encoding="utf-8"))
        if previous.get("code") != code:
            raise ExperimentError(
                f"{out}: its runs were made by other code ({previous.get('code')} != {code}); "
                "choose another --out"
            )
    t0 = time.perf_counter()
    index: dict[str, Any] = {
        "code": code,
        "directory": str(directory),
        "episodes_override": episodes,
        "started_unix": time.time(),
        "complete": False,
        "experiments": [],
    }
    done: dict[str, Path] = {}  # Experiment.fingerprint() -> its output directory
    results = []
    for f, exp in zip(files, experiments, strict=True):
        target = out / f.stem
        shared = done.get(exp.fingerprint())
        seeded = 0
        run_resume = resume
        if shared is not None and not (target / "episodes.csv").exists():
            seeded = _seed_from(shared, target, exp)
            run_resume = True
        if log:
            log(
                f"--all: {f.name} -> {target}"
                + (f" (starting from {seeded} episodes of {shared})" if seeded else "")
            )
        result = run_sweep(exp, target, resume=run_resume, log=log, **sweep_kwargs)
        results.append(result)
        done.setdefault(exp.fingerprint(), target)
        index["experiments"].append(
            {
                "file": str(f),
                "name": exp.name,
                "out": str(target),
                "episodes": len(result.rows),
                "ran": result.ran,
                "reused": result.skipped,
                "wall_s": result.wall_s,
            }
        )
        _write_index(index_path, index)
    if code_fingerprint() != code:
        raise ExperimentError(
            "--all: the companion/simulation sources changed during the run; the runs are not "
            "from one code version (see OUT/*/sweep.json)"
        )
    index["complete"] = True
    index["wall_s"] = time.perf_counter() - t0
    _write_index(index_path, index)
    return results


def _write_index(path: Path, index: dict[str, Any]) -> None:
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(index, indent=1), encoding="utf-8")
    os.replace(tmp, path)
