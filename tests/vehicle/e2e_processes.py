"""Real processes on loopback for the end-to-end tests: :class:`Procs` starts ``companion`` and
``simbridge`` (``python -m``, this checkout first on ``PYTHONPATH``) with their output in
``tmp``; :func:`stop_all` (the ``procs`` fixture of ``conftest.py``) stops whatever is still
running (SIGTERM, then SIGKILL)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path


def child_env() -> dict[str, str]:
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    return env


class Procs:
    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.started: list[subprocess.Popen[bytes]] = []
        self.logs: list[Path] = []

    def start(self, name: str, *args: str) -> subprocess.Popen[bytes]:
        module = "companion.cli" if name.startswith("companion") else "simbridge.cli"
        log = self.tmp / f"{name}.log"
        with open(log, "wb") as out:
            proc = subprocess.Popen(
                [sys.executable, "-m", module, *args],
                stdout=out,
                stderr=subprocess.STDOUT,
                env=child_env(),
                cwd=self.tmp,
            )
        self.started.append(proc)
        self.logs.append(log)
        return proc

    def text(self) -> str:
        return "\n".join(
            f"--- {p.name}\n{p.read_text(errors='replace')[-4000:]}"
            for p in self.logs
            if p.exists()
        )

    def stop(self, proc: subprocess.Popen[bytes], timeout_s: float = 5.0) -> int:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        try:
            return proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            raise AssertionError(f"process did not stop on SIGTERM\n{self.text()}") from None


def stop_all(p: Procs) -> None:
    for proc in p.started:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
