"""Builders of the Foxglove messages the logs write, every schema field filled
(docs/architecture.md §5).

Frames: ``ned`` is the paper's plane as MAVLink LOCAL_POSITION_NED (x north, y east, z down;
z = 0), ``map`` an ENU display frame (z up) with the static transform ``map -> ned``; vehicles
are children of ``ned`` (``auv`` for the companion's estimate, ``auv_truth`` for simbridge's).
Display topics (poses, arrows) are rounded to 0.1 mm; the ``auv.*`` topics keep the numbers.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from companion.nav.model import DisturbanceKind, field_accel

__all__ = [
    "FRAME_MAP",
    "FRAME_NED",
    "time_ns_to_stamp",
    "pose",
    "frame_transform",
    "map_to_ned",
    "poses_in_frame",
    "color",
    "scene_entity",
    "field_arrows",
    "target_circle",
    "field_scene",
    "pose_in_frame",
    "mission_scene",
    "log_message",
    "decimated",
    "PoseTrack",
]


#: Frames: the paper's plane as MAVLink LOCAL_POSITION_NED, and an ENU display frame.
FRAME_MAP = "map"
FRAME_NED = "ned"
_SQRT_HALF = math.sqrt(0.5)
#: map (ENU, z up) -> ned: 180 degrees about (1, 1, 0)/sqrt 2 (swaps x/y, flips z).
_MAP_TO_NED_ROTATION = {"x": _SQRT_HALF, "y": _SQRT_HALF, "z": 0.0, "w": 0.0}


def time_ns_to_stamp(t_ns: int) -> dict[str, int]:
    """Foxglove ``time`` ``{sec, nsec}`` of a non-negative integer nanosecond time."""
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


#: Display topics (poses, arrows) are rounded to 0.1 mm / 1e-5: they draw, the ``auv.*`` topics
#: keep full precision for replay. Rounding roughly halves the compressed size.
_DISPLAY_DIGITS = 4


def _yaw_quaternion(yaw_rad: float) -> dict[str, float]:
    return {
        "x": 0.0,
        "y": 0.0,
        "z": round(math.sin(0.5 * yaw_rad), 5),
        "w": round(math.cos(0.5 * yaw_rad), 5),
    }


def pose(x: float, y: float, yaw_rad: float = 0.0) -> dict[str, Any]:
    """foxglove.Pose at (x, y, 0) heading ``yaw_rad`` about the frame's z axis (rounded for
    display: 0.1 mm)."""
    return {
        "position": {
            "x": round(float(x), _DISPLAY_DIGITS),
            "y": round(float(y), _DISPLAY_DIGITS),
            "z": 0.0,
        },
        "orientation": _yaw_quaternion(yaw_rad),
    }


def frame_transform(
    t_ns: int, parent: str, child: str, x: float, y: float, rotation: dict[str, float]
) -> dict[str, Any]:
    return {
        "timestamp": time_ns_to_stamp(t_ns),
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": {"x": float(x), "y": float(y), "z": 0.0},
        "rotation": rotation,
    }


def map_to_ned(t_ns: int) -> dict[str, Any]:
    """The static display transform map (ENU) -> ned."""
    return frame_transform(t_ns, FRAME_MAP, FRAME_NED, 0.0, 0.0, dict(_MAP_TO_NED_ROTATION))


def poses_in_frame(t_ns: int, poses: list[dict[str, Any]]) -> dict[str, Any]:
    return {"timestamp": time_ns_to_stamp(t_ns), "frame_id": FRAME_NED, "poses": poses}


def color(r: float, g: float, b: float, a: float = 1.0) -> dict[str, float]:
    return {"r": r, "g": g, "b": b, "a": a}


def scene_entity(
    t_ns: int,
    entity_id: str,
    *,
    arrows: list[dict[str, Any]] | None = None,
    lines: list[dict[str, Any]] | None = None,
    metadata: Mapping[str, str] | None = None,
) -> dict[str, Any]:
    """A foxglove.SceneEntity in ``ned`` with every field present (unused primitives empty)."""
    return {
        "timestamp": time_ns_to_stamp(t_ns),
        "frame_id": FRAME_NED,
        "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False,
        "metadata": [{"key": k, "value": v} for k, v in (metadata or {}).items()],
        "arrows": arrows or [],
        "cubes": [],
        "spheres": [],
        "cylinders": [],
        "lines": lines or [],
        "triangles": [],
        "texts": [],
        "models": [],
    }


def field_arrows(
    kind: DisturbanceKind,
    params: Iterable[float],
    *,
    color: dict[str, float],
    extent_m: float = 10.0,
    n: int = 9,
    metres_per_m_s2: float = 1.5,
    max_length_m: float = 2.4,
) -> list[dict[str, Any]]:
    """foxglove.ArrowPrimitive per point of an ``n x n`` grid over ``[-extent, extent]^2``:
    direction and length (``metres_per_m_s2`` x magnitude, capped) of the field there."""
    axis = np.linspace(-extent_m, extent_m, n)
    gx, gy = np.meshgrid(axis, axis, indexing="ij")
    pos = np.column_stack([gx.ravel(), gy.ravel()])
    if kind is DisturbanceKind.NONE:
        acc = np.zeros_like(pos)
    else:
        acc = field_accel(kind, np.asarray(tuple(params), dtype=float), pos)
    arrows = []
    for (x, y), (ax, ay) in zip(pos.tolist(), acc.tolist(), strict=True):
        mag = math.hypot(ax, ay) if math.isfinite(ax) and math.isfinite(ay) else 0.0
        if mag < 1e-6:
            continue
        length = min(mag * metres_per_m_s2, max_length_m)
        arrows.append(
            {
                "pose": pose(x, y, math.atan2(ay, ax)),
                "shaft_length": round(0.75 * length, 3),
                "shaft_diameter": 0.06,
                "head_length": round(0.25 * length, 3),
                "head_diameter": 0.18,
                "color": color,
            }
        )
    return arrows


def target_circle(
    radius_m: float,
    *,
    points: int = 32,
    center_ne_m: tuple[float, float] = (0.0, 0.0),
    rgba: dict[str, float] | None = None,
    thickness_m: float = 0.05,
) -> dict[str, Any]:
    """foxglove.LinePrimitive: a circle of ``radius_m`` around ``center_ne_m`` (default the
    origin, the paper's target; green)."""
    ring = [
        {
            "x": round(radius_m * math.cos(2 * math.pi * k / points), _DISPLAY_DIGITS),
            "y": round(radius_m * math.sin(2 * math.pi * k / points), _DISPLAY_DIGITS),
            "z": 0.0,
        }
        for k in range(points)
    ]
    return {
        "type": 1,  # LINE_LOOP
        "pose": pose(*center_ne_m),
        "thickness": thickness_m,
        "scale_invariant": False,
        "points": ring,
        "color": rgba or color(0.2, 0.8, 0.2),
        "colors": [],
        "indices": [],
    }


def pose_in_frame(t_ns: int, x: float, y: float, yaw_rad: float = 0.0) -> dict[str, Any]:
    """foxglove.PoseInFrame in ``ned``."""
    return {"timestamp": time_ns_to_stamp(t_ns), "frame_id": FRAME_NED, "pose": pose(x, y, yaw_rad)}


def mission_scene(
    t_ns: int, waypoints: list[list[float]], current_seq: int | None
) -> dict[str, Any]:
    """foxglove.SceneUpdate of a mission: entity ``mission`` with each waypoint's acceptance
    circle (``[seq, north, east, radius]``; the current item yellow and thicker, the others
    white) and the legs between them (a LINE_STRIP); no waypoints: an empty entity."""
    lines = []
    for seq, north, east, radius in waypoints:
        current = int(seq) == current_seq
        lines.append(
            target_circle(
                radius,
                center_ne_m=(north, east),
                rgba=color(1.0, 0.85, 0.1) if current else color(0.9, 0.9, 0.9, 0.8),
                thickness_m=0.1 if current else 0.05,
            )
        )
    if len(waypoints) > 1:
        lines.append(
            {
                "type": 0,  # LINE_STRIP
                "pose": pose(0.0, 0.0),
                "thickness": 0.03,
                "scale_invariant": False,
                "points": [
                    {"x": round(n, _DISPLAY_DIGITS), "y": round(e, _DISPLAY_DIGITS), "z": 0.0}
                    for _seq, n, e, _r in waypoints
                ],
                "color": color(0.9, 0.9, 0.9, 0.5),
                "colors": [],
                "indices": [],
            }
        )
    meta = {"current": "" if current_seq is None else str(current_seq)}
    return {
        "deletions": [],
        "entities": [scene_entity(t_ns, "mission", lines=lines, metadata=meta)],
    }


def field_scene(
    t_ns: int,
    entity_id: str,
    *,
    arrows: list[dict[str, Any]],
    metadata: Mapping[str, str],
    reach_radius_m: float,
    target_ne_m: tuple[float, float] = (0.0, 0.0),
) -> dict[str, Any]:
    """foxglove.SceneUpdate: a field's arrows (entity ``entity_id``) and the reach circle
    around the target (entity ``target``)."""
    circle = target_circle(reach_radius_m, center_ne_m=target_ne_m)
    return {
        "deletions": [],
        "entities": [
            scene_entity(t_ns, entity_id, arrows=arrows, metadata=metadata),
            scene_entity(t_ns, "target", lines=[circle]),
        ],
    }


def log_message(t_ns: int, level: int, text: str, name: str) -> dict[str, Any]:
    return {
        "timestamp": time_ns_to_stamp(t_ns),
        "level": level,
        "message": text,
        "name": name,
        "file": "",
        "line": 0,
    }


def decimated(items: list[Any], max_items: int) -> list[Any]:
    """At most ``max_items`` of ``items``, evenly spaced, always keeping the first and last."""
    if len(items) <= max_items:
        return list(items)
    idx = np.unique(np.linspace(0, len(items) - 1, max_items).round().astype(int))
    return [items[i] for i in idx.tolist()]


class PoseTrack:
    """A vehicle's display messages, step by step (``(topic, log_time_ns, payload)``): on
    ``/tf`` ``map -> ned`` at the first and every ``every``-th step and ``ned ->
    child_frame_id`` every step; its pose on ``pose_topic``; with ``map -> ned``, the poses so
    far on ``trajectory_topic`` (at most ``max_poses``, see :func:`decimated`; the track kept
    for it is bounded too, evenly thinned as the run grows).  The heading
    follows the velocity and holds while the vehicle (nearly) stops."""

    def __init__(
        self,
        *,
        child_frame_id: str,
        pose_topic: str,
        trajectory_topic: str,
        every: int = 10,
        max_poses: int = 500,
    ) -> None:
        self.child_frame_id = child_frame_id
        self.pose_topic = pose_topic
        self.trajectory_topic = trajectory_topic
        self.every = int(every)
        self.max_poses = int(max_poses)
        # every `_stride`-th pose so far, at most 2 * max_poses: when full, every other one is
        # dropped and the stride doubles (a run of hours keeps a bounded, evenly spaced track)
        self.poses: list[dict[str, Any]] = []
        self._stride = 1
        self._yaw = 0.0

    def messages(
        self, n: int, t_ns: int, state: Sequence[float]
    ) -> list[tuple[str, int, dict[str, Any]]]:
        """The messages of step ``n`` at ``state`` = (x, y, vx, vy) in ``ned``."""
        x, y, vx, vy = state
        if vx * vx + vy * vy > 1e-8:
            self._yaw = math.atan2(vy, vx)
        here = pose(x, y, self._yaw)
        ts = time_ns_to_stamp(t_ns)
        keyframe = not self.poses or n % self.every == 0
        out: list[tuple[str, int, dict[str, Any]]] = []
        if keyframe:
            out.append(("/tf", t_ns, map_to_ned(t_ns)))
        transform = {
            "timestamp": ts,
            "parent_frame_id": FRAME_NED,
            "child_frame_id": self.child_frame_id,
            "translation": here["position"],
            "rotation": here["orientation"],
        }
        out.append(("/tf", t_ns, transform))
        out.append((self.pose_topic, t_ns, {"timestamp": ts, "frame_id": FRAME_NED, "pose": here}))
        stored = n % self._stride == 0 or not self.poses
        if stored:
            self.poses.append(here)
            if len(self.poses) > 2 * self.max_poses:
                self.poses = self.poses[::2]
                self._stride *= 2
        if keyframe:
            track = self.poses if stored else [*self.poses, here]
            trajectory = poses_in_frame(t_ns, decimated(track, self.max_poses))
            out.append((self.trajectory_topic, t_ns, trajectory))
        return out
