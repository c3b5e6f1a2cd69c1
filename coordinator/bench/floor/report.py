"""What ``shoal bench floor`` prints and writes: the table, the budgets, ``floor.csv``, ``floor.png``.

The budget of a target: a lockstep rate of f ticks/s with N robots on C cores leaves at most
C x 1000 / (f N) ms of CPU per robot tick, everything included (robot processes, router / N,
world / N); what the floor does not use of it (``left``) is what Shoal's own Python (brain,
gossip, codec, simworld's physics) may spend. Issue #16's targets: N = 100 at 10 ticks/s
(2.0 ms on 2 cores) and N = 200 at 4 ticks/s (2.5 ms).
"""

from __future__ import annotations

import csv
import os
from pathlib import Path
from typing import Optional

from coordinator.bench.harness import Column, format_table, pyplot

TARGETS = {100: 10.0, 200: 4.0}  # issue #16: robots -> ticks per second
CORES = os.cpu_count() or 1


def budget_ms(n: int, ticks_per_s: float, cores: int = CORES) -> float:
    """CPU per robot tick available at ``ticks_per_s`` with N robots on ``cores`` (module doc)."""
    return cores * 1000.0 / (ticks_per_s * n)


def target_of(n: int) -> Optional[float]:
    return TARGETS.get(n)


def flat(row: dict) -> dict:
    """One row's fields for the table and the CSV (``measure`` row keys, nested ones flattened)."""
    ms, per = row.get("ms", {}), row.get("per_robot_tick", {})
    rx = sum(v["ms"] for k, v in row.get("robot_threads", {}).items() if k.startswith("rx-"))
    rx_sw = sum(v["switches"] for k, v in row.get("robot_threads", {}).items() if k.startswith("rx-"))
    out = {k: row.get(k) for k in ("variant", "divisions", "robots", "security", "cells_per_robot", "hears_per_robot",
                                   "deliveries_per_robot_tick", "ticks", "window_s", "ticks_per_s", "complete")}
    out.update({f"ms_{k}": ms.get(k) for k in ("total", "main", "zenoh", "py_threads", "router", "world")})
    out.update({"ms_rx": round(rx, 3), "rx_switches_per_tick": round(rx_sw, 2),
                "samples_in_per_robot_tick": per.get("samples_in"), "wakeups_per_robot_tick": per.get("wakeups"),
                "main_switches_per_tick": row.get("main_switches_per_tick"),
                "robot_switches_per_tick": row.get("robot_switches_per_tick"),
                "main_runq_ms_per_tick": row.get("main_runq_ms_per_tick")})
    out.update({f"main_{p}_ms": per.get(f"cpu_ms_{p}") for p in ("sense", "beacon", "intake", "cmd")})
    f = target_of(row["robots"]) or 10.0
    out["target_ticks_per_s"] = f
    out["budget_ms"] = round(budget_ms(row["robots"], f), 3)
    out["left_ms"] = round(out["budget_ms"] - ms["total"], 3) if ms.get("total") is not None else None
    out["load1_before"] = float(row["loadavg_before"][0]) if row.get("loadavg_before") else None
    out["load1_after"] = float(row["loadavg_after"][0]) if row.get("loadavg_after") else None
    out["other_cpu_pct"] = row.get("other_cpu_pct")
    return out


_COLUMNS = [Column("variant", "variant", "<7"), Column("divisions", "d", ">2d"), Column("robots", "N", ">4d"),
            Column("cells_per_robot", "subs", ">5.1f"), Column("hears_per_robot", "hear", ">5.1f"),
            Column("ticks_per_s", "ticks/s", ">7.2f"), Column("ms_total", "total", ">6.3f", sep=" | "),
            Column("ms_main", "main", ">6.3f"), Column("ms_zenoh", "zenoh", ">6.3f"), Column("ms_rx", "rx", ">6.3f"),
            Column("ms_py_threads", "pyth", ">5.3f"), Column("ms_router", "rout/N", ">6.3f"),
            Column("ms_world", "wrld/N", ">6.3f"), Column("samples_in_per_robot_tick", "in/t", ">5.2f", sep=" | "),
            Column("wakeups_per_robot_tick", "wk/t", ">5.2f"), Column("main_switches_per_tick", "sw/t", ">5.2f"),
            Column("rx_switches_per_tick", "rxsw/t", ">6.2f"),
            Column("target_ticks_per_s", "@", ">3.0f", sep=" | "), Column("budget_ms", "budget", ">6.3f"),
            Column("left_ms", "left", ">6.3f"), Column("load1_before", "load", ">5.1f", sep=" | "),
            Column("complete", "ok", ">3")]

LEGEND = """ms of CPU per robot tick over the measured window: total = robot process (main thread + zenoh's threads +
other Python threads) + router/N + world/N; rx = zenoh's rx threads (part of zenoh); subs = cell subscriptions per
robot (cells of R/d); hear = robots within R per robot (the beacons a tick waits for); in/t = samples received per
robot tick (Sense + every beacon delivered); wk/t = main-thread wake-ups per tick; sw/t, rxsw/t = times the main
thread / the rx threads were scheduled in per tick; @ = the target rate (issue #16: 10 ticks/s at N <= 100, 4 at
N = 200), budget = 2 cores x 1000 / (@ x N), left = budget - total (for Shoal's own Python); load = 1-min load
average before the run; ok = every tick done with every expected beacon and command delivered."""


def format_floor_table(rows: list[dict]) -> str:
    lines = []
    for r in rows:
        f = flat(r)
        f["complete"] = "yes" if f["complete"] else "NO"
        lines.append(f)
    return format_table(_COLUMNS, lines)


def write_csv(rows: list[dict], path: Path) -> Path:
    flats = [flat(r) for r in rows]
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(flats[0]) if flats else ["variant"])
        w.writeheader()
        w.writerows(flats)
    return path


def plot_floor(rows: list[dict], path: Path) -> None:
    """Ticks per second and CPU per robot tick against N, log-log, a line per (variant, cell
    division), with the 10 ticks/s line and the CPU a robot tick may take at 10 ticks/s."""
    plt = pyplot()
    fig, (ax_rate, ax_cpu) = plt.subplots(1, 2, figsize=(12, 4.8))
    series: dict[tuple[str, int], list[dict]] = {}
    for r in rows:
        series.setdefault((r["variant"], r["divisions"]), []).append(r)
    for ci, ((variant, d), rs) in enumerate(sorted(series.items(), key=lambda kv: (kv[0][0] != "shoal", -kv[0][1]))):
        rs = sorted(rs, key=lambda r: r["robots"])
        style = "o-" if variant == "shoal" else "s--"
        label = f"{variant}, cells R/{d} ({rs[0]['cells_per_robot']:.0f} subs)"
        ax_rate.plot([r["robots"] for r in rs], [r["ticks_per_s"] for r in rs], style, color=f"C{ci}", label=label, ms=4)
        pts = [(r["robots"], r["ms"]["total"]) for r in rs if r.get("ms", {}).get("total")]
        if pts:
            ax_cpu.plot(*zip(*pts), style, color=f"C{ci}", label=label + " total", ms=4)
        pts = [(r["robots"], r["ms"]["zenoh"]) for r in rs if r.get("ms", {}).get("zenoh")]
        if pts:
            ax_cpu.plot(*zip(*pts), ":", color=f"C{ci}", label=label + " zenoh threads", lw=1)
    ns = sorted({r["robots"] for r in rows})
    ax_rate.axhline(10, color="k", ls=":", lw=1, label="10 ticks/s")
    ax_rate.axhline(4, color="0.5", ls=":", lw=1, label="4 ticks/s")
    if ns:
        grid = [ns[0] * (ns[-1] / ns[0]) ** (k / 40) for k in range(41)] if ns[-1] > ns[0] else ns
        ax_cpu.plot(grid, [budget_ms(int(round(n)), 10.0) for n in grid], "k:", lw=1,
                    label=f"available at 10 ticks/s ({CORES} cores)")
        ax_cpu.plot(grid, [budget_ms(int(round(n)), 4.0) for n in grid], ":", color="0.5", lw=1,
                    label="available at 4 ticks/s")
    for ax, title in ((ax_rate, "lockstep ticks per wall second"), (ax_cpu, "CPU per robot tick, ms (all processes)")):
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("robots N")
        ax.set_title(title, fontsize=10)
        ax.grid(True, which="both", alpha=0.25)
        ax.legend(fontsize=6)
    fig.suptitle("shoal bench floor: zenoh with Shoal's lockstep pattern, no brain", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
