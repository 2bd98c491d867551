"""simbridge's exception tree: everything raised on purpose derives from :class:`SimbridgeError`."""

from __future__ import annotations

__all__ = ["SimbridgeError", "ScenarioError", "ExperimentError"]


class SimbridgeError(Exception):
    """Root of every error raised by the simbridge package."""


class ScenarioError(SimbridgeError, ValueError):
    """A scenario file or name is invalid; the message names the file and the key."""


class ExperimentError(SimbridgeError, ValueError):
    """An experiment file is invalid; the message names the file and the key."""
