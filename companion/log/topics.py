"""The companion log's topics: packed Pilot steps -> JSON messages, in the writer.

:class:`CompanionConverter` runs in the writer process or thread of
``companion.log.recorder.McapRecorder`` and turns each :class:`companion.log.packing.PackedStep`
into the step's messages.  Every message is JSON with the schema :data:`COMPANION_TOPICS`
names (schemas in :mod:`.schemas`; frames in :mod:`.schemas.messages`: ``ned`` the
LOCAL_POSITION_NED plane of the paper's state, ``map`` an ENU display frame (z up), ``auv`` the
estimated vehicle)::

    /tf                        foxglove.FrameTransform  ned->auv every step, map->ned every 10
    /companion/pose            foxglove.PoseInFrame     state estimate
    /companion/plan            foxglove.PosesInFrame    MPC predicted states (empty in exploration)
    /companion/trajectory      foxglove.PosesInFrame    past estimates (every 10 steps, <= 500)
    /companion/field           foxglove.SceneUpdate     estimated field arrows on a grid + target
    /companion/goal            foxglove.PoseInFrame     the goal (on a change, and every 10 steps)
    /companion/mission         foxglove.SceneUpdate     mission waypoints, current item (on change)
    /events                    foxglove.Log             link events, recorder drops
    /companion/observation     auv.Observation.v1       every step
    /companion/estimate        auv.StateEstimate.v1     every step (covariance 16, row-major)
    /companion/model           auv.Model.v1             every step (A 16, B 8, row-major)
    /companion/identification  auv.Identification.v1   re-estimation steps
    /companion/disturbance     auv.Disturbance.v1       every step (family in use)
    /companion/disturbance_fit auv.DisturbanceFit.v1    re-estimation steps (every family's fit)
    /companion/mpc             auv.MpcSolution.v1       every step (ran=false in exploration)
    /companion/command         auv.Command.v1           every step
    /companion/timing          auv.StepTiming.v1        every step (+ recorder drop counter)
    /companion/extra           auv.StepExtra.v1         steps given ``extra=``
"""

from __future__ import annotations

import json
import math
from typing import TYPE_CHECKING, Any

import numpy as np

from companion.log.schemas.messages import (
    PoseTrack,
    color,
    field_arrows,
    field_scene,
    mission_scene,
    pose,
    pose_in_frame,
    poses_in_frame,
)
from companion.nav.model import PARAM_NAMES, DisturbanceKind

if TYPE_CHECKING:
    from companion.log.engine import TopicMessage
    from companion.log.packing import PackedMpc, PackedStep

__all__ = ["COMPANION_TOPICS", "CompanionConverter"]

COMPANION_TOPICS: dict[str, str] = {
    "/tf": "foxglove.FrameTransform",
    "/companion/pose": "foxglove.PoseInFrame",
    "/companion/plan": "foxglove.PosesInFrame",
    "/companion/trajectory": "foxglove.PosesInFrame",
    "/companion/field": "foxglove.SceneUpdate",
    "/companion/goal": "foxglove.PoseInFrame",
    "/companion/mission": "foxglove.SceneUpdate",
    "/events": "foxglove.Log",
    "/companion/observation": "auv.Observation.v1",
    "/companion/estimate": "auv.StateEstimate.v1",
    "/companion/model": "auv.Model.v1",
    "/companion/identification": "auv.Identification.v1",
    "/companion/disturbance": "auv.Disturbance.v1",
    "/companion/disturbance_fit": "auv.DisturbanceFit.v1",
    "/companion/mpc": "auv.MpcSolution.v1",
    "/companion/command": "auv.Command.v1",
    "/companion/timing": "auv.StepTiming.v1",
    "/companion/extra": "auv.StepExtra.v1",
}


def _finite_or_none(x: Any) -> float | None:
    if x is None:
        return None
    v = float(x)
    return v if math.isfinite(v) else None


# ------------------------------------------------------------------- plain values -> messages


class CompanionConverter:
    """Packed companion steps → messages (runs in the writer; keeps the trajectory state)."""

    #: Steps between two /companion/trajectory (and map->ned) messages; poses kept per message.
    TRAJECTORY_EVERY = 10
    TRAJECTORY_MAX_POSES = 500

    def __init__(self, *, reach_radius_m: float = 1.0, field_grid_extent_m: float = 10.0) -> None:
        self.reach_radius_m = float(reach_radius_m)
        self.field_extent_m = float(field_grid_extent_m)
        self._track = PoseTrack(
            child_frame_id="auv",
            pose_topic="/companion/pose",
            trajectory_topic="/companion/trajectory",
            every=self.TRAJECTORY_EVERY,
            max_poses=self.TRAJECTORY_MAX_POSES,
        )
        self._field_key: tuple[Any, ...] | None = None
        self._goal: tuple[float, float] | None = None
        self._goal_now: tuple[float, float] = (0.0, 0.0)
        self._mission_key: str | None = None

    def convert(self, item: tuple[Any, ...], dropped: int) -> list[TopicMessage]:
        rec: PackedStep = item[1]
        n, t = rec.step, rec.log_time_ns
        obs = np.asarray(rec.observation, dtype=float).tolist()
        est = np.asarray(rec.state_estimate, dtype=float).tolist()
        x, y, vx, vy = est
        out: list[TopicMessage] = self._track.messages(n, t, est)
        goal = tuple(rec.goal) if rec.goal is not None else (0.0, 0.0)
        if goal != self._goal or n % self.TRAJECTORY_EVERY == 0:
            out.append(("/companion/goal", t, pose_in_frame(t, goal[0], goal[1])))
        self._goal = self._goal_now = goal
        out.append(
            (
                "/companion/observation",
                t,
                {"step": n, "x_m": obs[0], "y_m": obs[1], "vx_m_s": obs[2], "vy_m_s": obs[3]},
            )
        )
        cov = rec.covariance
        out.append(
            (
                "/companion/estimate",
                t,
                {
                    "step": n,
                    "x_m": x,
                    "y_m": y,
                    "vx_m_s": vx,
                    "vy_m_s": vy,
                    "distance_m": math.hypot(x - goal[0], y - goal[1]),
                    "has_covariance": cov is not None,
                    "covariance": []
                    if cov is None
                    else np.asarray(cov, dtype=float).ravel().tolist(),
                },
            )
        )
        has_model = rec.a is not None and rec.b is not None
        out.append(
            (
                "/companion/model",
                t,
                {
                    "step": n,
                    "model_version": rec.model_version,
                    "has_model": has_model,
                    "a": np.asarray(rec.a, dtype=float).ravel().tolist() if has_model else [],
                    "b": np.asarray(rec.b, dtype=float).ravel().tolist() if has_model else [],
                },
            )
        )
        if rec.identification is not None:
            found, condition, reason, n_samples = rec.identification
            out.append(
                (
                    "/companion/identification",
                    t,
                    {
                        "step": n,
                        "found": found,
                        "condition": _finite_or_none(condition),
                        "reason": reason,
                        "n_samples": n_samples,
                        "model_version": rec.model_version,
                    },
                )
            )
        out.extend(self._disturbance_messages(rec, n, t))
        mpc = rec.mpc
        out.append(("/companion/mpc", t, _mpc_payload(n, rec.phase, mpc)))
        plan: list[dict[str, Any]] = []
        if mpc is not None and mpc.plan_s.ndim == 2 and mpc.plan_s.shape[1] >= 4:
            plan = [
                pose(px, py, _heading(pvx, pvy))
                for px, py, pvx, pvy in mpc.plan_s[:, :4].tolist()
                if math.isfinite(px) and math.isfinite(py)
            ]
        out.append(("/companion/plan", t, poses_in_frame(t, plan)))
        cmd = np.asarray(rec.command, dtype=float).tolist()
        out.append(
            (
                "/companion/command",
                t,
                {"step": n, "phase": rec.phase, "ax_m_s2": cmd[0], "ay_m_s2": cmd[1]},
            )
        )
        timing = rec.timing_s
        out.append(
            (
                "/companion/timing",
                t,
                {
                    "step": n,
                    "estimate_us": 1e6 * float(timing.get("estimate", 0.0)),
                    "identify_us": 1e6 * float(timing.get("identify", 0.0)),
                    "control_us": 1e6 * float(timing.get("control", 0.0)),
                    "total_us": 1e6 * float(timing.get("total", 0.0)),
                    "deadline_missed": rec.deadline_missed,
                    "recorder_dropped": int(dropped),
                    "recorder_queue_depth": rec.queue_depth,
                },
            )
        )
        if rec.extra is not None:
            extra = dict(rec.extra)
            mission = extra.pop("mission", None)
            if isinstance(mission, dict):
                out.extend(self._mission_messages(mission, t))
            values = {
                str(k): (v if isinstance(v, str | bool | None) else _finite_or_none(v))
                for k, v in extra.items()
            }
            out.append(("/companion/extra", t, {"step": n, "values": values}))
        return out

    def _mission_messages(self, mission: dict[str, Any], t: int) -> list[TopicMessage]:
        """The navigator's status (``waypoints`` ``[seq, north, east, radius]``, ``current``)
        as a scene, when it changed."""
        waypoints = [list(map(float, w)) for w in mission.get("waypoints") or []]
        current = mission.get("current")
        key = json.dumps([waypoints, current])
        if key == self._mission_key:
            return []
        self._mission_key = key
        seq = None if current is None else int(current)
        return [("/companion/mission", t, mission_scene(t, waypoints, seq))]

    def _disturbance_messages(self, rec: PackedStep, n: int, t: int) -> list[TopicMessage]:
        out: list[TopicMessage] = []
        fit = rec.disturbance
        kind = DisturbanceKind.NONE if fit is None else DisturbanceKind(fit.kind)
        params = [] if fit is None else [_finite_or_none(p) for p in fit.params]
        update = rec.disturbance_update
        out.append(
            (
                "/companion/disturbance",
                t,
                {
                    "step": n,
                    "kind": kind.value,
                    "param_names": list(PARAM_NAMES[kind]),
                    "params": params,
                    "updated": update is not None,
                },
            )
        )
        if update is not None:
            found, selected, fits, n_samples, elapsed_s, reason = update
            out.append(
                (
                    "/companion/disturbance_fit",
                    t,
                    {
                        "step": n,
                        "found": found,
                        "selected_kind": DisturbanceKind.NONE.value
                        if selected is None
                        else selected.kind,
                        "n_samples": n_samples,
                        "elapsed_us": 1e6 * elapsed_s,
                        "reason": reason,
                        "fits": [
                            {
                                "kind": f.kind,
                                "param_names": list(PARAM_NAMES[DisturbanceKind(f.kind)]),
                                "params": [_finite_or_none(p) for p in f.params],
                                "objective": _finite_or_none(f.objective),
                                "iterations": f.iterations,
                                "converged": f.converged,
                                "selected": f == selected,
                            }
                            for f in fits
                        ],
                    },
                )
            )
        goal = self._goal_now
        key = (kind, tuple(params), goal)
        if key != self._field_key:
            self._field_key = key
            arrows = field_arrows(
                kind,
                [p if p is not None else 0.0 for p in params],
                color=color(0.1, 0.6, 1.0),
                extent_m=self.field_extent_m,
            )
            meta = {
                "kind": kind.value,
                "step": str(n),
                "params": json.dumps(dict(zip(PARAM_NAMES[kind], params, strict=True))),
            }
            scene = field_scene(
                t,
                "estimated_field",
                arrows=arrows,
                metadata=meta,
                reach_radius_m=self.reach_radius_m,
                target_ne_m=goal,
            )
            out.append(("/companion/field", t, scene))
        return out


#: plan_u / plan_s are rounded to 1e-6 (m, m/s, m/s^2): a third of the bytes of full precision;
#: u0 and the command keep full precision.
_PLAN_DECIMALS = 6


def _heading(vx: float, vy: float) -> float:
    return math.atan2(vy, vx) if math.isfinite(vx) and math.isfinite(vy) else 0.0


def _mpc_payload(n: int, phase: str, mpc: PackedMpc | None) -> dict[str, Any]:
    if mpc is None:
        return {
            "step": n,
            "phase": phase,
            "ran": False,
            "found": False,
            "status": "",
            "solver_status": "",
            "iterations": 0,
            "solve_time_us": 0.0,
            "fallback_reason": "",
            "deadline_missed": False,
            "max_slack": None,
            "u0": [],
            "horizon": 0,
            "plan_u": [],
            "plan_s_rows": 0,
            "plan_s": [],
        }
    plan_u = mpc.plan_u.reshape(-1, 2) if mpc.plan_u.size else mpc.plan_u.reshape(0, 2)
    plan_s = mpc.plan_s.reshape(-1, 4) if mpc.plan_s.size else mpc.plan_s.reshape(0, 4)
    return {
        "step": n,
        "phase": phase,
        "ran": True,
        "found": mpc.found,
        "status": mpc.status,
        "solver_status": mpc.solver_status,
        "iterations": mpc.iterations,
        "solve_time_us": _finite_or_none(1e6 * mpc.solve_time_s),
        "fallback_reason": mpc.fallback_reason,
        "deadline_missed": mpc.deadline_missed,
        "max_slack": _finite_or_none(mpc.max_slack),
        "u0": mpc.u0.ravel().tolist(),
        "horizon": int(plan_u.shape[0]),
        "plan_u": np.round(plan_u, _PLAN_DECIMALS).ravel().tolist(),
        "plan_s_rows": int(plan_s.shape[0]),
        "plan_s": np.round(plan_s, _PLAN_DECIMALS).ravel().tolist(),
    }
