"""``shoal bench chaos``: how does the swarm degrade as the robots' links get lossy and slow?

A grid of real-time processes runs: for each scenario (``paper-4.2`` and ``chaos-25``, 25 robots,
below), packet loss ``--loss`` (default 0, 5, 10, 20, 30 %) times one-way delay ``--delay``
(default 0, 20, 50, 100 ms, jitter half the mean) on every robot's link, both directions, for
the whole run (``loss:all@0+9999=L%`` and ``delay:all@0+9999=D,D/2``: every cell, the 0/0 one
too, runs on the same path, namespaces and relay, so cells differ only in the impairment), and
``--seeds`` seeds (scenario seed + i). With ``--kill-at T`` (default 4 s, negative: none) each run
also kills group 0's pilot at T (``kill:pilot@T``) to time the re-election under those links.

Per run (from ``metrics.json`` and the tick log): ``foraged`` (all targets), ``mission_time_s``,
``collisions`` (obstacle + robot), ``epochs`` (groupings in ``metrics.groups``),
``false_deaths`` (``death`` events with why ``liveliness_lost`` of robots no fault hit: not the
killed pilot, nor a robot inside a pause or cut window plus ``GRACE_S``), ``reelect_s`` (the
kill's ``recovered_after_s``: every surviving member of the dead pilot's group acknowledges a
new pilot, simulated seconds) and its wall twin, ``violations`` (``shoal check``), ``late_commands``
per robot tick, ``pose_latency_p50_ms``, and what the network layer measured
(``drop_fraction``, ``delay_realised_ms``), and the machine's 1-minute load average at the start
and end (``load_avg_start``/``_end``: real-time runs on a shared machine also degrade when it is
busy). A run that does not forage by ``max_time_s`` counts as a failure with no mission time.

Per cell: ``runs``, ``success_rate``, medians of mission time, epochs and re-election, sums of
collisions, false deaths and violations. Writes ``chaos.json`` (cells and every run) and
``chaos.png`` (one row per scenario: success rate, mission time, false deaths, re-election time
over loss x delay). ``--quick``: loss 0/20, delay 0/50, one seed, paper-4.2 only, 12 s runs.

Writes through ``coordinator.bench.harness`` like every bench. Needs root (network faults, see
``coordinator.runtime.netns``).
"""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
import time
from pathlib import Path
from typing import Optional

from coordinator.bench.harness import BenchOutput, progress, pyplot

DEFAULT_LOSS = (0, 5, 10, 20, 30)
DEFAULT_DELAY = (0, 20, 50, 100)
DEFAULT_SCENARIOS = ("paper-4.2", "chaos-25")
QUICK = {"loss": (0, 20), "delay": (0, 50), "seeds": 1, "scenarios": ("paper-4.2",), "max_time_s": 12.0}
FAULT_S = 9999  # the impairment lasts the whole run
GRACE_S = 2.0  # a robot hit by a pause/cut may be dropped up to this long after its window

CHAOS_25 = """
name = "chaos-25"
seed = {seed}
[world]
size_m = [70, 70]
dt_s = 0.1
max_time_s = {max_time_s}
[robots]
count = 25
region = [22, 6, 50, 24]
[[targets]]
position = [10, 48]
[[targets]]
position = [60, 48]
[[obstacles]]
rect = [20, 34, 52, 35]
"""


MAX_TIME_S = {"paper-4.2": 60.0, "chaos-25": 80.0}  # both forage in ~26 / ~36 s without faults


def chaos_scenario(name: str, seed_offset: int, max_time_s: Optional[float]):
    """``paper-4.2`` (seed + offset) or the 25-robot ``chaos-25`` (seed 1 + offset); a run lasts at
    most ``max_time_s`` (default ``MAX_TIME_S``: a little over twice the fault-free mission)."""
    from simworld.scenario import load_scenario, load_scenario_text

    limit = max_time_s if max_time_s is not None else MAX_TIME_S.get(name)
    if name == "chaos-25":
        return load_scenario_text(CHAOS_25.format(seed=1 + seed_offset, max_time_s=float(limit or 80.0)),
                                  "<bench chaos-25>")
    sc = load_scenario(name)
    sc = dataclasses.replace(sc, seed=sc.seed + seed_offset)
    if limit is not None:
        sc = dataclasses.replace(sc, max_time_s=float(limit))
    return sc


def cell_faults(loss: float, delay: float, kill_at: Optional[float]) -> list[str]:
    faults = [f"loss:all@0+{FAULT_S}={loss:g}%", f"delay:all@0+{FAULT_S}={delay:g},{delay / 2:g}"]
    if kill_at is not None and kill_at >= 0:
        faults.append(f"kill:pilot@{kill_at:g}")
    return faults


def nearest_rank(values: list[float], q: float) -> Optional[float]:
    if not values:
        return None
    xs = sorted(values)
    return xs[min(max(math.ceil(q * len(xs)) - 1, 0), len(xs) - 1)]


def false_deaths(ticks: list[dict]) -> list[dict]:
    """Deaths by lost liveliness of robots that no kill, pause or cut explains (module doc)."""
    windows: list[tuple[int, float, float]] = []  # (robot, from s, to s)
    for rec in ticks:
        for ev in rec["ev"]:
            if ev.get("kind") != "fault":
                continue
            kind, at = ev.get("fault_kind"), float(ev.get("at_s", 0.0))
            if kind == "kill":
                windows += [(r, at, math.inf) for r in ev.get("robots", [])]
            elif kind in ("pause", "cut"):
                end = at + float(ev.get("duration_s") or 0.0) + GRACE_S
                windows += [(r, at, end) for r in ev.get("robots", [])]
    out = []
    for rec in ticks:
        for ev in rec["ev"]:
            if ev.get("kind") == "death" and ev.get("why") == "liveliness_lost":
                r, s = ev.get("robot"), float(ev.get("s", rec["s"]))
                if not any(w[0] == r and w[1] - 1e-9 <= s <= w[2] for w in windows):
                    out.append({"robot": r, "s": round(s, 2)})
    return out


def _check(run_dir: Path) -> int:
    """How many ``shoal check`` violations the run has (a damaged log counts as one)."""
    from coordinator.check.invariants import check_run

    return len(check_run(run_dir))


def run_cell(out_dir: Path, scenario: str, loss: float, delay: float, seed_offset: int,
             kill_at: Optional[float], max_time_s: Optional[float]) -> dict:
    from wire.ticklog import load_run
    from coordinator.runtime.run import run_scenario

    sc = chaos_scenario(scenario, seed_offset, max_time_s)
    run_dir = out_dir / f"{scenario}-loss{loss:g}-delay{delay:g}-s{seed_offset}"
    if run_dir.exists():
        shutil.rmtree(run_dir)
    faults = cell_faults(loss, delay, kill_at)
    row: dict = {"scenario": scenario, "loss_pct": loss, "delay_ms": delay, "jitter_ms": delay / 2,
                 "seed": sc.seed, "faults": faults, "run_dir": str(run_dir), "error": None}
    t0 = time.monotonic()
    row["load_avg_start"] = round(os.getloadavg()[0], 2)  # a shared machine: how busy it was
    try:
        run_dir, m = run_scenario(sc, runtime="processes", out=run_dir, faults=faults, clock="realtime",
                                  quiet=True, argv=["bench", "chaos", scenario, str(loss), str(delay)])
    except Exception as exc:
        row.update(error=f"{type(exc).__name__}: {exc}", wall_s=round(time.monotonic() - t0, 1))
        return row
    _h, ticks, _e = load_run(run_dir)
    by_kind = {f["kind"]: f for f in m.get("faults", [])}
    kill, lossf, delayf = by_kind.get("kill", {}), by_kind.get("loss", {}), by_kind.get("delay", {})
    msgs = m.get("messages", {})
    robot_ticks = max(sum(len(r["cmds"]) for r in ticks), 1)
    fd = false_deaths(ticks)
    row.update({
        "wall_s": round(time.monotonic() - t0, 1), "end_reason": m.get("end_reason"),
        "load_avg_end": round(os.getloadavg()[0], 2),
        "foraged": bool(m.get("all_foraged")), "mission_time_s": m.get("mission_time_s"),
        "collisions": int(m.get("obstacle_collisions", 0)) + int(m.get("robot_collisions", 0)),
        "obstacle_collisions": m.get("obstacle_collisions"), "robot_collisions": m.get("robot_collisions"),
        "epochs": len(m.get("groups", [])), "false_deaths": len(fd), "false_death_events": fd[:50],
        "killed": kill.get("robots"), "pilot_hit": kill.get("pilot_hit"),
        "reelect_s": kill.get("recovered_after_s"), "reelect_wall_s": kill.get("recovered_after_wall_s"),
        "violations": _check(run_dir),
        "late_commands_per_robot_tick": round(msgs.get("late_commands", 0) / robot_ticks, 4),
        "pose_latency_p50_ms": msgs.get("pose_latency_p50_ms"),
        "pose_latency_p99_ms": msgs.get("pose_latency_p99_ms"),
        "drop_fraction": (lossf.get("network") or {}).get("drop_fraction"),
        "delay_realised_ms": (delayf.get("network") or {}).get("realised_mean_ms"),
    })
    return row


def summarise(rows: list[dict]) -> list[dict]:
    cells: dict[tuple, list[dict]] = {}
    for r in rows:
        cells.setdefault((r["scenario"], r["loss_pct"], r["delay_ms"]), []).append(r)
    out = []
    for (sc, loss, delay), rs in cells.items():
        ok = [r for r in rs if not r.get("error")]

        def med(key, among=ok):
            return nearest_rank([r[key] for r in among if r.get(key) is not None], 0.5)

        out.append({
            "scenario": sc, "loss_pct": loss, "delay_ms": delay, "runs": len(rs), "errors": len(rs) - len(ok),
            "success_rate": round(sum(r["foraged"] for r in ok) / len(rs), 3) if rs else None,
            "mission_time_s_median": med("mission_time_s", [r for r in ok if r.get("foraged")]),
            "collisions": sum(r["collisions"] for r in ok),
            "epochs_median": med("epochs"),
            "false_deaths": sum(r["false_deaths"] for r in ok),
            "reelect_s_median": med("reelect_s"),
            "reelect_s_max": max((r["reelect_s"] for r in ok if r.get("reelect_s") is not None), default=None),
            "not_reelected": sum(1 for r in ok if r.get("pilot_hit") and r.get("reelect_s") is None),
            "violations": sum(r["violations"] or 0 for r in ok),
            "runs_with_violations": sum(1 for r in ok if r.get("violations")),
            "late_commands_per_robot_tick_median": med("late_commands_per_robot_tick"),
            "pose_latency_p50_ms_median": med("pose_latency_p50_ms"),
            "drop_fraction_median": med("drop_fraction"),
            "delay_realised_ms_median": med("delay_realised_ms"),
            "load_avg_median": med("load_avg_end"),
        })
    out.sort(key=lambda c: (c["scenario"], c["loss_pct"], c["delay_ms"]))
    return out


def plot_chaos(cells: list[dict], path: Path) -> None:
    import numpy as np

    plt = pyplot()
    scenarios = sorted({c["scenario"] for c in cells}, key=lambda s: (s != "paper-4.2", s))
    losses = sorted({c["loss_pct"] for c in cells})
    delays = sorted({c["delay_ms"] for c in cells})
    panels = [("success_rate", "success rate", "RdYlGn", (0, 1)),
              ("mission_time_s_median", "mission time (s, median)", "viridis_r", None),
              ("false_deaths", "false deaths (sum)", "Reds", None),
              ("reelect_s_median", "re-election after kill:pilot (s)", "magma_r", None),
              ("collisions", "collisions (sum)", "Reds", None)]
    fig, axes = plt.subplots(len(scenarios), len(panels), figsize=(3.1 * len(panels), 2.7 * len(scenarios)),
                             squeeze=False)
    for i, sc in enumerate(scenarios):
        by = {(c["loss_pct"], c["delay_ms"]): c for c in cells if c["scenario"] == sc}
        for j, (key, title, cmap, lim) in enumerate(panels):
            ax = axes[i][j]
            grid = np.full((len(losses), len(delays)), np.nan)
            for a, lo in enumerate(losses):
                for b, de in enumerate(delays):
                    v = (by.get((lo, de)) or {}).get(key)
                    if v is not None:
                        grid[a, b] = v
            finite = grid[np.isfinite(grid)]
            vmin, vmax = lim if lim else ((float(finite.min()), float(finite.max()) or 1.0) if finite.size else (0, 1))
            im = ax.imshow(grid, cmap=cmap, vmin=vmin, vmax=vmax if vmax > vmin else vmin + 1, aspect="auto",
                           origin="lower")
            for a in range(len(losses)):
                for b in range(len(delays)):
                    v = grid[a, b]
                    r, g, bl, _ = im.cmap(im.norm(v)) if np.isfinite(v) else (1, 1, 1, 1)
                    ink = "black" if 0.299 * r + 0.587 * g + 0.114 * bl > 0.5 else "white"
                    ax.text(b, a, "-" if not np.isfinite(v) else (f"{v:.2f}" if key == "success_rate" else f"{v:.3g}"),
                            ha="center", va="center", fontsize=7, color=ink)
            ax.set_xticks(range(len(delays)), [f"{d:g}" for d in delays], fontsize=7)
            ax.set_yticks(range(len(losses)), [f"{lo:g}" for lo in losses], fontsize=7)
            if i == len(scenarios) - 1:
                ax.set_xlabel("one-way delay (ms, jitter half)", fontsize=7)
            if j == 0:
                ax.set_ylabel(f"{sc}\nloss (%)", fontsize=8)
            ax.set_title(title, fontsize=8)
    fig.suptitle("shoal bench chaos: real-time runs under loss x delay on every robot's link", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fmt(v, spec: str = "{:.3g}") -> str:
    return "-" if v is None else spec.format(v)


def run_chaos(out_dir: Path, loss=DEFAULT_LOSS, delay=DEFAULT_DELAY, seeds: int = 2,
              scenarios=DEFAULT_SCENARIOS, kill_at: Optional[float] = 4.0, max_time_s: Optional[float] = None,
              quick: bool = False) -> dict:
    """The grid (module doc); returns what ``chaos.json`` holds."""
    if quick:
        loss, delay, seeds, scenarios = QUICK["loss"], QUICK["delay"], QUICK["seeds"], QUICK["scenarios"]
        max_time_s = max_time_s if max_time_s is not None else QUICK["max_time_s"]
    out = BenchOutput(out_dir)
    out_dir = out.dir
    from coordinator.runtime.netns import preflight

    preflight(25)  # fail before the first run, not in every cell
    grid = [(sc, lo, de, s) for sc in scenarios for s in range(seeds) for lo in loss for de in delay]
    progress(f"bench chaos: {len(grid)} runs ({', '.join(scenarios)}; loss {list(loss)} %; delay {list(delay)} ms; "
          f"{seeds} seed(s); kill:pilot@{kill_at if kill_at is not None and kill_at >= 0 else '-'})")
    rows = []
    started = time.monotonic()
    result: dict = {}
    for k, (sc, lo, de, s) in enumerate(grid):
        row = run_cell(out_dir, sc, lo, de, s, kill_at, max_time_s)
        rows.append(row)
        progress(f"  [{k + 1}/{len(grid)}] {sc} loss {lo:g}% delay {de:g}ms seed {row['seed']}: "
              + (f"ERROR {row['error']}" if row.get("error") else
                 f"foraged {row['foraged']} in {_fmt(row['mission_time_s'])} s, collisions {row['collisions']}, "
                 f"epochs {row['epochs']}, false deaths {row['false_deaths']}, re-elect {_fmt(row['reelect_s'])} s, "
                 f"violations {row['violations']}, drop {_fmt(row['drop_fraction'])}, delay "
                 f"{_fmt(row['delay_realised_ms'])} ms") + f" (wall {row.get('wall_s')} s)")
        result = {"loss_pct": list(loss), "delay_ms": list(delay), "seeds": seeds, "scenarios": list(scenarios),
                  "kill_at_s": kill_at, "max_time_s": max_time_s, "complete": k + 1 == len(grid),
                  "wall_s": round(time.monotonic() - started, 1), "cells": summarise(rows), "rows": rows}
        out.write_json("chaos.json", result)  # after every run: partial results survive
        if row.get("end_reason") == "interrupted":  # Ctrl-C stopped that run: stop the grid too
            raise KeyboardInterrupt
    print("cells (success, mission s, collisions, epochs, false deaths, re-elect s, violations):")
    for c in result.get("cells", []):
        print(f"  {c['scenario']:9s} loss {c['loss_pct']:>4g}% delay {c['delay_ms']:>4g}ms: "
              f"{c['success_rate']:.2f}  {_fmt(c['mission_time_s_median'])}  {c['collisions']}  "
              f"{_fmt(c['epochs_median'])}  {c['false_deaths']}  {_fmt(c['reelect_s_median'])}  {c['violations']}")
    out.write_figure("chaos.png", lambda path: plot_chaos(result.get("cells", []), path))
    return result
