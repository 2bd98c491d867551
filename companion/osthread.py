"""The companion's threads named as the OS sees them (``top -H``, ``ps -L``,
``/proc/PID/task/TID/comm``, ``benchmarks/footprint.py``): CPython 3.11 keeps a thread's name
inside Python, so every thread of a process shows the process's name there."""

from __future__ import annotations

import ctypes
import ctypes.util
import sys
from typing import Any

__all__ = ["name_os_thread"]

_PR_SET_NAME = 15  # <linux/prctl.h>
_libc: Any = None


def name_os_thread(name: str) -> bool:
    """Give the calling thread the OS name ``name`` (Linux: its first 15 bytes, as the kernel
    keeps them).  False, and nothing else, where that is not possible (another OS, no libc)."""
    global _libc
    if not sys.platform.startswith("linux"):
        return False
    try:
        if _libc is None:
            _libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        return int(_libc.prctl(_PR_SET_NAME, name.encode("utf-8")[:15], 0, 0, 0)) == 0
    except (OSError, AttributeError):
        return False
