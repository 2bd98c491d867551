"""Leaving a process once its work is closed and written (the console entry points).

Python's own exit joins the non-daemon threads, runs the ``atexit`` handlers, then tears down
every module and object.  With numba's objects loaded that teardown took 0.35-0.4 s of a fresh
interpreter's exit, 0.05-0.1 s once they are frozen from the collector (``docs/performance.md``,
"The local structure search, and where issue 22 stands": "The exit"), and it frees nothing the
operating system does not free anyway.  :func:`exit_now` does the first two steps, flushes
stdout and stderr, and leaves with ``os._exit``.  Only the entry points call it, after
``main()`` has returned (every log, summary and child closed); ``main()`` itself returns, for
callers in the same process (the tests).
"""

from __future__ import annotations

import atexit
import os
import sys
import threading
from typing import NoReturn


def exit_now(code: int | None) -> NoReturn:
    """Exit with ``code`` (None: 0) as Python's exit would, without the interpreter's
    teardown: non-daemon threads joined, ``atexit`` handlers run (the log writers' safety
    close, multiprocessing's joins, logging's flush), stdout and stderr flushed."""
    main = threading.main_thread()
    for thread in threading.enumerate():
        if thread is not main and not thread.daemon:
            thread.join()
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            if stream is not None:
                stream.flush()
        except (OSError, ValueError):  # a closed pipe or stream: nothing more can be said
            pass
    os._exit(int(code or 0) & 0xFF)
