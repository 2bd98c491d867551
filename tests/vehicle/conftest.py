"""Fixtures of the end-to-end tests (real processes on loopback)."""

from __future__ import annotations

import pytest
from e2e_processes import Procs, stop_all


@pytest.fixture
def procs(tmp_path):
    """A :class:`e2e_processes.Procs` in the test's tmp dir; leftovers stopped afterwards."""
    p = Procs(tmp_path)
    try:
        yield p
    finally:
        stop_all(p)
