"""``realtime.png``: mission time against lockstep's, beacon age at use, late and degraded ticks."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from coordinator.bench.harness import pyplot


def plot(result: dict, path: Path) -> None:
    plt = pyplot()
    names = [n for n, sc in result["scenarios"].items() if sc["summary"]]
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    ax = axes[0]
    for i, name in enumerate(names):
        sc = result["scenarios"][name]
        ratios = [r["mission_ratio"] for r in sc["runs"] if r.get("mission_ratio") is not None]
        ax.scatter([i] * len(ratios), ratios, s=16, alpha=0.7, color="tab:blue")
        fails = [r for r in sc["runs"] if not r["success"]]
        if fails:
            ax.scatter([i] * len(fails), [r.get("mission_ratio") or 1.0 for r in fails], marker="x", color="tab:red")
    ax.axhline(1.0, color="k", lw=0.8)
    ax.axhline(1.1, color="gray", lw=0.8, ls="--")
    ax.set_xticks(range(len(names)), names, rotation=30, ha="right")
    ax.set_ylabel("mission time / lockstep's")
    ax.set_title("mission time (x: a run that failed)")
    ax = axes[1]
    bottom = np.zeros(len(names))
    for label in ("0", "1", "2", "3-4", "5+", "newer"):
        vals = np.array([(result["scenarios"][n]["summary"]["beacon_age_fraction"] or {}).get(label, 0.0)
                         for n in names])
        ax.bar(range(len(names)), vals, bottom=bottom, label=f"age {label}")
        bottom += vals
    ax.set_xticks(range(len(names)), names, rotation=30, ha="right")
    ax.set_ylabel("fraction of beacons used")
    ax.set_title("beacon age at use (ticks)")
    ax.legend(fontsize=7, loc="lower right")
    ax = axes[2]
    late = [100 * (result["scenarios"][n]["summary"]["late_tick_fraction_mean"] or 0.0) for n in names]
    held = [100 * (result["scenarios"][n]["summary"]["held_fraction_mean"] or 0.0) for n in names]
    capped = [100 * (result["scenarios"][n]["summary"]["capped_fraction_mean"] or 0.0) for n in names]
    x = np.arange(len(names))
    ax.bar(x - 0.25, late, 0.25, label="late ticks")
    ax.bar(x, held, 0.25, label="held decisions")
    ax.bar(x + 0.25, capped, 0.25, label="speed-capped decisions")
    for i, n in enumerate(names):
        s = result["scenarios"][n]["summary"]
        bad = s["robot_collisions"] + s["obstacle_collisions"] + s["violations"]
        ax.annotate(f"{bad}", (i, max(late[i], held[i], capped[i]) + 1), ha="center", fontsize=8,
                    color="tab:red" if bad else "tab:green")
    ax.set_xticks(x, names, rotation=30, ha="right")
    ax.set_ylabel("%")
    ax.set_title("late ticks, degraded decisions\n(number: collisions + violations)")
    ax.legend(fontsize=7)
    hog = ", with a CPU hog" if result["config"]["hog"] else ""
    fig.suptitle(f"shoal bench realtime: {result['config']['runs']} real-time runs per scenario{hog}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
