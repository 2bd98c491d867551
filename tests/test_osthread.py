"""companion.osthread: the OS name of the companion's threads (top -H, /proc, footprint.py)."""

from __future__ import annotations

import sys
import threading
from pathlib import Path

import pytest

from companion.osthread import name_os_thread

linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc and prctl")


def _comm(native_id: int) -> str:
    return Path(f"/proc/self/task/{native_id}/comm").read_text().strip()


@linux_only
def test_a_thread_gets_its_os_name_cut_to_15_bytes():
    got: dict[str, object] = {}

    def body() -> None:
        got["ok"] = name_os_thread("a-very-long-thread-name")
        got["comm"] = _comm(threading.get_native_id())

    t = threading.Thread(target=body)
    t.start()
    t.join()
    assert got == {"ok": True, "comm": "a-very-long-thr"}
    assert _comm(threading.get_native_id()) != "a-very-long-thr"  # only the calling thread


@linux_only
def test_the_identification_worker_is_named():
    from companion.nav.updates import ThreadExecutor

    executor = ThreadExecutor(wait=True)
    try:
        native = executor._pool.submit(threading.get_native_id).result()
        assert _comm(native) == "identification"
    finally:
        executor.shutdown()


def test_elsewhere_it_says_no_and_does_nothing(monkeypatch):
    monkeypatch.setattr(sys, "platform", "darwin")
    assert name_os_thread("x") is False
