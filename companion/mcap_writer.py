"""A JSON MCAP log whose writing happens off the caller's thread: :class:`McapJsonLog`.

The base of ``companion.recorder.McapRecorder`` and ``simbridge.truthlog.TruthRecorder``.  On
the caller's (hot) path only a snapshot is queued: subclasses hand :meth:`McapJsonLog._submit`
a tuple, which goes onto a bounded ``queue.Queue`` (``queue_size``) without blocking; a full
queue drops the item, counts it (``stats["dropped"]``), logs a rate-limited warning and the file
gets a ``foxglove.Log`` warning: drops are never silent.  Everything else happens elsewhere, in
a :class:`companion.mcap_engine.Engine`:

* ``writer="process"`` (default): a feeder thread pickles each item (after :meth:`_pack`) onto
  the stdin of a writer child process (:func:`companion.mcap_engine.child_main`) that converts
  to JSON, owns the ``mcap.Writer`` and its zstd chunk compression, at nice 10: the JSON
  building runs on another core and never holds this process's GIL (a writer *thread* shares it
  with the loop; ``benchmarks/recorder_timing.py`` compares both).  The child ignores
  SIGINT/SIGTERM (the parent decides when to stop) and finishes the file on ``close()`` or when
  its stdin reaches EOF because the parent died: even a SIGKILLed producer leaves a finished file.
* ``writer="thread"``: the same engine in a thread of this process (no child; for tests and for
  platforms without ``subprocess``).

Crash safety.  The engine closes the current chunk every ``flush_interval_s`` (1 s) and when it
exceeds ``chunk_size`` and flushes it to the OS, so a killed writer (the child SIGKILLed, e.g.
with its whole process group) leaves a file whose complete chunks a linear scan recovers
(``companion inspect``): all but about the last second.  ``close()`` writes the summary and
index; it is registered with ``atexit`` (normal exit, ``sys.exit``, an uncaught
``KeyboardInterrupt``) and :func:`finish_on_signals` turns SIGTERM/SIGHUP into ``SystemExit`` so
``finally`` and ``atexit`` run.
"""

from __future__ import annotations

import atexit
import datetime as _dt
import logging
import math
import os
import pickle
import queue
import select
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from companion.errors import RecorderError
from companion.mcap_engine import Engine, write_frame

__all__ = [
    "McapJsonLog",
    "RecorderError",
    "LOG_LEVELS",
    "DEFAULT_QUEUE_SIZE",
    "DEFAULT_CHUNK_SIZE",
    "timestamped_log_path",
    "finish_on_signals",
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

DEFAULT_QUEUE_SIZE = 2048
DEFAULT_CHUNK_SIZE = 512 * 1024
_STOP = object()
_DROP_WARN_INTERVAL_S = 1.0
_CHILD_START_TIMEOUT_S = 60.0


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


def finish_on_signals(signals: Iterable[int] = (signal.SIGTERM, signal.SIGHUP)) -> None:
    """Make ``signals`` raise ``SystemExit(128 + signum)`` in the main thread, so ``finally``
    blocks and ``atexit`` (which closes every open recorder) run. SIGINT already raises
    ``KeyboardInterrupt``. Call from the main thread of a program, not from a library."""

    def handler(signum: int, _frame: Any) -> None:
        raise SystemExit(128 + signum)

    for sig in signals:
        signal.signal(sig, handler)


# ------------------------------------------------------------------- the producer side (API)


class McapJsonLog:
    """A JSON/jsonschema MCAP log whose writing happens off the caller's thread.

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
        queue_size: int = DEFAULT_QUEUE_SIZE,
        flush_interval_s: float = 1.0,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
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
        self._engine: Engine | None = None
        self._child: subprocess.Popen[bytes] | None = None
        if writer == "thread":
            try:
                self._engine = Engine(cfg)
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
            logger.warning(
                "%s: dropped %s (%s); %d dropped so far",
                self.path,
                self._describe(item),
                reason,
                dropped,
            )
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
        return {
            "records": self._records,
            "dropped": self._dropped,
            "bytes": size,
            "queued": self._queue.qsize(),
        }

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
                logger.error(
                    "%s: writer process did not finish in %.0f s; killing it "
                    "(complete chunks stay readable)",
                    self.path,
                    timeout_s,
                )
                self._child.kill()
                self._child.wait()
            if self._child.returncode != 0:
                logger.error("%s: writer process exited with %s", self.path, self._child.returncode)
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
            [sys.executable, "-c", "from companion.mcap_engine import child_main; child_main()"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            env=env,
            close_fds=True,
        )
        assert child.stdin is not None and child.stdout is not None
        try:
            write_frame(child.stdin.fileno(), pickle.dumps(cfg, protocol=5))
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
            raise RecorderError(
                f"{self.path}: the MCAP writer process did not start ({line or 'no answer'})"
            )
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
                    write_frame(fd, pickle.dumps(frame, protocol=5))
                    break
                if self._failed is not None:
                    with self._drop_lock:
                        self._dropped += 1
                    continue
                try:
                    frame = ("item", self._dropped, self._pack(item))
                    write_frame(fd, pickle.dumps(frame, protocol=5))
                except OSError as exc:  # BrokenPipeError: the child is gone
                    self._failed = repr(exc)
                    with self._drop_lock:
                        self._dropped += 1
                    logger.error(
                        "%s: the writer process is gone (%r); further records are "
                        "dropped and counted",
                        self.path,
                        exc,
                    )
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
