"""The trajectory fit's compiled kernels, prepared off the control path (:class:`KernelGate`).

numba compiles :mod:`companion.nav.filters` once and caches the machine code on disk; a cold
cache (after install or upgrade) takes some 25-30 s on the 2-core machine of
docs/performance.md, a warm one about half a second to load.  Before this gate the Pilot did
either inside its constructor, so the companion said nothing and did not listen until the
compiler was done.

A :class:`KernelGate` does it in a background thread.  On a cold cache the compile runs in a
child process (``compile_fn``, default :func:`compile_in_child`): the compiler holds the GIL
for its whole run, and in a child it holds another interpreter's, so the control step and the
handshake go on at full speed on the other core; the thread then loads the kernels from the
cache the child wrote (``load_fn``, :func:`companion.nav.filters.warm_up`) and gives back
LLVM's code pages, which the loaded kernels never use (``release_fn``,
:func:`companion.nav.filters.release_compiler_pages`: some 69 MB of resident memory).  If
the child fails the thread compiles in-process (slower for the loop, but the identification
still starts).

The Pilot asks :meth:`KernelGate.ready` before it starts an update: in real time a not-ready
gate defers the update (counted, ``updates_deferred_compiling``); with a waiting executor
(lockstep) it waits, via :meth:`KernelGate.wait`.  ``companion --lockstep`` does not get that
far before they are ready: its runner holds the handshake's arming step on the gate
(:meth:`KernelGate.hold`, the runner's ``arm_gate``) and goes on polling meanwhile.  The
companion's CLI prints what is compiled, about how long it takes and that it happens once;
``companion warm-up`` fills the cache ahead.
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from companion.osthread import name_os_thread

__all__ = ["KernelGate", "compile_in_child", "COMPILE_CHILD_CODE"]

#: What the compiling child runs: the same warm-up the parent then loads from the cache.
COMPILE_CHILD_CODE = "from companion.nav import filters; filters.warm_up()"


def compile_in_child(timeout_s: float = 600.0) -> None:
    """Compile the kernels into the on-disk cache in a child interpreter; raises
    ``RuntimeError`` (with the end of its output) when it fails."""
    done = subprocess.run(
        [sys.executable, "-c", COMPILE_CHILD_CODE],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        check=False,
    )
    if done.returncode != 0:
        tail = (done.stderr or done.stdout).strip()[-400:]
        raise RuntimeError(f"the compiling child exited with status {done.returncode}: {tail}")


def _load() -> float:
    from companion.nav import filters

    return filters.warm_up()


def _release() -> float:
    """LLVM's pages back (:func:`companion.nav.filters.release_compiler_pages`), then every
    object alive now (numba's type system and registries, the imported modules: some hundreds
    of thousands) moved out of the garbage collector's sight (``gc.freeze``): they live as
    long as the process, and the collector's full passes over them cost CPU in flight and
    0.35 s at exit."""
    import gc

    from companion.nav import filters

    released = filters.release_compiler_pages()
    gc.freeze()
    return released


def _cache_is_cold() -> bool:
    from companion.nav import filters  # imports numba: a quarter of a second, in the thread

    return not filters.cache_is_warm()


class KernelGate:
    """Compiles or loads the kernels in a background thread; see the module docstring.

    ``cold`` says whether the on-disk cache lacks them; None (default) reads it in the thread
    (``check_fn``, default ``not filters.cache_is_warm()``, which imports numba; ``compile_fn``
    default :func:`compile_in_child`, ``load_fn`` default ``filters.warm_up``), and ``on_cold()``
    is called there first when it does (the companion's one line).  Only a cold cache runs
    ``compile_fn`` before ``load_fn``.  ``say(level, text)`` (optional) is told when a waiting
    caller starts to wait, and when the kernels are ready after a compile or fail.
    ``needed=False`` makes a gate that is ready at once and loads nothing (the process
    executor's child loads its own)."""

    def __init__(
        self,
        *,
        cold: bool | None = None,
        compile_fn: Callable[[], Any] | None = None,
        load_fn: Callable[[], Any] | None = None,
        check_fn: Callable[[], bool] | None = None,
        release_fn: Callable[[], float] | None = None,
        on_cold: Callable[[], None] | None = None,
        say: Callable[[str, str], None] | None = None,
        needed: bool = True,
    ) -> None:
        self.cold = cold
        # the defaults are looked up now, not at definition (tests replace them)
        self.compile_fn = compile_fn if compile_fn is not None else compile_in_child
        self.load_fn = load_fn if load_fn is not None else _load
        self.check_fn = check_fn if check_fn is not None else _cache_is_cold
        self.release_fn = release_fn if release_fn is not None else _release
        self.released_mb: float | None = None
        self.on_cold = on_cold
        self._checked = threading.Event()
        self.say = say
        self.needed = needed
        self._ready = threading.Event()
        self._thread: threading.Thread | None = None
        self._t0 = time.perf_counter()
        self.compile_s: float | None = None
        self.load_s: float | None = None
        self.ready_after_s: float | None = None
        self.error: str | None = None
        self.waited_s = 0.0
        self._hold_t0: float | None = None  # when a non-blocking caller started to wait
        self._lock = threading.Lock()
        if not needed:
            self.cold = False
            self.ready_after_s = 0.0
            self._ready.set()
        if self.cold is not None:
            self._checked.set()

    def start(self) -> KernelGate:
        """Start the background thread (once); returns self."""
        if self.needed and self._thread is None:
            self._t0 = time.perf_counter()
            self._thread = threading.Thread(
                target=self._prepare, name="kernel-compile", daemon=True
            )
            self._thread.start()
        return self

    def ready(self) -> bool:
        return self._ready.is_set()

    def is_cold(self) -> bool:
        """Whether the cache was cold: waits (briefly) for the thread to have read it."""
        if not self._checked.is_set():
            if self._thread is None:
                self.start()
            self._checked.wait()
        return bool(self.cold)

    def wait(self, timeout_s: float | None = None) -> bool:
        """Block until the kernels are ready (or ``timeout_s``); says so first if it waits for
        a compile (a cold cache)."""
        if self._ready.is_set():
            return True
        if self._thread is None:
            self.start()
        self._say_waiting("waiting for the identification's kernels to compile")
        t0 = time.perf_counter()
        ok = self._ready.wait(timeout_s)
        self.waited_s += time.perf_counter() - t0
        return ok

    def hold(self, what: str) -> None:
        """A caller starts to wait without blocking (``companion --lockstep``'s runner holds
        its arming step and goes on polling): says so on a cold cache, as :meth:`wait` does,
        with ``what`` (what is done meanwhile), and counts the time from now until the kernels
        are ready in ``waited_s``.  Once per gate; nothing when they are ready already."""
        with self._lock:
            if self._ready.is_set() or self._hold_t0 is not None:
                return
            self._hold_t0 = time.perf_counter()
        if self._thread is None:
            self.start()
        self._say_waiting(f"{what}; waiting for the identification's kernels to compile")

    def _say_waiting(self, text: str) -> None:
        if self.say is not None and self.is_cold():  # a warm load is short: no line
            self.say("info", f"lockstep: {text} ({time.perf_counter() - self._t0:.1f} s so far)")

    def status(self) -> dict[str, Any]:
        """For the companion's ``--summary-json`` (``kernels``)."""
        return {
            "needed": self.needed,
            "cold_cache": self.cold,
            "compile_s": self.compile_s,
            "load_s": self.load_s,
            "ready_after_s": self.ready_after_s,
            "waited_s": self.waited_s,
            "released_llvm_mb": self.released_mb,
            "error": self.error,
        }

    def _prepare(self) -> None:
        name_os_thread("kernel-compile")
        try:
            if self.cold is None:
                try:
                    self.cold = bool(self.check_fn())
                finally:
                    self._checked.set()
                if self.cold and self.on_cold is not None:
                    self.on_cold()
            if self.cold:
                t0 = time.perf_counter()
                try:
                    self.compile_fn()
                except Exception as exc:  # noqa: BLE001 - then compile here, slower but working
                    self.error = f"{type(exc).__name__}: {exc}"
                    if self.say is not None:
                        self.say(
                            "warning",
                            f"compiling the kernels in a child failed ({self.error}); "
                            "compiling them in this process",
                        )
                self.compile_s = time.perf_counter() - t0
            t1 = time.perf_counter()
            self.load_fn()
            self.load_s = time.perf_counter() - t1
            self.released_mb = float(self.release_fn())
        except Exception as exc:  # noqa: BLE001 - the updates then fail, counted, and say why
            self.error = f"{type(exc).__name__}: {exc}"
            if self.say is not None:
                self.say("error", f"the identification's kernels failed to load: {self.error}")
        finally:
            self.cold = bool(self.cold)
            self._checked.set()
            try:
                if self.cold and self.error is None and self.say is not None:
                    # said before the gate opens, so that it comes before anything a waiting
                    # caller says once it is open ("handshake done: GUIDED and armed", ...)
                    self.say(
                        "info",
                        f"kernels compiled and loaded in {time.perf_counter() - self._t0:.1f} "
                        "s; identification starts (the next run loads them from the cache)",
                    )
            except OSError:  # a closed stdout: nothing can be said, the kernels are ready
                pass
            finally:  # the gate opens whatever saying so did
                with self._lock:
                    now = time.perf_counter()
                    self.ready_after_s = now - self._t0
                    if self._hold_t0 is not None:
                        self.waited_s += now - self._hold_t0
                    self._ready.set()
