"""``shoal bench floor``: the floor under Shoal's lockstep, what zenoh alone costs in its pattern.

For each variant of ``variants`` ("shoal": the floor robot on Shoal's bus adapter and wake-up,
``robot``; "bare": plain zenoh-python, ``bare``), each cell division d of ``divisions`` (cells of
R / d: 5 is Shoal's) and each N of ``robots_list`` in increasing order: N still robots where
``shoal bench scale`` starts N (``plan.floor_plan``), one floor world, a router, lockstep as fast
as it goes for ``seconds`` of wall time after ``warmup_s`` (``measure.run_one``, into
``<out>/<variant>-d<d>/n<N>/``). One progress line per run (and the world's every ~2 s), then the
table and the budgets left at issue #16's targets (``report``).

Writes ``floor.json`` ({"seconds", "warmup_s", "security", "cores", "rows", "table"}; the row
keys are in ``measure``), ``floor.csv`` (``report.flat``) and ``floor.png``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

from coordinator.bench.floor.measure import FloorRunError, run_one
from coordinator.bench.floor.plan import BEACON_BYTES, floor_plan
from coordinator.bench.floor.report import (CORES, LEGEND, budget_ms, flat, format_floor_table, plot_floor,
                                            target_of, write_csv)
from coordinator.bench.harness import BenchOutput, progress

VARIANTS = ("shoal", "bare")


def run_floor(out_dir: Path, robots_list: Sequence[int] = (25, 50, 100, 200), seconds: float = 10.0,
              divisions: Sequence[int] = (5,), variants: Sequence[str] = ("shoal",), security: str = "usrpwd",
              warmup_s: float = 2.0, beacon_bytes: int = BEACON_BYTES) -> dict:
    """Run every (variant, division, N); print and write the results (module doc); returns
    ``floor.json``'s content."""
    out = BenchOutput(out_dir)
    sizes = sorted(set(robots_list))
    rows = []
    progress(f"bench floor: variants {list(variants)}, cell divisions {list(divisions)}, sizes {sizes}, "
             f"{seconds:g} s measured after {warmup_s:g} s of warm-up, security {security}, beacon {beacon_bytes} B")
    for variant in variants:
        for d in divisions:
            for n in sizes:
                plan = floor_plan(n, d, beacon_bytes)
                progress(f"  {variant}, cells R/{d}, N={n}: {plan.per_robot('cell_exprs'):.1f} subscriptions and "
                         f"{plan.per_robot('hears'):.2f} robots in range per robot")
                try:
                    row = run_one(plan, out.path(f"{variant}-d{d}") / f"n{n}", seconds, warmup_s, variant, security,
                                  progress=progress)
                except FloorRunError as exc:
                    progress(f"  {variant}, cells R/{d}, N={n}: FAILED: {exc}")
                    continue
                rows.append(row)
                progress(_line(row))
    table = format_floor_table(rows)
    print(table)
    print(LEGEND)
    for line in _budget_lines(rows):
        print(line)
    result = {"seconds": seconds, "warmup_s": warmup_s, "security": security, "cores": CORES,
              "beacon_bytes": beacon_bytes, "rows": rows, "table": table}
    out.write_json("floor.json", result)
    if rows:
        write_csv(rows, out.path("floor.csv"))
    out.write_figure("floor.png", lambda path: plot_floor(rows, path))
    print(f"wrote {out.path('floor.json')}, floor.csv, floor.png")
    return result


def _line(row: dict) -> str:
    f = flat(row)
    return (f"  -> {row['ticks']} ticks in {row['window_s']:.1f} s: {row['ticks_per_s']:.2f} ticks/s, "
            f"{f['ms_total']} ms CPU per robot tick (main {f['ms_main']}, zenoh {f['ms_zenoh']}, "
            f"router/N {f['ms_router']}, world/N {f['ms_world']}), {f['samples_in_per_robot_tick']} samples in "
            f"and {f['wakeups_per_robot_tick']:.2f} wake-ups per robot tick, load {row['loadavg_before'][0]} -> "
            f"{row['loadavg_after'][0]}" + ("" if row["complete"] else
                                            f", INCOMPLETE {row['mismatches']} {row['problems'][:3]}"))


def _budget_lines(rows: list[dict]) -> list[str]:
    """Issue #16's targets against each row of their N (``report`` module doc)."""
    out = []
    for r in rows:
        f = target_of(r["robots"])
        total = r.get("ms", {}).get("total")
        if f is None or total is None:
            continue
        avail = budget_ms(r["robots"], f)
        out.append(f"target N={r['robots']} at {f:g} ticks/s [{r['variant']}, R/{r['divisions']}]: the floor runs "
                   f"{r['ticks_per_s']:.2f} ticks/s ({'reached' if r['ticks_per_s'] >= f else 'NOT reached'}); "
                   f"{total:.3f} of {avail:.3f} ms per robot tick, {avail - total:.3f} ms left for Shoal's Python")
    return out
