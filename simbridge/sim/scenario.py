"""Scenario files: the disturbed AUV one episode runs in.

Shape (``config/scenarios/<type>.yaml``)::

    disturbance: {type: swirl, k: 1.2, x0: 2.0, y0: -3.0}
    initial_state: [7.0, 6.0, 0.0, -0.5]
    observation: {noise_std: 0.1}      # 0 means total observation
    target: [0.0, 0.0]                 # optional: the goal (north, east) m, default the origin
    autopilot: ardusub                 # optional: ideal | ardusub (default: the command's)
    position_source: dvl               # optional: dvl | gps | none (ardusub: none refuses GUIDED)
    dynamics: {dt: 0.1, friction: 0.5}                           # optional
    episode: {reach_radius: 1.0, fail_distance: 20.0, max_steps: 500}  # optional; reach 0: never
    plant: bluerov2                    # optional: paper (default) | bluerov2 | a mapping
                                       # (simbridge.sim.plants.spec.parse_plant)
    sensors: {dvl: {...}, fix: {...}}  # optional, bluerov2 only (simbridge.sim.sensors)

Types and keys: none; constant (k, alpha); hcurrent (k, y0, width); vcurrent (k, x0, width);
swirl (k, x0, y0).  A parameter or the initial state left out is sampled with the seed from the
paper's distributions (Section 4.1.1: k ~ U[-1.5, 1.5], x0, y0 ~ N(0, 3), alpha ~ U[0, 2π),
width ~ N(5, 1)); initial states follow the authors' code: U[-10, 10]^2 x U[-2, 2]^2.
The reach test (``reach_radius``), the failure distance and the cost are taken relative to the
``target`` (the paper's target is the origin).

``plant:`` absent (None) is today's paper plant, exactly; ``plant: {model: paper, ...}`` sets its
mismatch knobs.  ``plant: bluerov2`` reads the disturbance as water velocity
(:mod:`simbridge.sim.water`).  On bluerov2 the observation is not eq. 7: ``noise_std > 0``
("partial") means the vehicle's own fused estimate from ``sensors:`` (their defaults when the
key is absent), ``noise_std == 0`` ("total") the exact state (:mod:`simbridge.sim.plants.truth`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from companion.errors import CompanionError
from companion.nav.config import read_yaml
from companion.nav.model import PARAM_NAMES, Disturbance, DisturbanceKind
from simbridge.errors import ScenarioError
from simbridge.sim.plants.spec import (
    BlueROV2Spec,
    PaperPlantSpec,
    check_mapping,
    check_number,
    parse_plant,
)
from simbridge.sim.sensors import SensorSpec, parse_sensors

__all__ = [
    "Distributions",
    "ScenarioSpec",
    "Scenario",
    "EpisodeStreams",
    "episode_streams",
    "load_scenario",
    "parse_scenario",
    "scenario_names",
    "observation_noise",
    "DEFAULT_SCENARIO",
    "AUTOPILOTS",
    "POSITION_SOURCES",
    "plant_as_dict",
    "sensors_as_dict",
]

REPO_CONFIG = Path(__file__).resolve().parents[2] / "config"

#: ``autopilot:`` values (simbridge.sim.profiles.AutopilotKind) and ``position_source:`` values
AUTOPILOTS = ("ideal", "ardusub")
POSITION_SOURCES = ("dvl", "gps", "none")

#: The embedded default scenario (used when no file is found by name): a swirl.
DEFAULT_SCENARIO: dict[str, Any] = {
    "disturbance": {"type": "swirl", "k": 1.2, "x0": 2.0, "y0": -3.0},
    "initial_state": [7.0, 6.0, 0.0, -0.5],
    "observation": {"noise_std": 0.1},
}


#: Initial positions drawn at most this often to find one outside the reach radius (the box's
#: corners outside it must not be vanishingly small: see ``_parse``).
_MAX_INITIAL_DRAWS = 10_000


@dataclass(frozen=True)
class Distributions:
    """Where unspecified scenario values are drawn from (defaults: the paper, Section 4.1.1)."""

    k_range: tuple[float, float] = (-1.5, 1.5)
    center_std: float = 3.0
    width_mean: float = 5.0
    width_std: float = 1.0
    width_min: float = 0.5
    position_range: float = 10.0
    velocity_range: float = 2.0

    def __post_init__(self) -> None:
        if len(self.k_range) != 2:
            raise ScenarioError(f"k_range: expected [low, high], got {list(self.k_range)}")
        lo, hi = self.k_range
        if not lo <= hi:
            raise ScenarioError(
                f"k_range: expected [low, high] with low <= high, got {self.k_range}"
            )
        for name in ("center_std", "width_std", "position_range", "velocity_range"):
            if getattr(self, name) < 0:
                raise ScenarioError(f"{name}: expected >= 0, got {getattr(self, name)}")
        if not self.width_min > 0:
            raise ScenarioError(f"width_min: expected > 0, got {self.width_min}")


@dataclass(frozen=True)
class EpisodeStreams:
    """Independent random streams of one seed (common random numbers across models)."""

    scenario: np.random.Generator
    initial: np.random.Generator
    noise: np.random.Generator
    exploration: np.random.Generator
    #: the plant's own randomness (paper: process noise; bluerov2: turbulence)
    plant: np.random.Generator | None = None
    #: the vehicle's sensors (bluerov2: DVL and position-fix noise, DVL dropouts)
    sensors: np.random.Generator | None = None


def episode_streams(seed: int) -> EpisodeStreams:
    """Six independent generators spawned from ``SeedSequence(seed)``: the first four are the
    children 0-3 that ``spawn(4)`` gave before the plant and sensor streams (4, 5) existed, so
    every existing stream is unchanged."""
    if seed < 0:
        raise ScenarioError(f"seed: expected an integer >= 0, got {seed}")
    children = np.random.SeedSequence(seed).spawn(6)
    return EpisodeStreams(*(np.random.default_rng(c) for c in children))


def plant_as_dict(plant: PaperPlantSpec | BlueROV2Spec) -> dict[str, Any]:
    """The ``plant:`` mapping that :func:`parse_plant` reads back as ``plant``."""
    if isinstance(plant, PaperPlantSpec):
        out: dict[str, Any] = {"model": "paper"}
        if plant.drag is not None:
            out["drag"] = list(plant.drag)
        return out | {
            "process_noise_std": plant.process_noise_std,
            "actuator_lag_s": plant.actuator_lag_s,
        }
    out = {"model": "bluerov2", "speed_scale": plant.speed_scale, "heading": plant.heading_rad}
    if plant.turbulence is not None:
        t = plant.turbulence
        out["turbulence"] = {"intensity": t.intensity_m_s, "time_constant": t.time_constant_s}
    return out


def sensors_as_dict(sensors: SensorSpec) -> dict[str, Any]:
    """The ``sensors:`` mapping that :func:`parse_sensors` reads back as ``sensors``."""
    s = sensors
    return {
        "dvl": {
            "noise_std": s.dvl_noise_std_m_s,
            "rate_hz": s.dvl_rate_hz,
            "dropout": s.dvl_dropout,
        },
        "fix": {
            "noise_std": s.fix_noise_std_m,
            "rate_hz": s.fix_rate_hz,
            "latency_s": s.fix_latency_s,
        },
        "estimator": {"accel_noise_std": s.accel_noise_std_m_s2},
    }


@dataclass(frozen=True)
class Scenario:
    """A fully specified episode environment."""

    disturbance: Disturbance
    initial_state: tuple[float, float, float, float]
    noise_std: float = 0.0
    dt_s: float = 0.1
    friction_per_s: float = 0.5
    reach_radius_m: float = 1.0
    fail_distance_m: float = 20.0
    max_steps: int = 500
    name: str = "scenario"
    target_ne_m: tuple[float, float] = (0.0, 0.0)
    #: ``autopilot:`` ideal | ardusub, None when the file says nothing (each command's default)
    autopilot: str | None = None
    #: ``position_source:`` dvl | gps | none: what gives the vehicle an absolute position
    position_source: str = "dvl"
    #: ``plant:`` None: the paper's plant exactly (today's); else the parsed spec
    plant: PaperPlantSpec | BlueROV2Spec | None = None
    #: ``sensors:`` None: the defaults (bluerov2) / none (paper)
    sensors: SensorSpec | None = None

    @property
    def is_bluerov2(self) -> bool:
        return isinstance(self.plant, BlueROV2Spec)

    @property
    def target_state(self) -> np.ndarray:
        """``(4,)`` the reference state: at rest on the target."""
        return np.array([self.target_ne_m[0], self.target_ne_m[1], 0.0, 0.0])

    def with_noise(self, noise_std: float) -> Scenario:
        from dataclasses import replace

        return replace(self, noise_std=float(noise_std))

    def as_dict(self) -> dict[str, Any]:
        return {
            "disturbance": {"type": self.disturbance.kind.value, **self.disturbance.as_dict()},
            "initial_state": list(self.initial_state),
            "observation": {"noise_std": self.noise_std},
            "target": list(self.target_ne_m),
            "dynamics": {"dt": self.dt_s, "friction": self.friction_per_s},
            "episode": {
                "reach_radius": self.reach_radius_m,
                "fail_distance": self.fail_distance_m,
                "max_steps": self.max_steps,
            },
            **({"autopilot": self.autopilot} if self.autopilot is not None else {}),
            **(
                {"position_source": self.position_source}
                if self.position_source != "dvl"
                else {}
            ),
            **({"plant": plant_as_dict(self.plant)} if self.plant is not None else {}),
            **({"sensors": sensors_as_dict(self.sensors)} if self.sensors is not None else {}),
        }


@dataclass(frozen=True)
class ScenarioSpec:
    """A scenario as written in a file: parameters may be missing (None), to be sampled."""

    kind: DisturbanceKind
    params: dict[str, float | None]
    initial_state: tuple[float, ...] | None
    noise_std: float | None
    dt_s: float = 0.1
    friction_per_s: float = 0.5
    reach_radius_m: float = 1.0
    fail_distance_m: float = 20.0
    max_steps: int = 500
    name: str = "scenario"
    distributions: Distributions = field(default_factory=Distributions)
    target_ne_m: tuple[float, float] = (0.0, 0.0)
    autopilot: str | None = None
    position_source: str = "dvl"
    plant: PaperPlantSpec | BlueROV2Spec | None = None
    sensors: SensorSpec | None = None

    def resolve(self, streams: EpisodeStreams, *, noise_std: float | None = None) -> Scenario:
        """Fill in what the file left out, from the seed's scenario and initial streams.

        All values are drawn in a fixed order whether or not the file sets them, so that two
        specs differing in one key still share every other draw.
        """
        dist = self.distributions
        rng = streams.scenario
        drawn = {
            "k": rng.uniform(*dist.k_range),
            "alpha": rng.uniform(0.0, 2.0 * math.pi),
            "x0": rng.normal(0.0, dist.center_std),
            "y0": rng.normal(0.0, dist.center_std),
            "width": max(dist.width_min, rng.normal(dist.width_mean, dist.width_std)),
        }
        values = {
            name: (drawn[name] if self.params.get(name) is None else self.params[name])
            for name in PARAM_NAMES[self.kind]
        }
        disturbance = Disturbance.from_dict(self.kind, values)  # type: ignore[arg-type]
        rng0 = streams.initial
        target = np.array(self.target_ne_m)
        for _ in range(_MAX_INITIAL_DRAWS):
            pos = rng0.uniform(-dist.position_range, dist.position_range, size=2)
            vel = rng0.uniform(-dist.velocity_range, dist.velocity_range, size=2)
            if np.hypot(*(pos - target)) > self.reach_radius_m:
                break
        else:
            if self.initial_state is None:
                raise ScenarioError(
                    f"{self.name}: no initial position in +-{dist.position_range} m (position_"
                    f"range) outside reach_radius {self.reach_radius_m} m in "
                    f"{_MAX_INITIAL_DRAWS} draws"
                )
        s0 = self.initial_state if self.initial_state is not None else (*pos, *vel)
        noise = noise_std if noise_std is not None else self.noise_std
        return Scenario(
            disturbance=disturbance,
            initial_state=tuple(float(v) for v in s0),  # type: ignore[arg-type]
            noise_std=float(noise if noise is not None else 0.0),
            dt_s=self.dt_s,
            friction_per_s=self.friction_per_s,
            reach_radius_m=self.reach_radius_m,
            fail_distance_m=self.fail_distance_m,
            max_steps=self.max_steps,
            name=self.name,
            target_ne_m=self.target_ne_m,
            autopilot=self.autopilot,
            position_source=self.position_source,
            plant=self.plant,
            sensors=self.sensors,
        )


# --------------------------------------------------------------------------- parsing


#: the scenario's validators are the plant spec's (each error names the key)
_number = check_number
_mapping = check_mapping


def parse_scenario(
    data: Any, *, source: str, distributions: Distributions | None = None
) -> ScenarioSpec:
    """Validate a scenario mapping; every error names ``source`` and the offending key."""
    try:
        return _parse(data, source, distributions or Distributions())
    except ScenarioError as exc:
        raise ScenarioError(f"{source}: {exc}") from None


def _parse(data: Any, source: str, distributions: Distributions) -> ScenarioSpec:
    top = _mapping(
        data,
        "scenario",
        (
            "disturbance",
            "initial_state",
            "observation",
            "target",
            "dynamics",
            "episode",
            "autopilot",
            "position_source",
            "plant",
            "sensors",
        ),
    )
    if "disturbance" not in top:
        raise ScenarioError("disturbance: missing (expected e.g. {type: swirl, k: 1.2, ...})")
    dist = top["disturbance"]
    if not isinstance(dist, dict) or "type" not in dist:
        raise ScenarioError(
            f"disturbance.type: missing (expected one of: "
            f"{', '.join(k.value for k in DisturbanceKind)})"
        )
    try:
        kind = DisturbanceKind(dist["type"])
    except ValueError:
        raise ScenarioError(
            f"disturbance.type: expected one of {', '.join(k.value for k in DisturbanceKind)},"
            f" got {dist['type']!r}"
        ) from None
    names = PARAM_NAMES[kind]
    _mapping(dist, "disturbance", ("type", *names))
    params: dict[str, float | None] = {}
    for name in names:
        if dist.get(name) is None:
            params[name] = None
            continue
        params[name] = _number(dist[name], f"disturbance.{name}", positive=(name == "width"))
    s0 = top.get("initial_state")
    initial: tuple[float, ...] | None = None
    if s0 is not None:
        if not isinstance(s0, list) or len(s0) != 4:
            raise ScenarioError(
                f"initial_state: expected a list of 4 numbers [x, y, vx, vy], got {s0!r}"
            )
        initial = tuple(_number(v, f"initial_state[{i}]") for i, v in enumerate(s0))
    target = (0.0, 0.0)
    if top.get("target") is not None:
        t = top["target"]
        if not isinstance(t, list) or len(t) != 2:
            raise ScenarioError(f"target: expected [north, east] in metres, got {t!r}")
        target = (_number(t[0], "target[0]"), _number(t[1], "target[1]"))
    noise_std: float | None = None
    if top.get("observation") is not None:
        obs = _mapping(top["observation"], "observation", ("noise_std",))
        if obs.get("noise_std") is not None:
            noise_std = _number(obs["noise_std"], "observation.noise_std", nonneg=True)
    dyn = _mapping(top.get("dynamics") or {}, "dynamics", ("dt", "friction"))
    ep = _mapping(
        top.get("episode") or {}, "episode", ("reach_radius", "fail_distance", "max_steps")
    )
    max_steps = ep.get("max_steps", 500)
    if isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1:
        raise ScenarioError(f"episode.max_steps: expected an integer >= 1, got {max_steps!r}")
    reach = _number(ep.get("reach_radius", 1.0), "episode.reach_radius", nonneg=True)
    fail = _number(ep.get("fail_distance", 20.0), "episode.fail_distance", positive=True)
    if not fail > reach:
        raise ScenarioError(f"episode.fail_distance: expected > reach_radius ({reach}), got {fail}")
    if initial is not None and math.hypot(initial[0] - target[0], initial[1] - target[1]) >= fail:
        raise ScenarioError(
            f"initial_state: starts at or beyond fail_distance ({fail} m) from the target"
        )
    if initial is None and reach >= distributions.position_range * math.sqrt(2):
        raise ScenarioError(
            f"episode.reach_radius: {reach} m covers every initial position drawn from +-"
            f"{distributions.position_range} m (distributions.position_range): set initial_state"
        )
    autopilot = top.get("autopilot")
    if autopilot is not None and autopilot not in AUTOPILOTS:
        raise ScenarioError(
            f"autopilot: expected one of {', '.join(AUTOPILOTS)}, got {autopilot!r}"
        )
    position_source = top.get("position_source", "dvl")
    if position_source not in POSITION_SOURCES:
        raise ScenarioError(
            f"position_source: expected one of {', '.join(POSITION_SOURCES)}, "
            f"got {position_source!r}"
        )
    plant = None if top.get("plant") is None else parse_plant(top["plant"])
    sensors = None
    if top.get("sensors") is not None:
        if not isinstance(plant, BlueROV2Spec):
            raise ScenarioError(
                "sensors: only with plant: bluerov2 (the paper plant's observation is eq. 7's "
                "noise, observation.noise_std)"
            )
        sensors = parse_sensors(top["sensors"])
    return ScenarioSpec(
        autopilot=autopilot,
        position_source=position_source,
        plant=plant,
        sensors=sensors,
        kind=kind,
        params=params,
        initial_state=initial,
        noise_std=noise_std,
        dt_s=_number(dyn.get("dt", 0.1), "dynamics.dt", positive=True),
        friction_per_s=_number(dyn.get("friction", 0.5), "dynamics.friction", nonneg=True),
        reach_radius_m=reach,
        fail_distance_m=fail,
        max_steps=max_steps,
        name=Path(source).stem,
        distributions=distributions,
        target_ne_m=target,
    )


def observation_noise(spec: ScenarioSpec, mode: str | None) -> float | None:
    """The ``--observation`` flag: ``total`` is no noise, ``partial`` the file's ``noise_std``
    (0.1 if the file sets none or 0), ``None`` leaves it to the file."""
    if mode is None:
        return None
    if mode == "total":
        return 0.0
    if mode == "partial":
        return spec.noise_std if spec.noise_std else 0.1
    raise ScenarioError(f"observation: expected total or partial, got {mode!r}")


def scenario_names() -> list[str]:
    """Names of the scenarios shipped in ``config/scenarios``."""
    folder = REPO_CONFIG / "scenarios"
    return sorted(p.stem for p in folder.glob("*.yaml")) if folder.is_dir() else []


def load_scenario(name_or_file: str | None) -> ScenarioSpec:
    """A scenario by file path or by name (``config/scenarios/<name>.yaml`` in the working
    directory, then in the repository); ``None`` or ``"default"`` gives the embedded default."""
    if name_or_file in (None, "default"):
        return parse_scenario(DEFAULT_SCENARIO, source="default")
    assert name_or_file is not None
    candidates = [Path(name_or_file)]
    if not name_or_file.endswith((".yaml", ".yml")):
        candidates += [
            Path("config/scenarios") / f"{name_or_file}.yaml",
            REPO_CONFIG / "scenarios" / f"{name_or_file}.yaml",
        ]
    for path in candidates:
        if path.is_file():
            try:
                data = read_yaml(path)
            except CompanionError as exc:
                raise ScenarioError(f"cannot read scenario: {exc}") from None
            spec = parse_scenario(data, source=str(path))
            return spec
    if Path(name_or_file).is_dir():
        raise ScenarioError(f"scenario {name_or_file!r}: is a folder, not a scenario file")
    known = ", ".join(scenario_names()) or "(none found)"
    raise ScenarioError(
        f"scenario {name_or_file!r}: no such file, and not a known name (known: {known})"
    )
