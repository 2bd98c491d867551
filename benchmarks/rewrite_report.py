"""Rewrite a finished sweep's summary.json and tables.md from its episodes.csv with the current
report code (the episodes are not re-run; the figures are left as they are).

Run: ``python benchmarks/rewrite_report.py EXPERIMENT.yaml DIR``.  The code fingerprint of the
episodes stays the one in ``DIR/sweep.json``; this only changes how they are tabulated.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from simbridge.experiments.report import write_report  # noqa: E402
from simbridge.experiments.spec import load_experiment  # noqa: E402
from simbridge.experiments.tasks import read_rows  # noqa: E402


def main() -> int:
    experiment_file, out = sys.argv[1], Path(sys.argv[2])
    experiment = load_experiment(experiment_file)
    rows = read_rows(out / "episodes.csv")
    old = json.loads((out / "summary.json").read_text())
    figures = old.get("figures") or []
    summary = write_report(
        experiment, rows, out, wall_s=old["wall_s"], runs=old.get("runs", ()), figures=False
    )
    if figures:  # keep the figures' links
        summary["figures"] = figures
        (out / "summary.json").write_text(json.dumps(summary, indent=1), encoding="utf-8")
        from simbridge.experiments.report import render_tables

        (out / "tables.md").write_text(render_tables(summary), encoding="utf-8")
    print(f"rewrote {out / 'summary.json'} and {out / 'tables.md'} from {len(rows)} episodes")
    return 0


if __name__ == "__main__":
    sys.exit(main())
