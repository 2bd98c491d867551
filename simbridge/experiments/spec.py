"""Experiment files of ``simbridge sweep``: the Monte Carlo grid of the paper's Section 4.

Experiment file (``config/experiments/*.yaml``; every key optional except where noted)::

    extends: paper.yaml          # start from another experiment file (relative path), then merge
    name: paper                  # default: the file's stem
    description: free text       # shown in tables.md
    seed: 0                      # seed base (integer >= 0)
    episodes: 100                # initial states per disturbance
    disturbances: [none, swirl, hcurrent, vcurrent, constant]
    observations: [[total, none], [partial, none], [partial, kf]]   # (observation, estimator)
    models: [K, T, TCDE, TFDE]   # any of K T TCDE TFDE TCDE+D TFDE+D, and the oracle K+D
    noise_std: 0.1               # observation noise of "partial" (eq. 7); "total" is exact
    burn_in_steps: 0             # authors' random-control warm-up (not counted)
    burn_in_source: pilot        # pilot | raw: how the burn-in feeds the window (below)
    kf_covariance: model         # model | true_a: the KF covariance propagated with the TRUE A
    distributions: {...}         # simbridge.sim.scenario.Distributions (k_range, center_std, ...)
    episode: {reach_radius: 1.0, fail_distance: 20.0, max_steps: 500}
    pilot: {...}                 # companion PilotConfig keys (not model/state_estimator),
                                 # applied to every episode; validated by load_mapping
    figure_index: 3              # initial state of the trajectory figures (default: per
                                 # disturbance, the first one at least 8 m from the target)
    plant: bluerov2              # a scenario's plant: key (absent: the paper plant, exactly)
    plants:                      # OR a plant axis: named variants, each a plant: value
      - {name: exact, plant: paper}
      - {name: lag-0.15, plant: {model: paper, actuator_lag_s: 0.15}}
    sensors: {dvl: {...}}        # a scenario's sensors: key (bluerov2 only)
    autopilot: ardusub           # ideal | ardusub: what runs each episode (absent: ideal)

Unknown keys and bad values raise :class:`ExperimentError` naming the file and the key.

The plant axis (``plants:``): one file sweeps several plants.  Each variant has a ``name``
(letters, digits, ``.``, ``_``, ``-``: it names the ``plant`` column of ``episodes.csv``, the
report's sections and ``figures/<name>/``) and a ``plant`` (anything the ``plant:`` key takes;
``sensors`` and ``autopilot`` apply to every variant).  ``plant`` and ``plants`` exclude each
other.  Every variant runs the whole grid with the same seeds (common random numbers across
plants too: variant ``a`` and ``b`` of one (disturbance, initial state) share the field, the
initial state, the noise and the exploration).  :meth:`Experiment.variant` is one variant as a
one-plant experiment; a file without ``plants`` is exactly as before (its ``resolved()``, its
fingerprint and its ``episodes.csv`` do not mention the axis).

Settings that give the Pilot a part of the truth exist here only, never in the companion's
configuration (:mod:`simbridge.sim.truth`): the model ``K+D`` (the oracle: known kinematics
with the TRUE field inside the MPC prediction) and ``kf_covariance: true_a`` (the authors' KF,
whose covariance follows the true A).  ``burn_in_source: raw`` is the authors' burn-in: raw
observations into the window, no KF and no identification before the counted episode
(``pilot``, the default, runs every burn-in step through ``Pilot.step``).

Common random numbers: the episode of (disturbance d, initial state i) uses the seed
``seed + 100000 * code(d) + i`` (codes none 0, swirl 1, hcurrent 2, vcurrent 3, constant 4) for
every model and every (observation, estimator) pair, so all of them share the disturbance
parameters, the initial state, the observation noise and the exploration controls
(:func:`simbridge.sim.scenario.episode_streams`).  The seed does not depend on the position in the
grid: a smaller grid (``--episodes 2``, fewer models) reproduces the same episodes.

Size: one file's schema (every key, its validation and its error) reads best in one place, the
docstring above beside the code that enforces it.
"""


from __future__ import annotations

import copy
import dataclasses
import enum
import hashlib
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.errors import CompanionError
from companion.nav.config import ModelKind, PilotConfig, StateEstimatorKind, load_mapping, read_yaml
from simbridge.errors import ExperimentError, ScenarioError
from simbridge.sim.plants.spec import parse_plant
from simbridge.sim.scenario import Distributions, ScenarioSpec, parse_scenario
from simbridge.sim.truth import BURN_IN_SOURCES, TruthAccess

__all__ = [
    "GridModel",
    "ORACLE_MODELS",
    "KF_COVARIANCES",
    "SEED_STRIDE",
    "DISTURBANCE_CODES",
    "PAPER_DEFAULTS",
    "ObservationSetting",
    "PlantVariant",
    "Experiment",
    "load_experiment",
    "parse_experiment",
]

DISTURBANCE_CODES = {"none": 0, "swirl": 1, "hcurrent": 2, "vcurrent": 3, "constant": 4}
SEED_STRIDE = 100_000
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
    "burn_in_source",
    "kf_covariance",
    "distributions",
    "episode",
    "pilot",
    "figure_index",
    "plant",
    "plants",
    "sensors",
    "autopilot",
)
#: Keys absent from PAPER_DEFAULTS: when a file leaves them out, neither ``resolved()`` nor the
#: fingerprint mentions them (files written before they existed keep their fingerprint).
_OPTIONAL_SCENARIO_KEYS = ("plant", "sensors", "autopilot")
_EPISODE_KEYS = ("reach_radius", "fail_distance", "max_steps")
_VARIANT_KEYS = ("name", "plant")
_VARIANT_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")
PAPER_DEFAULTS: dict[str, Any] = {
    "seed": 0,
    "episodes": 100,
    "disturbances": ["none", "swirl", "hcurrent", "vcurrent", "constant"],
    "observations": [["total", "none"], ["partial", "none"], ["partial", "kf"]],
    "models": ["K", "T", "TCDE", "TFDE"],
    "noise_std": 0.1,
    "burn_in_steps": 0,
    "burn_in_source": "pilot",
    "kf_covariance": "model",
    "distributions": {},
    "episode": {},
    "pilot": {},
    "figure_index": None,
}


#: Models that exist in simulation only (label -> the Pilot's model): they are given the truth.
ORACLE_MODELS = {"K+D": ModelKind.K}
KF_COVARIANCES = ("model", "true_a")

# --------------------------------------------------------------------------- experiment


@dataclass(frozen=True)
class GridModel:
    """One model of the grid: its label (episodes.csv, tables), the Pilot's model, and whether
    it is the oracle (the true field in the MPC prediction, :mod:`simbridge.sim.truth`)."""

    value: str
    kind: ModelKind
    oracle: bool = False

    @classmethod
    def parse(cls, label: str) -> GridModel:
        if label in ORACLE_MODELS:
            return cls(label, ORACLE_MODELS[label], oracle=True)
        return cls(ModelKind(label).value, ModelKind(label))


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
class PlantVariant:
    """One variant of the plant axis: its ``name`` and its ``plant:`` value as written."""

    name: str
    plant: Any

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "plant": _jsonable(copy.deepcopy(self.plant))}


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
    models: tuple[GridModel, ...]
    noise_std: float
    burn_in_steps: int
    burn_in_source: str  # simbridge.sim.truth.BURN_IN_SOURCES
    kf_covariance: str  # KF_COVARIANCES
    distributions: Distributions
    reach_radius_m: float
    fail_distance_m: float
    max_steps: int
    pilot: PilotConfig
    figure_index: int | None  # None: per disturbance, the first initial state >= 8 m away
    mapping: dict[str, Any]
    #: ``plant`` / ``sensors`` / ``autopilot`` as written (absent keys are not here)
    scenario_keys: dict[str, Any] = dataclasses.field(default_factory=dict)
    #: the plant axis (``plants:``); empty: one plant, ``scenario_keys``'s
    plants: tuple[PlantVariant, ...] = ()

    def with_episodes(self, episodes: int) -> Experiment:
        if (
            isinstance(episodes, bool)
            or not isinstance(episodes, int)
            or not (1 <= episodes < SEED_STRIDE)
        ):
            raise ExperimentError(
                f"--episodes: expected an integer in [1, {SEED_STRIDE}), got {episodes!r}"
            )
        mapping = dict(self.mapping, episodes=episodes)
        return dataclasses.replace(self, episodes=episodes, mapping=mapping)

    @property
    def n_episodes(self) -> int:
        per_plant = (
            self.episodes * len(self.disturbances) * len(self.observations) * len(self.models)
        )
        return per_plant * max(1, len(self.plants))

    @property
    def plant_names(self) -> tuple[str, ...]:
        return tuple(v.name for v in self.plants)

    def variant(self, name: str) -> Experiment:
        """The plant variant ``name`` as a one-plant experiment (``plant:`` set to its value,
        no axis): its grid, scenarios and report are those of a file with that ``plant:``."""
        for v in self.plants:
            if v.name == name:
                keys = {**self.scenario_keys, "plant": copy.deepcopy(v.plant)}
                mapping = {k: val for k, val in self.mapping.items() if k != "plants"}
                mapping["plant"] = copy.deepcopy(v.plant)
                return dataclasses.replace(self, plants=(), scenario_keys=keys, mapping=mapping)
        raise ExperimentError(
            f"{self.source}: no plant variant {name!r} (plants: {', '.join(self.plant_names)})"
        )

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
            "burn_in_source": self.burn_in_source,
            "kf_covariance": self.kf_covariance,
            "distributions": _jsonable(dataclasses.asdict(self.distributions)),
            "episode": {
                "reach_radius": self.reach_radius_m,
                "fail_distance": self.fail_distance_m,
                "max_steps": self.max_steps,
            },
            "pilot": _jsonable(dataclasses.asdict(self.pilot)),
            "figure_index": self.figure_index,
            **_jsonable(self.scenario_keys),
            **({"plants": [v.as_dict() for v in self.plants]} if self.plants else {}),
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
        if self.plants:
            raise ExperimentError(
                f"{self.source}: a grid with a plant axis has one scenario per plant variant "
                "(use Experiment.variant(name))"
            )
        noise = 0.0 if observation == "total" else self.noise_std
        data = {
            "disturbance": {"type": disturbance},
            "observation": {"noise_std": noise},
            "episode": {
                "reach_radius": self.reach_radius_m,
                "fail_distance": self.fail_distance_m,
                "max_steps": self.max_steps,
            },
            **copy.deepcopy(self.scenario_keys),
        }
        return parse_scenario(
            data, source=f"{self.source} ({disturbance})", distributions=self.distributions
        )

    def pilot_for(self, model: GridModel, setting: ObservationSetting) -> PilotConfig:
        return self.pilot.replace(model=model.kind, state_estimator=setting.state_estimator)

    def truth_for(self, model: GridModel) -> TruthAccess:
        """What of the truth this model's Pilot is given (:mod:`simbridge.sim.truth`)."""
        return TruthAccess(
            field_in_prediction=model.oracle, kf_covariance_true_a=self.kf_covariance == "true_a"
        )

    def model(self, label: str) -> GridModel:
        """The grid's model labelled ``label``."""
        for m in self.models:
            if m.value == label:
                return m
        raise ExperimentError(f"{self.source}: no model {label!r} in the grid")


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


def load_experiment(path: str | Path, overrides: dict[str, Any] | None = None) -> Experiment:
    """Read and validate an experiment file (following ``extends``), with ``overrides``
    merged over it as a file that ``extends`` it would (a development grid on other seeds)."""
    path = Path(path)
    data = _read_with_extends(path, seen=())
    if overrides:
        data = _merge(data, overrides)
    return parse_experiment(data, source=str(path))


def _read_with_extends(path: Path, *, seen: tuple[Path, ...]) -> dict[str, Any]:
    try:
        data = read_yaml(path)
    except CompanionError as exc:
        raise ExperimentError(str(exc)) from None
    if data is None:  # it would run the whole default grid, 6,000 episodes: surely a mistake
        raise ExperimentError(
            f"{path}: the file is empty; an experiment names what it runs (or extends one: "
            "extends: paper.yaml)"
        )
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
        what = "is a folder, not a file" if parent_path.is_dir() else "no such file"
        raise ExperimentError(f"{path}: extends: {what}: {parent_path}")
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


def _choice(value: Any, where: str, choices: tuple[str, ...]) -> str:
    if value not in choices:
        raise ExperimentError(f"{where}: expected one of {', '.join(choices)}, got {value!r}")
    return value


def _list(value: Any, where: str) -> list[Any]:
    if not isinstance(value, list) or not value:
        raise ExperimentError(f"{where}: expected a non-empty list, got {value!r}")
    return value


def _unique(items: list[Any], value: list[Any], where: str) -> tuple[Any, ...]:
    """``items`` (the validated, hashable entries of the list ``value``), without duplicates."""
    if len(set(items)) != len(items):
        raise ExperimentError(f"{where}: duplicate entries in {value!r}")
    return tuple(items)


def parse_experiment(data: Any, *, source: str) -> Experiment:
    """Validate a (merged) experiment mapping; errors are prefixed with ``source``."""
    try:
        return _parse(data, source)
    except ExperimentError as exc:
        raise ExperimentError(f"{source}: {exc}") from None
    except (CompanionError, ScenarioError) as exc:
        text = str(exc)  # a scenario's error already names the file (and the disturbance)
        raise ExperimentError(text if text.startswith(source) else f"{source}: {text}") from None


#: The plant's period in every grid (the paper's; an experiment has no ``dynamics`` key).
GRID_DT_S = 0.1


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
    episodes = _int(d["episodes"], "episodes", 1, SEED_STRIDE - 1)

    disturbances = []
    for i, v in enumerate(_list(d["disturbances"], "disturbances")):
        if not isinstance(v, str) or v not in DISTURBANCE_CODES:
            raise ExperimentError(
                f"disturbances[{i}]: expected one of {', '.join(DISTURBANCE_CODES)}, got {v!r}"
            )
        disturbances.append(v)
    _unique(disturbances, d["disturbances"], "disturbances")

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
    _unique(observations, d["observations"], "observations")

    models = []
    for i, v in enumerate(_list(d["models"], "models")):
        try:
            models.append(GridModel.parse(v))
        except (ValueError, TypeError):
            choices = ", ".join([m.value for m in ModelKind] + list(ORACLE_MODELS))
            raise ExperimentError(f"models[{i}]: expected one of {choices}, got {v!r}") from None
    _unique(models, d["models"], "models")

    noise_std = _num(d["noise_std"], "noise_std", minimum=0.0)
    if noise_std == 0 and any(o.observation == "partial" for o in observations):
        raise ExperimentError("noise_std: partial observation needs noise_std > 0")
    burn_in = _int(d["burn_in_steps"], "burn_in_steps", 0)
    burn_in_source = _choice(d["burn_in_source"], "burn_in_source", BURN_IN_SOURCES)
    kf_covariance = _choice(d["kf_covariance"], "kf_covariance", KF_COVARIANCES)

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
    # what each simulated episode sets itself (simbridge.sim.episode.run_episode): written in
    # the file it would be listed as a setting in tables.md and have no effect
    # (the values they take anyway, e.g. config/companion.yaml's blocks pasted in, are fine)
    if "dt_s" in pilot_data and pilot_data["dt_s"] != GRID_DT_S:
        raise ExperimentError(
            f"pilot.dt_s: the Pilot steps once per plant step, every {GRID_DT_S} s in these "
            f"grids (the paper's); it is not a setting of an experiment (got {pilot_data['dt_s']})"
        )
    navigation = pilot_data.get("navigation")
    goal = navigation.get("goal") if isinstance(navigation, dict) else None
    if goal is not None and list(goal) != [0, 0]:
        raise ExperimentError(
            "pilot.navigation.goal: each episode's goal is its scenario's target (the origin "
            f"in these grids, the paper's); it is not a setting of an experiment (got {goal})"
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

    scenario_keys = {k: d[k] for k in _OPTIONAL_SCENARIO_KEYS if d.get(k) is not None}
    plants = _plant_variants(d.get("plants"))
    if plants and "plant" in scenario_keys:
        raise ExperimentError(
            "plant, plants: exclude each other (plant: one plant for the whole grid; plants: "
            "a plant axis, each variant with its own plant)"
        )
    exp = Experiment(
        plants=plants,
        scenario_keys=scenario_keys,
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
        burn_in_source=burn_in_source,
        kf_covariance=kf_covariance,
        distributions=distributions,
        reach_radius_m=reach,
        fail_distance_m=fail,
        max_steps=max_steps,
        pilot=pilot,
        figure_index=figure_index,
        mapping=d,
    )
    observation = "partial" if noise_std > 0 else "total"
    for v in plants or (None,):  # validates the scenario side once, early
        one = exp if v is None else exp.variant(v.name)
        try:
            for dist in exp.disturbances:
                one.scenario_spec(dist, observation)
        except ScenarioError as exc:
            if v is None:
                raise
            raise ExperimentError(f"plants ({v.name}): {exc}") from None
    return exp


def _plant_variants(value: Any) -> tuple[PlantVariant, ...]:
    """The ``plants:`` axis (module docstring): each entry's keys, name and plant checked."""
    if value is None:
        return ()
    variants = []
    for i, entry in enumerate(_list(value, "plants")):
        where = f"plants[{i}]"
        if not isinstance(entry, dict):
            raise ExperimentError(
                f"{where}: expected a mapping {{name: ..., plant: ...}}, got {entry!r}"
            )
        for key in entry:
            if key not in _VARIANT_KEYS:
                raise ExperimentError(
                    f"{where}.{key}: unknown key (expected one of: {', '.join(_VARIANT_KEYS)})"
                )
        for key in _VARIANT_KEYS:
            if entry.get(key) is None:
                raise ExperimentError(f"{where}.{key}: missing")
        name = entry["name"]
        if not isinstance(name, str) or not _VARIANT_NAME.fullmatch(name):
            raise ExperimentError(
                f"{where}.name: expected a name of letters, digits, '.', '_', '-' (not first), "
                f"got {name!r}"
            )
        try:
            parse_plant(entry["plant"], where=f"{where}.plant")
        except ScenarioError as exc:
            raise ExperimentError(str(exc)) from None
        variants.append(PlantVariant(name, copy.deepcopy(entry["plant"])))
    names = [v.name for v in variants]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise ExperimentError(f"plants: duplicate names {', '.join(map(repr, dupes))}")
    return tuple(variants)


