"""The grid of a sweep: one :class:`EpisodeTask` per (plant variant, disturbance, initial state,
observation, model) with common-random-number seeds, and the ``episodes.csv`` rows it produces
(columns, formatting, reading back for ``--resume``).

A grid with a plant axis (``plants:``) writes one more column, ``plant`` (the variant's name),
before :data:`COLUMNS`; a grid without one writes exactly :data:`COLUMNS`, and its rows carry
``plant`` None."""


from __future__ import annotations

import csv
import dataclasses
import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.nav.config import PilotConfig
from simbridge.errors import ExperimentError
from simbridge.experiments.spec import (
    DISTURBANCE_CODES,
    SEED_STRIDE,
    Experiment,
)
from simbridge.sim.scenario import ScenarioSpec
from simbridge.sim.truth import NO_TRUTH, TruthAccess

__all__ = [
    "csv_line",
    "episode_seed",
    "EpisodeTask",
    "expand",
    "grid_order",
    "COLUMNS",
    "COLUMN_NAMES",
    "PLANT_COLUMN",
    "TIMING_COLUMNS",
    "row_from_summary",
    "write_rows",
    "read_rows",
    "row_key",
]

# --------------------------------------------------------------------------- grid


def episode_seed(experiment_seed: int, disturbance: str, index: int) -> int:
    """The common-random-numbers seed of (disturbance, initial-state index)."""
    return experiment_seed + SEED_STRIDE * DISTURBANCE_CODES[disturbance] + index


@dataclass(frozen=True)
class EpisodeTask:
    """One cell of the grid, self-contained (picklable for process pools and Dask)."""

    experiment: str
    disturbance: str
    index: int
    obs: str
    state: str
    model: str
    seed: int
    noise_std: float
    burn_in_steps: int
    spec: ScenarioSpec
    pilot: PilotConfig
    burn_in_source: str = "pilot"
    truth: TruthAccess = NO_TRUTH
    plant: str | None = None  # the plant variant's name (None: a grid without a plant axis)

    @property
    def key(self) -> tuple[str, int, str, str, str, str | None]:
        return (self.disturbance, self.index, self.obs, self.state, self.model, self.plant)


def expand(experiment: Experiment) -> list[EpisodeTask]:
    """Every episode of the grid in a fixed order (plant variant, disturbance, obs setting,
    index, model).  Every plant variant runs the same seeds."""
    if experiment.plants:
        return [
            dataclasses.replace(task, plant=name)
            for name in experiment.plant_names
            for task in expand(experiment.variant(name))
        ]
    tasks = []
    for dist in experiment.disturbances:
        for setting in experiment.observations:
            spec = experiment.scenario_spec(dist, setting.observation)
            for index in range(experiment.episodes):
                seed = episode_seed(experiment.seed, dist, index)
                for model in experiment.models:
                    tasks.append(
                        EpisodeTask(
                            experiment=experiment.name,
                            disturbance=dist,
                            index=index,
                            obs=setting.obs,
                            state=setting.state,
                            model=model.value,
                            seed=seed,
                            noise_std=spec.noise_std or 0.0,
                            burn_in_steps=experiment.burn_in_steps,
                            spec=spec,
                            pilot=experiment.pilot_for(model, setting),
                            burn_in_source=experiment.burn_in_source,
                            truth=experiment.truth_for(model),
                        )
                    )
    return tasks


def grid_order(experiment: Experiment) -> Callable[[dict[str, Any]], tuple]:
    """Sort key putting rows in :func:`expand`'s order."""
    dists = {d: i for i, d in enumerate(experiment.disturbances)}
    obs = {(o.obs, o.state): i for i, o in enumerate(experiment.observations)}
    models = {m.value: i for i, m in enumerate(experiment.models)}
    plants = {name: i for i, name in enumerate(experiment.plant_names)}

    def key(row: dict[str, Any]) -> tuple:
        return (
            plants.get(row.get("plant"), 99),
            dists.get(row["disturbance"], 99),
            obs.get((row["obs"], row["state"]), 99),
            int(row["index"]),
            models.get(row["model"], 99),
        )

    return key


# --------------------------------------------------------------------------- rows

_PARAM_COLUMNS = ("k", "alpha", "x0", "y0", "width")

#: (name, type) of every episodes.csv column, in order.  Types: str, int, float, bool, and
#: ``float?`` / ``str?`` for optional values (empty cell).
COLUMNS: tuple[tuple[str, str], ...] = (
    ("disturbance", "str"),
    ("index", "int"),
    ("obs", "str"),
    ("state", "str"),
    ("model", "str"),
    ("seed", "int"),
    ("noise_std", "float"),
    ("burn_in_steps", "int"),
    ("init_x", "float"),
    ("init_y", "float"),
    ("init_vx", "float"),
    ("init_vy", "float"),
    *((f"true_{p}", "float?") for p in _PARAM_COLUMNS),
    ("reached", "bool"),
    ("failed", "bool"),
    ("steps", "int"),
    ("cost", "float"),
    ("mpc_cost", "float?"),
    ("model_error", "float?"),
    ("detected", "str?"),
    *((f"det_{p}", "float?") for p in _PARAM_COLUMNS),
    ("identified_step", "int?"),
    ("mpc_steps", "int?"),
    ("velocity_violation_steps", "int?"),
    ("position_violation_steps", "int?"),
    ("max_position_excess", "float?"),
    ("box_violation_steps", "int"),
    ("max_box_excess", "float"),
    ("mpc_box_violation_steps", "int?"),
    ("mpc_max_box_excess", "float?"),
    ("fallbacks", "int"),
    ("wall_s", "float"),
    ("deadline_misses", "int"),
    ("mpc_p50_us", "float?"),
    ("mpc_p99_us", "float?"),
    ("mpc_max_us", "float?"),
    ("step_p50_us", "float?"),
    ("step_p99_us", "float?"),
    ("step_max_us", "float?"),
)
COLUMN_NAMES = tuple(name for name, _ in COLUMNS)
#: The first column of a grid with a plant axis: the plant variant's name.
PLANT_COLUMN = ("plant", "str")
#: Columns that measure time and so differ between runs of the same episode.
TIMING_COLUMNS = (
    "wall_s",
    "deadline_misses",
    "mpc_p50_us",
    "mpc_p99_us",
    "mpc_max_us",
    "step_p50_us",
    "step_p99_us",
    "step_max_us",
)


def row_from_summary(task: EpisodeTask, summary: dict[str, Any]) -> dict[str, Any]:
    """The episodes.csv row of a finished task from ``EpisodeResult.summary()``."""
    init = summary["initial_state"]
    true_params = summary["true_params"] or {}
    det_params = summary["disturbance_params"] or {}
    row: dict[str, Any] = {
        "plant": task.plant,
        "disturbance": task.disturbance,
        "index": task.index,
        "obs": task.obs,
        "state": task.state,
        "model": task.model,
        "seed": task.seed,
        "noise_std": float(summary["observation_noise_std"]),
        "burn_in_steps": task.burn_in_steps,
        "init_x": init[0],
        "init_y": init[1],
        "init_vx": init[2],
        "init_vy": init[3],
        **{f"true_{p}": true_params.get(p) for p in _PARAM_COLUMNS},
        "reached": bool(summary["reached"]),
        "failed": bool(summary["failed"]),
        "steps": int(summary["steps"]),
        "cost": float(summary["cost"]),
        "mpc_cost": summary.get("mpc_cost"),
        "model_error": summary["model_error"],
        "detected": summary["disturbance_detected"],
        **{f"det_{p}": det_params.get(p) for p in _PARAM_COLUMNS},
        "identified_step": summary.get("identified_step"),
        "mpc_steps": summary.get("mpc_steps"),
        "velocity_violation_steps": summary.get("velocity_violation_steps"),
        "position_violation_steps": summary.get("position_violation_steps"),
        "max_position_excess": summary.get("max_position_excess"),
        "box_violation_steps": int(summary["box_violation_steps"]),
        "max_box_excess": float(summary["max_box_excess"]),
        "mpc_box_violation_steps": summary.get("mpc_box_violation_steps"),
        "mpc_max_box_excess": summary.get("mpc_max_box_excess"),
        "fallbacks": int(summary["fallbacks"]),
        "wall_s": float(summary["wall_s"]),
        "deadline_misses": int(summary["deadline_misses"]),
        "mpc_p50_us": summary["mpc_solve_us"]["p50"],
        "mpc_p99_us": summary["mpc_solve_us"]["p99"],
        "mpc_max_us": summary["mpc_solve_us"]["max"],
        "step_p50_us": summary["pilot_step_us"]["p50"],
        "step_p99_us": summary["pilot_step_us"]["p99"],
        "step_max_us": summary["pilot_step_us"]["max"],
    }
    return row


def _format(value: Any, kind: str) -> str:
    if value is None:
        return ""
    if kind.startswith("float"):
        return repr(float(value))
    if kind == "bool":
        return "true" if value else "false"
    return str(value)


def _parse_cell(text: str, kind: str, where: str) -> Any:
    if kind.endswith("?") and text == "":
        return None
    base = kind.rstrip("?")
    try:
        if base == "float":
            return float(text)
        if base == "int":
            return int(text)
        if base == "bool":
            if text not in ("true", "false"):
                raise ValueError(text)
            return text == "true"
        return text
    except ValueError:
        raise ExperimentError(f"{where}: expected {base}, got {text!r}") from None


def _columns(plant: bool) -> tuple[tuple[str, str], ...]:
    return (PLANT_COLUMN, *COLUMNS) if plant else COLUMNS


def csv_line(row: dict[str, Any], *, plant: bool = False) -> list[str]:
    """The cells of ``row``; ``plant``: with the ``plant`` column first (a plant axis)."""
    return [_format(row.get(name), kind) for name, kind in _columns(plant)]


def write_rows(path: Path, rows: Iterable[dict[str, Any]], *, plant: bool = False) -> None:
    """Write ``rows`` (header first) atomically (temporary file then rename); ``plant``: with
    the ``plant`` column first (a grid with a plant axis)."""
    tmp = path.with_suffix(".csv.tmp")
    with tmp.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow([name for name, _ in _columns(plant)])
        for row in rows:
            writer.writerow(csv_line(row, plant=plant))
    os.replace(tmp, path)


def read_rows(path: Path) -> list[dict[str, Any]]:
    """Typed rows of an episodes.csv; a truncated last line (killed writer) is dropped.  A
    file with the ``plant`` column first (a plant axis) gives each row its variant's name,
    any other file ``plant`` None."""
    with path.open(newline="", encoding="utf-8") as fh:
        lines = list(csv.reader(fh))
    if not lines:
        return []
    if lines[0][:1] == [PLANT_COLUMN[0]]:
        plants = [cells[0] if cells else "" for cells in lines[1:]]
        lines = [cells[1:] for cells in lines]
    else:
        plants = [None] * (len(lines) - 1)
    header = tuple(lines[0])
    kinds = dict(COLUMNS)
    older = (
        header != COLUMN_NAMES
        and set(header) <= set(COLUMN_NAMES)
        and all(kinds[c].endswith("?") for c in set(COLUMN_NAMES) - set(header))
        and [c for c in COLUMN_NAMES if c in header] == list(header)
    )
    if older:  # a file from before optional columns were added: they read as empty
        lines = [list(COLUMN_NAMES)] + [_widen(header, cells) for cells in lines[1:]]
        header = COLUMN_NAMES
    if header != COLUMN_NAMES:
        raise ExperimentError(
            f"{path}: the header does not match this version's columns (first difference: "
            f"{next((a for a, b in zip(header, COLUMN_NAMES, strict=False) if a != b), 'length')})"
        )
    rows = []
    for i, cells in enumerate(lines[1:], start=2):
        if len(cells) != len(COLUMNS):
            if i == len(lines):
                break  # partial final line
            raise ExperimentError(f"{path}:{i}: expected {len(COLUMNS)} cells, got {len(cells)}")
        try:
            rows.append(
                {
                    "plant": plants[i - 2],
                    **{
                        name: _parse_cell(text, kind, f"{path}:{i}: {name}")
                        for (name, kind), text in zip(COLUMNS, cells, strict=True)
                    },
                }
            )
        except ExperimentError:
            if i == len(lines):
                break
            raise
    return rows


def _widen(header: tuple[str, ...], cells: list[str]) -> list[str]:
    if len(cells) != len(header):
        return cells  # a truncated line stays truncated (dropped or reported by the caller)
    by_name = dict(zip(header, cells, strict=True))
    return [by_name.get(name, "") for name in COLUMN_NAMES]


def row_key(row: dict[str, Any]) -> tuple[str, int, str, str, str, str | None]:
    return (
        row["disturbance"],
        int(row["index"]),
        row["obs"],
        row["state"],
        row["model"],
        row.get("plant"),
    )


