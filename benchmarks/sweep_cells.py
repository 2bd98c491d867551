"""Per-cell figures of a sweep's episodes.csv: TFDE's final family (Wilson 95 % intervals; row
none: the share ending with a field) and the paired cost gains T/K, TFDE/T, TFDE+D/T in % with
95 % percentile bootstrap intervals over the initial states (2,000 resamples, seed 0).

Run: ``python benchmarks/sweep_cells.py RUN/episodes.csv [...]``.
"""

import csv
import math
import sys

import numpy as np


def load(p):
    rows = list(csv.DictReader(open(p)))
    d = {}
    for r in rows:
        d[(r.get("plant", ""), r["disturbance"], r["index"], r["model"])] = r
    return d


def wilson(k, n, z=1.96):
    if n == 0:
        return (0, 1)
    p = k / n
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0, c - h), min(1, c + h)


for path in sys.argv[1:]:
    d = load(path)
    plants = sorted({k[0] for k in d})
    dists = ["none", "swirl", "hcurrent", "vcurrent", "constant"]
    models = sorted({k[3] for k in d})
    print(path)
    for pl in plants:
        line = []
        for dist in dists:
            tf = [r for k, r in d.items() if k[0] == pl and k[1] == dist and k[3] == "TFDE"]
            if not tf:
                continue
            det = [r["detected"] or "none" for r in tf]
            ok = sum((x != "none") if dist == "none" else (x == dist) for x in det)
            lo, hi = wilson(ok, len(tf))
            line.append(f"{dist[:5]} {ok}/{len(tf)}={ok / len(tf):.2f}[{lo:.2f},{hi:.2f}]")
        print(f"  {pl or '-'} TFDE:", "  ".join(line))
        for base, m in (("K", "T"), ("T", "TFDE"), ("T", "TFDE+D")):
            if base not in models or m not in models:
                continue
            cells = []
            for dist in dists:
                idx = sorted({k[2] for k in d if k[0] == pl and k[1] == dist})
                pairs = [
                    (float(d[(pl, dist, i, base)]["cost"]), float(d[(pl, dist, i, m)]["cost"]))
                    for i in idx
                    if (pl, dist, i, base) in d and (pl, dist, i, m) in d
                ]
                if not pairs:
                    continue
                b = np.array([p[0] for p in pairs])
                x = np.array([p[1] for p in pairs])
                gain = 100 * (b.sum() - x.sum()) / b.sum()
                rng = np.random.default_rng(0)
                boots = []
                for _ in range(2000):
                    j = rng.integers(0, len(b), len(b))
                    boots.append(100 * (b[j].sum() - x[j].sum()) / b[j].sum())
                lo, hi = np.percentile(boots, [2.5, 97.5])
                nr = sum(
                    1
                    for i in idx
                    if (pl, dist, i, m) in d and d[(pl, dist, i, m)]["reached"] != "true"
                )
                cells.append(
                    f"{dist[:5]} {gain:+.2f}[{lo:+.2f},{hi:+.2f}]" + (f" nr{nr}" if nr else "")
                )
            print(f"  {pl or '-'} {m}/{base} gain %:", "  ".join(cells))
