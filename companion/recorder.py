"""Every Pilot step to MCAP, off the control path (DESIGN §6).

``McapRecorder(path, metadata=..., attachments=...)`` writes one companion log::

    rec = McapRecorder(companion_log_path("logs"), metadata={...}, attachments={...})
    rec.record_step(record, log_time_ns=t_ns)      # cheap: a snapshot onto a bounded queue
    rec.log_event("warning", "failsafe: ...", log_time_ns=t_ns)
    rec.close()                                    # idempotent; summary + index written

Off the hot path. ``record_step`` / ``log_event`` take a snapshot (a tuple of references: the
record's arrays are copies, the MPC's are read-only; writable MPC arrays are copied) and put it
on a bounded ``queue.Queue`` (``queue_size``) without blocking; a full queue drops the item,
counts it (``stats["dropped"]``), logs a rate-limited warning and the file gets a
``foxglove.Log`` warning: drops are never silent. Everything else happens elsewhere:

* ``writer="process"`` (default): a feeder thread pickles each snapshot onto the stdin pipe of a
  writer child process (``python -c`` running :func:`_child_main`), which converts to JSON, owns
  the ``mcap.Writer`` and its zstd chunk compression, at nice 10: the JSON building (~0.25 ms a
  step) runs on another core and never holds this process's GIL (a writer *thread* must share
  it with the loop; ``benchmarks/recorder_timing.py`` compares both). The child ignores
  SIGINT/SIGTERM (the parent decides when to stop) and finishes the file on ``close()`` or when
  its stdin reaches EOF because the parent died: even a SIGKILLed companion leaves a finished
  file.
* ``writer="thread"``: the same engine in a thread of this process (no child; for tests and for
  platforms without ``subprocess``).

Crash safety. The engine closes the current chunk every ``flush_interval_s`` (1 s) and when it
exceeds ``chunk_size`` and flushes it to the OS, so a killed writer (the child SIGKILLed, e.g.
with its whole process group) leaves a file whose complete chunks a linear scan recovers
(``companion inspect``): all but about the last second. ``close()`` writes the summary and index;
it is registered with ``atexit`` (normal exit, ``sys.exit``, an uncaught ``KeyboardInterrupt``)
and :func:`finish_on_signals` turns SIGTERM/SIGHUP into ``SystemExit`` so ``finally`` and
``atexit`` run.

Time base: ``log_time_ns`` is the caller's simulation time on the shared epoch (the vehicle's
SYSTEM_TIME); every message's log time, publish time and ``timestamp`` are that value.

Topics (all JSON; schemas in ``companion.schemas``; frames in ``companion.schemas.messages``:
``ned`` the LOCAL_POSITION_NED plane of the paper's state, ``map`` an ENU display frame (z up),
``auv`` the estimated vehicle)::

    /tf                        foxglove.FrameTransform  ned->auv every step, map->ned every 10
    /companion/pose            foxglove.PoseInFrame     state estimate
    /companion/plan            foxglove.PosesInFrame    MPC predicted states (empty in exploration)
    /companion/trajectory      foxglove.PosesInFrame    past estimates (every 10 steps, <= 500)
    /companion/field           foxglove.SceneUpdate     estimated field arrows on a grid + target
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

Metadata records: ``run`` (the caller's ``metadata``), ``versions`` (package versions, git
revision read from ``.git`` without running git) and, on close, ``recorder`` (final stats and
how the log ended).
"""

from __future__ import annotations

import atexit
import datetime as _dt
import importlib
import importlib.metadata
import json
import logging
import math
import os
import pickle
import platform
import queue
import select
import signal
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from companion.errors import CompanionError
from companion.model import PARAM_NAMES, DisturbanceKind
from companion.schemas import FOXGLOVE_PACKAGE_VERSION, schema_bytes
from companion.schemas.messages import (
    FRAME_NED,
    color,
    decimated,
    field_arrows,
    log_message,
    map_to_ned,
    pose,
    poses_in_frame,
    scene_entity,
    target_circle,
    time_ns_to_stamp,
)

if TYPE_CHECKING:  # the recorder only reads StepRecord fields; no import cycle with the Pilot
    from companion.pilot import StepRecord

__all__ = [
    "RecorderError",
    "McapJsonLog",
    "McapRecorder",
    "CompanionConverter",
    "COMPANION_TOPICS",
    "LOG_LEVELS",
    "companion_log_path",
    "timestamped_log_path",
    "finish_on_signals",
    "run_versions",
    "git_revision",
    "dumps",
]

logger = logging.getLogger(__name__)

#: foxglove.LogLevel values by the names ``log_event`` accepts (case-insensitive).
LOG_LEVELS: dict[str, int] = {
    "unknown": 0,
    "debug": 1,
    "info": 2,
    "warning": 3,
    "warn": 3,
    "error": 4,
    "fatal": 5,
    "critical": 5,
}

COMPANION_TOPICS: dict[str, str] = {
    "/tf": "foxglove.FrameTransform",
    "/companion/pose": "foxglove.PoseInFrame",
    "/companion/plan": "foxglove.PosesInFrame",
    "/companion/trajectory": "foxglove.PosesInFrame",
    "/companion/field": "foxglove.SceneUpdate",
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

_STOP = object()
_DEFAULT_QUEUE = 2048
_DEFAULT_CHUNK = 512 * 1024
_DROP_WARN_INTERVAL_S = 1.0
_CHILD_START_TIMEOUT_S = 60.0
_FRAME_HEADER = struct.Struct("<I")

Message = tuple[str, int, dict[str, Any]]  # topic, log_time_ns, JSON payload


class RecorderError(CompanionError, ValueError):
    """Bad arguments to a recorder (metadata not str -> str, an unknown log level, ...) or a
    writer that could not start."""


# ------------------------------------------------------------------------------ small helpers


def _finite_or_none(x: Any) -> float | None:
    if x is None:
        return None
    v = float(x)
    return v if math.isfinite(v) else None


def _sanitize(obj: Any) -> Any:
    """Replace non-finite floats by None (JSON has no NaN/Infinity), recursively."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _sanitize(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_sanitize(v) for v in obj]
    return obj


def dumps(obj: Any) -> bytes:
    """Compact strict JSON; non-finite floats become null."""
    try:
        return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()
    except ValueError:
        return json.dumps(_sanitize(obj), separators=(",", ":"), allow_nan=False).encode()


def _enum_str(x: Any) -> str:
    if x is None:
        return ""
    value = getattr(x, "value", x)
    return value if isinstance(value, str) else str(value)


def timestamped_log_path(log_dir: str | os.PathLike[str], prefix: str) -> Path:
    """``log_dir/<prefix>-<UTC time>.mcap`` (directory created; ``-1``, ``-2``... if taken)."""
    folder = Path(log_dir)
    folder.mkdir(parents=True, exist_ok=True)
    now = _dt.datetime.now(_dt.UTC)
    stamp = now.strftime("%Y%m%dT%H%M%S") + f".{now.microsecond // 1000:03d}Z"
    path = folder / f"{prefix}-{stamp}.mcap"
    k = 1
    while path.exists():
        path = folder / f"{prefix}-{stamp}-{k}.mcap"
        k += 1
    return path


def companion_log_path(log_dir: str | os.PathLike[str]) -> Path:
    """``log_dir/companion-<UTC time>.mcap``, e.g. ``logs/companion-20250101T120000.123Z.mcap``."""
    return timestamped_log_path(log_dir, "companion")


def git_revision(start: Path | None = None) -> str:
    """The checked-out commit of the repository holding this package, read from ``.git``
    (no git process is run); ``"unknown"`` outside a work tree."""
    here = (start or Path(__file__)).resolve()
    for folder in (here, *here.parents):
        dot_git = folder / ".git"
        if dot_git.is_file():  # worktree / submodule: "gitdir: <path>"
            text = dot_git.read_text(encoding="utf-8", errors="replace").strip()
            if text.startswith("gitdir:"):
                dot_git = (folder / text.split(":", 1)[1].strip()).resolve()
        if not dot_git.is_dir():
            continue
        try:
            head = (dot_git / "HEAD").read_text(encoding="utf-8").strip()
            if not head.startswith("ref:"):
                return head
            ref = head.split(":", 1)[1].strip()
            common = dot_git
            if (dot_git / "commondir").is_file():
                common = (dot_git / (dot_git / "commondir").read_text().strip()).resolve()
            for base in (dot_git, common):
                if (base / ref).is_file():
                    return (base / ref).read_text(encoding="utf-8").strip()
            packed = common / "packed-refs"
            if packed.is_file():
                for line in packed.read_text(encoding="utf-8").splitlines():
                    parts = line.split()
                    if len(parts) == 2 and parts[1] == ref:
                        return parts[0]
            return f"unknown ({ref} has no commit)"
        except OSError:
            return "unknown"
    return "unknown"


def run_versions() -> dict[str, str]:
    """Package versions, Python, platform and git revision (for the ``versions`` metadata)."""
    out = {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "git_revision": git_revision(),
        "mcap_library": LIBRARY_IDENTIFIER,
        "foxglove_schemas": FOXGLOVE_PACKAGE_VERSION,
    }
    for dist in ("auv-mpc-companion", "numpy", "scipy", "piqp", "pymavlink", "mcap", "zstandard"):
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


def _media_type(name: str) -> str:
    lower = name.lower()
    if lower.endswith((".yaml", ".yml")):
        return "application/yaml"
    if lower.endswith(".json"):
        return "application/json"
    if lower.endswith((".txt", ".md")):
        return "text/plain"
    return "application/octet-stream"


def finish_on_signals(signals: Iterable[int] = (signal.SIGTERM, signal.SIGHUP)) -> None:
    """Make ``signals`` raise ``SystemExit(128 + signum)`` in the main thread, so ``finally``
    blocks and ``atexit`` (which closes every open recorder) run. SIGINT already raises
    ``KeyboardInterrupt``. Call from the main thread of a program, not from a library."""

    def handler(signum: int, _frame: Any) -> None:
        raise SystemExit(128 + signum)

    for sig in signals:
        signal.signal(sig, handler)


# ------------------------------------------------------------------------------ the engine


class _Engine:
    """Owns the file and the ``mcap.Writer``; turns packed items into JSON messages (runs in
    the writer child process or the writer thread, never in the loop's thread)."""

    def __init__(self, cfg: Mapping[str, Any]) -> None:
        self.path = Path(cfg["path"])
        self.node_name = str(cfg["node_name"])
        self.flush_interval_s = float(cfg["flush_interval_s"])
        module, _, qualname = str(cfg["converter"]).partition(":")
        self.converter = getattr(importlib.import_module(module), qualname)(
            **cfg["converter_kwargs"]
        )
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}[cfg["compression"]]
        self._file = open(self.path, "wb")  # noqa: SIM115 - closed in finish()
        self._writer = Writer(self._file, chunk_size=int(cfg["chunk_size"]), compression=comp)
        self._writer.start(profile="", library=f"auv-mpc-companion {LIBRARY_IDENTIFIER}")
        schema_ids: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        for topic, schema_name in cfg["topics"].items():
            if schema_name not in schema_ids:
                schema_ids[schema_name] = self._writer.register_schema(
                    name=schema_name, encoding="jsonschema", data=schema_bytes(schema_name)
                )
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding="json", schema_id=schema_ids[schema_name]
            )
        self._sequence = dict.fromkeys(self._channels, 0)
        self._writer.add_metadata("run", dict(cfg["metadata"]))
        self._writer.add_metadata("versions", run_versions())
        now = time.time_ns()
        for name, data in cfg["attachments"].items():
            self._writer.add_attachment(
                create_time=now, log_time=now, name=name, media_type=_media_type(name),
                data=bytes(data),
            )
        self._file.flush()
        self.handled = 0
        self.messages = 0
        self.errors = 0
        self.failed: BaseException | None = None
        self._dropped_reported = 0
        self._last_log_time_ns = 0
        self._next_flush = time.monotonic() + self.flush_interval_s

    def time_to_flush(self) -> float:
        return max(0.0, self._next_flush - time.monotonic())

    def handle(self, item: tuple[Any, ...], dropped: int) -> None:
        """Write the messages of one packed item; ``dropped`` is the producer's drop counter."""
        self.handled += 1
        self._report_drops(dropped)
        if self.failed is not None:
            return
        try:
            if item[0] == "event":
                _, code, text, t_ns = item
                messages: Iterable[Message] = [
                    ("/events", t_ns, log_message(t_ns, code, text, self.node_name))
                ]
            else:
                messages = self.converter.convert(item, dropped)
        except Exception as exc:  # a bug must not stop the log: count, log, record it
            self.errors += 1
            logger.exception("%s: cannot convert %s", self.path, item[0])
            t_ns = self._last_log_time_ns
            messages = [("/events", t_ns, log_message(
                t_ns, 4, f"recorder: cannot convert {item[0]}: {exc!r}", self.node_name))]
        for topic, t_ns, payload in messages:
            self._write(topic, t_ns, payload)

    def tick(self, dropped: int) -> None:
        """Close the chunk and flush when the flush period has passed."""
        if time.monotonic() >= self._next_flush:
            self._report_drops(dropped)
            self.flush()
            self._next_flush = time.monotonic() + self.flush_interval_s

    def flush(self) -> None:
        if self.failed is not None:
            return
        try:
            self._writer.flush()
        except (OSError, ValueError) as exc:
            self._fail(exc)

    def finish(self, final: Mapping[str, str]) -> None:
        """Write the ``recorder`` metadata, the summary and the index; close the file."""
        try:
            if self.failed is None:
                stats = {"handled": str(self.handled), "messages": str(self.messages),
                         "errors": str(self.errors), **final}
                self._writer.add_metadata("recorder", stats)
                self._writer.finish()
                self._file.flush()
        except (OSError, ValueError) as exc:
            self._fail(exc)
        finally:
            try:
                self._file.close()
            except OSError as exc:
                self._fail(exc)

    def _write(self, topic: str, t_ns: int, payload: dict[str, Any]) -> None:
        if self.failed is not None:
            return
        self._sequence[topic] += 1
        try:
            self._writer.add_message(
                channel_id=self._channels[topic], log_time=t_ns, data=dumps(payload),
                publish_time=t_ns, sequence=self._sequence[topic],
            )
        except (OSError, ValueError) as exc:
            self._fail(exc)
            return
        self.messages += 1
        self._last_log_time_ns = max(self._last_log_time_ns, t_ns)

    def _report_drops(self, dropped: int) -> None:
        if dropped > self._dropped_reported:
            new = dropped - self._dropped_reported
            self._dropped_reported = dropped
            t_ns = self._last_log_time_ns
            self._write("/events", t_ns, log_message(
                t_ns, 3, f"recorder: dropped {new} items (queue full); {dropped} in total",
                self.node_name))

    def _fail(self, exc: BaseException) -> None:
        self.failed = exc
        logger.error("%s: writing failed, recording stops: %r", self.path, exc)


# ------------------------------------------------------------------- the writer child process


def _write_frame(fd: int, payload: bytes) -> None:
    data = memoryview(_FRAME_HEADER.pack(len(payload)) + payload)
    while data:
        n = os.write(fd, data)  # releases the GIL while the pipe is full
        data = data[n:]


class _FrameReader:
    """Length-prefixed frames from a file descriptor, with a timeout."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.buffer = bytearray()

    def read(self, timeout_s: float | None) -> bytes | None:
        """The next frame, None on timeout; EOFError when the writer side closed."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            if len(self.buffer) >= _FRAME_HEADER.size:
                (size,) = _FRAME_HEADER.unpack_from(self.buffer)
                end = _FRAME_HEADER.size + size
                if len(self.buffer) >= end:
                    frame = bytes(self.buffer[_FRAME_HEADER.size:end])
                    del self.buffer[:end]
                    return frame
            wait = None if deadline is None else max(0.0, deadline - time.monotonic())
            ready, _, _ = select.select([self.fd], [], [], wait)
            if not ready:
                return None
            chunk = os.read(self.fd, 1 << 16)
            if not chunk:
                raise EOFError
            self.buffer += chunk


def _child_main() -> None:
    """Entry of the writer child: config frame, then item frames until "stop" or EOF."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole process group:
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # the parent decides when the log ends
    try:  # the control loop comes first; a writer that falls behind fills its queue (drops
        os.nice(10)  # are counted and logged), it never delays a step
    except OSError:
        pass
    logging.basicConfig(level=logging.WARNING, format="mcap writer: %(levelname)s %(message)s")
    reader = _FrameReader(sys.stdin.fileno())
    status = sys.stdout
    cfg = pickle.loads(reader.read(None) or b"")
    try:
        engine = _Engine(cfg)
    except Exception as exc:
        status.write(f"error: {exc!r}\n")
        status.flush()
        sys.exit(1)
    status.write("ready\n")
    status.flush()
    dropped = 0
    try:
        while True:
            frame = reader.read(engine.time_to_flush())
            if frame is not None:
                kind, dropped, payload = pickle.loads(frame)
                if kind == "stop":
                    engine.finish({**payload, "ended": "closed"})
                    return
                engine.handle(payload, dropped)
            engine.tick(dropped)
    except EOFError:
        engine.finish({"dropped": str(dropped), "ended": "input closed (producer gone)"})


# ------------------------------------------------------------------- the producer side (API)


class McapJsonLog:
    """A JSON/jsonschema MCAP log whose writing happens off the caller's thread (shared by the
    companion recorder and ``simbridge.truthlog``).

    ``converter`` is ``"module:Class"``: a class built with ``converter_kwargs`` in the writer
    (child process or thread) whose ``convert(item, dropped)`` returns ``(topic, log_time_ns,
    payload)`` messages for the items subclasses :meth:`_submit` (after :meth:`_pack`).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        topics: Mapping[str, str],
        metadata: Mapping[str, str],
        attachments: Mapping[str, bytes],
        node_name: str,
        converter: str,
        converter_kwargs: Mapping[str, Any] | None = None,
        writer: str = "process",
        queue_size: int = _DEFAULT_QUEUE,
        flush_interval_s: float = 1.0,
        chunk_size: int = _DEFAULT_CHUNK,
        compression: str = "zstd",
    ) -> None:
        _check_metadata(metadata, "metadata")
        for name, data in attachments.items():
            if not isinstance(name, str) or not isinstance(data, bytes | bytearray | memoryview):
                raise RecorderError(
                    f"attachments: expected str -> bytes, got {name!r} -> {type(data).__name__}"
                )
        if writer not in ("process", "thread"):
            raise RecorderError(f"writer: expected 'process' or 'thread', got {writer!r}")
        if compression not in ("zstd", "lz4", "none"):
            raise RecorderError(
                f"compression: expected 'zstd', 'lz4' or 'none', got {compression!r}"
            )
        if queue_size < 1:
            raise RecorderError(f"queue_size: expected >= 1, got {queue_size}")
        if not flush_interval_s > 0:
            raise RecorderError(f"flush_interval_s: expected > 0, got {flush_interval_s}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.writer = writer
        cfg = {
            "path": str(self.path.resolve()),
            "topics": dict(topics),
            "metadata": dict(metadata),
            "attachments": {k: bytes(v) for k, v in attachments.items()},
            "node_name": node_name,
            "converter": converter,
            "converter_kwargs": dict(converter_kwargs or {}),
            "flush_interval_s": float(flush_interval_s),
            "chunk_size": int(chunk_size),
            "compression": compression,
        }
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=queue_size)
        self._records = 0  # step items accepted onto the queue
        self._dropped = 0
        self._last_drop_warning = -math.inf
        self._drop_lock = threading.Lock()
        self._closed = False
        self._close_lock = threading.Lock()
        self._failed: str | None = None
        self._engine: _Engine | None = None
        self._child: subprocess.Popen[bytes] | None = None
        if writer == "thread":
            try:
                self._engine = _Engine(cfg)
            except OSError as exc:
                raise RecorderError(f"{self.path}: cannot write the log: {exc}") from exc
            target = self._run_thread
        else:
            self._child = self._start_child(cfg)
            target = self._run_feeder
        self._thread = threading.Thread(
            target=target, name=f"mcap-{writer}-{node_name}", daemon=True
        )
        self._thread.start()
        atexit.register(self.close)

    # -------------------------------------------------------------- hot path (caller thread)

    def _submit(self, item: tuple[Any, ...]) -> bool:
        """Queue ``item`` without blocking; a full queue (or a closed log) drops and counts it."""
        if not self._closed:
            try:
                self._queue.put_nowait(item)
                return True
            except queue.Full:
                pass
        with self._drop_lock:
            self._dropped += 1
            dropped = self._dropped
            now = time.monotonic()
            warn = now - self._last_drop_warning >= _DROP_WARN_INTERVAL_S
            if warn:
                self._last_drop_warning = now
        if warn:
            reason = "closed" if self._closed else "queue full"
            logger.warning("%s: dropped %s (%s); %d dropped so far", self.path,
                           self._describe(item), reason, dropped)
        return False

    def log_event(self, level: str, text: str, *, log_time_ns: int) -> None:
        """A ``foxglove.Log`` on ``/events`` (levels: debug, info, warning, error, fatal)."""
        try:
            code = LOG_LEVELS[level.lower()]
        except (KeyError, AttributeError):
            raise RecorderError(
                f"log_event: level must be one of {sorted(LOG_LEVELS)}, got {level!r}"
            ) from None
        self._submit(("event", code, str(text), int(log_time_ns)))

    @property
    def stats(self) -> dict[str, int]:
        """``records`` (steps accepted), ``dropped``, ``bytes`` (file size on disk now) and
        ``queued`` (waiting for the writer)."""
        try:
            size = os.stat(self.path).st_size
        except OSError:
            size = 0
        return {"records": self._records, "dropped": self._dropped, "bytes": size,
                "queued": self._queue.qsize()}

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self, timeout_s: float = 30.0) -> None:
        """Drain the queue, write the summary and index, close the file (idempotent)."""
        with self._close_lock:
            if self._closed:
                return
            self._closed = True
        atexit.unregister(self.close)
        deadline = time.monotonic() + timeout_s
        try:  # blocks only until the writer makes room
            self._queue.put(_STOP, timeout=timeout_s)
        except queue.Full:
            logger.error("%s: writer is stuck; file left unfinished", self.path)
            return
        self._thread.join(max(0.0, deadline - time.monotonic()))
        if self._child is not None:
            try:
                self._child.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                logger.error("%s: writer process did not finish in %.0f s; killing it "
                             "(complete chunks stay readable)", self.path, timeout_s)
                self._child.kill()
                self._child.wait()
            if self._child.returncode != 0:
                logger.error("%s: writer process exited with %s", self.path,
                             self._child.returncode)
        elif self._thread.is_alive():
            logger.error("%s: writer thread did not finish within %.0f s", self.path, timeout_s)

    def __enter__(self) -> McapJsonLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ for subclasses

    def _pack(self, item: tuple[Any, ...]) -> tuple[Any, ...]:
        """Item → picklable plain values (runs in the feeder/writer thread, off the hot path)."""
        return item

    def _describe(self, item: tuple[Any, ...]) -> str:
        """Names a dropped item in the warning (only called on drops)."""
        return "an event" if item[0] == "event" else f"{item[0]} {item[1]}"

    def _final_stats(self) -> dict[str, str]:
        return {"records": str(self._records), "dropped": str(self._dropped)}

    # ------------------------------------------------------------------ writer thread mode

    def _run_thread(self) -> None:
        engine = self._engine
        assert engine is not None
        try:
            while True:
                try:
                    item = self._queue.get(timeout=engine.time_to_flush())
                except queue.Empty:
                    item = None
                if item is _STOP:
                    break
                if item is not None:
                    engine.handle(self._pack(item), self._dropped)
                engine.tick(self._dropped)
        except Exception:  # a bug here must not lose the file: log it and still finish
            logger.exception("%s: writer thread failed; finishing the file", self.path)
        finally:
            engine.finish({**self._final_stats(), "ended": "closed"})

    # ------------------------------------------------------------------ process mode

    def _start_child(self, cfg: dict[str, Any]) -> subprocess.Popen[bytes]:
        package_root = str(Path(__file__).resolve().parent.parent)
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(
            p for p in (package_root, env.get("PYTHONPATH", "")) if p
        )
        child = subprocess.Popen(
            [sys.executable, "-c", "from companion.recorder import _child_main; _child_main()"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env, close_fds=True,
        )
        assert child.stdin is not None and child.stdout is not None
        try:
            _write_frame(child.stdin.fileno(), pickle.dumps(cfg, protocol=5))
            ready, _, _ = select.select([child.stdout], [], [], _CHILD_START_TIMEOUT_S)
            line = child.stdout.readline().decode(errors="replace").strip() if ready else ""
        except OSError as exc:
            line = f"error: {exc!r}"
        if line != "ready":
            child.kill()
            child.wait()
            for pipe in (child.stdin, child.stdout):
                try:
                    pipe.close()
                except OSError:
                    pass
            raise RecorderError(f"{self.path}: the MCAP writer process did not start "
                                f"({line or 'no answer'})")
        child.stdout.close()
        return child

    def _run_feeder(self) -> None:
        child = self._child
        assert child is not None and child.stdin is not None
        fd = child.stdin.fileno()
        try:
            while True:
                item = self._queue.get()
                if item is _STOP:
                    frame = ("stop", self._dropped, self._final_stats())
                    _write_frame(fd, pickle.dumps(frame, protocol=5))
                    break
                if self._failed is not None:
                    with self._drop_lock:
                        self._dropped += 1
                    continue
                try:
                    frame = ("item", self._dropped, self._pack(item))
                    _write_frame(fd, pickle.dumps(frame, protocol=5))
                except (BrokenPipeError, OSError) as exc:
                    self._failed = repr(exc)
                    with self._drop_lock:
                        self._dropped += 1
                    logger.error("%s: the writer process is gone (%r); further records are "
                                 "dropped and counted", self.path, exc)
        except Exception:
            logger.exception("%s: feeder thread failed", self.path)
        finally:
            try:
                child.stdin.close()
            except OSError:
                pass


def _check_metadata(metadata: Mapping[str, str], what: str) -> None:
    if not isinstance(metadata, Mapping):
        raise RecorderError(f"{what}: expected a dict of str -> str, got {type(metadata).__name__}")
    for k, v in metadata.items():
        if not isinstance(k, str) or not isinstance(v, str):
            raise RecorderError(
                f"{what}: expected str -> str, got {k!r} -> {type(v).__name__} (use json.dumps "
                f"for structured values)"
            )


# ------------------------------------------------------------------------- companion recorder


class _Fit(NamedTuple):
    kind: str
    params: tuple[float, ...]
    objective: float
    iterations: int
    converged: bool


class _Mpc(NamedTuple):
    """The MPC fields the log needs, copied at ``record_step`` time (the controller may reuse
    its arrays on the next solve)."""

    found: bool
    u0: np.ndarray
    plan_u: np.ndarray
    plan_s: np.ndarray
    status: str
    solver_status: str
    iterations: int
    solve_time_s: float
    fallback_reason: str
    deadline_missed: bool
    max_slack: float


class _Step(NamedTuple):
    """A StepRecord as plain values (what crosses the pipe to the writer)."""

    step: int
    phase: str
    log_time_ns: int
    observation: np.ndarray
    state_estimate: np.ndarray
    covariance: np.ndarray | None
    a: np.ndarray | None
    b: np.ndarray | None
    model_version: int
    identification: tuple[bool, float, str, int] | None  # found, condition, reason, n_samples
    disturbance_update: tuple[bool, _Fit | None, tuple[_Fit, ...], int, float, str] | None
    disturbance: _Fit | None
    mpc: _Mpc | None
    command: np.ndarray
    timing_s: dict[str, float]
    deadline_missed: bool
    extra: dict[str, Any] | None
    queue_depth: int


def _pack_fit(f: Any) -> _Fit | None:
    if f is None:
        return None
    return _Fit(DisturbanceKind(f.kind).value, tuple(float(p) for p in f.params),
                float(f.objective), int(f.iterations), bool(f.converged))


def _frozen(a: Any) -> np.ndarray:
    """``a`` itself when it is a read-only float array (MpcController returns those), else a
    copy: what is queued must not change before the writer reads it."""
    if isinstance(a, np.ndarray) and not a.flags.writeable and a.dtype == np.float64:
        return a
    return np.array(a, dtype=float)


def _mpc_is_frozen(m: Any) -> bool:
    return all(isinstance(a, np.ndarray) and not a.flags.writeable
               for a in (m.u0, m.plan_u, m.plan_s))


def _snapshot_mpc(m: Any) -> _Mpc:
    return _Mpc(
        bool(m.found), _frozen(m.u0), _frozen(m.plan_u), _frozen(m.plan_s),
        _enum_str(m.status), _enum_str(m.solver_status), int(m.iterations),
        float(m.solve_time_s), _enum_str(m.fallback_reason), bool(m.deadline_missed),
        float(m.max_slack),
    )


class McapRecorder(McapJsonLog):
    """The companion's per-run MCAP log; see the module docstring for topics and guarantees.

    ``metadata`` (str → str) is written as the ``run`` metadata record (put the run
    configuration there, e.g. ``{"config": json.dumps(...), "reach_radius_m": "1.0"}``);
    ``attachments`` (name → bytes) are stored as attachments (the config and scenario YAML).
    ``companion inspect`` reads ``reach_radius_m`` from ``run`` when present (default 1 m).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        metadata: dict[str, str],
        attachments: dict[str, bytes],
        writer: str = "process",
        queue_size: int = _DEFAULT_QUEUE,
        flush_interval_s: float = 1.0,
        chunk_size: int = _DEFAULT_CHUNK,
        compression: str = "zstd",
        reach_radius_m: float | None = None,
        field_grid_extent_m: float = 10.0,
    ) -> None:
        if reach_radius_m is None:
            try:
                reach_radius_m = float(metadata.get("reach_radius_m", 1.0))
            except (TypeError, ValueError, AttributeError):
                reach_radius_m = 1.0
        super().__init__(
            path,
            topics=COMPANION_TOPICS,
            metadata=metadata,
            attachments=attachments,
            node_name="companion",
            converter="companion.recorder:CompanionConverter",
            converter_kwargs={"reach_radius_m": reach_radius_m,
                              "field_grid_extent_m": field_grid_extent_m},
            writer=writer,
            queue_size=queue_size,
            flush_interval_s=flush_interval_s,
            chunk_size=chunk_size,
            compression=compression,
        )

    def record_step(
        self, record: StepRecord, *, log_time_ns: int, extra: dict[str, Any] | None = None
    ) -> None:
        """Queue one Pilot step for the log (never blocks; a full queue drops and counts it).

        ``extra`` (flat name → number/str/bool) goes to ``/companion/extra``.
        """
        mpc = record.mpc
        if mpc is not None and not _mpc_is_frozen(mpc):  # MpcController's arrays are read-only
            mpc = _snapshot_mpc(mpc)
        item = ("step", record, mpc, int(log_time_ns), None if extra is None else dict(extra))
        if self._submit(item):
            self._records += 1

    def _describe(self, item: tuple[Any, ...]) -> str:
        return "an event" if item[0] == "event" else f"step {item[1].step}"

    def _pack(self, item: tuple[Any, ...]) -> tuple[Any, ...]:
        if item[0] != "step":
            return item
        _, rec, mpc, t, extra = item
        ident = rec.identification
        upd = rec.disturbance_update
        return ("step", _Step(
            step=int(rec.step),
            phase=str(rec.phase),
            log_time_ns=t,
            observation=rec.observation,
            state_estimate=rec.state_estimate,
            covariance=rec.covariance,
            a=rec.a,
            b=rec.b,
            model_version=int(rec.model_version),
            identification=None if ident is None else (
                bool(ident.found), float(ident.condition), str(ident.reason),
                int(ident.n_samples)),
            disturbance_update=None if upd is None else (
                bool(upd.found), _pack_fit(upd.selected),
                tuple(f for f in (_pack_fit(x) for x in upd.fits) if f is not None),
                int(upd.n_samples), float(upd.elapsed_s), str(upd.reason)),
            disturbance=_pack_fit(rec.disturbance),
            mpc=None if mpc is None else _snapshot_mpc(mpc),
            command=rec.command,
            timing_s=dict(rec.timing_s or {}),
            deadline_missed=bool(rec.deadline_missed),
            extra=extra,
            queue_depth=self._queue.qsize(),
        ))


class CompanionConverter:
    """Packed companion steps → messages (runs in the writer; keeps the trajectory state)."""

    #: Steps between two /companion/trajectory (and map->ned) messages; poses kept per message.
    TRAJECTORY_EVERY = 10
    TRAJECTORY_MAX_POSES = 500

    def __init__(self, *, reach_radius_m: float = 1.0, field_grid_extent_m: float = 10.0) -> None:
        self.reach_radius_m = float(reach_radius_m)
        self.field_extent_m = float(field_grid_extent_m)
        self._trajectory: list[dict[str, Any]] = []
        self._yaw = 0.0
        self._field_key: tuple[Any, ...] | None = None

    def convert(self, item: tuple[Any, ...], dropped: int) -> list[Message]:
        rec: _Step = item[1]
        n, t = rec.step, rec.log_time_ns
        ts = time_ns_to_stamp(t)
        obs = np.asarray(rec.observation, dtype=float).tolist()
        est = np.asarray(rec.state_estimate, dtype=float).tolist()
        x, y, vx, vy = est
        if vx * vx + vy * vy > 1e-8:
            self._yaw = math.atan2(vy, vx)
        here = pose(x, y, self._yaw)
        out: list[Message] = []

        first = not self._trajectory
        if first or n % self.TRAJECTORY_EVERY == 0:
            out.append(("/tf", t, map_to_ned(t)))
        out.append(("/tf", t, {
            "timestamp": ts, "parent_frame_id": FRAME_NED, "child_frame_id": "auv",
            "translation": here["position"], "rotation": here["orientation"],
        }))
        out.append(("/companion/pose", t, {"timestamp": ts, "frame_id": FRAME_NED, "pose": here}))
        self._trajectory.append(here)
        if first or n % self.TRAJECTORY_EVERY == 0:
            out.append(("/companion/trajectory", t, poses_in_frame(
                t, decimated(self._trajectory, self.TRAJECTORY_MAX_POSES))))

        out.append(("/companion/observation", t, {
            "step": n, "x_m": obs[0], "y_m": obs[1], "vx_m_s": obs[2], "vy_m_s": obs[3]}))
        cov = rec.covariance
        out.append(("/companion/estimate", t, {
            "step": n, "x_m": x, "y_m": y, "vx_m_s": vx, "vy_m_s": vy,
            "distance_m": math.hypot(x, y),
            "has_covariance": cov is not None,
            "covariance": [] if cov is None else np.asarray(cov, dtype=float).ravel().tolist(),
        }))
        has_model = rec.a is not None and rec.b is not None
        out.append(("/companion/model", t, {
            "step": n, "model_version": rec.model_version, "has_model": has_model,
            "a": np.asarray(rec.a, dtype=float).ravel().tolist() if has_model else [],
            "b": np.asarray(rec.b, dtype=float).ravel().tolist() if has_model else [],
        }))
        if rec.identification is not None:
            found, condition, reason, n_samples = rec.identification
            out.append(("/companion/identification", t, {
                "step": n, "found": found, "condition": _finite_or_none(condition),
                "reason": reason, "n_samples": n_samples, "model_version": rec.model_version,
            }))
        out.extend(self._disturbance_messages(rec, n, t))
        mpc = rec.mpc
        out.append(("/companion/mpc", t, _mpc_payload(n, rec.phase, mpc)))
        plan: list[dict[str, Any]] = []
        if mpc is not None and mpc.plan_s.ndim == 2 and mpc.plan_s.shape[1] >= 4:
            plan = [pose(px, py, _heading(pvx, pvy))
                    for px, py, pvx, pvy in mpc.plan_s[:, :4].tolist()
                    if math.isfinite(px) and math.isfinite(py)]
        out.append(("/companion/plan", t, poses_in_frame(t, plan)))
        cmd = np.asarray(rec.command, dtype=float).tolist()
        out.append(("/companion/command", t, {
            "step": n, "phase": rec.phase, "ax_m_s2": cmd[0], "ay_m_s2": cmd[1]}))
        timing = rec.timing_s
        out.append(("/companion/timing", t, {
            "step": n,
            "estimate_us": 1e6 * float(timing.get("estimate", 0.0)),
            "identify_us": 1e6 * float(timing.get("identify", 0.0)),
            "control_us": 1e6 * float(timing.get("control", 0.0)),
            "total_us": 1e6 * float(timing.get("total", 0.0)),
            "deadline_missed": rec.deadline_missed,
            "recorder_dropped": int(dropped),
            "recorder_queue_depth": rec.queue_depth,
        }))
        if rec.extra is not None:
            values = {str(k): (v if isinstance(v, str | bool | None) else _finite_or_none(v))
                      for k, v in rec.extra.items()}
            out.append(("/companion/extra", t, {"step": n, "values": values}))
        return out

    def _disturbance_messages(self, rec: _Step, n: int, t: int) -> list[Message]:
        out: list[Message] = []
        fit = rec.disturbance
        kind = DisturbanceKind.NONE if fit is None else DisturbanceKind(fit.kind)
        params = [] if fit is None else [_finite_or_none(p) for p in fit.params]
        update = rec.disturbance_update
        out.append(("/companion/disturbance", t, {
            "step": n, "kind": kind.value, "param_names": list(PARAM_NAMES[kind]),
            "params": params, "updated": update is not None,
        }))
        if update is not None:
            found, selected, fits, n_samples, elapsed_s, reason = update
            out.append(("/companion/disturbance_fit", t, {
                "step": n, "found": found,
                "selected_kind": DisturbanceKind.NONE.value if selected is None else selected.kind,
                "n_samples": n_samples, "elapsed_us": 1e6 * elapsed_s, "reason": reason,
                "fits": [{
                    "kind": f.kind, "param_names": list(PARAM_NAMES[DisturbanceKind(f.kind)]),
                    "params": [_finite_or_none(p) for p in f.params],
                    "objective": _finite_or_none(f.objective), "iterations": f.iterations,
                    "converged": f.converged, "selected": f == selected,
                } for f in fits],
            }))
        key = (kind, tuple(params))
        if key != self._field_key:
            self._field_key = key
            arrows = field_arrows(kind, [p if p is not None else 0.0 for p in params],
                                  color=color(0.1, 0.6, 1.0), extent_m=self.field_extent_m)
            meta = {"kind": kind.value, "step": str(n), "params": json.dumps(
                dict(zip(PARAM_NAMES[kind], params, strict=True)))}
            out.append(("/companion/field", t, {"deletions": [], "entities": [
                scene_entity(t, "estimated_field", arrows=arrows, metadata=meta),
                scene_entity(t, "target", lines=[target_circle(self.reach_radius_m)]),
            ]}))
        return out


#: plan_u / plan_s are rounded to 1e-6 (m, m/s, m/s^2): a third of the bytes of full precision;
#: u0 and the command keep full precision.
_PLAN_DECIMALS = 6


def _heading(vx: float, vy: float) -> float:
    return math.atan2(vy, vx) if math.isfinite(vx) and math.isfinite(vy) else 0.0


def _mpc_payload(n: int, phase: str, mpc: _Mpc | None) -> dict[str, Any]:
    if mpc is None:
        return {
            "step": n, "phase": phase, "ran": False, "found": False, "status": "",
            "solver_status": "", "iterations": 0, "solve_time_us": 0.0, "fallback_reason": "",
            "deadline_missed": False, "max_slack": None, "u0": [], "horizon": 0,
            "plan_u": [], "plan_s_rows": 0, "plan_s": [],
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
