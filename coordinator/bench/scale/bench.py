"""``shoal bench scale``: how the processes runtime scales with the number of robots.

For each clock of ``clocks``, each delivery of ``deliveries`` ("cells": a robot subscribes to
the cells of its hearing disc; "broadcast": to every pose), each security mode of
``securities`` (``coordinator.runtime.trust``: insecure, usrpwd + ACL, tls) and each N of
``robots_list`` in increasing order: the world of ``scenario.scale_scenario`` run by
``measure.run_one`` (robot processes on a zenoh router, watched from the side through
``/proc`` and a passive zenoh observer) into ``<out>/<clock>-<delivery>-<security>/n<N>/``. A
real-time series stops after the first N that breaks (``broken``: under 9.5 ticks/s or 5 %
late ticks or an error): larger swarms would only break harder. One progress line per run,
then the table (``table``), the per-robot-tick CPU breakdown (``breakdown``), their legends and
the targets (``summary``). With ``profile``, the lockstep run of 100 robots (else the largest)
of the first delivery and security is also profiled
(``py-spy record``, if installed, on simworld and a few robots, niced, plus per-thread CPU),
summarised in ``profile.txt`` (``profile_text``).

Writes ``scale.json`` (``clocks, seconds, world_m, comm_radius_m, profiled, rows, targets,
table, breakdown``; the row keys are in ``row``, ``measure`` and ``breakdown``), ``scale.png``
(``figure``) and ``profile.txt``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

from coordinator.bench.harness import BenchOutput, progress
from coordinator.bench.scale.breakdown import LEGEND as BREAKDOWN_LEGEND
from coordinator.bench.scale.breakdown import format_breakdown, format_robot_threads
from coordinator.bench.scale.figure import plot_study
from coordinator.bench.scale.measure import run_one
from coordinator.bench.scale.profile_text import write_profile
from coordinator.bench.scale.scenario import COMM_RADIUS_M, WORLD_M
from coordinator.bench.scale.startup import format_startup
from coordinator.bench.scale.summary import targets_of
from coordinator.bench.scale.table import LEGEND, format_table

DELIVERIES = ("cells", "broadcast")
SECURITIES = ("insecure", "usrpwd", "tls")


def broken(row: dict) -> bool:
    """A real-time run that did not hold 10 Hz: under 9.5 ticks/s, >= 5 % late ticks, or an error."""
    return (row.get("error") is not None or (row.get("ticks_per_s") or 0) < 9.5
            or (row.get("late_tick_fraction") or 0) >= 0.05)


def run_scale(out_dir: Path, robots_list: Sequence[int] = (10, 25, 50, 100), clock: str = "lockstep",
              seconds: float = 10.0, profile: bool = True, deliveries: Sequence[str] = ("cells",),
              securities: Sequence[str] = ("usrpwd",), launcher: str = "warm",
              clocks: Sequence[str] = ()) -> dict:
    """Run every series and size; print and write the results (module doc); returns
    ``scale.json``'s content. ``clocks`` (default: ``(clock,)``) may hold both clocks."""
    out = BenchOutput(out_dir)
    clocks = list(clocks) or [clock]
    sizes = sorted(set(robots_list))
    profiled_n = 100 if 100 in sizes else sizes[-1]  # the size the targets are about
    rows = []
    profiler = prof_row = None
    progress(f"bench scale: clocks {clocks}, deliveries {list(deliveries)}, security {list(securities)}, "
             f"launcher {launcher}, {seconds:g} s simulated per size, sizes {sizes}")
    for clk in clocks:
        for delivery in deliveries:
            for security in securities:
                for n in sizes:
                    profiled = (profile and clk == "lockstep" and n == profiled_n and delivery == deliveries[0]
                                and security == securities[0])
                    series = f"{clk}-{delivery}-{security}"
                    row, prof = run_one(n, out.path(series) / f"n{n}", clk, seconds,
                                        out.dir if profiled else None, delivery=delivery, security=security,
                                        launcher=launcher)
                    rows.append(row)
                    if profiled:
                        profiler, prof_row = prof, row
                    progress(_size_line(row))
                    progress(format_robot_threads(row))
                    progress(format_startup(row))
                    if clk == "realtime" and broken(row):
                        progress(f"  {series}: broke at N={n}; larger sizes skipped")
                        break
    table = format_table(rows)
    print(table)
    print(LEGEND)
    breakdown = format_breakdown(rows)
    print(breakdown)
    print(BREAKDOWN_LEGEND)
    targets = {}
    for clk in clocks:
        for delivery in deliveries:
            for security in securities:
                sel = [r for r in rows if (r["clock"], r["delivery"], r["security"]) == (clk, delivery, security)]
                for k, v in targets_of(sel, clk).items():
                    targets[f"{k} [{delivery}, {security}]"] = v
    for k, v in targets.items():
        print(f"target {k}: {'MET' if v['met'] else 'NOT MET'} (measured {v['measured']})")
    result = {"clocks": clocks, "seconds": seconds, "world_m": WORLD_M, "comm_radius_m": COMM_RADIUS_M,
              "launcher": launcher, "profiled": profile, "rows": rows, "targets": targets, "table": table,
              "breakdown": breakdown}
    out.write_json("scale.json", result)
    out.write_figure("scale.png", lambda path: plot_study(rows, path))
    if profile and "lockstep" in clocks:
        write_profile(out.path("profile.txt"), profiler, prof_row, "lockstep")
        print(f"profile: {out.path('profile.txt')}")
    return result


def _size_line(row: dict) -> str:
    n = row["robots"]
    b = (row.get("breakdown") or {}).get("ms", {})
    return (f"  N={n} [{row['clock']}, {row['delivery']}, {row['security']}]: {row['ticks']} ticks, "
            f"{row['ticks_per_s']} ticks/s, late {row['late_tick_fraction']}, robot CPU {row['robot_cpu_pct_mean']} %, "
            f"{b.get('total', '-')} ms CPU per robot tick, deaths {row['deaths']}, end {row['end_reason']}, "
            f"wall {row['wall_s']} s (first tick after {row['launch_to_first_tick_s']} s)"
            + (f", ERROR {row['error']}" if row["error"] else "")
            + (f", mass liveliness loss at tick {row['mass_death_tick']}, {row['ticks_without_robots']} ticks "
               "with no live robot" if row["mass_death_tick"] is not None else "")
            + "".join(f"\n    robot {e['robot']} exited early (tick {e['at_tick']}): {e['log_tail']}"
                      for e in row["robots_exited_early"]))
