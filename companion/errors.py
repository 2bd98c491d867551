"""The companion's exception tree: every error this package raises on purpose derives from
:class:`CompanionError`, so a caller can catch ours without catching everything."""

from __future__ import annotations

__all__ = [
    "CompanionError",
    "ConfigError",
    "ShapeError",
    "LinkError",
    "HandshakeTimeout",
    "RecorderError",
    "GoalOutsideArea",
]


class CompanionError(Exception):
    """Root of every error raised by the companion package."""


class ConfigError(CompanionError, ValueError):
    """A configuration or scenario file (or value) is malformed; the message names file and key."""


class ShapeError(CompanionError, ValueError):
    """An array argument has the wrong shape or holds non-finite values; the message names it."""


class LinkError(CompanionError, OSError):
    """The MAVLink link could not be opened or used."""


class HandshakeTimeout(CompanionError, TimeoutError):
    """The vehicle did not acknowledge a handshake step in time."""


class RecorderError(CompanionError, ValueError):
    """Bad arguments to a recorder (metadata not str -> str, an unknown log level, ...), a log
    directory or file that cannot be created or written at the start (the message names it and
    the errno), or a writer that could not start.  A write that fails later never raises: see
    ``companion.log.writer``."""


class GoalOutsideArea(CompanionError, ValueError):
    """A goal (or a mission item) outside the operating area (``navigation.area``); the message
    names the point, the area and the axis that is out of range."""
