"""JSON schemas of the MCAP logs: Foxglove's (vendored, pinned: see ``VENDORED.md``) and ours.

Every message of a companion or simbridge log is JSON with one of these schemas:

* ``foxglove.*`` — verbatim copies of Foxglove's schemas (``@foxglove/schemas`` 2.1.0), so the
  Foxglove app renders the topics natively (3D panel, Log panel);
* ``auv.*.vN`` — the project's topics. Every one carries ``step``; matrices are flattened
  row-major (Foxglove plots no nested arrays); every property is required and no other property
  is allowed. The version is part of the name: change a schema, bump its ``vN``.

``strict_schema`` makes every declared property required (Foxglove's schemas leave some optional,
e.g. ``timestamp.sec``; every field is filled) and ``validator`` builds a
``jsonschema`` validator of the strict form (``jsonschema`` is a test dependency, imported lazily).
"""

from __future__ import annotations

import copy
import functools
import json
from pathlib import Path
from typing import Any

from companion.nav.model import DisturbanceKind

__all__ = [
    "FOXGLOVE_SCHEMAS",
    "PROJECT_SCHEMAS",
    "SCHEMA_DIR",
    "FOXGLOVE_PACKAGE_VERSION",
    "schema",
    "schema_bytes",
    "strict_schema",
    "validator",
]

SCHEMA_DIR = Path(__file__).resolve().parent
FOXGLOVE_PACKAGE_VERSION = "@foxglove/schemas 2.1.0"

FOXGLOVE_SCHEMAS: tuple[str, ...] = (
    "foxglove.FrameTransform",
    "foxglove.PoseInFrame",
    "foxglove.PosesInFrame",
    "foxglove.SceneUpdate",
    "foxglove.Log",
)

# ---------------------------------------------------------------------------- building blocks

_NUM: dict[str, Any] = {"type": "number"}
#: Solver outputs that may legitimately be non-finite (e.g. an infinite condition number) are
#: written as null: JSON has no NaN/Infinity.
_NUM_OR_NULL: dict[str, Any] = {"type": ["number", "null"]}
_INT: dict[str, Any] = {"type": "integer"}
_STEP: dict[str, Any] = {"type": "integer", "minimum": 0, "description": "Pilot step index n"}
_STR: dict[str, Any] = {"type": "string"}
_BOOL: dict[str, Any] = {"type": "boolean"}
_KIND: dict[str, Any] = {"type": "string", "enum": [k.value for k in DisturbanceKind]}


def _array(items: dict[str, Any], *sizes: int, description: str = "") -> dict[str, Any]:
    """An array schema; ``sizes`` lists the allowed lengths (none given: any length)."""
    out: dict[str, Any] = {"type": "array", "items": items}
    if sizes:
        out["minItems"] = min(sizes)
        out["maxItems"] = max(sizes)
    if description:
        out["description"] = description
    return out


def _object(title: str, description: str, **properties: dict[str, Any]) -> dict[str, Any]:
    """An object schema where every property is required and no other is allowed."""
    return {
        "title": title,
        "description": description,
        "type": "object",
        "properties": properties,
        "required": list(properties),
        "additionalProperties": False,
    }


def _state_fields() -> dict[str, dict[str, Any]]:
    return {
        "x_m": _NUM,
        "y_m": _NUM,
        "vx_m_s": _NUM,
        "vy_m_s": _NUM,
    }


_FIT = _object(
    "auv.FamilyFit",
    "One disturbance family's least-squares fit (FDE eq. 26-31 or CDE eq. 25)",
    kind=_KIND,
    param_names=_array(_STR),
    params=_array(_NUM_OR_NULL),
    objective=_NUM_OR_NULL,
    iterations=_INT,
    converged=_BOOL,
    selected=_BOOL,
)

#: The project's schemas, by name. Topic → schema: see ``companion.log.topics`` and
#: ``simbridge.vehicle.truthlog``.
PROJECT_SCHEMAS: dict[str, dict[str, Any]] = {
    "auv.Observation.v1": _object(
        "auv.Observation.v1",
        "The observation o_n the Pilot received at step n (LOCAL_POSITION_NED frame)",
        step=_STEP,
        **_state_fields(),
    ),
    "auv.StateEstimate.v1": _object(
        "auv.StateEstimate.v1",
        "State estimate after step n's KF update (= observation without KF); covariance is "
        "the 4x4 posterior flattened row-major, empty without KF",
        step=_STEP,
        **_state_fields(),
        distance_m=_NUM,
        has_covariance=_BOOL,
        covariance=_array(_NUM, 0, 16),
    ),
    "auv.Model.v1": _object(
        "auv.Model.v1",
        "Transition model in use after step n's identification: A (4x4) and B (4x2) "
        "flattened row-major, empty before the first accepted model",
        step=_STEP,
        model_version=_INT,
        has_model=_BOOL,
        a=_array(_NUM, 0, 16),
        b=_array(_NUM, 0, 8),
    ),
    "auv.Identification.v1": _object(
        "auv.Identification.v1",
        "Least-squares re-estimation of (A, B) at step n (eq. 19/21); only on re-estimation steps",
        step=_STEP,
        found=_BOOL,
        condition=_NUM_OR_NULL,
        reason=_STR,
        n_samples=_INT,
        model_version=_INT,
    ),
    "auv.Disturbance.v1": _object(
        "auv.Disturbance.v1",
        "Disturbance family and parameters in use after step n ('none' before any estimate)",
        step=_STEP,
        kind=_KIND,
        param_names=_array(_STR),
        params=_array(_NUM_OR_NULL),
        updated=_BOOL,
    ),
    "auv.DisturbanceFit.v1": _object(
        "auv.DisturbanceFit.v1",
        "Every family's fit at a re-estimation step and the selected one (Algorithms 1-2)",
        step=_STEP,
        found=_BOOL,
        selected_kind=_KIND,
        n_samples=_INT,
        elapsed_us=_NUM,
        reason=_STR,
        fits=_array(_FIT),
    ),
    "auv.MpcSolution.v1": _object(
        "auv.MpcSolution.v1",
        "The MPC's solution at step n (ran=false during exploration: fields are defaults); "
        "plan_u is (horizon x 2) and plan_s (plan_s_rows x 4), both flattened row-major and "
        "rounded to 1e-6",
        step=_STEP,
        phase=_STR,
        ran=_BOOL,
        found=_BOOL,
        status=_STR,
        solver_status=_STR,
        iterations=_INT,
        solve_time_us=_NUM_OR_NULL,
        fallback_reason=_STR,
        deadline_missed=_BOOL,
        max_slack=_NUM_OR_NULL,
        u0=_array(_NUM_OR_NULL, 0, 2),
        horizon=_INT,
        plan_u=_array(_NUM_OR_NULL),
        plan_s_rows=_INT,
        plan_s=_array(_NUM_OR_NULL),
    ),
    "auv.Command.v1": _object(
        "auv.Command.v1",
        "The acceleration command u_n sent at step n (inside the actuator box)",
        step=_STEP,
        phase=_STR,
        ax_m_s2=_NUM,
        ay_m_s2=_NUM,
    ),
    "auv.StepTiming.v1": _object(
        "auv.StepTiming.v1",
        "Per-stage wall time of Pilot.step n and the recorder's own counters",
        step=_STEP,
        estimate_us=_NUM,
        identify_us=_NUM,
        control_us=_NUM,
        total_us=_NUM,
        deadline_missed=_BOOL,
        recorder_dropped=_INT,
        recorder_queue_depth=_INT,
    ),
    "auv.StepExtra.v1": _object(
        "auv.StepExtra.v1",
        "Caller-supplied per-step values (e.g. link counters), flat key -> scalar",
        step=_STEP,
        values={
            "type": "object",
            "additionalProperties": {"type": ["number", "string", "boolean", "null"]},
        },
    ),
    "auv.Truth.v1": _object(
        "auv.Truth.v1",
        "simbridge truth at step n: true state s_n, true field d(s_n), the command applied "
        "during the step (after saturation) and the observation noise o_n - s_n",
        step=_STEP,
        **_state_fields(),
        distance_m=_NUM,
        field_ax_m_s2=_NUM,
        field_ay_m_s2=_NUM,
        command_ax_m_s2=_NUM,
        command_ay_m_s2=_NUM,
        noise=_array(_NUM, 4),
    ),
}


@functools.cache
def _load(name: str) -> dict[str, Any]:
    if name in PROJECT_SCHEMAS:
        return PROJECT_SCHEMAS[name]
    if name in FOXGLOVE_SCHEMAS:
        path = SCHEMA_DIR / f"{name}.json"
        return json.loads(path.read_text(encoding="utf-8"))
    known = ", ".join((*FOXGLOVE_SCHEMAS, *PROJECT_SCHEMAS))
    raise KeyError(f"unknown schema {name!r} (known: {known})")


def schema(name: str) -> dict[str, Any]:
    """The schema called ``name`` (a deep copy: safe to modify)."""
    return copy.deepcopy(_load(name))


@functools.cache
def schema_bytes(name: str) -> bytes:
    """The schema as embedded in MCAP Schema records (UTF-8 JSON)."""
    return json.dumps(_load(name), separators=(",", ":")).encode()


def strict_schema(s: dict[str, Any]) -> dict[str, Any]:
    """A copy of ``s`` where every object that declares ``properties`` requires all of them and
    forbids others (``additionalProperties: false``), recursively (arrays, oneOf, ...)."""

    def walk(node: Any) -> Any:
        if isinstance(node, dict):
            out = {k: walk(v) for k, v in node.items()}
            props = out.get("properties")
            if isinstance(props, dict) and props:
                out["required"] = list(props)
                out["additionalProperties"] = False
            return out
        if isinstance(node, list):
            return [walk(v) for v in node]
        return node

    return walk(copy.deepcopy(s))


@functools.cache
def validator(name: str) -> Any:
    """A ``jsonschema`` Draft 2020-12 validator of ``strict_schema(schema(name))``."""
    import jsonschema  # test dependency

    s = strict_schema(schema(name))
    jsonschema.Draft202012Validator.check_schema(s)
    return jsonschema.Draft202012Validator(s)
