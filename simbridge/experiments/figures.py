"""Figures of a sweep (``DIR/figures/*.png``, matplotlib, the optional ``plots`` extra): per
disturbance the field with a TCDE and a TFDE trajectory, like the paper's Figure 2, and the cost
per model as box plots per observation setting."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["DISTURBANCE_NAMES", "write_figures"]

#: Display names of the disturbance families, as the paper's tables print them.
DISTURBANCE_NAMES = {
    "none": "None",
    "swirl": "Swirl",
    "hcurrent": "H. Current",
    "vcurrent": "V. Current",
    "constant": "Constant",
}


def write_figures(
    experiment: Any,
    rows: Sequence[dict[str, Any]],
    figures_dir: Path,
    trajectories: dict[str, dict[str, Any]] | None,
    *,
    label: str = "",
) -> list[Path]:
    """Per disturbance: the field with a TCDE and a TFDE trajectory (Figure 2), and the cost
    per model (box plots per observation setting).  ``label`` (e.g. the plant variant) is
    added to every title.  Returns the files written."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:  # optional extra "plots"
        return []
    from companion.nav.model import Disturbance

    figures_dir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    styles = {
        "TCDE": ("tab:red", "-"),
        "TFDE": ("tab:blue", "--"),
        "T": ("tab:gray", ":"),
        "K": ("black", "-."),
        "TFDE+D": ("tab:green", "-"),
        "TCDE+D": ("tab:orange", "-"),
    }
    for dist, info in (trajectories or {}).items():
        fig, ax = plt.subplots(figsize=(5.2, 5.2))
        results = info["models"]
        first = next(iter(results.values()))
        field: Disturbance = first.scenario.disturbance
        lim = 12.0
        g = np.linspace(-lim, lim, 21)
        xx, yy = np.meshgrid(g, g)
        acc = field.accel(np.column_stack([xx.ravel(), yy.ravel()]))
        if np.any(acc):
            ax.quiver(
                xx,
                yy,
                acc[:, 0].reshape(xx.shape),
                acc[:, 1].reshape(xx.shape),
                color="0.25",
                width=0.003,
            )
        for m, res in results.items():
            color, ls = styles.get(m, (None, "-"))
            st = res.states
            outcome = "reached" if res.reached else ("failed" if res.failed else "timeout")
            ax.plot(
                st[:, 0],
                st[:, 1],
                ls,
                color=color,
                lw=1.6,
                label=f"{m}: {res.steps} steps, cost {res.cost:.0f} ({outcome})",
            )
        s0 = first.scenario.initial_state
        ax.plot(s0[0], s0[1], "o", color="tab:green", ms=8)
        ax.plot(0, 0, "*", color="tab:green", ms=14)
        ax.add_patch(
            plt.Circle((0, 0), experiment.reach_radius_m, fill=False, color="tab:green", lw=0.8)
        )
        params = ", ".join(f"{k}={v:.2f}" for k, v in field.as_dict().items())
        ax.set_title(
            f"{DISTURBANCE_NAMES.get(dist, dist)} ({params})\n{info['setting']}, initial state "
            f"#{info['index']}" + (f", {label}" if label else ""),
            fontsize=9,
        )
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.legend(fontsize=7, loc="lower left")
        fig.tight_layout()
        path = figures_dir / f"trajectories_{dist}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)

    models = [m.value for m in experiment.models]
    settings = [o.label for o in experiment.observations]
    for dist in experiment.disturbances:
        fig, axes = plt.subplots(
            1, len(settings), figsize=(3.2 * len(settings) + 0.6, 3.6), squeeze=False, sharey=True
        )
        for ax, label in zip(axes[0], settings, strict=True):
            obs, state = label.split("/")
            data = [
                [
                    r["cost"]
                    for r in rows
                    if r["disturbance"] == dist
                    and r["obs"] == obs
                    and r["state"] == state
                    and r["model"] == m
                ]
                for m in models
            ]
            if any(data):
                ax.boxplot([d if d else [np.nan] for d in data], showmeans=True)
                ax.set_xticks(range(1, len(models) + 1), models, rotation=45, fontsize=8)
                means = [np.mean(d) if d else np.nan for d in data]
                for i, mu in enumerate(means, start=1):
                    ax.annotate(f"{mu:.0f}", (i, mu), fontsize=6, ha="center", va="bottom")
            ax.set_yscale("log")
            ax.set_title(label, fontsize=9)
        axes[0][0].set_ylabel("total cost (log)")
        name = DISTURBANCE_NAMES.get(dist, dist)
        suffix = f", {label}" if label else ""
        fig.suptitle(f"Cost per model — {name}{suffix} (triangle: mean)", fontsize=10)
        fig.tight_layout()
        path = figures_dir / f"cost_{dist}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written


