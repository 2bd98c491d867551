"""Monte Carlo grid of the paper's Section 4 (``simbridge sweep``): experiment files, grid
expansion with common random numbers, execution backends, ``episodes.csv`` and resume.

Experiment file (``config/experiments/*.yaml``; every key optional except where noted)::

    extends: paper.yaml          # start from another experiment file (relative path), then merge
    name: paper                  # default: the file's stem
    description: free text       # shown in tables.md
    seed: 0                      # seed base (integer >= 0)
    episodes: 100                # initial states per disturbance
    disturbances: [none, swirl, hcurrent, vcurrent, constant]
    observations: [[total, none], [partial, none], [partial, kf]]   # (observation, estimator)
    models: [K, T, TCDE, TFDE]   # any of K T TCDE TFDE TCDE+D TFDE+D
    noise_std: 0.1               # observation noise of "partial" (eq. 7); "total" is exact
    burn_in_steps: 0             # authors' random-control warm-up (not counted)
    distributions: {...}         # simbridge.sim.scenario.Distributions (k_range, center_std, ...)
    episode: {reach_radius: 1.0, fail_distance: 20.0, max_steps: 500}
    pilot: {...}                 # companion PilotConfig keys (not model/state_estimator),
                                 # applied to every episode; validated by load_mapping
    figure_index: 3              # initial state of the trajectory figures (default: per
                                 # disturbance, the first one at least 8 m from the target)

Unknown keys and bad values raise :class:`ExperimentError` naming the file and the key.

Common random numbers: the episode of (disturbance d, initial state i) uses the seed
``seed + 100000 * code(d) + i`` (codes none 0, swirl 1, hcurrent 2, vcurrent 3, constant 4) for
every model and every (observation, estimator) pair, so all of them share the disturbance
parameters, the initial state, the observation noise and the exploration controls
(:func:`simbridge.sim.scenario.episode_streams`).  The seed does not depend on the position in the
grid: a smaller grid (``--episodes 2``, fewer models) reproduces the same episodes.

Every episode is :func:`simbridge.sim.episode.run_episode` (the code behind ``simbridge episode``);
rows are appended to ``episodes.csv`` as they finish (so an interrupted sweep keeps its work and
``--resume`` skips it), then the file is rewritten in grid order, so its content does not depend
on the number of workers or the backend (except the timing columns, :data:`TIMING_COLUMNS`).
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import enum
import hashlib
import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from companion.errors import CompanionError
from companion.nav.config import ModelKind, PilotConfig, StateEstimatorKind, load_mapping, read_yaml
from simbridge.errors import ExperimentError, ScenarioError
from simbridge.sim.scenario import Distributions, ScenarioSpec, parse_scenario

__all__ = [
    "ObservationSetting",
    "Experiment",
    "EpisodeTask",
    "COLUMNS",
    "TIMING_COLUMNS",
    "load_experiment",
    "parse_experiment",
    "expand",
    "episode_seed",
    "run_task",
    "run_tasks",
    "read_rows",
    "write_rows",
    "SweepResult",
    "run_sweep",
    "Progress",
]

DISTURBANCE_CODES = {"none": 0, "swirl": 1, "hcurrent": 2, "vcurrent": 3, "constant": 4}
_SEED_STRIDE = 100_000
_TOP_KEYS = (
    "extends",
    "name",
    "description",
    "seed",
    "episodes",
    "disturbances",
    "observations",
    "models",
    "noise_std",
    "burn_in_steps",
    "distributions",
    "episode",
    "pilot",
    "figure_index",
)
_EPISODE_KEYS = ("reach_radius", "fail_distance", "max_steps")
PAPER_DEFAULTS: dict[str, Any] = {
    "seed": 0,
    "episodes": 100,
    "disturbances": ["none", "swirl", "hcurrent", "vcurrent", "constant"],
    "observations": [["total", "none"], ["partial", "none"], ["partial", "kf"]],
    "models": ["K", "T", "TCDE", "TFDE"],
    "noise_std": 0.1,
    "burn_in_steps": 0,
    "distributions": {},
    "episode": {},
    "pilot": {},
    "figure_index": None,
}


# --------------------------------------------------------------------------- experiment


@dataclass(frozen=True)
class ObservationSetting:
    """One (observation, state estimator) pair of the grid: ``total`` means o = s exactly."""

    observation: str  # "total" | "partial"
    state_estimator: StateEstimatorKind

    @property
    def obs(self) -> str:
        return "T" if self.observation == "total" else "P"

    @property
    def state(self) -> str:
        return "N" if self.state_estimator is StateEstimatorKind.NONE else "KF"

    @property
    def label(self) -> str:
        return f"{self.obs}/{self.state}"


@dataclass(frozen=True)
class Experiment:
    """A validated experiment file (module docstring); ``mapping`` is the merged YAML."""

    name: str
    source: str
    description: str
    seed: int
    episodes: int
    disturbances: tuple[str, ...]
    observations: tuple[ObservationSetting, ...]
    models: tuple[ModelKind, ...]
    noise_std: float
    burn_in_steps: int
    distributions: Distributions
    reach_radius_m: float
    fail_distance_m: float
    max_steps: int
    pilot: PilotConfig
    figure_index: int | None  # None: per disturbance, the first initial state >= 8 m away
    mapping: dict[str, Any]

    def with_episodes(self, episodes: int) -> Experiment:
        if (
            isinstance(episodes, bool)
            or not isinstance(episodes, int)
            or not (1 <= episodes < _SEED_STRIDE)
        ):
            raise ExperimentError(
                f"--episodes: expected an integer in [1, {_SEED_STRIDE}), got {episodes!r}"
            )
        mapping = dict(self.mapping, episodes=episodes)
        return dataclasses.replace(self, episodes=episodes, mapping=mapping)

    @property
    def n_episodes(self) -> int:
        return self.episodes * len(self.disturbances) * len(self.observations) * len(self.models)

    def fingerprint(self) -> str:
        """Hash of the settings that determine one episode's row: everything but the grid's
        shape (``episodes``, ``disturbances``, ``observations``, ``models``) and the labels.
        A resumed sweep must match it, so ``--resume`` may also *extend* a finished sweep with
        more initial states, disturbances, observation settings or models."""
        shape = (
            "episodes",
            "disturbances",
            "observations",
            "models",
            "name",
            "description",
            "figure_index",
        )
        keep = {k: v for k, v in self.resolved().items() if k not in shape}
        text = json.dumps(keep, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def resolved(self) -> dict[str, Any]:
        """Every setting with defaults filled in, JSON-able (for summary.json and tables.md)."""
        return {
            "name": self.name,
            "description": self.description,
            "seed": self.seed,
            "episodes": self.episodes,
            "disturbances": list(self.disturbances),
            "observations": [[o.observation, o.state_estimator.value] for o in self.observations],
            "models": [m.value for m in self.models],
            "noise_std": self.noise_std,
            "burn_in_steps": self.burn_in_steps,
            "distributions": _jsonable(dataclasses.asdict(self.distributions)),
            "episode": {
                "reach_radius": self.reach_radius_m,
                "fail_distance": self.fail_distance_m,
                "max_steps": self.max_steps,
            },
            "pilot": _jsonable(dataclasses.asdict(self.pilot)),
            "figure_index": self.figure_index,
        }

    def pilot_changes(self) -> dict[str, Any]:
        """The pilot settings that differ from the companion defaults, dotted keys."""
        base = _flatten(
            _jsonable(
                dataclasses.asdict(
                    PilotConfig(model=self.pilot.model, state_estimator=self.pilot.state_estimator)
                )
            )
        )
        mine = _flatten(_jsonable(dataclasses.asdict(self.pilot)))
        return {k: v for k, v in mine.items() if base.get(k) != v}

    def scenario_spec(self, disturbance: str, observation: str) -> ScenarioSpec:
        noise = 0.0 if observation == "total" else self.noise_std
        data = {
            "disturbance": {"type": disturbance},
            "observation": {"noise_std": noise},
            "episode": {
                "reach_radius": self.reach_radius_m,
                "fail_distance": self.fail_distance_m,
                "max_steps": self.max_steps,
            },
        }
        return parse_scenario(
            data, source=f"{self.source} ({disturbance})", distributions=self.distributions
        )

    def pilot_for(self, model: ModelKind, setting: ObservationSetting) -> PilotConfig:
        return self.pilot.replace(model=model, state_estimator=setting.state_estimator)


def _jsonable(value: Any) -> Any:
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    return value


def _flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """Deep merge: mappings merge key by key, everything else is replaced."""
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def load_experiment(path: str | Path) -> Experiment:
    """Read and validate an experiment file (following ``extends``)."""
    path = Path(path)
    data = _read_with_extends(path, seen=())
    return parse_experiment(data, source=str(path))


def _read_with_extends(path: Path, *, seen: tuple[Path, ...]) -> dict[str, Any]:
    try:
        data = read_yaml(path)
    except CompanionError as exc:
        raise ExperimentError(str(exc)) from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ExperimentError(
            f"{path}: expected a mapping at the top level, got {type(data).__name__}"
        )
    parent = data.pop("extends", None)
    if parent is None:
        return data
    if not isinstance(parent, str):
        raise ExperimentError(f"{path}: extends: expected a file name, got {parent!r}")
    parent_path = (path.parent / parent).resolve()
    if parent_path in seen or parent_path == path.resolve():
        raise ExperimentError(f"{path}: extends: cycle through {parent_path}")
    if not parent_path.is_file():
        raise ExperimentError(f"{path}: extends: no such file {parent_path}")
    base = _read_with_extends(parent_path, seen=(*seen, path.resolve()))
    return _merge(base, data)


def _int(value: Any, where: str, minimum: int, maximum: int | None = None) -> int:
    if (
        isinstance(value, bool)
        or not isinstance(value, int)
        or value < minimum
        or (maximum is not None and value > maximum)
    ):
        rng = f">= {minimum}" if maximum is None else f"in [{minimum}, {maximum}]"
        raise ExperimentError(f"{where}: expected an integer {rng}, got {value!r}")
    return value


def _num(value: Any, where: str, *, minimum: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ExperimentError(f"{where}: expected a finite number, got {value!r}")
    if minimum is not None and value < minimum:
        raise ExperimentError(f"{where}: expected a number >= {minimum}, got {value!r}")
    return float(value)


def _list(value: Any, where: str) -> list[Any]:
    if not isinstance(value, list) or not value:
        raise ExperimentError(f"{where}: expected a non-empty list, got {value!r}")
    if len({json.dumps(v, sort_keys=True) for v in value}) != len(value):
        raise ExperimentError(f"{where}: duplicate entries in {value!r}")
    return value


def parse_experiment(data: Any, *, source: str) -> Experiment:
    """Validate a (merged) experiment mapping; errors are prefixed with ``source``."""
    try:
        return _parse(data, source)
    except ExperimentError as exc:
        raise ExperimentError(f"{source}: {exc}") from None
    except (CompanionError, ScenarioError) as exc:
        raise ExperimentError(f"{source}: {exc}") from None


def _parse(data: Any, source: str) -> Experiment:
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ExperimentError(f"expected a mapping at the top level, got {type(data).__name__}")
    for key in data:
        if key not in _TOP_KEYS:
            raise ExperimentError(f"{key}: unknown key (expected one of: {', '.join(_TOP_KEYS)})")
    d = _merge(PAPER_DEFAULTS, {k: v for k, v in data.items() if k != "extends"})
    name = d.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        raise ExperimentError(f"name: expected a non-empty string, got {name!r}")
    description = d.get("description", "")
    if not isinstance(description, str):
        raise ExperimentError(f"description: expected a string, got {description!r}")
    seed = _int(d["seed"], "seed", 0, 2**31)
    episodes = _int(d["episodes"], "episodes", 1, _SEED_STRIDE - 1)

    disturbances = []
    for i, v in enumerate(_list(d["disturbances"], "disturbances")):
        if v not in DISTURBANCE_CODES:
            raise ExperimentError(
                f"disturbances[{i}]: expected one of {', '.join(DISTURBANCE_CODES)}, got {v!r}"
            )
        disturbances.append(v)

    observations = []
    for i, v in enumerate(_list(d["observations"], "observations")):
        where = f"observations[{i}]"
        if not isinstance(v, list) or len(v) != 2:
            raise ExperimentError(f"{where}: expected [total|partial, none|kf], got {v!r}")
        if v[0] not in ("total", "partial"):
            raise ExperimentError(f"{where}[0]: expected total or partial, got {v[0]!r}")
        try:
            est = StateEstimatorKind(v[1])
        except ValueError:
            raise ExperimentError(f"{where}[1]: expected none or kf, got {v[1]!r}") from None
        observations.append(ObservationSetting(v[0], est))

    models = []
    for i, v in enumerate(_list(d["models"], "models")):
        try:
            models.append(ModelKind(v))
        except ValueError:
            choices = ", ".join(m.value for m in ModelKind)
            raise ExperimentError(f"models[{i}]: expected one of {choices}, got {v!r}") from None

    noise_std = _num(d["noise_std"], "noise_std", minimum=0.0)
    if noise_std == 0 and any(o.observation == "partial" for o in observations):
        raise ExperimentError("noise_std: partial observation needs noise_std > 0")
    burn_in = _int(d["burn_in_steps"], "burn_in_steps", 0)

    dist_data = d["distributions"]
    if not isinstance(dist_data, dict):
        raise ExperimentError(f"distributions: expected a mapping, got {dist_data!r}")
    try:
        distributions = load_mapping(Distributions, dist_data, source="distributions")
    except CompanionError as exc:
        raise ExperimentError(str(exc).replace("distributions: ", "distributions.", 1)) from None
    except ScenarioError as exc:
        raise ExperimentError(f"distributions.{exc}") from None

    ep = d["episode"]
    if not isinstance(ep, dict):
        raise ExperimentError(f"episode: expected a mapping, got {ep!r}")
    for key in ep:
        if key not in _EPISODE_KEYS:
            raise ExperimentError(
                f"episode.{key}: unknown key (expected one of: {', '.join(_EPISODE_KEYS)})"
            )
    reach = _num(ep.get("reach_radius", 1.0), "episode.reach_radius", minimum=0.0)
    fail = _num(ep.get("fail_distance", 20.0), "episode.fail_distance", minimum=0.0)
    max_steps = _int(ep.get("max_steps", 500), "episode.max_steps", 1)
    if not 0 < reach < fail:
        raise ExperimentError(
            f"episode: expected 0 < reach_radius ({reach}) < fail_distance ({fail})"
        )

    pilot_data = d["pilot"]
    if not isinstance(pilot_data, dict):
        raise ExperimentError(f"pilot: expected a mapping, got {pilot_data!r}")
    for key in ("model", "state_estimator"):
        if key in pilot_data:
            raise ExperimentError(
                f"pilot.{key}: set by the grid (use the top-level "
                f"{'models' if key == 'model' else 'observations'} key)"
            )
    try:
        pilot = load_mapping(PilotConfig, pilot_data, source="pilot")
    except CompanionError as exc:
        raise ExperimentError(str(exc).replace("pilot: ", "pilot.", 1)) from None
    figure_index = d["figure_index"]
    if figure_index is not None:
        figure_index = _int(figure_index, "figure_index", 0)
        if figure_index >= episodes:
            figure_index = 0

    exp = Experiment(
        name=name,
        source=source,
        description=description.strip(),
        seed=seed,
        episodes=episodes,
        disturbances=tuple(disturbances),
        observations=tuple(observations),
        models=tuple(models),
        noise_std=noise_std,
        burn_in_steps=burn_in,
        distributions=distributions,
        reach_radius_m=reach,
        fail_distance_m=fail,
        max_steps=max_steps,
        pilot=pilot,
        figure_index=figure_index,
        mapping=d,
    )
    for dist in exp.disturbances:  # validates the scenario side once, early
        exp.scenario_spec(dist, "partial" if noise_std > 0 else "total")
    return exp


# --------------------------------------------------------------------------- grid


def episode_seed(experiment_seed: int, disturbance: str, index: int) -> int:
    """The common-random-numbers seed of (disturbance, initial-state index)."""
    return experiment_seed + _SEED_STRIDE * DISTURBANCE_CODES[disturbance] + index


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

    @property
    def key(self) -> tuple[str, int, str, str, str]:
        return (self.disturbance, self.index, self.obs, self.state, self.model)


def expand(experiment: Experiment) -> list[EpisodeTask]:
    """Every episode of the grid in a fixed order (disturbance, obs setting, index, model)."""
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
                        )
                    )
    return tasks


def grid_order(experiment: Experiment) -> Callable[[dict[str, Any]], tuple]:
    """Sort key putting rows in :func:`expand`'s order."""
    dists = {d: i for i, d in enumerate(experiment.disturbances)}
    obs = {(o.obs, o.state): i for i, o in enumerate(experiment.observations)}
    models = {m.value: i for i, m in enumerate(experiment.models)}

    def key(row: dict[str, Any]) -> tuple:
        return (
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
    ("model_error", "float?"),
    ("detected", "str?"),
    *((f"det_{p}", "float?") for p in _PARAM_COLUMNS),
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
        "model_error": summary["model_error"],
        "detected": summary["disturbance_detected"],
        **{f"det_{p}": det_params.get(p) for p in _PARAM_COLUMNS},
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


def _csv_line(row: dict[str, Any]) -> list[str]:
    return [_format(row.get(name), kind) for name, kind in COLUMNS]


def write_rows(path: Path, rows: Iterable[dict[str, Any]]) -> None:
    """Write ``rows`` (header first) atomically (temporary file then rename)."""
    tmp = path.with_suffix(".csv.tmp")
    with tmp.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(COLUMN_NAMES)
        for row in rows:
            writer.writerow(_csv_line(row))
    os.replace(tmp, path)


def read_rows(path: Path) -> list[dict[str, Any]]:
    """Typed rows of an episodes.csv; a truncated last line (killed writer) is dropped."""
    with path.open(newline="", encoding="utf-8") as fh:
        lines = list(csv.reader(fh))
    if not lines:
        return []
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
                    name: _parse_cell(text, kind, f"{path}:{i}: {name}")
                    for (name, kind), text in zip(COLUMNS, cells, strict=True)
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


def row_key(row: dict[str, Any]) -> tuple[str, int, str, str, str]:
    return (row["disturbance"], int(row["index"]), row["obs"], row["state"], row["model"])


# --------------------------------------------------------------------------- execution


_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
_blas_limited = False


def _set_thread_env() -> None:
    for var in _THREAD_VARS:
        os.environ[var] = "1"


def _limit_threads() -> None:
    """One BLAS/OpenMP thread in this process: the environment variables (for processes started
    from here, read when numpy loads) and, when ``threadpoolctl`` is installed, the already
    loaded BLAS too.  Episodes are 4x4 algebra: threads only contend (and can change rounding)."""
    global _blas_limited
    _set_thread_env()
    if not _blas_limited:
        try:
            from threadpoolctl import threadpool_limits
        except ImportError:
            return
        threadpool_limits(limits=1)
        _blas_limited = True


def run_task(task: EpisodeTask) -> dict[str, Any]:
    """Run one grid cell with :func:`simbridge.sim.episode.run_episode`; returns its row."""
    from simbridge.sim.episode import run_episode
    from simbridge.sim.scenario import episode_streams

    _limit_threads()
    scenario = task.spec.resolve(episode_streams(task.seed), noise_std=task.noise_std)
    result = run_episode(
        scenario, task.pilot, seed=task.seed, burn_in_steps=task.burn_in_steps, keep_records=True
    )
    summary = result.summary()
    if "mpc_box_violation_steps" not in summary:
        summary.update(mpc_box_statistics(result))
    return row_from_summary(task, summary)


def mpc_box_statistics(result: Any) -> dict[str, Any]:
    """Box violations of the TRUE state over the steps the MPC controlled (not the random
    exploration): ``{"mpc_box_violation_steps": int, "mpc_max_box_excess": float}``.
    ``result`` is an EpisodeResult run with ``keep_records=True``."""
    import numpy as np

    from companion.nav.pilot import Phase
    from simbridge.sim.episode import STATE_BOX

    steps = 0
    worst = 0.0
    for rec, s_next in zip(result.records, result.states[1:], strict=True):
        if rec.phase != Phase.MPC:
            continue
        excess = float(np.max(np.abs(s_next) - STATE_BOX))
        if excess > 0:
            steps += 1
            worst = max(worst, excess)
    return {"mpc_box_violation_steps": steps, "mpc_max_box_excess": worst}


def run_task_result(task: EpisodeTask):  # -> EpisodeResult (for figures)
    """Like :func:`run_task` but returns the full :class:`EpisodeResult` (trajectories)."""
    from simbridge.sim.episode import run_episode
    from simbridge.sim.scenario import episode_streams

    scenario = task.spec.resolve(episode_streams(task.seed), noise_std=task.noise_std)
    return run_episode(scenario, task.pilot, seed=task.seed, burn_in_steps=task.burn_in_steps)


def _worker_init() -> None:
    _limit_threads()


def _run_local(
    tasks: Sequence[EpisodeTask], workers: int, on_row: Callable[[dict[str, Any]], None]
) -> None:
    if workers == 1 or len(tasks) <= 1:
        for task in tasks:
            on_row(run_task(task))
        return
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    _set_thread_env()  # inherited by the spawned workers before they import numpy
    ctx = mp.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init) as pool:
        pending = set()
        queue = iter(tasks)
        # keep a bounded number in flight: memory stays small and an interrupt is prompt
        for task in queue:
            pending.add(pool.submit(run_task, task))
            if len(pending) >= 4 * workers:
                break
        try:
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    on_row(fut.result())
                    nxt = next(queue, None)
                    if nxt is not None:
                        pending.add(pool.submit(run_task, nxt))
        except BaseException:
            for fut in pending:
                fut.cancel()
            # a lone SIGINT/SIGTERM to this process does not reach the workers: stop them
            for proc in list(getattr(pool, "_processes", {}).values()):
                proc.terminate()
            pool.shutdown(wait=False, cancel_futures=True)
            raise


def _run_dask(
    tasks: Sequence[EpisodeTask], address: str, on_row: Callable[[dict[str, Any]], None]
) -> None:
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise ExperimentError(
            "--scheduler needs dask.distributed: pip install 'auv-mpc-companion[dask]'"
        ) from None
    try:
        client = Client(address, timeout="10s")
    except (OSError, TimeoutError) as exc:
        raise ExperimentError(f"--scheduler {address}: cannot connect: {exc}") from None
    try:
        client.run(_limit_threads)
        futures = client.map(run_task, list(tasks), pure=False)
        for fut in as_completed(futures):
            on_row(fut.result())
            fut.release()
    finally:
        client.close()


def run_tasks(
    tasks: Sequence[EpisodeTask],
    on_row: Callable[[dict[str, Any]], None],
    *,
    workers: int = 1,
    scheduler: str | None = None,
) -> None:
    """Run ``tasks`` on local processes (``workers``) or a Dask cluster (``scheduler``)."""
    if scheduler is not None:
        _run_dask(tasks, scheduler, on_row)
    else:
        _run_local(tasks, workers, on_row)


# --------------------------------------------------------------------------- progress


def _hms(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    s = int(round(seconds))
    h, rem = divmod(s, 3600)
    m, s = divmod(rem, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else (f"{m}m{s:02d}s" if m else f"{s}s")


class Progress:
    """Done / rate / ETA on ``stream``: a redrawn bar on a terminal, else a line every
    ``interval_s`` seconds (and at the end)."""

    def __init__(
        self,
        total: int,
        *,
        stream: TextIO | None = None,
        tty: bool | None = None,
        interval_s: float = 10.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.total = total
        self.done = 0
        self.stream = stream if stream is not None else sys.stderr
        self.tty = self.stream.isatty() if tty is None else tty
        self.interval_s = interval_s
        self.clock = clock
        self.t0 = clock()
        self._last = -math.inf

    def line(self) -> str:
        elapsed = self.clock() - self.t0
        rate = self.done / elapsed if elapsed > 0 else 0.0
        eta = (self.total - self.done) / rate if rate > 0 else math.inf
        pct = 100.0 * self.done / self.total if self.total else 100.0
        return (
            f"{self.done}/{self.total} episodes ({pct:.1f}%), {rate:.1f} ep/s, "
            f"elapsed {_hms(elapsed)}, ETA {_hms(eta)}"
        )

    def update(self, n: int = 1) -> None:
        self.done += n
        now = self.clock()
        if self.tty:
            if now - self._last >= 0.1 or self.done >= self.total:
                width = 30
                filled = int(width * self.done / self.total) if self.total else width
                bar = "#" * filled + "-" * (width - filled)
                self.stream.write(f"\r[{bar}] {self.line()}\x1b[K")
                self.stream.flush()
                self._last = now
        elif now - self._last >= self.interval_s or self.done >= self.total:
            self.stream.write(f"sweep: {self.line()}\n")
            self.stream.flush()
            self._last = now

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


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


#: Source files whose content determines an episode's row (hashed into sweep.json).
_CODE_FILES = ("simbridge/sim/episode.py", "simbridge/sim/physics.py", "simbridge/sim/scenario.py")


def code_fingerprint() -> str:
    """Hash of the companion package and the simulation modules: a resumed sweep must run the
    same code as the rows it keeps."""
    root = Path(__file__).resolve().parents[2]
    files = sorted((root / "companion").rglob("*.py")) + [root / f for f in _CODE_FILES]
    h = hashlib.sha256()
    for f in files:
        if f.is_file():
            h.update(f.relative_to(root).as_posix().encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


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
    out.mkdir(parents=True, exist_ok=True)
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

    # rewrite cleanly (drops a truncated last line), then append as episodes finish
    write_rows(csv_path, existing)
    backend = f"dask {scheduler}" if scheduler else f"local x{workers}"
    if log:
        log(
            f"sweep {experiment.name}: {len(tasks)} episodes ({experiment.episodes} initial "
            f"states x "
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
            writer.writerow(_csv_line(row))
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
    write_rows(csv_path, rows + sorted(extra, key=grid_order(experiment)))
    total_wall = sum(r["wall_s"] for r in previous_runs) + wall
    result = SweepResult(
        experiment, rows, len(new_rows), len(tasks) - len(todo), wall, total_wall, out
    )
    if report:
        from simbridge.experiments import report as report_mod

        trajectories = trajectory_results(experiment) if figures else None
        report_mod.write_report(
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
    partial observation with a KF when the grid has it)."""
    setting = next(
        (
            o
            for o in experiment.observations
            if (o.observation, o.state_estimator) == ("partial", StateEstimatorKind.KF)
        ),
        experiment.observations[-1],
    )
    available = [m for m in models if ModelKind(m) in experiment.models]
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
                pilot=experiment.pilot_for(ModelKind(m), setting),
            )
            out[dist]["models"][m] = run_task_result(task)
    return out
