"""simbridge's truth log: DIR/simbridge-<UTC time>.mcap beside the companion's log
(docs/architecture.md §5).

The same writer machinery as ``companion.log.recorder`` (``companion.log.writer``: bounded queue,
drops counted and logged, a writer process or thread, a flush about once a second, summary and
index on close) with the truth::

    truth = TruthRecorder(truth_log_path("logs"), metadata={...}, attachments={...})
    truth.record(n, log_time_ns=t_ns, state=s_n, field_accel=d_n, command=u_n, noise=eps_n)
    truth.close()

Record semantics at step ``n`` (the index of the Pilot's step): ``state`` is the true ``s_n`` (the
state that produced observation ``o_n``), ``noise`` is ``o_n - s_n``, ``field_accel`` is the true
``d(s_n)`` (m/s^2) and ``command`` the command applied during step n after saturation. Record the
terminal state too (one last record with ``command`` zero): ``companion inspect --truth`` sums the
paper's cost ``s_{n+1}^T Q s_{n+1} + u_n^T R u_n`` over consecutive records, so with the terminal
record it equals the episode's cost.

``log_time_ns`` must be on the companion's time base (the vehicle's SYSTEM_TIME epoch plus the
simulation time of state n) so both files open together in Foxglove, aligned.

Topics::

    /tf                    foxglove.FrameTransform  ned->auv_truth every step, map->ned every 10
    /simbridge/pose        foxglove.PoseInFrame     true pose
    /simbridge/trajectory  foxglove.PosesInFrame    past true positions (every 10 steps, <= 500)
    /simbridge/field       foxglove.SceneUpdate     the true field on a grid (once, when given)
    /simbridge/truth       auv.Truth.v1             every record
    /events                foxglove.Log             vehicle events (name "simbridge")
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from companion.log.schemas.messages import PoseTrack, color, field_arrows, field_scene
from companion.log.writer import DEFAULT_QUEUE_SIZE, McapJsonLog, timestamped_log_path
from companion.nav.model import Disturbance, DisturbanceKind
from simbridge.errors import SimbridgeError

__all__ = ["TruthRecorder", "TruthConverter", "TRUTH_TOPICS", "truth_log_path", "TruthLogError"]

TRUTH_TOPICS: dict[str, str] = {
    "/tf": "foxglove.FrameTransform",
    "/simbridge/pose": "foxglove.PoseInFrame",
    "/simbridge/trajectory": "foxglove.PosesInFrame",
    "/simbridge/field": "foxglove.SceneUpdate",
    "/simbridge/truth": "auv.Truth.v1",
    "/events": "foxglove.Log",
}


class TruthLogError(SimbridgeError, ValueError):
    """A truth record with the wrong shape."""


def truth_log_path(log_dir: str | os.PathLike[str]) -> Path:
    """``log_dir/simbridge-<UTC time>.mcap`` (directory created)."""
    return timestamped_log_path(log_dir, "simbridge")


def _vector(value: Any, size: int, name: str) -> tuple[float, ...]:
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.shape != (size,):
        raise TruthLogError(
            f"TruthRecorder.record: {name} must have shape ({size},), got {np.shape(value)}"
        )
    return tuple(arr.tolist())


class TruthRecorder(McapJsonLog):
    """simbridge's per-run truth log; see the module docstring.

    ``disturbance`` (optional) draws the true field on ``/simbridge/field`` once; ``metadata``,
    ``attachments``, ``writer``, ``queue_size`` and ``flush_interval_s`` as for
    ``companion.log.recorder.McapRecorder``.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        metadata: dict[str, str],
        attachments: dict[str, bytes],
        disturbance: Disturbance | None = None,
        reach_radius_m: float = 1.0,
        target_ne_m: tuple[float, float] = (0.0, 0.0),
        writer: str = "process",
        queue_size: int = DEFAULT_QUEUE_SIZE,
        flush_interval_s: float = 1.0,
        compression: str = "zstd",
    ) -> None:
        field = None
        if disturbance is not None:
            field = (disturbance.kind.value, tuple(float(p) for p in disturbance.params))
        super().__init__(
            path,
            topics=TRUTH_TOPICS,
            metadata=metadata,
            attachments=attachments,
            node_name="simbridge",
            converter="simbridge.vehicle.truthlog:TruthConverter",
            converter_kwargs={
                "field": field,
                "reach_radius_m": float(reach_radius_m),
                "target_ne_m": (float(target_ne_m[0]), float(target_ne_m[1])),
            },
            writer=writer,
            queue_size=queue_size,
            flush_interval_s=flush_interval_s,
            compression=compression,
        )

    def record(
        self,
        step: int,
        *,
        log_time_ns: int,
        state: np.ndarray,
        field_accel: np.ndarray,
        command: np.ndarray,
        noise: np.ndarray,
    ) -> None:
        """Queue the truth of step ``step`` (never blocks; a full queue drops and counts it)."""
        item = (
            "truth",
            int(step),
            int(log_time_ns),
            _vector(state, 4, "state"),
            _vector(field_accel, 2, "field_accel"),
            _vector(command, 2, "command"),
            _vector(noise, 4, "noise"),
        )
        if self._submit(item):
            self._records += 1

    def _describe(self, item: tuple[Any, ...]) -> str:
        return "an event" if item[0] == "event" else f"truth step {item[1]}"


class TruthConverter:
    """Truth items → messages (runs in the writer process or thread)."""

    TRAJECTORY_EVERY = 10
    TRAJECTORY_MAX_POSES = 500

    def __init__(
        self,
        *,
        field: tuple[str, tuple[float, ...]] | None = None,
        reach_radius_m: float = 1.0,
        target_ne_m: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        self.field = None if field is None else Disturbance(DisturbanceKind(field[0]), field[1])
        self.reach_radius_m = float(reach_radius_m)
        self.target_ne_m = (float(target_ne_m[0]), float(target_ne_m[1]))
        self._track = PoseTrack(
            child_frame_id="auv_truth",
            pose_topic="/simbridge/pose",
            trajectory_topic="/simbridge/trajectory",
            every=self.TRAJECTORY_EVERY,
            max_poses=self.TRAJECTORY_MAX_POSES,
        )

    def convert(self, item: tuple[Any, ...], dropped: int) -> list[tuple[str, int, dict[str, Any]]]:
        _, n, t, state, field, command, noise = item
        x, y, vx, vy = state
        first = not self._track.poses
        out = self._track.messages(n, t, state)
        if first and self.field is not None:
            d = self.field
            meta = {"kind": d.kind.value, "params": json.dumps(d.as_dict())}
            arrows = field_arrows(d.kind, d.params, color=color(1.0, 0.55, 0.1))
            scene = field_scene(
                t, "true_field", arrows=arrows, metadata=meta,
                reach_radius_m=self.reach_radius_m, target_ne_m=self.target_ne_m,
            )  # fmt: skip
            out.append(("/simbridge/field", t, scene))
        out.append(
            (
                "/simbridge/truth",
                t,
                {
                    "step": n,
                    "x_m": x,
                    "y_m": y,
                    "vx_m_s": vx,
                    "vy_m_s": vy,
                    "distance_m": math.hypot(x - self.target_ne_m[0], y - self.target_ne_m[1]),
                    "field_ax_m_s2": field[0],
                    "field_ay_m_s2": field[1],
                    "command_ax_m_s2": command[0],
                    "command_ay_m_s2": command[1],
                    "noise": list(noise),
                },
            )
        )
        return out
