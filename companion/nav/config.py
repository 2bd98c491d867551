"""Frozen, validated configuration read once from YAML.

:func:`load_mapping` turns a YAML mapping into a (nested) frozen dataclass, checking every key
against the dataclass fields: an unknown key, a wrong type or a value out of range raises
:class:`ConfigError` naming the file, the dotted key and what was expected.  Range checks live in
each dataclass's ``__post_init__`` (which raises ``ConfigError`` with the field name; the loader
prefixes the file and the path).

Defaults are the paper's Section 4.1: dt = 0.1 s, k_f = 0.5 1/s, N0 = 20, Q = diag(100,100,1,1),
R = diag(0.1,0.1), |x|,|y| <= 10 m, |v| <= 2 m/s, |u| <= 2 m/s^2, re-estimation every 5 steps,
entries of the estimated matrices below 0.01 set to 0.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from companion.errors import ConfigError
from companion.nav.disturbance import FdeOptions
from companion.nav.mpc import MpcSettings
from companion.nav.navigation import NavigationConfig
from companion.nav.thrust import ThrusterSpec
from companion.nav.trajectory import TrajectoryOptions

__all__ = [
    "ModelKind",
    "StateEstimatorKind",
    "DisturbanceFit",
    "ResidualModel",
    "SampleSource",
    "IdentificationMethod",
    "Eq21Samples",
    "ExplorationConfig",
    "IdentificationConfig",
    "KalmanConfig",
    "PilotConfig",
    "load_mapping",
    "read_yaml",
    "load_pilot_config",
]


class ModelKind(enum.StrEnum):
    """Which model the Pilot uses (paper Section 4.3, plus our offset-free variants)."""

    K = "K"  # known A, B (eq 34), no disturbance estimate
    T = "T"  # transition estimator alone, eq 19
    TCDE = "TCDE"  # transition + constant disturbance estimator, Algorithm 2
    TFDE = "TFDE"  # transition + full disturbance estimator, Algorithm 1
    TCDE_D = "TCDE+D"  # TCDE with the estimated field inside the MPC prediction
    TFDE_D = "TFDE+D"  # TFDE with the estimated field inside the MPC prediction

    @property
    def estimates_transition(self) -> bool:
        return self is not ModelKind.K

    @property
    def disturbance_estimator(self) -> str | None:
        if self in (ModelKind.TCDE, ModelKind.TCDE_D):
            return "cde"
        if self in (ModelKind.TFDE, ModelKind.TFDE_D):
            return "fde"
        return None

    @property
    def disturbance_in_prediction(self) -> bool:
        return self in (ModelKind.TCDE_D, ModelKind.TFDE_D)


class StateEstimatorKind(enum.StrEnum):
    NONE = "none"
    KF = "kf"


class DisturbanceFit(enum.StrEnum):
    """How TCDE/TFDE combine the field fit with least squares (see companion.nav.joint)."""

    JOINT = "joint"  # min over (A, B, p) of one sum of squares (variable projection)
    ALTERNATING = "alternating"  # the paper's Algorithm 1/2: eq 22 with the previous model


class SampleSource(enum.StrEnum):
    """What the least-squares window stores as s_n: the state estimate (paper) or the raw
    observation (decouples identification from a KF running on the model being identified)."""

    ESTIMATE = "estimate"
    OBSERVATION = "observation"


class ResidualModel(enum.StrEnum):
    """Which model gives the eq. 22 residuals in the alternating form."""

    ESTIMATED = "estimated"  # the paper: the previous Â, B̂
    KNOWN = "known"  # the authors' code: the true Δ and k_f


class Eq21Samples(enum.StrEnum):
    """Which samples the paper method's eq. 21 (least squares with the field) uses."""

    FDE = "fde"  # the last fde.max_samples, the same ones the field is fitted on (the paper's M)
    WINDOW = "window"  # the whole identification window (the authors' estimators.py)


class IdentificationMethod(enum.StrEnum):
    """Which re-estimation ``companion.nav.updates.identify`` runs."""

    #: output error over the whole window, kinematics and field jointly (companion.nav.trajectory)
    TRAJECTORY = "trajectory"
    PAPER = "paper"  # eq. 19/21 with Algorithm 1/2, or their joint least-squares form


class NewGoalExploration(enum.StrEnum):
    """Whether the Pilot orbits a new goal (:class:`ExplorationConfig.at_new_goal`)."""

    NEVER = "never"
    ALWAYS = "always"
    UNCONFIDENT = "unconfident"


@dataclass(frozen=True)
class ExplorationConfig:
    """The excitation that lets the identification see the kinematics and the field.

    * the first ``steps`` steps (and until a first model is accepted) are open loop: random
      controls uniform in the actuator box, a new draw every ``hold_steps`` steps and held in
      between (1, the default and the paper's: a new draw every step);
    * the next ``dither_steps`` steps are the MPC's command plus a dither, uniform in
      ``dither_amplitude`` times the actuator box, a new draw every ``dither_hold_steps`` steps,
      clipped to the box (0, the default: no dither).  The closed loop's command compensates the
      field, so without it command and field are nearly collinear in the window;
    * the next ``orbit_steps`` steps (counted from ``steps`` too, with the dither if both) the
      MPC tracks a point on the circle of ``orbit_radius_m`` round the goal (0, the default:
      the goal itself): with ``orbit_lead_deg`` set, the point ``orbit_lead_deg`` degrees ahead
      of the vehicle's own bearing from the goal (the vehicle comes onto the circle and goes
      round it); without, a point circling the goal once per ``orbit_period_s`` seconds from a
      random phase.  The path bends round the goal, where the per-step cost is low, and shows
      the field in more directions than the straight approach does.

    Every draw comes from the Pilot's ``rng``: one ``uniform(-bound, bound)`` ``(2,)`` per
    open-loop or dither draw, one ``uniform(0, 2 pi)`` for the timed orbit's phase.
    """

    steps: int = 20
    hold_steps: int = 1
    dither_steps: int = 0
    dither_amplitude: float = 0.5
    dither_hold_steps: int = 1
    orbit_steps: int = 60
    orbit_radius_m: float = 3.0
    orbit_period_s: float = 8.0
    orbit_lead_deg: float | None = 45.0
    #: At a new goal (:meth:`companion.nav.pilot.Pilot.set_goal`: a mission item, a new
    #: target) orbit it again for ``orbit_steps``: ``never``; ``always``; ``unconfident``: when
    #: the identification is not confident of its family (the selected family's statistic is
    #: not ``confident_lr`` above every other's; for "no field", the best field's is not
    #: ``confident_lr`` below the threshold).
    at_new_goal: NewGoalExploration = NewGoalExploration.UNCONFIDENT
    confident_lr: float = 40.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "at_new_goal", NewGoalExploration(self.at_new_goal))
        if not (self.confident_lr >= 0 and math.isfinite(self.confident_lr)):
            raise ConfigError(f"confident_lr: expected a number >= 0, got {self.confident_lr}")
        if self.steps < 0:
            raise ConfigError(f"steps: expected an integer >= 0, got {self.steps}")
        if self.hold_steps < 1:
            raise ConfigError(f"hold_steps: expected an integer >= 1, got {self.hold_steps}")
        if self.dither_steps < 0:
            raise ConfigError(f"dither_steps: expected an integer >= 0, got {self.dither_steps}")
        if not 0 < self.dither_amplitude <= 1:
            raise ConfigError(
                "dither_amplitude: expected 0 < value <= 1 (a share of the actuator box), got "
                f"{self.dither_amplitude}"
            )
        if self.dither_hold_steps < 1:
            raise ConfigError(
                f"dither_hold_steps: expected an integer >= 1, got {self.dither_hold_steps}"
            )
        if self.orbit_steps < 0:
            raise ConfigError(f"orbit_steps: expected an integer >= 0, got {self.orbit_steps}")
        if not self.orbit_radius_m > 0:
            raise ConfigError(
                f"orbit_radius_m: expected a positive number of metres, got {self.orbit_radius_m}"
            )
        if not self.orbit_period_s > 0:
            raise ConfigError(
                f"orbit_period_s: expected a positive number of seconds, got {self.orbit_period_s}"
            )
        if self.orbit_lead_deg is not None and not -90 < self.orbit_lead_deg < 90:
            raise ConfigError(
                "orbit_lead_deg: expected -90 < degrees < 90 (ahead of the vehicle's bearing), "
                f"got {self.orbit_lead_deg}"
            )


@dataclass(frozen=True)
class IdentificationConfig:
    """Least squares (19)/(21) over a window of samples, re-run every ``every`` steps."""

    every: int = 5
    zero_threshold: float = 0.01
    window: int = 1000
    min_samples: int = 10
    max_condition: float = 1e8
    max_standard_error: float | None = None  # e.g. 0.2: refuse a model this uncertain
    ridge: float = 0.0
    disturbance_fit: DisturbanceFit = DisturbanceFit.JOINT
    residual_model: ResidualModel = ResidualModel.ESTIMATED
    samples: SampleSource = SampleSource.OBSERVATION
    method: IdentificationMethod = IdentificationMethod.TRAJECTORY
    #: ``paper`` method with a field estimator: eq. 21 on the FDE's samples or the whole window.
    eq21_samples: Eq21Samples = Eq21Samples.FDE
    #: An update started at step n is applied at the start of step n + d; 0 computes and
    #: applies it inside step n (the inline behaviour of the paper's pipeline).
    apply_delay_steps: int = 5

    def __post_init__(self) -> None:
        if self.apply_delay_steps < 0:
            raise ConfigError(
                f"apply_delay_steps: expected an integer >= 0, got {self.apply_delay_steps}"
            )
        if self.every < 1:
            raise ConfigError(f"every: expected an integer >= 1, got {self.every}")
        if not 0 <= self.zero_threshold < 1:
            raise ConfigError(f"zero_threshold: expected 0 <= value < 1, got {self.zero_threshold}")
        if self.min_samples < 6:
            raise ConfigError(
                f"min_samples: expected >= 6 (4 states + 2 inputs per row), got {self.min_samples}"
            )
        if self.window < self.min_samples:
            raise ConfigError(
                f"window: expected >= min_samples ({self.min_samples}), got {self.window}"
            )
        if not self.max_condition > 1:
            raise ConfigError(f"max_condition: expected > 1, got {self.max_condition}")
        if self.max_standard_error is not None and not self.max_standard_error > 0:
            raise ConfigError(f"max_standard_error: expected > 0, got {self.max_standard_error}")
        if self.ridge < 0:
            raise ConfigError(f"ridge: expected >= 0, got {self.ridge}")


@dataclass(frozen=True)
class KalmanConfig:
    """KF on the (known or estimated) linear model; H = I, diagonal noise covariances."""

    observation_noise_std: tuple[float, ...] = (0.1, 0.1, 0.1, 0.1)
    process_noise_std: tuple[float, ...] = (0.01, 0.01, 0.05, 0.05)
    initial_std: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0)
    #: TCDE/TFDE: add the estimated field (dt * d̂ on the velocity rows) to the KF prediction.
    predict_with_disturbance: bool = True
    #: The full process-noise covariance Q ``4 x 4`` (rows of 4 numbers), replacing
    #: ``diag(process_noise_std²)`` when given, e.g. the authors' position-velocity terms.
    process_noise_covariance: tuple[tuple[float, ...], ...] | None = None

    def __post_init__(self) -> None:
        for name in ("observation_noise_std", "process_noise_std", "initial_std"):
            value = getattr(self, name)
            if len(value) != 4 or not all(v > 0 and math.isfinite(v) for v in value):
                raise ConfigError(f"{name}: expected 4 positive numbers, got {list(value)}")
        q = self.process_noise_covariance
        if q is not None:
            where = "process_noise_covariance"
            if len(q) != 4 or any(len(row) != 4 for row in q):
                raise ConfigError(f"{where}: expected 4 rows of 4 numbers, got {q!r}")
            m = np.array(q, dtype=float)
            if not np.all(np.isfinite(m)):
                raise ConfigError(f"{where}: expected finite numbers, got {q!r}")
            if not np.allclose(m, m.T, rtol=0.0, atol=1e-12):
                raise ConfigError(f"{where}: expected a symmetric matrix, got {q!r}")
            if float(np.linalg.eigvalsh(m).min()) <= 0.0:
                raise ConfigError(f"{where}: expected a positive definite matrix, got {q!r}")

    def process_noise_matrix(self) -> np.ndarray:
        """Q ``(4, 4)``: ``process_noise_covariance`` when given, else diag(process_noise_std²)."""
        if self.process_noise_covariance is not None:
            return np.array(self.process_noise_covariance, dtype=float)
        return np.diag(np.square(self.process_noise_std))


@dataclass(frozen=True)
class PilotConfig:
    """Everything one Pilot needs; ``dt_s`` is the control period (known to the companion)."""

    model: ModelKind = ModelKind.TFDE
    state_estimator: StateEstimatorKind = StateEstimatorKind.KF
    dt_s: float = 0.1
    known_friction_per_s: float = 0.5
    exploration: ExplorationConfig = field(default_factory=ExplorationConfig)
    identification: IdentificationConfig = field(default_factory=IdentificationConfig)
    kalman: KalmanConfig = field(default_factory=KalmanConfig)
    mpc: MpcSettings = field(default_factory=MpcSettings)
    fde: FdeOptions = field(default_factory=FdeOptions)
    trajectory: TrajectoryOptions = field(default_factory=TrajectoryOptions)
    navigation: NavigationConfig = field(default_factory=NavigationConfig)
    #: the vehicle's horizontal thrusters, to read its motor outputs (SERVO_OUTPUT_RAW) as a
    #: force (companion.nav.thrust)
    thrusters: ThrusterSpec = field(default_factory=ThrusterSpec)
    #: velocity setpoints (ArduSub's GUIDED) are v̂ + u * velocity_lead_s: how far ahead of the
    #: estimate the MPC's input u (m/s^2) places the target, s (companion.nav.navigation)
    velocity_lead_s: float = 1.0

    def __post_init__(self) -> None:
        if tuple(self.mpc.state_bound[:2]) != (10.0, 10.0):
            raise ConfigError(
                f"mpc.state_bound: the position entries ({list(self.mpc.state_bound[:2])}) are "
                "replaced by navigation.area (north and east limits, metres); keep them 10 and "
                "set navigation.area instead"
            )
        if not (self.dt_s > 0 and math.isfinite(self.dt_s)):
            raise ConfigError(f"dt_s: expected a positive number of seconds, got {self.dt_s}")
        if not (self.velocity_lead_s > 0 and math.isfinite(self.velocity_lead_s)):
            raise ConfigError(
                f"velocity_lead_s: expected a positive number of seconds, got "
                f"{self.velocity_lead_s}"
            )
        if not (self.known_friction_per_s >= 0 and math.isfinite(self.known_friction_per_s)):
            raise ConfigError(
                f"known_friction_per_s: expected a number >= 0, got {self.known_friction_per_s}"
            )

    def replace(self, **changes: Any) -> PilotConfig:
        return dataclasses.replace(self, **changes)


# --------------------------------------------------------------------------- loading


def _type_name(tp: Any) -> str:
    if isinstance(tp, type):
        if issubclass(tp, enum.Enum):
            return "one of " + ", ".join(repr(m.value) for m in tp)
        if dataclasses.is_dataclass(tp):
            return "a mapping"
        return {"float": "a number", "int": "an integer", "bool": "true or false"}.get(
            tp.__name__, tp.__name__
        )
    origin = typing.get_origin(tp)
    if origin is tuple:
        return "a list of numbers"
    return str(tp)


def _convert(value: Any, tp: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return _convert(value, args[0], where)
    if origin is tuple:
        (item_tp, *_rest) = typing.get_args(tp)
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where}: expected {_type_name(tp)}, got {value!r}")
        return tuple(_convert(v, item_tp, f"{where}[{i}]") for i, v in enumerate(value))
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a mapping, got {value!r}")
        return _build(tp, value, where)
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        try:
            return tp(value)
        except ValueError:
            raise ConfigError(f"{where}: expected {_type_name(tp)}, got {value!r}") from None
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{where}: expected a finite number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    raise ConfigError(f"{where}: unsupported field type {tp!r}")  # pragma: no cover


def _build(cls: type, data: dict[str, Any], where: str) -> Any:
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    prefix = f"{where}." if where else ""
    for key in data:
        if not isinstance(key, str):
            raise ConfigError(
                f"{prefix}{key!r}: expected a key name (text), got {type(key).__name__} {key!r}"
            )
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(
            f"{prefix}{unknown[0]}: unknown key (expected one of: {', '.join(sorted(fields))})"
        )
    kwargs = {name: _convert(v, hints[name], f"{prefix}{name}") for name, v in data.items()}
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        raise ConfigError(f"{prefix}{exc}" if where else str(exc)) from None


def load_mapping(cls: type, data: Any, *, source: str) -> Any:
    """Build dataclass ``cls`` from a YAML mapping; errors are prefixed with ``source``."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(
            f"{source}: expected a mapping at the top level, got {type(data).__name__}"
        )
    try:
        return _build(cls, data, "")
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None


@functools.cache
def _loader() -> Any:
    """PyYAML's SafeLoader with two changes for hand-written configs: a number in exponent form
    without a dot (``1e-2``, which YAML 1.1 reads as a string) is a float, as YAML 1.2 and
    Python read it (so a name such as ``1e3`` must be quoted to stay text); and a key given
    twice in one mapping is an error naming it (PyYAML keeps the last one without a word).
    Merge keys (``<<: *anchor``) still merge, and the mapping's own keys override them."""
    import re

    import yaml

    class Loader(yaml.SafeLoader):
        def construct_mapping(self, node: Any, deep: bool = False) -> Any:
            if isinstance(node, yaml.MappingNode):
                seen: dict[Any, Any] = {}
                for key_node, _value in node.value:
                    if key_node.tag == "tag:yaml.org,2002:merge":  # `<<: *anchor`: merged
                        continue  # by SafeLoader (its keys may be overridden, by design)
                    key = self.construct_object(key_node, deep=True)
                    try:
                        first = seen.setdefault(key, key_node)
                    except TypeError:  # an unhashable key: PyYAML's own error follows
                        continue
                    if first is not key_node:
                        line = first.start_mark.line + 1
                        raise yaml.constructor.ConstructorError(
                            "while constructing a mapping", node.start_mark,
                            f"found the key {key!r} twice (first on line {line})",
                            key_node.start_mark,
                        )  # fmt: skip
            return super().construct_mapping(node, deep=deep)

    Loader.add_implicit_resolver(
        "tag:yaml.org,2002:float",
        re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
        list("-+0123456789"),
    )
    return Loader


def read_yaml(path: str | Path) -> Any:
    """Parse a YAML file (:func:`_loader`: ``1e-2`` is a number, a repeated key an error); a
    missing or unreadable file, text that is not UTF-8 and invalid YAML are a ConfigError
    naming the file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text (byte {exc.start}: {exc.reason})") from None
    import yaml  # here: the companion on its built-in defaults reads no YAML

    try:
        return yaml.load(text, Loader=_loader())  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: invalid YAML: {exc}") from None
    except (ValueError, AttributeError) as exc:
        # a tagged scalar that is not one: `!!float x` (ValueError), `!!timestamp x` (PyYAML's
        # timestamp constructor fails with AttributeError when its pattern does not match)
        raise ConfigError(f"{path}: invalid YAML: {exc}") from None
    except RecursionError:
        raise ConfigError(f"{path}: invalid YAML: nested too deeply") from None


def load_pilot_config(path: str | Path | None = None, **overrides: Any) -> PilotConfig:
    """The companion's config file (``config/companion.yaml`` shape); None gives the defaults."""
    if path is None:
        cfg = PilotConfig()
    else:
        cfg = load_mapping(PilotConfig, read_yaml(path), source=str(path))
    return cfg.replace(**overrides) if overrides else cfg
