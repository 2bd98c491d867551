"""``python -m fuzz run``: each target under atheris (libFuzzer), one after the other.

Every target runs in its own worker process (``python -m fuzz worker``) for ``--seconds``;
libFuzzer reads the committed seed corpus (``fuzz/corpus/<target>``, never written) and keeps
what it finds in ``<work>/corpus/<target>``.  A worker records a finding (an exception outside
our documented roots, a broken invariant) with its input in ``<work>/findings/<target>/`` and
goes on fuzzing; a hang (libFuzzer's ``-timeout``), a crash of the interpreter or running out of
memory ends the worker, its input is kept as libFuzzer's artifact in the same folder, and the
worker is restarted for the time left.  Per target the run prints executions, exec/s, the
coverage of the seeds and at the end (new coverage) and the findings, and writes them to
``<work>/summary.json``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import subprocess
import sys
import time
import traceback
from pathlib import Path
from typing import Any

__all__ = ["main", "worker"]

REPO = Path(__file__).resolve().parents[1]
TARGET_NAMES = ("link", "link-signed", "vehicle", "scenario", "experiment", "companion-config")
_YAML_TARGETS = ("scenario", "experiment", "companion-config")
_INSTRUMENT = ["companion", "simbridge", "pymavlink", "yaml", "fuzz"]
_STATUS = re.compile(r"^#(\d+)\s+(\w+)\s+cov: (\d+) ft: (\d+) corp: (\d+)/")
_STAT = re.compile(r"^stat::(\w+):\s+(\d+)")


# --------------------------------------------------------------------------- the worker


def _signature(exc: BaseException) -> str:
    """Exception type and the innermost frame in our code (where it was raised otherwise)."""
    frames = traceback.extract_tb(exc.__traceback__)
    ours = [f for f in frames if f.filename.startswith(str(REPO))]
    f = (ours or frames)[-1]
    where = Path(f.filename)
    where = where.relative_to(REPO) if where.is_relative_to(REPO) else where
    return f"{type(exc).__name__} at {where}:{f.lineno} in {f.name}"


def worker(target_name: str, findings_dir: Path, libfuzzer_args: list[str]) -> None:
    """Fuzz one target until libFuzzer stops (does not return)."""
    import atheris

    with atheris.instrument_imports(include=_INSTRUMENT):
        from fuzz.harness import TARGETS
    target = TARGETS[target_name]
    findings_dir.mkdir(parents=True, exist_ok=True)
    summary_path = findings_dir / "findings.json"
    seen: dict[str, dict[str, Any]] = (
        json.loads(summary_path.read_text()) if summary_path.is_file() else {}
    )
    last_flush = [0.0]

    def flush(force: bool) -> None:
        if force or time.monotonic() - last_flush[0] > 2.0:
            summary_path.write_text(json.dumps(seen, indent=1))
            last_flush[0] = time.monotonic()

    def one_input(data: bytes) -> None:
        try:
            target.one_input(data)
        except Exception as exc:  # noqa: BLE001 - the harness only lets findings through
            sig = _signature(exc)
            entry = seen.get(sig)
            if entry is None:
                name = hashlib.sha1(sig.encode()).hexdigest()[:12]
                (findings_dir / f"{name}.bin").write_bytes(data)
                text = "".join(traceback.format_exception(exc))
                (findings_dir / f"{name}.txt").write_text(f"{sig}\n\n{text}")
                seen[sig] = entry = {"count": 0, "input": f"{name}.bin", "message": str(exc)[:300]}
                print(f"fuzz: NEW FINDING {sig}: {str(exc)[:200]}", file=sys.stderr, flush=True)
                entry["count"] += 1
                flush(True)
            else:
                entry["count"] += 1
                flush(False)

    atheris.Setup([sys.argv[0], *libfuzzer_args], one_input)
    (findings_dir / "started").write_text(repr(time.time()))  # imports and instrumentation done
    try:
        atheris.Fuzz()
    finally:
        flush(True)


# --------------------------------------------------------------------------- the runner


def _parse_log(text: str) -> dict[str, Any]:
    first = last = None
    stats: dict[str, int] = {}
    for line in text.splitlines():
        m = _STATUS.match(line)
        if m:
            row = {"execs": int(m[1]), "cov": int(m[3]), "ft": int(m[4]), "corpus": int(m[5])}
            if first is None and m[2] == "INITED":
                first = row
            last = row
        s = _STAT.match(line)
        if s:
            stats[s[1]] = int(s[2])
    return {"inited": first, "last": last, "stats": stats}


def _run_target(name: str, seconds: float, work: Path, timeout_s: int, max_len: int) -> dict:
    corpus = work / "corpus" / name
    findings = work / "findings" / name
    corpus.mkdir(parents=True, exist_ok=True)
    findings.mkdir(parents=True, exist_ok=True)
    (findings / "findings.json").unlink(missing_ok=True)
    path = os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])
    env = dict(os.environ, PYTHONPATH=path)
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    env.setdefault("OMP_NUM_THREADS", "1")
    execs = 0
    new_units = 0
    inited = last = None
    stops: list[dict[str, Any]] = []
    log_path = work / f"{name}.log"
    log_path.write_text("")
    started = findings / "started"
    fuzzed = 0.0  # seconds spent fuzzing (a worker's start-up, ~10 s of instrumentation, aside)
    while (left := seconds - fuzzed) > 1.0:
        started.unlink(missing_ok=True)
        cmd = [
            sys.executable,
            "-m",
            "fuzz",
            "worker",
            "--findings",
            str(findings),
            name,
            "--",
            str(corpus),
            str(REPO / "fuzz" / "corpus" / name),
            f"-max_total_time={int(left)}",
            f"-timeout={timeout_s}",
            f"-max_len={max_len}",
            "-rss_limit_mb=2048",
            f"-artifact_prefix={findings}/",
            "-print_final_stats=1",
        ]
        if name in _YAML_TARGETS:
            cmd.append(f"-dict={REPO / 'fuzz' / 'yaml.dict'}")
        proc = subprocess.run(
            cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            errors="replace",
        )
        elapsed = time.time() - float(started.read_text()) if started.is_file() else 0.0
        fuzzed += elapsed
        with log_path.open("a") as f:
            f.write(proc.stdout)
        parsed = _parse_log(proc.stdout)
        stats = parsed["stats"]
        run_execs = stats.get("number_of_executed_units") or (parsed["last"] or {}).get("execs", 0)
        execs += run_execs
        new_units += stats.get("new_units_added", 0)
        inited = inited or parsed["inited"]
        last = parsed["last"] or last
        if proc.returncode != 0:
            kind = next(
                (k for k in ("timeout", "crash", "oom", "leak") if f"{k}-" in proc.stdout), "exit"
            )
            artifact = re.findall(r"Test unit written to (\S+)", proc.stdout)
            stops.append(
                {
                    "kind": kind,
                    "returncode": proc.returncode,
                    "artifact": artifact[-1] if artifact else None,
                    "after_s": round(fuzzed, 1),
                }
            )
            if not elapsed:  # the worker could not even start: do not loop
                print(proc.stdout[-3000:], file=sys.stderr)
                break
    summary_path = findings / "findings.json"
    found = json.loads(summary_path.read_text()) if summary_path.is_file() else {}
    cov0 = (inited or {}).get("cov", 0)
    cov1 = (last or {}).get("cov", cov0)
    return {
        "target": name,
        "seconds": round(fuzzed, 1),
        "executions": execs,
        "exec_per_s": round(execs / fuzzed) if fuzzed > 0 else 0,
        "seed_coverage": cov0,
        "final_coverage": cov1,
        "new_coverage": cov1 - cov0,
        "seed_features": (inited or {}).get("ft", 0),
        "final_features": (last or {}).get("ft", 0),
        "new_units": new_units,
        "findings": found,
        "stops": stops,
        "log": str(log_path),
    }


def _print_row(r: dict[str, Any]) -> None:
    n_found = len(r["findings"]) + len(r["stops"])
    print(
        f"{r['target']:<17} {r['executions']:>10,} {r['exec_per_s']:>8,} "
        f"{r['seed_coverage']:>6} -> {r['final_coverage']:<6} (+{r['new_coverage']:<4}) "
        f"{r['new_units']:>6} {n_found:>9}",
        flush=True,
    )
    for sig, entry in r["findings"].items():
        print(f"    finding x{entry['count']}: {sig}: {entry['message'][:160]}")
        print(f"      input: {Path(r['log']).parent / 'findings' / r['target'] / entry['input']}")
    for stop in r["stops"]:
        print(f"    {stop['kind']} (worker exit {stop['returncode']}): {stop['artifact']}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m fuzz", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="fuzz the targets one after the other")
    run.add_argument("--target", default="all", help=f"all or one of: {', '.join(TARGET_NAMES)}")
    run.add_argument("--seconds", type=float, default=60.0, help="per target (default 60)")
    run.add_argument("--work", type=Path, default=REPO / "fuzz" / "work", help="corpus, findings")
    run.add_argument("--timeout", type=int, default=10, help="s one input may take (a hang)")
    run.add_argument("--max-len", type=int, default=4096, help="longest input, bytes")
    sub.add_parser("seeds", help="rewrite the committed seed corpus fuzz/corpus/")
    w = sub.add_parser("worker", help="(internal) one target under atheris")
    w.add_argument("target", choices=TARGET_NAMES)
    w.add_argument("--findings", type=Path, required=True)
    w.add_argument("libfuzzer", nargs=argparse.REMAINDER)
    args = p.parse_args(argv)

    if args.command == "worker":
        rest = args.libfuzzer[1:] if args.libfuzzer[:1] == ["--"] else args.libfuzzer
        worker(args.target, args.findings, rest)
        return 0
    if args.command == "seeds":
        from fuzz.seeds import write_corpus, write_yaml_dict

        for target, n in write_corpus().items():
            print(f"fuzz/corpus/{target}: {n} files")
        print(f"fuzz/yaml.dict: {write_yaml_dict()} entries")
        return 0
    names = TARGET_NAMES if args.target == "all" else (args.target,)
    if any(n not in TARGET_NAMES for n in names):
        p.error(f"--target: expected all or one of {', '.join(TARGET_NAMES)}, got {args.target}")
    try:
        import atheris  # noqa: F401
    except ImportError:
        p.error("atheris is not installed: pip install -e '.[fuzz]' (or pip install atheris)")
    args.work.mkdir(parents=True, exist_ok=True)
    print(
        f"{'target':<17} {'executions':>10} {'exec/s':>8} {'coverage seeds -> end (new)':<27} "
        f"{'+units':>6} {'findings':>9}",
        flush=True,
    )
    results = []
    for name in names:
        r = _run_target(name, args.seconds, args.work, args.timeout, args.max_len)
        _print_row(r)
        results.append(r)
    (args.work / "summary.json").write_text(json.dumps(results, indent=1))
    total = sum(len(r["findings"]) + len(r["stops"]) for r in results)
    print(f"findings: {total} (details: {args.work / 'summary.json'})")
    return 1 if total else 0
