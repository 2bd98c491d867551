"""A JSON MCAP log whose writing happens off the caller's thread: :class:`McapJsonLog`.

The base of ``companion.log.recorder.McapRecorder`` and
``simbridge.vehicle.truthlog.TruthRecorder``.  On
the caller's (hot) path only a snapshot is queued: subclasses hand :meth:`McapJsonLog._submit`
a tuple, which goes onto a bounded ``queue.Queue`` (``queue_size``) without blocking; a full
queue drops the item, counts it (``stats["dropped"]``), logs a rate-limited warning and the file
gets a ``foxglove.Log`` warning: drops are never silent.  Everything else happens elsewhere, in
a :class:`companion.log.engine.Engine`:

* ``writer="process"`` (default): a feeder thread pickles each item (after :meth:`_pack`) onto
  the stdin of a writer child process (:func:`companion.log.engine.child_main`) that converts
  to JSON, owns the ``mcap.Writer`` and its zstd chunk compression, at nice 10 once it has
  started: the JSON building runs on another core and never holds this process's GIL (a writer
  *thread* shares it with the loop; ``benchmarks/recorder_timing.py`` compares both).  The
  child ignores SIGINT/SIGTERM (the parent decides when to stop) and finishes the file on
  ``close()`` or when its stdin reaches EOF because the parent died: even a SIGKILLed producer
  leaves a finished file.
* ``writer="thread"``: the same engine in a thread of this process (no child; for tests and for
  platforms without ``subprocess``).

Crash safety.  The engine closes the current chunk every ``flush_interval_s`` (1 s) and when it
exceeds ``chunk_size`` and flushes it to the OS, so a killed writer (the child SIGKILLed, e.g.
with its whole process group) leaves a file whose complete chunks a linear scan recovers
(``companion inspect``): all but about the last second.  ``close()`` writes the summary and
index; it is registered with ``atexit`` (normal exit, ``sys.exit``, an uncaught
``KeyboardInterrupt``) and :func:`finish_on_signals` turns SIGTERM/SIGHUP into ``SystemExit`` so
``finally`` and ``atexit`` run.

Failures.  A full or failing disk (the engine's first I/O error), a writer child that dies
(SIGKILL, a crash) or a writer thread that fails puts the log in the failed state, reported once:
one ``logger.error`` naming the file and the errno (``No space left on device (ENOSPC, errno
28)``) or how the child ended (``killed by SIGKILL``), :attr:`McapJsonLog.error` and
``stats["write_errors"]``.  The caller's thread is never blocked nor raised at: recording stops,
every later item is dropped and counted (``stats["dropped"]``, no more warnings per drop), and
the items the writer had taken but not yet flushed are counted in ``stats["lost"]`` (at most
that many when the child was killed).  What was flushed before (``stats["written"]``) stays
readable by a linear scan (``companion inspect``).  ``close()`` then returns at once, does not
raise and logs one summary warning.  A log directory that cannot be created, or a file that
cannot be created or written at the start, raises :class:`RecorderError` naming it.

Size: the writer's two modes (a child process, or a thread for tests and short tools) share
their queue, counters and failure reporting, which are most of this module.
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
from companion.log.engine import Engine, describe_error, write_frame
from companion.osthread import name_os_thread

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


def _log_dir(log_dir: str | os.PathLike[str]) -> Path:
    """``log_dir``, created if needed; RecorderError naming it when it cannot be."""
    folder = Path(log_dir)
    if folder.exists() and not folder.is_dir():
        raise RecorderError(f"log directory {folder}: exists and is not a directory")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        at = f" (at {exc.filename})" if exc.filename and Path(exc.filename) != folder else ""
        raise RecorderError(
            f"log directory {folder}: cannot create it: {describe_error(exc)}{at}"
        ) from exc
    return folder


def timestamped_log_path(log_dir: str | os.PathLike[str], prefix: str) -> Path:
    """``log_dir/<prefix>-<UTC time>.mcap`` (directory created; ``-1``, ``-2``... if taken).

    Raises RecorderError naming ``log_dir`` when it is not a directory or cannot be created."""
    folder = _log_dir(log_dir)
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
        full_wait_s: float = 0.0,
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
        if not (full_wait_s >= 0 and math.isfinite(full_wait_s)):
            raise RecorderError(f"full_wait_s: expected a number >= 0, got {full_wait_s}")
        #: How long a full queue makes the caller wait for room before the item is dropped:
        #: 0 in real time (the loop never blocks on its log), > 0 in lockstep, where the
        #: vehicle waits for us anyway and a complete log is worth the wait.
        self.full_wait_s = float(full_wait_s)
        self.path = Path(path)
        _log_dir(self.path.parent)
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
        self._failed: str | None = None  # what stopped the recording (names file and errno)
        self._fail_lock = threading.Lock()
        self._handed = 0  # items given to the engine (thread) or sent to the child (process)
        self._discarded = 0  # items accepted, then thrown away by the writer side after a failure
        self._child_written = 0  # the child's last "written N"
        self._stop_sent = False
        self._engine: Engine | None = None
        self._child: subprocess.Popen[bytes] | None = None
        self._status_thread: threading.Thread | None = None
        self._wake = threading.Event()  # the writer thread's: a half-full queue, or close()
        self._wake_at = max(1, queue_size // 2)
        if writer == "thread":
            try:
                self._engine = Engine(cfg)
            except OSError as exc:
                raise RecorderError(
                    f"{self.path}: cannot write the log: {describe_error(exc)}"
                ) from exc
            target = self._run_thread
        else:
            self._child = self._start_child(cfg)
            target = self._run_feeder
            self._status_thread = threading.Thread(
                target=self._read_status, name=f"mcap-status-{node_name}", daemon=True
            )
            self._status_thread.start()
        self._thread = threading.Thread(
            target=target, name=f"mcap-{writer}-{node_name}", daemon=True
        )
        self._thread.start()
        atexit.register(self.close)

    # -------------------------------------------------------------- hot path (caller thread)

    def _submit(self, item: tuple[Any, ...]) -> bool:
        """Queue ``item`` (waiting at most ``full_wait_s`` for room; by default not at all); a
        queue still full, a closed or a failed log drops and counts it (after a failure,
        silently: the failure was reported)."""
        if not self._closed and self._failed is None:
            try:
                if self.full_wait_s > 0:
                    self._queue.put(item, timeout=self.full_wait_s)
                else:
                    self._queue.put_nowait(item)
                if self._engine is not None and self._queue.qsize() >= self._wake_at:
                    self._wake.set()  # the writer thread drains before its flush period ends
                return True
            except queue.Full:
                pass
        with self._drop_lock:
            self._dropped += 1
            dropped = self._dropped
            now = time.monotonic()
            warn = self._failed is None and now - self._last_drop_warning >= _DROP_WARN_INTERVAL_S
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
        """``records`` (steps accepted), ``dropped`` (items not accepted: queue full, closed or
        failed log), ``written`` (items the writer has flushed to the file), ``lost`` (items
        accepted but not in the file because the writing failed), ``write_errors`` (1 once
        failed, see :attr:`error`), ``bytes`` (file size on disk now) and ``queued`` (waiting
        for the writer).  Items are steps and events: a submitted step is counted in
        ``records`` or ``dropped``, and an accepted one is in the file or counted in ``lost``."""
        try:
            size = os.stat(self.path).st_size
        except OSError:
            size = 0
        written = self._written()
        return {
            "records": self._records,
            "dropped": self._dropped,
            "written": written,
            "lost": self._lost(written),
            "write_errors": 0 if self._failed is None else 1,
            "bytes": size,
            "queued": self._queue.qsize(),
        }

    @property
    def error(self) -> str | None:
        """Why recording stopped (names the file and the errno or the writer's end), or None."""
        return self._failed

    @property
    def writer_pid(self) -> int | None:
        """The writer child's process id (``writer="process"``), else None."""
        return None if self._child is None else self._child.pid

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self, timeout_s: float = 30.0) -> None:
        """Drain the queue, write the summary and index, close the file (idempotent).

        Never raises for a failed log (see the module docstring): it logs a summary instead."""
        with self._close_lock:
            if self._closed:
                return
            self._closed = True
        atexit.unregister(self.close)
        deadline = time.monotonic() + timeout_s
        if self._thread.is_alive():
            try:  # blocks only until the writer makes room
                self._wake.set()
                self._queue.put(_STOP, timeout=timeout_s)
                self._wake.set()
            except queue.Full:
                logger.error("%s: writer is stuck; file left unfinished", self.path)
                return
        else:  # it died of a bug (already reported): what it left in the queue is lost
            while not self._queue.empty():
                self._queue.get_nowait()
                self._discarded += 1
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
            if self._status_thread is not None:
                self._status_thread.join(max(0.1, deadline - time.monotonic()))
            if self._child.returncode != 0 and self._failed is None:
                logger.error("%s: writer process exited with %s", self.path, self._child.returncode)
        elif self._thread.is_alive():
            logger.error("%s: writer thread did not finish within %.0f s", self.path, timeout_s)
        if self._failed is not None:
            s = self.stats
            logger.warning(
                "%s: closed after the recording failed: %d items written before the failure "
                "(readable by companion inspect), %d lost with it, %d dropped in all",
                self.path,
                s["written"],
                s["lost"],
                s["dropped"],
            )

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

    # ------------------------------------------------------------------ failures

    def _written(self) -> int:
        if self._engine is not None:
            return self._engine.written
        return self._child_written

    def _lost(self, written: int) -> int:
        if self._failed is None:
            return 0
        return max(0, self._handed - written) + self._discarded

    def _on_failure(self, what: str, *, exc_info: bool = False) -> None:
        """Enter the failed state (first call only) and say so, once (with the traceback of
        the exception being handled when ``exc_info``: a bug rather than a fault)."""
        with self._fail_lock:
            if self._failed is not None:
                return
            self._failed = what
        logger.error(
            "%s; recording stopped: later records are dropped and counted (stats['dropped'])",
            what,
            exc_info=exc_info,
        )

    # ------------------------------------------------------------------ writer thread mode

    def _run_thread(self) -> None:
        """Wake once a flush period (or when the queue is half full, or at close), handle
        everything queued back to back, then flush: one wake-up a second instead of one a
        record, and the converter runs with its code and data in the caches (about half the
        CPU a record, measured at 10 Hz: docs/performance.md).  What a crash can lose is
        unchanged: the items of the chunk not yet flushed, about the last second."""
        name_os_thread(threading.current_thread().name)
        engine = self._engine
        assert engine is not None
        try:
            stop = False
            while not stop:
                self._wake.wait(engine.time_to_flush())
                self._wake.clear()
                while True:
                    try:
                        item = self._queue.get_nowait()
                    except queue.Empty:
                        break
                    if item is _STOP:
                        stop = True
                        break
                    if self._failed is None:
                        self._handed += 1
                        engine.handle(self._pack(item), self._dropped)
                    else:
                        self._discarded += 1
                engine.tick(self._dropped)
                if engine.error is not None:
                    self._on_failure(engine.error)
        except Exception as exc:  # a bug here must not lose the file: log it and still finish
            self._on_failure(f"the writer thread of {self.path} failed: {exc!r}", exc_info=True)
        finally:
            engine.finish({**self._final_stats(), "ended": "closed"})
            if engine.error is not None:
                self._on_failure(engine.error)

    # ------------------------------------------------------------------ process mode

    def _start_child(self, cfg: dict[str, Any]) -> subprocess.Popen[bytes]:
        package_root = str(Path(__file__).resolve().parents[2])
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(
            p for p in (package_root, env.get("PYTHONPATH", "")) if p
        )
        child = subprocess.Popen(
            [sys.executable, "-c", "from companion.log.engine import child_main; child_main()"],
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
            if line.startswith("oserror: "):  # the file cannot be created or written
                detail = line.removeprefix("oserror: ")
                raise RecorderError(f"{self.path}: cannot write the log: {detail}")
            raise RecorderError(
                f"{self.path}: the MCAP writer process did not start ({line or 'no answer'})"
            )
        return child  # its stdout stays open: the status lines (see _read_status)

    def _child_death(self) -> str:
        """How the writer child ended, for the failure report (waits briefly for its status)."""
        child = self._child
        assert child is not None
        try:
            rc: int | None = child.wait(timeout=1.0)
        except subprocess.TimeoutExpired:
            rc = None
        if rc is None:
            how = "closed its pipes but is still running"
        elif rc < 0:
            try:
                how = f"was killed by {signal.Signals(-rc).name}"
            except ValueError:
                how = f"was killed by signal {-rc}"
        else:
            how = f"exited with status {rc}"
        return f"the MCAP writer process of {self.path} (pid {child.pid}) {how}"

    def _read_status(self) -> None:
        """The child's ``written N`` / ``failed ...`` lines; EOF before ``stop`` means it died."""
        name_os_thread(threading.current_thread().name)
        child = self._child
        assert child is not None and child.stdout is not None
        try:
            for raw in child.stdout:
                kind, _, rest = raw.decode(errors="replace").strip().partition(" ")
                if kind == "written" and rest.isdigit():
                    self._child_written = int(rest)
                elif kind == "failed":
                    self._on_failure(rest)
        except (OSError, ValueError):
            pass
        finally:
            try:
                child.stdout.close()
            except OSError:
                pass
        if not self._stop_sent:
            self._on_failure(self._child_death())

    def _run_feeder(self) -> None:
        name_os_thread(threading.current_thread().name)
        child = self._child
        assert child is not None and child.stdin is not None
        fd = child.stdin.fileno()
        try:
            while True:
                item = self._queue.get()
                if item is _STOP:
                    self._stop_sent = True  # from now on the child's EOF is expected
                    try:  # a failed child still closes its file; a dead one cannot
                        frame = ("stop", self._dropped, self._final_stats())
                        write_frame(fd, pickle.dumps(frame, protocol=5))
                    except OSError:
                        pass
                    break
                if self._failed is not None:
                    self._discarded += 1
                    continue
                try:
                    frame = ("item", self._dropped, self._pack(item))
                    write_frame(fd, pickle.dumps(frame, protocol=5))
                except OSError:  # BrokenPipeError: the child is gone
                    self._discarded += 1
                    self._on_failure(self._child_death())
                else:
                    self._handed += 1
        except Exception as exc:
            self._discarded += 1  # the item in hand
            self._on_failure(f"the feeder thread of {self.path} failed: {exc!r}", exc_info=True)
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
