"""The compiled kernels prepared off the control path (companion.nav.kernels.KernelGate), and
the Pilot's updates around them: deferred in real time (counted), waited for in lockstep."""

from __future__ import annotations

import threading
import time

import numpy as np

from companion.nav import filters
from companion.nav.config import PilotConfig
from companion.nav.kernels import KernelGate
from companion.nav.model import paper_matrices
from companion.nav.pilot import Pilot
from companion.nav.updates import InlineExecutor, ThreadExecutor


class _Said:
    def __init__(self) -> None:
        self.lines: list[tuple[str, str]] = []

    def __call__(self, level: str, text: str) -> None:
        self.lines.append((level, text))


def test_a_cold_gate_compiles_then_loads_and_announces_once():
    calls: list[str] = []
    said = _Said()
    gate = KernelGate(
        check_fn=lambda: True,
        compile_fn=lambda: calls.append("compile"),
        load_fn=lambda: calls.append("load"),
        on_cold=lambda: calls.append("line"),
        say=said,
    ).start()
    assert gate.wait(10.0) and gate.ready()
    assert calls == ["line", "compile", "load"]
    assert gate.is_cold()
    status = gate.status()
    assert status["cold_cache"] is True and status["error"] is None
    assert status["compile_s"] is not None and status["load_s"] is not None
    assert any("kernels compiled and loaded" in text for _, text in said.lines)


def test_the_ready_line_comes_before_the_gate_opens_and_a_failing_say_still_opens_it():
    """The line is said before the gate opens (a waiting caller's own lines come after it);
    a say that raises (a closed stdout) does not keep the gate shut."""
    seen: list[bool] = []
    gate: KernelGate | None = None

    def say(level: str, text: str) -> None:
        if "kernels compiled and loaded" in text:
            assert gate is not None
            seen.append(gate.ready())
            raise BrokenPipeError("stdout closed")

    gate = KernelGate(
        check_fn=lambda: True, compile_fn=lambda: None, load_fn=lambda: None, say=say
    )
    gate.start()
    assert gate.wait(10.0) and gate.ready()
    assert seen == [False]


def test_a_warm_gate_only_loads_and_says_nothing():
    calls: list[str] = []
    said = _Said()
    gate = KernelGate(
        check_fn=lambda: False,
        compile_fn=lambda: calls.append("compile"),
        load_fn=lambda: calls.append("load"),
        on_cold=lambda: calls.append("line"),
        say=said,
    ).start()
    assert gate.wait(10.0)  # (the wait itself says that it waits: lockstep's line)
    assert calls == ["load"] and not gate.is_cold()
    assert gate.status()["compile_s"] is None
    assert not [text for _, text in said.lines if "compil" in text]


def test_a_failed_child_compile_falls_back_to_compiling_in_process():
    calls: list[str] = []
    said = _Said()

    def broken_child() -> None:
        raise RuntimeError("no compiler here")

    gate = KernelGate(
        cold=True, compile_fn=broken_child, load_fn=lambda: calls.append("load"), say=said
    ).start()
    assert gate.wait(10.0)
    assert calls == ["load"]
    assert "no compiler here" in (gate.status()["error"] or "")
    # the gate's thread says it; the waiting thread may say that it waits first (a race)
    warnings = [text for level, text in said.lines if level == "warning"]
    assert len(warnings) == 1 and "in this process" in warnings[0], said.lines


def test_an_unneeded_gate_is_ready_at_once():
    gate = KernelGate(needed=False)
    assert gate.ready() and not gate.is_cold() and gate.status()["needed"] is False


def _drive(pilot: Pilot, steps: int) -> list[np.ndarray]:
    a, b = paper_matrices()
    s = np.array([6.0, -4.0, 0.5, 0.0])
    commands = []
    for _ in range(steps):
        u, _rec = pilot.step(s)
        commands.append(u)
        s = a @ s + b @ u
    return commands


def test_real_time_defers_updates_until_the_kernels_are_ready_and_counts_them():
    """Control runs from the first step; identification starts once the gate opens."""
    filters.warm_up()  # the real kernels, for the updates after the gate opens
    release = threading.Event()
    gate = KernelGate(cold=False, load_fn=release.wait).start()
    executor = ThreadExecutor(wait=False)
    pilot = Pilot(PilotConfig(), rng=np.random.default_rng(0), executor=executor, kernels=gate)
    try:
        _drive(pilot, 40)  # every identification.every (5) steps from min_samples on
        deferred = pilot.updates_deferred_compiling
        assert deferred > 0
        assert pilot.started_updates == 0
        assert pilot.update_counters["updates_deferred_compiling"] == deferred
        release.set()
        assert gate.wait(10.0)
        _drive(pilot, 20)
        assert pilot.started_updates > 0
        assert pilot.updates_deferred_compiling == deferred
    finally:
        pilot.close()


def test_lockstep_waits_for_the_kernels_says_so_and_stays_deterministic():
    """A waiting executor waits at its first update (the gate started by the wait): same
    commands as without a gate; waiting for a compile says so."""
    filters.warm_up()
    said = _Said()

    def slow_load() -> None:
        time.sleep(0.3)

    reference = _drive(Pilot(PilotConfig(), rng=np.random.default_rng(3)), 60)
    gate = KernelGate(cold=True, compile_fn=lambda: None, load_fn=slow_load, say=said)
    pilot = Pilot(
        PilotConfig(), rng=np.random.default_rng(3), executor=InlineExecutor(), kernels=gate
    )
    commands = _drive(pilot, 60)
    assert pilot.updates_deferred_compiling == 0 and pilot.started_updates > 0
    assert any("lockstep: waiting" in text for _, text in said.lines)
    assert any("kernels compiled and loaded" in text for _, text in said.lines)
    assert gate.status()["waited_s"] > 0.0
    np.testing.assert_array_equal(np.array(commands), np.array(reference))


def test_a_pilot_without_identification_needs_no_kernels():
    from companion.nav.config import ModelKind

    gate = KernelGate(cold=True, compile_fn=lambda: None, load_fn=lambda: None)
    pilot = Pilot(PilotConfig(model=ModelKind.K), rng=np.random.default_rng(0), kernels=gate)
    assert pilot.kernels is None
    _drive(pilot, 5)


_SMAPS = """\
7f0000000000-7f0000001000 r--p 00000000 fe:00 1 /venv/llvmlite/binding/libllvmlite.so
Size:                  4 kB
Rss:                   0 kB
Private_Dirty:         0 kB
Anonymous:             0 kB
7f0000001000-7f0000009000 r-xp 00001000 fe:00 1 /venv/llvmlite/binding/libllvmlite.so
Size:                 32 kB
Rss:                  28 kB
Private_Clean:         8 kB
Private_Dirty:        20 kB
Anonymous:             0 kB
7f0000009000-7f000000b000 r--p 00009000 fe:00 1 /venv/llvmlite/binding/libllvmlite.so
Size:                  8 kB
Rss:                   8 kB
Private_Dirty:         8 kB
Anonymous:             8 kB
7f000000b000-7f000000c000 rw-p 0000b000 fe:00 1 /venv/llvmlite/binding/libllvmlite.so
Size:                  4 kB
Rss:                   4 kB
Anonymous:             0 kB
7f000000c000-7f000000d000 r-xp 00000000 fe:00 2 /usr/lib/libc.so.6
Size:                  4 kB
Rss:                   4 kB
Anonymous:             0 kB
"""


def test_llvm_pages_are_dropped_when_no_copy_on_write_page_would_be_lost():
    got = filters.droppable_mappings(_SMAPS, "libllvmlite")
    # the code (its file pages dirty in the page cache after a fresh install: Private_Dirty,
    # not Anonymous) and the untouched header go; the relocated data (anonymous copies), the
    # writable data and other libraries stay
    assert got == [
        (0x7F0000000000, 0x7F0000001000, 0),
        (0x7F0000001000, 0x7F0000009000, 28),
    ]



_LAZY_LOADS_CODE = """
import numpy as np
from companion.nav import filters
from companion.nav.config import load_pilot_config
from companion.nav.model import paper_matrices
from companion.nav.pilot import Pilot
from companion.nav.updates import InlineExecutor


def signatures():
    return {n: sorted(map(str, getattr(filters, n).signatures)) for n in filters.kernel_names()}


filters.warm_up()
before = signatures()
pilot = Pilot(load_pilot_config(None), rng=np.random.default_rng(0), executor=InlineExecutor())
a, b = paper_matrices(0.1)
s = np.array([6.0, -4.0, 0.5, 0.0])
for _ in range(60):
    u, _rec = pilot.step(s)
    s = a @ s + b @ u
assert pilot.started_updates > 5, pilot.started_updates
after = signatures()
print({n: after[n] for n in after if after[n] != before[n]} or "none")
"""


def test_warm_up_prepares_every_kernel_the_updates_call():
    """After ``filters.warm_up`` an update adds no signature to any kernel: each one it calls
    from Python, with the types it passes, was loaded by the warm-up.  ``project_at`` (which
    the shipped config's AR(2) scores call) and ``jacobian_at`` were not, and the first update
    of a run loaded them from the cache (some 12 ms).  In a child
    interpreter, so that no other test's calls have loaded them."""
    import subprocess
    import sys

    done = subprocess.run(
        [sys.executable, "-c", _LAZY_LOADS_CODE], capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == "none", done.stdout
