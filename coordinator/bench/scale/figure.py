"""``scale.png`` of ``shoal bench scale``: the scaling study against N on log-log axes.

Six panels, one line per (clock, delivery, security) series of the rows: ticks per wall second
(with the 10 Hz line), CPU per robot tick (everything: robot processes, router/N, simworld/N,
from the breakdown), bytes in and out per robot tick, pose delivery latency p50/p99 (publish to
the receiving process's callback) beside the beacon's age when used, peak RSS and PSS per robot
process, and launch to tick 0.
"""

from __future__ import annotations

from pathlib import Path

from coordinator.bench.harness import pyplot
from coordinator.bench.scale.summary import steady_or_run


def series_label(r: dict) -> str:
    parts = [r.get("clock", "lockstep"), r.get("delivery", "cells")]
    if r.get("security", "usrpwd") != "usrpwd":
        parts.append(r["security"])
    return " ".join(parts)


def _series(rows: list[dict]) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    for r in rows:
        out.setdefault(series_label(r), []).append(r)
    return {k: sorted(v, key=lambda r: r["robots"]) for k, v in out.items()}


def _value(r: dict, key: str):
    if key.startswith("breakdown."):
        v = (r.get("breakdown") or {}).get("ms", {}).get(key.split(".", 1)[1])
    else:
        v = steady_or_run(r, key)[0]
    return v if isinstance(v, (int, float)) and v > 0 else None


def plot_study(rows: list[dict], path: Path) -> None:
    plt = pyplot()
    fig, axes = plt.subplots(2, 3, figsize=(15, 8.5))
    panels = [
        ("ticks per wall second", [("ticks_per_s", "", "o-")]),
        ("CPU per robot tick, ms (all processes)", [("breakdown.total", "", "o-"), ("breakdown.zenoh", " zenoh", "x:")]),
        ("bytes per robot tick (steady)", [("steady_bytes_in_per_robot_tick", " in", "o-"),
                                           ("steady_bytes_out_per_robot_tick", " out", "s--")]),
        ("pose latency, ms", [("steady_pose_delivery_p50_ms", " delivery p50", "o-"),
                              ("steady_pose_delivery_p99_ms", " delivery p99", "s--"),
                              ("steady_beacon_age_p50_ms", " age at use p50", "^:")]),
        ("memory per robot process, MiB", [("robot_rss_mb", " RSS", "o-"), ("robot_pss_mb", " PSS", "s--")]),
        ("launch to tick 0, s", [("launch_to_first_tick_s", "", "o-")]),
    ]
    series = _series(rows)
    for ax, (title, lines) in zip(axes.flat, panels):
        for ci, (name, rs) in enumerate(series.items()):
            for key, suffix, style in lines:
                pts = [(r["robots"], _value(r, key)) for r in rs]
                pts = [(n, v) for n, v in pts if v is not None]
                if pts:
                    ax.plot(*zip(*pts), style, color=f"C{ci}", label=name + suffix, ms=4)
        if title.startswith("ticks"):
            ax.axhline(10, color="k", ls=":", lw=1, label="10 Hz")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("robots N")
        ax.set_title(title, fontsize=10)
        ax.grid(True, which="both", alpha=0.25)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=6)
    fig.suptitle("shoal bench scale: one process per robot on a 2-core machine", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
