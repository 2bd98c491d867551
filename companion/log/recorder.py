"""Every Pilot step to MCAP, off the control path (docs/architecture.md §5).

``McapRecorder(path, metadata=..., attachments=...)`` writes one companion log::

    rec = McapRecorder(companion_log_path("logs"), metadata={...}, attachments={...})
    rec.record_step(record, log_time_ns=t_ns)      # cheap: a snapshot onto a bounded queue
    rec.log_event("warning", "failsafe: ...", log_time_ns=t_ns)
    rec.close()                                    # idempotent; summary + index written

Off the hot path. ``record_step`` / ``log_event`` take a snapshot (a tuple of references: the
record's arrays are copies, the MPC's are read-only; writable MPC arrays are copied) and put it
on a bounded queue without blocking; a full queue drops the item, counts it
(``stats["dropped"]``), logs a rate-limited warning and the file gets a ``foxglove.Log``
warning: drops are never silent. The writing happens in a writer child process (default,
``writer="process"``) or thread (``writer="thread"``) that closes and flushes a chunk about once
a second: a killed writer leaves every complete chunk readable (all but about the last second),
and the child finishes the file even when the companion is SIGKILLed. ``close()`` is registered
with ``atexit``; :func:`finish_on_signals` turns SIGTERM/SIGHUP into ``SystemExit``.

Faults never reach the control loop: a full or failing disk or a killed writer child is
reported once (a logged error naming the file and the errno or signal, ``.error``,
``stats["write_errors"]``), later records are dropped and counted, ``close()`` stays quiet and
the file keeps what was flushed before (``companion inspect`` reads it). A ``log_dir`` or file
that cannot be created raises :class:`RecorderError` at the start, naming it.

Where it lives: the queue, the writer process or thread and the crash-safety guarantees in
:mod:`companion.log.writer` (shared with ``simbridge.vehicle.truthlog``); the file, chunking and
flushing in :mod:`companion.log.engine`; ``StepRecord`` -> plain values in
:mod:`companion.log.packing`; the topics (the table of topic, schema and rate) and their
messages in :mod:`companion.log.topics`; the schemas in ``companion.log.schemas``.

Time base: ``log_time_ns`` is the caller's simulation time on the shared epoch (the vehicle's
SYSTEM_TIME); every message's log time, publish time and ``timestamp`` are that value.

Metadata records: ``run`` (the caller's ``metadata``), ``versions`` (package versions, git
revision read from ``.git`` without running git) and, on close, ``recorder`` (final stats and
how the log ended).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

from companion.errors import RecorderError
from companion.log.engine import dumps, git_revision, run_versions
from companion.log.packing import frozen_mpc, pack_step
from companion.log.topics import COMPANION_TOPICS, CompanionConverter
from companion.log.writer import (
    DEFAULT_CHUNK_SIZE,
    DEFAULT_QUEUE_SIZE,
    LOG_LEVELS,
    McapJsonLog,
    finish_on_signals,
    timestamped_log_path,
)

if TYPE_CHECKING:  # the recorder only reads StepRecord fields; no import cycle with the Pilot
    from companion.nav.pilot import StepRecord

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


def companion_log_path(log_dir: str | os.PathLike[str]) -> Path:
    """``log_dir/companion-<UTC time>.mcap``, e.g. ``logs/companion-20250101T120000.123Z.mcap``."""
    return timestamped_log_path(log_dir, "companion")


class McapRecorder(McapJsonLog):
    """The companion's per-run MCAP log; see the module docstring for the guarantees and
    ``companion.log.topics`` for the topics.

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
        queue_size: int = DEFAULT_QUEUE_SIZE,
        flush_interval_s: float = 1.0,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        compression: str = "zstd",
        reach_radius_m: float | None = None,
        field_grid_extent_m: float = 10.0,
        full_wait_s: float = 0.0,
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
            converter="companion.log.topics:CompanionConverter",
            converter_kwargs={
                "reach_radius_m": reach_radius_m,
                "field_grid_extent_m": field_grid_extent_m,
            },
            writer=writer,
            queue_size=queue_size,
            flush_interval_s=flush_interval_s,
            chunk_size=chunk_size,
            compression=compression,
            full_wait_s=full_wait_s,
        )

    def record_step(
        self, record: StepRecord, *, log_time_ns: int, extra: dict[str, Any] | None = None
    ) -> None:
        """Queue one Pilot step for the log (a full queue drops and counts it, at once in real
        time, after ``full_wait_s`` in lockstep).

        ``extra`` (flat name → number/str/bool) goes to ``/companion/extra``.
        """
        mpc = frozen_mpc(record.mpc)  # MpcController's arrays are read-only: no copy
        item = ("step", record, mpc, int(log_time_ns), None if extra is None else dict(extra))
        if self._submit(item):
            self._records += 1

    def _describe(self, item: tuple[Any, ...]) -> str:
        return "an event" if item[0] == "event" else f"step {item[1].step}"

    def _pack(self, item: tuple[Any, ...]) -> tuple[Any, ...]:
        if item[0] != "step":
            return item
        _, rec, mpc, t, extra = item
        packed = pack_step(
            rec, mpc=mpc, log_time_ns=t, extra=extra, queue_depth=self._queue.qsize()
        )
        return ("step", packed)
