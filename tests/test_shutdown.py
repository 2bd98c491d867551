"""companion.shutdown.exit_now: Python's exit without the interpreter's teardown."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

SCRIPT = textwrap.dedent(
    """
    import atexit, sys, threading, time
    from pathlib import Path
    from companion.shutdown import exit_now

    out = Path(sys.argv[1])
    def late():
        time.sleep(0.2)
        (out / "thread").write_text("joined")
    threading.Thread(target=late).start()  # non-daemon: exit waits for it, as Python's does
    atexit.register(lambda: (out / "atexit").write_text("ran"))
    sys.stdout.write("buffered, no newline")  # flushed before the exit
    exit_now(int(sys.argv[2]))
    """
)


def test_exit_now_joins_threads_runs_atexit_flushes_and_keeps_the_code(tmp_path: Path) -> None:
    res = subprocess.run(
        [sys.executable, "-c", SCRIPT, str(tmp_path), "3"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert res.returncode == 3, res.stderr
    assert res.stdout == "buffered, no newline"
    assert (tmp_path / "thread").read_text() == "joined"
    assert (tmp_path / "atexit").read_text() == "ran"


def test_exit_now_with_none_is_success(tmp_path: Path) -> None:
    code = "from companion.shutdown import exit_now; exit_now(None)"
    assert subprocess.run([sys.executable, "-c", code], timeout=60).returncode == 0
