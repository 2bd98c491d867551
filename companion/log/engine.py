"""The writer side of a JSON MCAP log: the file, the ``mcap.Writer``, chunking and flushing.

:class:`Engine` runs where the writing happens, never in the control loop's thread: in the
writer child process (:func:`child_main`, fed length-prefixed pickled frames on its stdin by
:class:`companion.log.writer.McapJsonLog`) or in the writer thread.  It registers one JSON
channel a topic with the topic's jsonschema (``companion.log.schemas``), writes the ``run`` and
``versions`` metadata and the attachments, turns queued items into messages through a converter
(``"module:Class"``), reports producer drops as ``foxglove.Log`` warnings on ``/events``, closes
the current chunk and flushes it to the OS every ``flush_interval_s`` (so a killed writer leaves
every complete chunk readable by a linear scan) and, on :meth:`Engine.finish`, writes the
``recorder`` metadata, the summary and the index.

A converter error is logged and recorded as an ``/events`` error, never stops the log.  An I/O
error (a full disk: ENOSPC, a failing one: EIO) stops the writing for good: the first one is kept
in ``Engine.failed`` / ``Engine.error`` (its errno named by :func:`describe_error`) and reported
by the caller side, once; the engine does not log it.  ``Engine.written`` counts the items whose
data had reached the OS at the last successful flush (what a crash of the writer cannot lose).

The child reports to its parent with lines on its stdout: ``ready`` (or ``oserror: ...`` /
``error: ...`` when it cannot start), then ``written N`` after each flush that moved ``written``
and ``failed <what>`` when the writing failed.
"""

from __future__ import annotations

import errno
import importlib
import json
import logging
import math
import os
import pickle
import platform
import select
import signal
import struct
import sys
import time
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import orjson
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from companion.log.schemas import FOXGLOVE_PACKAGE_VERSION, schema_bytes
from companion.log.schemas.messages import log_message

__all__ = [
    "Engine",
    "TopicMessage",
    "describe_error",
    "dumps",
    "git_revision",
    "run_versions",
    "write_frame",
    "FrameReader",
    "child_main",
]

logger = logging.getLogger(__name__)

TopicMessage = tuple[str, int, dict[str, Any]]  # topic, log_time_ns, JSON payload

_FRAME_HEADER = struct.Struct("<I")


# ------------------------------------------------------------------------------ JSON, versions


def _sanitize(obj: Any) -> Any:
    """Replace non-finite floats by None (JSON has no NaN/Infinity), recursively."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _sanitize(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_sanitize(v) for v in obj]
    return obj


#: orjson's options: numpy arrays and scalars as JSON numbers, int keys as strings (as the
#: standard library does).  orjson writes non-finite floats as null, as :func:`_sanitize` does.
_ORJSON_OPTIONS = orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_NON_STR_KEYS


def dumps(obj: Any) -> bytes:
    """Compact strict JSON; non-finite floats become null.

    orjson: 13x the standard library's speed on the companion's per-step payloads (0.06
    against 0.79 ms a step, docs/performance.md), which the writer pays every step.  A value
    orjson does not take (an integer over 64 bits, a float subclass) goes through the
    standard library, whose error names what cannot be written."""
    try:
        return orjson.dumps(obj, option=_ORJSON_OPTIONS)
    except TypeError:
        pass
    try:
        return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()
    except ValueError:
        return json.dumps(_sanitize(obj), separators=(",", ":"), allow_nan=False).encode()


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


def platform_string() -> str:
    """``platform.platform()``'s system, release and machine (and the C library), without the
    ``uname -p`` child process ``platform.platform()`` starts on Linux to learn the processor
    (10-30 ms of each log's start)."""
    lib, lib_version = platform.libc_ver()
    parts = [platform.system(), platform.release(), platform.machine()]
    return "-".join(parts + ([f"with-{lib}{lib_version}"] if lib else []))


def run_versions() -> dict[str, str]:
    """Package versions, Python, platform and git revision (for the ``versions`` metadata)."""
    out = {
        "python": platform.python_version(),
        "platform": platform_string(),
        "git_revision": git_revision(),
        "mcap_library": LIBRARY_IDENTIFIER,
        "foxglove_schemas": FOXGLOVE_PACKAGE_VERSION,
    }
    import importlib.metadata  # here, not at import: the writer child never needs it

    for dist in ("auv-mpc-companion", "numpy", "scipy", "piqp", "pymavlink", "mcap", "zstandard"):
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


def describe_error(exc: BaseException) -> str:
    """``No space left on device (ENOSPC, errno 28)`` for an OSError, else ``repr(exc)``."""
    if isinstance(exc, OSError) and exc.errno is not None:
        code = errno.errorcode.get(exc.errno, "?")
        return f"{exc.strerror or os.strerror(exc.errno)} ({code}, errno {exc.errno})"
    return repr(exc)


def _close_quietly(file: Any) -> None:
    """Close ``file``; a flush error on the way (the disk is full) is not raised again."""
    try:
        file.close()
    except (OSError, ValueError):
        pass


def _media_type(name: str) -> str:
    lower = name.lower()
    if lower.endswith((".yaml", ".yml")):
        return "application/yaml"
    if lower.endswith(".json"):
        return "application/json"
    if lower.endswith((".txt", ".md")):
        return "text/plain"
    return "application/octet-stream"


# ------------------------------------------------------------------------------ the engine


class Engine:
    """Owns the file and the ``mcap.Writer``; turns packed items into JSON messages (runs in
    the writer child process or the writer thread, never in the loop's thread).

    Raises OSError when the file cannot be created or its header written (the file is closed).
    """

    def __init__(self, cfg: Mapping[str, Any]) -> None:
        self.path = Path(cfg["path"])
        self.node_name = str(cfg["node_name"])
        self.flush_interval_s = float(cfg["flush_interval_s"])
        module, _, qualname = str(cfg["converter"]).partition(":")
        self.converter = getattr(importlib.import_module(module), qualname)(
            **cfg["converter_kwargs"]
        )
        comp = {
            "zstd": CompressionType.ZSTD,
            "lz4": CompressionType.LZ4,
            "none": CompressionType.NONE,
        }[cfg["compression"]]
        self._file = open(self.path, "wb")  # noqa: SIM115 - closed in finish()
        try:
            self._start(cfg, comp)
        except BaseException:
            _close_quietly(self._file)
            raise
        self.handled = 0  # items given to handle()
        self.written = 0  # of those, items whose data reached the OS at the last flush
        self.messages = 0
        self.errors = 0
        self.failed: BaseException | None = None
        self._dropped_reported = 0
        self._last_log_time_ns = 0
        self._next_flush = time.monotonic() + self.flush_interval_s

    def _start(self, cfg: Mapping[str, Any], comp: CompressionType) -> None:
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
                create_time=now,
                log_time=now,
                name=name,
                media_type=_media_type(name),
                data=bytes(data),
            )
        self._file.flush()

    @property
    def error(self) -> str | None:
        """What stopped the writing, e.g. ``writing /x.mcap failed: No space left on device
        (ENOSPC, errno 28)``; None while it works."""
        if self.failed is None:
            return None
        return f"writing {self.path} failed: {describe_error(self.failed)}"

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
                messages: Iterable[TopicMessage] = [
                    ("/events", t_ns, log_message(t_ns, code, text, self.node_name))
                ]
            else:
                messages = self.converter.convert(item, dropped)
        except Exception as exc:  # a bug must not stop the log: count, log, record it
            self.errors += 1
            logger.exception("%s: cannot convert %s", self.path, item[0])
            t_ns = self._last_log_time_ns
            messages = [
                (
                    "/events",
                    t_ns,
                    log_message(
                        t_ns, 4, f"recorder: cannot convert {item[0]}: {exc!r}", self.node_name
                    ),
                )
            ]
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
            self._writer.flush()  # closes the chunk, writes it and flushes the file
        except (OSError, ValueError) as exc:
            self._fail(exc)
        else:
            self.written = self.handled

    def finish(self, final: Mapping[str, str]) -> None:
        """Write the ``recorder`` metadata, the summary and the index; close the file."""
        try:
            if self.failed is None:
                stats = {
                    "handled": str(self.handled),
                    "messages": str(self.messages),
                    "errors": str(self.errors),
                    **final,
                }
                self._writer.add_metadata("recorder", stats)
                self._writer.finish()
                self._file.flush()
                self.written = self.handled
        except (OSError, ValueError) as exc:
            self._fail(exc)
        finally:
            try:
                self._file.close()
            except (OSError, ValueError) as exc:
                self._fail(exc)

    def _write(self, topic: str, t_ns: int, payload: dict[str, Any]) -> None:
        if self.failed is not None:
            return
        self._sequence[topic] += 1
        try:
            self._writer.add_message(
                channel_id=self._channels[topic],
                log_time=t_ns,
                data=dumps(payload),
                publish_time=t_ns,
                sequence=self._sequence[topic],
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
            self._write(
                "/events",
                t_ns,
                log_message(
                    t_ns,
                    3,
                    f"recorder: dropped {new} items (queue full); {dropped} in total",
                    self.node_name,
                ),
            )

    def _fail(self, exc: BaseException) -> None:
        """Keep the first I/O error (later ones follow from it: the same full disk)."""
        if self.failed is None:
            self.failed = exc


# ------------------------------------------------------------------- the writer child process


def write_frame(fd: int, payload: bytes) -> None:
    data = memoryview(_FRAME_HEADER.pack(len(payload)) + payload)
    while data:
        n = os.write(fd, data)  # releases the GIL while the pipe is full
        data = data[n:]


class FrameReader:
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
                    frame = bytes(self.buffer[_FRAME_HEADER.size : end])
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


class _Status:
    """The child's report lines to its parent (its stdout pipe); a parent that is gone is no
    reason to stop: the file is still finished, and the failure goes to stderr instead."""

    def __init__(self, stream: Any) -> None:
        self.stream = stream
        self.ok = True
        self.written = 0
        self.failed = False

    def send(self, line: str) -> bool:
        if self.ok:
            try:
                self.stream.write(line + "\n")
                self.stream.flush()
            except (OSError, ValueError):
                self.ok = False
        return self.ok

    def report(self, engine: Engine) -> None:
        if engine.written != self.written:
            self.written = engine.written
            self.send(f"written {engine.written}")
        if engine.error is not None and not self.failed:
            self.failed = True
            if not self.send(f"failed {engine.error}"):
                logger.error("%s; recording stopped", engine.error)


def child_main() -> None:
    """Entry of the writer child: config frame, then item frames until "stop" or EOF.

    Exits with status 1 when the writing failed (already reported on stdout), else 0."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole process group:
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # the parent decides when the log ends
    logging.basicConfig(level=logging.WARNING, format="mcap writer: %(levelname)s %(message)s")
    reader = FrameReader(sys.stdin.fileno())
    status = sys.stdout
    cfg = pickle.loads(reader.read(None) or b"")
    try:
        engine = Engine(cfg)
    except OSError as exc:
        status.write(f"oserror: {describe_error(exc)}\n")
        status.flush()
        sys.exit(1)
    except Exception as exc:
        status.write(f"error: {exc!r}\n")
        status.flush()
        sys.exit(1)
    report = _Status(status)
    report.send("ready")
    # Lower priority only now: the control loop comes first (a writer that falls behind fills
    # its queue; drops are counted and logged, it never delays a step), but its parent waits
    # for this "ready", and at nice 10 the start-up got a tenth of a core beside the other
    # processes of a demo on a busy machine.
    try:
        os.nice(10)
    except OSError:
        pass
    dropped = 0
    try:
        while True:
            frame = reader.read(engine.time_to_flush())
            if frame is not None:
                kind, dropped, payload = pickle.loads(frame)
                if kind == "stop":
                    engine.finish({**payload, "ended": "closed"})
                    break
                engine.handle(payload, dropped)
            engine.tick(dropped)
            report.report(engine)
    except EOFError:
        engine.finish({"dropped": str(dropped), "ended": "input closed (producer gone)"})
    report.report(engine)
    if engine.failed is not None:
        sys.exit(1)
