"""Per-cell figures of a sweep's episodes.csv: TFDE's final family (Wilson 95 % intervals; row
none: the share ending with a field) and the paired cost gains T/K, TFDE/T, TFDE+D/T in % with
their 95 % paired bootstrap intervals over the initial states: the sweep's own
:func:`simbridge.experiments.metrics.true_family_share` and
:func:`simbridge.experiments.intervals.paired_comparison`, per plant variant and cell, on one
line per model (``tables.md`` has them too, spread over several tables).

Run: ``python benchmarks/sweep_cells.py RUN/episodes.csv [...]``.
"""

import os
import sys
from pathlib import Path

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from simbridge.experiments import intervals, metrics  # noqa: E402
from simbridge.experiments.tasks import read_rows  # noqa: E402

GAINS = (("T", "K"), ("TFDE", "T"), ("TFDE+D", "T"))


def print_cells(path: str) -> None:
    rows = read_rows(Path(path))
    print(path)
    for plant in sorted({r.get("plant") or "" for r in rows}):
        cells = metrics.cells(r for r in rows if (r.get("plant") or "") == plant)
        line = []
        for cell, by_model in cells.items():
            fde = by_model.get("TFDE")
            if fde:
                share, (lo, hi) = metrics.true_family_share(fde)
                hits = round(share * len(fde))
                line.append(f"{cell[2][:5]} {hits}/{len(fde)}={share:.2f}[{lo:.2f},{hi:.2f}]")
        print(f"  {plant or '-'} TFDE:", "  ".join(line))
        for first, second in GAINS:
            out = []
            for cell, by_model in cells.items():
                a, b = by_model.get(first), by_model.get(second)
                if not (a and b):
                    continue
                c = intervals.paired_comparison(a, b, first=first, second=second)
                lo, hi = c["gain_ci"]
                nr = c["not_reached"][first]
                out.append(f"{cell[2][:5]} {c['gain']:+.2f}[{lo:+.2f},{hi:+.2f}]"
                           + (f" nr{nr}" if nr else ""))  # fmt: skip
            if out:
                print(f"  {plant or '-'} {first}/{second} gain %:", "  ".join(out))


if __name__ == "__main__":
    for p in sys.argv[1:]:
        print_cells(p)
