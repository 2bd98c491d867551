"""``companion inspect LOG.mcap [--json] [--plot OUT.png] [--truth SIM.mcap]``: offline summary.

Reads finished and unfinished files alike. A finished file (it ends with the MCAP magic and has a
summary) is read through its index; any other file — a killed run — by a linear scan that keeps
every complete, CRC-valid chunk and stops at the first truncated or damaged record (the writer
closes a chunk about once a second, so at most about the last second is missing).

What is reported and how it is computed:

* ``steps``: distinct Pilot steps logged (``/companion/timing``, one per step); ``missing_steps``
  are gaps between the first and the last; ``duration_s`` spans their log times.
* ``reached``: with ``--truth``, the last true state is within the reach radius of the origin;
  without it, an ``/events`` message saying the target was reached, else the last *estimate*
  within the radius (``reached_source`` says which). The radius is ``reach_radius_m`` from the
  ``run`` metadata of either file, 1 m by default.
* ``cost``: the paper's eq. 8 ``sum_n s_{n+1}^T Q s_{n+1} + u_n^T R u_n`` with
  Q = diag(100, 100, 1, 1), R = diag(0.1, 0.1), over consecutive logged steps. Without ``--truth``
  s is the companion's state estimate and u the command sent (``cost_source: estimate``); with
  it, s is the true state and u the applied command from the simbridge log (``truth``).
* ``mpc_solve_us`` p50/p99/max over steps where the MPC ran; ``pilot_step_us`` of the whole step.
* ``deadline_misses``: steps whose Pilot.step exceeded the time budget; ``mpc_deadline_misses``:
  solves the MPC itself flagged. ``fallbacks`` (total) and ``fallback_reasons`` (by reason).
* ``disturbance_family``: the family in use each time it changes (step, time, parameters).
* ``dropped``: records the recorder dropped (its final stats when finished, else the last
  counter in ``/companion/timing``).

Memory: ``companion inspect`` decodes only the fields it reports (:data:`SUMMARY_FIELDS`, and
:data:`PLOT_FIELDS` with ``--plot``) and only counts the other messages, so the Foxglove display
topics (tracks, scenes, plans) of a long run are never held; ``read_log(path)`` without ``fields``
keeps every decoded message.

Size: the reader (indexed, and a linear scan for cut-off files), the summary and the plots all
work on the one :class:`LogData` this module defines.
"""

from __future__ import annotations

import argparse
import bisect
import json
import math
import re
import struct
import sys
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Chunk, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk

from companion.errors import CompanionError

__all__ = [
    "LogData", "read_log", "summarize", "format_summary", "plot", "main", "build_parser",
    "SUMMARY_FIELDS", "PLOT_FIELDS",
]

Q_DIAG = np.array([100.0, 100.0, 1.0, 1.0])
R_DIAG = np.array([0.1, 0.1])
DEFAULT_REACH_RADIUS_M = 1.0
_MCAP_MAGIC = b"\x89MCAP0\r\n"
_LEVEL_NAMES = {0: "unknown", 1: "debug", 2: "info", 3: "warning", 4: "error", 5: "fatal"}
_REACHED = re.compile(r"(?<!not )\breached\b", re.IGNORECASE)


#: topic -> the payload keys :func:`summarize` reads (None: the whole payload).  A topic absent
#: from the map given to :func:`read_log` is counted, not decoded.
SUMMARY_FIELDS: dict[str, tuple[str, ...] | None] = {
    "/companion/timing": ("step", "total_us", "deadline_missed", "recorder_dropped"),
    "/companion/estimate": ("step", "x_m", "y_m", "vx_m_s", "vy_m_s", "distance_m"),
    "/companion/command": ("step", "phase", "ax_m_s2", "ay_m_s2"),
    "/companion/mpc": ("step", "ran", "solve_time_us", "deadline_missed", "fallback_reason",
                       "status"),
    "/companion/disturbance": ("step", "kind", "param_names", "params"),
    "/events": None,
    "/simbridge/truth": ("step", "x_m", "y_m", "vx_m_s", "vy_m_s", "command_ax_m_s2",
                         "command_ay_m_s2", "distance_m"),
}
#: what :func:`plot` reads beyond :data:`SUMMARY_FIELDS`
PLOT_FIELDS: dict[str, tuple[str, ...] | None] = {
    **SUMMARY_FIELDS, "/companion/observation": ("step", "x_m", "y_m"),
}

Fields = Mapping[str, "tuple[str, ...] | None"]


class InspectError(CompanionError):
    """The file cannot be read as MCAP at all, is not the kind of log asked for, or the plot
    cannot be written."""


@dataclass
class LogData:
    """Decoded messages of one MCAP file."""

    path: Path
    finished: bool  # ends with a footer and a summary: read through the index
    recovered: bool  # read by the linear scan (unfinished file)
    read_error: str | None  # what stopped the linear scan
    messages: dict[str, list[tuple[int, dict[str, Any]]]] = field(default_factory=dict)
    schemas: dict[str, str] = field(default_factory=dict)  # topic -> schema name
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    undecodable: int = 0
    counts: Counter[str] = field(default_factory=Counter)  # topic -> messages, decoded or not

    def topic(self, name: str) -> list[tuple[int, dict[str, Any]]]:
        return self.messages.get(name, [])


# ---------------------------------------------------------------------------------- reading


def _ends_with_magic(path: Path) -> bool:
    size = path.stat().st_size
    if size < 2 * len(_MCAP_MAGIC):
        return False
    with open(path, "rb") as f:
        f.seek(-len(_MCAP_MAGIC), 2)
        return f.read() == _MCAP_MAGIC


def _add_message(
    data: LogData, topic: str, schema_name: str, msg: Message, fields: Fields | None
) -> None:
    data.counts[topic] += 1
    data.schemas.setdefault(topic, schema_name)
    if fields is not None and topic not in fields:
        return  # counted, not decoded
    keep = None if fields is None else fields[topic]  # None: the whole payload
    try:
        payload = json.loads(msg.data)
    except (UnicodeDecodeError, json.JSONDecodeError):
        data.undecodable += 1
        return
    if keep is not None and isinstance(payload, dict):
        payload = {k: payload[k] for k in keep if k in payload}
    data.messages.setdefault(topic, []).append((msg.log_time, payload))


def _read_indexed(path: Path, fields: Fields | None) -> LogData:
    """Through the summary's chunk index, one chunk at a time (the reader's ``iter_messages``
    either merges every chunk by log time, which costs more than the rest of the read, or, in
    file order, expands every chunk before it yields the first message)."""
    data = LogData(path=path, finished=True, recovered=False, read_error=None)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is None or not summary.chunk_indexes:
            raise McapError("no summary or chunk index")
        for index in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            f.seek(index.chunk_start_offset + 1 + 8)  # opcode and record length
            for record in breakup_chunk(Chunk.read(ReadDataStream(f))):
                if isinstance(record, Message):
                    channel = summary.channels[record.channel_id]
                    schema = summary.schemas.get(channel.schema_id)
                    _add_message(data, channel.topic, "" if schema is None else schema.name,
                                 record, fields)
        for meta in reader.iter_metadata():
            data.metadata[meta.name] = dict(meta.metadata)
        for att in reader.iter_attachments():
            data.attachments[att.name] = bytes(att.data)
    _sort_by_log_time(data)
    return data


def _sort_by_log_time(data: LogData) -> None:
    for items in data.messages.values():
        items.sort(key=lambda m: m[0])


_SCAN_ERRORS = (McapError, EOFError, struct.error, ValueError, OverflowError, MemoryError)


def _read_linear(path: Path, fields: Fields | None) -> LogData:
    """Every complete record up to the first truncated or corrupt one (chunk CRCs checked)."""
    data = LogData(path=path, finished=False, recovered=True, read_error=None)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}

    def handle(record: Any) -> None:
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            channels[record.id] = record
        elif isinstance(record, Message):
            channel = channels.get(record.channel_id)
            if channel is None:
                data.undecodable += 1
                return
            schema = schemas.get(channel.schema_id)
            _add_message(data, channel.topic, "" if schema is None else schema.name, record,
                         fields)
        elif isinstance(record, Metadata):
            data.metadata[record.name] = dict(record.metadata)
        elif isinstance(record, Attachment):
            data.attachments[record.name] = bytes(record.data)

    with open(path, "rb") as f:
        records = StreamReader(f, emit_chunks=True, validate_crcs=False).records
        while True:
            try:
                record = next(records)
            except StopIteration:
                break
            except _SCAN_ERRORS as exc:
                data.read_error = _scan_error(exc, f.tell())
                break
            if isinstance(record, Chunk):
                try:
                    inner = breakup_chunk(record, validate_crc=True)
                except _SCAN_ERRORS as exc:
                    data.read_error = _scan_error(exc, f.tell())
                    break
                except Exception as exc:  # zstandard.ZstdError and friends: a damaged chunk
                    data.read_error = _scan_error(exc, f.tell())
                    break
                for r in inner:
                    handle(r)
            elif isinstance(record, Footer):
                break
            else:
                handle(record)
    _sort_by_log_time(data)
    return data


def _scan_error(exc: BaseException, offset: int) -> str:
    name = type(exc).__name__
    text = str(exc) or "truncated"
    return f"{name} near byte {offset}: {text}"


def read_log(path: str | Path, fields: Fields | None = None) -> LogData:
    """Read a finished (indexed) or unfinished (linear scan) MCAP file.

    ``fields`` (topic -> payload keys, None for all of them): decode only these topics and keep
    only these keys; every other message is counted in ``LogData.counts``.  Without it every
    message is decoded and kept whole."""
    p = Path(path)
    if not p.is_file():
        raise InspectError(f"{p}: no such file")
    with open(p, "rb") as f:
        if f.read(len(_MCAP_MAGIC)) != _MCAP_MAGIC:
            raise InspectError(f"{p}: not an MCAP file (bad magic)")
    if _ends_with_magic(p):
        try:
            return _read_indexed(p, fields)
        except _SCAN_ERRORS:
            pass
    return _read_linear(p, fields)


# ------------------------------------------------------------------------------- summarising


def percentiles_us(values_us: list[float]) -> dict[str, float | None]:
    arr = np.asarray([v for v in values_us if v is not None], dtype=float)
    if arr.size == 0:
        return {"p50": None, "p99": None, "max": None}
    return {
        "p50": float(np.percentile(arr, 50)),
        "p99": float(np.percentile(arr, 99)),
        "max": float(arr.max()),
    }


def _by_step(items: list[tuple[int, dict[str, Any]]]) -> dict[int, tuple[int, dict[str, Any]]]:
    out: dict[int, tuple[int, dict[str, Any]]] = {}
    for t, m in items:
        out.setdefault(int(m["step"]), (t, m))
    return out


def _stage_cost(s_next: list[float], u: list[float], target_ne_m: tuple[float, float]) -> float:
    """The paper's stage cost (eq. 8) of the error from the target state (target, zero speed),
    as simbridge's episode cost is (``simbridge.sim.physics.stage_cost``)."""
    err = np.asarray(s_next, dtype=float) - (target_ne_m[0], target_ne_m[1], 0.0, 0.0)
    return float(Q_DIAG @ np.square(err) + R_DIAG @ np.square(u))


def _pair_cost(
    states: dict[int, list[float]],
    commands: dict[int, list[float]],
    target_ne_m: tuple[float, float],
) -> tuple[float, int]:
    cost, pairs = 0.0, 0
    for n, u in commands.items():
        s_next = states.get(n + 1)
        if s_next is not None:
            cost += _stage_cost(s_next, u, target_ne_m)
            pairs += 1
    return cost, pairs


def _target(log: LogData, truth: LogData | None) -> tuple[float, float]:
    """Where the run was going: the truth log's ``target_ne_m`` (the scenario's), else the
    companion's ``goal_ne_m`` (its ``--goal``), else the origin (logs written before either)."""
    for data, key in ((truth, "target_ne_m"), (log, "goal_ne_m")):
        text = None if data is None else data.metadata.get("run", {}).get(key)
        if text:
            try:
                north, east = (float(v) for v in str(text).split(","))
            except ValueError:
                continue
            if math.isfinite(north) and math.isfinite(east):
                return north, east
    return 0.0, 0.0


def _role(data: LogData) -> str | None:
    """Whose log it is: "companion" or "simbridge" (its ``run`` metadata, else its topics)."""
    role = data.metadata.get("run", {}).get("role")
    if role in ("companion", "simbridge"):
        return str(role)
    if any(t.startswith("/companion/") for t in data.counts):
        return "companion"
    if any(t.startswith("/simbridge/") for t in data.counts):
        return "simbridge"
    return None


def _reach_radius(*logs: LogData | None) -> float:
    for log in logs:
        if log is None:
            continue
        value = log.metadata.get("run", {}).get("reach_radius_m")
        if value is not None:
            try:
                return float(value)
            except ValueError:
                continue
    return DEFAULT_REACH_RADIUS_M


def _state(m: dict[str, Any]) -> list[float]:
    return [float(m["x_m"]), float(m["y_m"]), float(m["vx_m_s"]), float(m["vy_m_s"])]


def summarize(log: LogData, truth: LogData | None = None) -> dict[str, Any]:
    """The JSON-able summary of a companion log (and its truth log); see the module docstring."""
    timing = _by_step(log.topic("/companion/timing"))
    estimates = _by_step(log.topic("/companion/estimate"))
    commands = _by_step(log.topic("/companion/command"))
    mpc = _by_step(log.topic("/companion/mpc"))
    steps = sorted(timing or commands)
    times = [timing[n][0] if n in timing else commands[n][0] for n in steps]
    radius = _reach_radius(log, truth)
    target = _target(log, truth)

    out: dict[str, Any] = {
        "file": str(log.path),
        "finished": log.finished,
        "recovered_by_linear_scan": log.recovered,
        "read_error": log.read_error,
        "steps": len(steps),
        "first_step": steps[0] if steps else None,
        "last_step": steps[-1] if steps else None,
        "missing_steps": (steps[-1] - steps[0] + 1 - len(steps)) if steps else 0,
        "duration_s": (times[-1] - times[0]) / 1e9 if times else 0.0,
        "start_time_ns": times[0] if times else None,
        "phases": dict(Counter(m["phase"] for _, m in commands.values())),
        "reach_radius_m": radius,
        "target_ne_m": list(target),
    }

    # reached
    events = [m for _, m in log.topic("/events")]
    final_est = estimates[max(estimates)][1] if estimates else None
    out["final_estimate_distance_m"] = None if final_est is None else final_est["distance_m"]
    truth_summary: dict[str, Any] | None = None
    if truth is not None:
        truth_summary = _summarize_truth(truth, estimates, radius, target)
        out["reached"] = truth_summary["reached"]
        out["reached_source"] = "truth"
    elif any(_REACHED.search(str(e.get("message", ""))) for e in events):
        out["reached"], out["reached_source"] = True, "event"
    elif final_est is not None:
        out["reached"] = bool(final_est["distance_m"] < radius)
        out["reached_source"] = "estimate"
    else:
        out["reached"], out["reached_source"] = None, None

    # cost
    if truth_summary is not None:
        out["cost"], out["cost_source"] = truth_summary["cost"], "truth"
        out["cost_transitions"] = truth_summary["cost_transitions"]
    else:
        cost, pairs = _pair_cost(
            {n: _state(m) for n, (_, m) in estimates.items()},
            {n: [m["ax_m_s2"], m["ay_m_s2"]] for n, (_, m) in commands.items()},
            target,
        )
        out["cost"] = cost if pairs else None
        out["cost_source"] = "estimate"
        out["cost_transitions"] = pairs

    # MPC and timing
    ran = [m for _, m in mpc.values() if m["ran"]]
    out["mpc_solves"] = len(ran)
    out["mpc_solve_us"] = percentiles_us([m["solve_time_us"] for m in ran])
    out["pilot_step_us"] = percentiles_us([m["total_us"] for _, m in timing.values()])
    out["deadline_misses"] = sum(bool(m["deadline_missed"]) for _, m in timing.values())
    out["mpc_deadline_misses"] = sum(bool(m["deadline_missed"]) for m in ran)
    reasons = Counter(m["fallback_reason"] for m in ran if m["fallback_reason"])
    out["fallbacks"] = sum(reasons.values())
    out["fallback_reasons"] = dict(reasons)
    out["mpc_status"] = dict(Counter(m["status"] for m in ran))

    # disturbance family over time
    transitions: list[dict[str, Any]] = []
    t0 = times[0] if times else 0
    last_kind = None
    for n in sorted(d := _by_step(log.topic("/companion/disturbance"))):
        t, m = d[n]
        if m["kind"] != last_kind:
            last_kind = m["kind"]
            transitions.append({
                "step": n, "time_s": (t - t0) / 1e9, "kind": m["kind"],
                "params": dict(zip(m["param_names"], m["params"], strict=False)),
            })
    out["disturbance_family"] = transitions
    if d:
        last = d[max(d)][1]
        out["disturbance_final"] = {
            "kind": last["kind"], "params": dict(zip(last["param_names"], last["params"],
                                                     strict=False))}
    else:
        out["disturbance_final"] = None
    out["disturbance_updates"] = log.counts["/companion/disturbance_fit"]

    # drops and events
    recorder = log.metadata.get("recorder")
    if recorder is not None and "dropped" in recorder:
        out["dropped"], out["dropped_source"] = int(recorder["dropped"]), "recorder stats"
    else:
        counters = [int(m["recorder_dropped"]) for _, m in timing.values()]
        out["dropped"] = max(counters) if counters else 0
        out["dropped_source"] = "last /companion/timing counter"
    levels = Counter(_LEVEL_NAMES.get(int(e.get("level", 0)), "unknown") for e in events)
    out["events"] = {
        "count": len(events),
        "by_level": dict(levels),
        "notable": [f"[{_LEVEL_NAMES.get(int(e['level']), '?')}] {e['message']}"
                    for e in events if int(e.get("level", 0)) >= 3][:20],
    }
    out["messages"] = dict(sorted(log.counts.items()))
    out["metadata"] = {k: v for k, v in log.metadata.items() if k in ("run", "versions")}
    out["attachments"] = sorted(log.attachments)
    if truth_summary is not None:
        out["truth"] = truth_summary
    return out


def _summarize_truth(
    truth: LogData,
    estimates: dict[int, tuple[int, dict[str, Any]]],
    radius: float,
    target_ne_m: tuple[float, float],
) -> dict[str, Any]:
    records = _by_step(truth.topic("/simbridge/truth"))
    states = {n: _state(m) for n, (_, m) in records.items()}
    applied = {n: [m["command_ax_m_s2"], m["command_ay_m_s2"]] for n, (_, m) in records.items()}
    cost, pairs = _pair_cost(states, applied, target_ne_m)
    last = records[max(records)][1] if records else None
    final_distance = (
        None if last is None
        else math.hypot(last["x_m"] - target_ne_m[0], last["y_m"] - target_ne_m[1])
    )  # fmt: skip
    # estimate error, aligned by log time (both logs share the vehicle's time base)
    truth_times = sorted((t, n) for n, (t, _) in records.items())
    keys = [t for t, _ in truth_times]
    errors = []
    for t, m in estimates.values():
        i = bisect.bisect_left(keys, t)
        best = None
        for j in (i - 1, i):
            if 0 <= j < len(keys) and abs(keys[j] - t) <= 50_000_000:
                if best is None or abs(keys[j] - t) < abs(keys[best] - t):
                    best = j
        if best is not None:
            s = states[truth_times[best][1]]
            errors.append(math.hypot(m["x_m"] - s[0], m["y_m"] - s[1]))
    return {
        "file": str(truth.path),
        "finished": truth.finished,
        "read_error": truth.read_error,
        "steps": len(records),
        "reached": None if final_distance is None else bool(final_distance < radius),
        "final_distance_m": final_distance,
        "cost": cost if pairs else None,
        "cost_transitions": pairs,
        "matched_estimates": len(errors),
        "estimate_error_rms_m": float(np.sqrt(np.mean(np.square(errors)))) if errors else None,
        "estimate_error_max_m": float(max(errors)) if errors else None,
    }


# ------------------------------------------------------------------------------- formatting


def _us(v: float | None) -> str:
    return "-" if v is None else f"{v:.0f} us"


def _params(p: dict[str, Any]) -> str:
    return ", ".join(f"{k}={v:.3g}" if isinstance(v, int | float) else f"{k}={v}"
                     for k, v in p.items())


def format_summary(s: dict[str, Any]) -> str:
    """The human-readable report of :func:`summarize`."""
    if s["finished"]:
        state = "finished, indexed"
    else:
        state = f"UNFINISHED, recovered by linear scan (stopped at: {s['read_error'] or 'end'})"
    phases = ", ".join(f"{v} {k}" for k, v in sorted(s["phases"].items()))
    lines = [f"companion log {s['file']} ({state})"]
    if s["steps"]:
        lines.append(f"  steps            : {s['steps']} ({s['first_step']}..{s['last_step']}; "
                     f"{phases}), duration {s['duration_s']:.1f} s")
    else:
        lines.append("  steps            : 0")
    reached = {True: "yes", False: "no", None: "unknown"}[s["reached"]]
    if s["reached_source"] == "estimate":
        where = f"last estimate {s['final_estimate_distance_m']:.2f} m from the target"
    elif s["reached_source"] == "truth":
        final = s["truth"]["final_distance_m"]
        where = "no truth records" if final is None else f"true final distance {final:.2f} m"
    else:
        where = s["reached_source"] or "no data"
    lines.append(f"  reached          : {reached} ({where}; radius {s['reach_radius_m']:g} m)")
    if s["cost"] is None:
        lines.append("  cost             : - (fewer than two consecutive steps)")
    else:
        on = "the true state (simbridge log)" if s["cost_source"] == "truth" else \
            "the state estimate (no --truth)"
        lines.append(f"  cost             : {s['cost']:.1f} on {on}, "
                     f"{s['cost_transitions']} transitions, Q=diag(100,100,1,1) R=diag(0.1,0.1)")
    m = s["mpc_solve_us"]
    lines.append(f"  MPC solve        : p50 {_us(m['p50'])}, p99 {_us(m['p99'])}, "
                 f"max {_us(m['max'])} ({s['mpc_solves']} solves)")
    p = s["pilot_step_us"]
    lines.append(f"  Pilot step       : p50 {_us(p['p50'])}, p99 {_us(p['p99'])}, "
                 f"max {_us(p['max'])}")
    lines.append(f"  deadline misses  : {s['deadline_misses']} steps over budget "
                 f"({s['mpc_deadline_misses']} flagged by the MPC)")
    lines.append(f"  fallbacks        : {s['fallbacks']}")
    for reason, count in sorted(s["fallback_reasons"].items(), key=lambda kv: -kv[1]):
        lines.append(f"      {reason}: {count}")
    lines.append(f"  disturbance      : {len(s['disturbance_family'])} transitions, "
                 f"{s['disturbance_updates']} re-estimations")
    for tr in s["disturbance_family"]:
        lines.append(f"      step {tr['step']:5d} ({tr['time_s']:6.1f} s) {tr['kind']} "
                     f"{_params(tr['params'])}")
    lines.append(f"  dropped records  : {s['dropped']} ({s['dropped_source']}); "
                 f"missing steps {s['missing_steps']}")
    ev = s["events"]
    lines.append(f"  events           : {ev['count']} "
                 f"({', '.join(f'{v} {k}' for k, v in sorted(ev['by_level'].items())) or 'none'})")
    for text in ev["notable"]:
        lines.append(f"      {text}")
    if "truth" in s:
        t = s["truth"]
        err = t["estimate_error_rms_m"]
        done = "finished" if t["finished"] else "UNFINISHED"
        lines.append(f"  truth            : {t['file']} ({done}), {t['steps']} records, "
                     f"estimate error RMS {'-' if err is None else f'{err:.3f} m'} over "
                     f"{t['matched_estimates']} steps")
    return "\n".join(lines)


# --------------------------------------------------------------------------------- plotting


def plot(log: LogData, out_path: str | Path, truth: LogData | None = None) -> Path:
    """Trajectory (with the truth), commands and solve times to ``out_path`` (PNG, Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    est = sorted(_by_step(log.topic("/companion/estimate")).items())
    obs = sorted(_by_step(log.topic("/companion/observation")).items())
    cmd = sorted(_by_step(log.topic("/companion/command")).items())
    mpc = sorted(_by_step(log.topic("/companion/mpc")).items())
    timing = sorted(_by_step(log.topic("/companion/timing")).items())
    t0 = min((t for _, (t, _) in est), default=0)

    def secs(items: list[tuple[int, tuple[int, dict[str, Any]]]]) -> np.ndarray:
        return np.array([(t - t0) / 1e9 for _, (t, _) in items])

    fig, axes = plt.subplots(2, 2, figsize=(12, 9))
    ax = axes[0, 0]
    if obs:
        ax.plot([m["x_m"] for _, (_, m) in obs], [m["y_m"] for _, (_, m) in obs], ".",
                ms=2, color="0.6", label="observation")
    if est:
        ax.plot([m["x_m"] for _, (_, m) in est], [m["y_m"] for _, (_, m) in est], "-",
                color="tab:blue", label="estimate")
        ax.plot(est[0][1][1]["x_m"], est[0][1][1]["y_m"], "o", color="tab:blue", label="start")
    truth_rows = sorted(_by_step(truth.topic("/simbridge/truth")).items()) if truth else []
    if truth_rows:
        ax.plot([m["x_m"] for _, (_, m) in truth_rows], [m["y_m"] for _, (_, m) in truth_rows],
                "-", color="tab:orange", label="truth")
    radius = _reach_radius(log, truth)
    tx, ty = _target(log, truth)
    circle = np.linspace(0, 2 * np.pi, 100)
    ax.plot(tx + radius * np.cos(circle), ty + radius * np.sin(circle), "g-", lw=1,
            label="target")
    ax.set(xlabel="x (m, north)", ylabel="y (m, east)", title="trajectory")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(loc="best", fontsize=8)

    ax = axes[0, 1]
    if est:
        ts = secs(est)
        for key, style in (("x_m", "-"), ("y_m", "-"), ("vx_m_s", "--"), ("vy_m_s", "--")):
            ax.plot(ts, [m[key] for _, (_, m) in est], style, label=f"estimate {key}")
    if truth_rows:
        tt = secs(truth_rows)
        for key in ("x_m", "y_m"):
            ax.plot(tt, [m[key] for _, (_, m) in truth_rows], ":", label=f"truth {key}")
    ax.set(xlabel="time (s)", title="position and velocity")
    ax.legend(loc="best", fontsize=7)

    ax = axes[1, 0]
    if cmd:
        tc = secs(cmd)
        ax.step(tc, [m["ax_m_s2"] for _, (_, m) in cmd], where="post", label="ax (m/s²)")
        ax.step(tc, [m["ay_m_s2"] for _, (_, m) in cmd], where="post", label="ay (m/s²)")
        ax.legend(loc="best", fontsize=8)
    ax.set(xlabel="time (s)", title="commands")

    ax = axes[1, 1]
    ran = [(n, tm) for n, tm in mpc if tm[1]["ran"] and tm[1]["solve_time_us"] is not None]
    if ran:
        ax.plot(secs(ran), [m["solve_time_us"] for _, (_, m) in ran], ".", ms=3,
                label="MPC solve")
    if timing:
        ax.plot(secs(timing), [max(m["total_us"], 1e-3) for _, (_, m) in timing], ".", ms=2,
                label="Pilot step")
    if ran or timing:
        ax.set_yscale("log")
        ax.legend(loc="best", fontsize=8)
    ax.set(xlabel="time (s)", ylabel="µs", title="solve and step times")
    fig.suptitle(Path(log.path).name)
    fig.tight_layout()
    out = Path(out_path)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, dpi=100)
    except (OSError, ValueError) as exc:  # a file where a folder should be; '.txt'
        raise InspectError(f"--plot {out_path}: cannot write the plot: {exc}") from None
    finally:
        plt.close(fig)
    return out


# ------------------------------------------------------------------------------------- CLI


def _json_safe(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    return obj


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="companion inspect",
        description="Summarise a companion MCAP log (finished or unfinished).",
    )
    p.add_argument("log", help="companion-<time>.mcap")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", metavar="OUT.png", help="draw trajectory, commands, solve times")
    p.add_argument("--truth", metavar="SIM.mcap", help="simbridge truth log of the same run")
    return p


def main(argv: list[str]) -> int:
    """``companion inspect`` entry point; returns the process exit code."""
    args = build_parser().parse_args(argv)
    fields = PLOT_FIELDS if args.plot else SUMMARY_FIELDS
    try:
        log = read_log(args.log, fields)
        truth = read_log(args.truth, fields) if args.truth else None
        if _role(log) == "simbridge":
            raise InspectError(f"{args.log}: this is simbridge's truth log; give the companion's "
                               "log first and this one as --truth")
        if truth is not None and _role(truth) == "companion":
            raise InspectError(f"--truth {args.truth}: this is a companion log, not simbridge's "
                               "truth log (simbridge-<time>.mcap)")
        summary = summarize(log, truth)
        if args.plot:
            summary["plot"] = str(plot(log, args.plot, truth))
    except (InspectError, OSError) as exc:
        print(f"companion inspect: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(_json_safe(summary), allow_nan=False))
    else:
        print(format_summary(summary))
        if args.plot:
            print(f"  plot             : {summary['plot']}")
    return 0
