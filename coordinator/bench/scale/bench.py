"""``shoal bench scale``: how the processes runtime scales with the number of robots.

For each N of ``robots_list``: the world of ``scenario.scale_scenario`` run by ``measure.run_one``
(robot processes on a zenoh router, watched from the side through ``/proc`` and a passive zenoh
observer) into ``<out>/n<N>/``; one progress line per size, then the table (``table``), its
legend and the targets (``summary``). At the largest N a profile of simworld and a few robots is
taken in the steady window (``py-spy record``, if installed, plus per-thread CPU from /proc),
summarised in ``profile.txt`` (``profile_text``).

Writes ``scale.json`` (``clock, seconds, world_m, comm_radius_m, profiled, rows, targets,
table``; the row keys are in ``row`` and ``measure``), ``scale.png`` and ``profile.txt``.
"""

from __future__ import annotations

from pathlib import Path

from coordinator.bench.harness import BenchOutput, progress
from coordinator.bench.scale.measure import run_one
from coordinator.bench.scale.profile_text import write_profile
from coordinator.bench.scale.scenario import COMM_RADIUS_M, WORLD_M
from coordinator.bench.scale.summary import targets_of
from coordinator.bench.scale.table import LEGEND, format_table, plot_scale


def run_scale(out_dir: Path, robots_list: list[int] = (10, 25, 50, 100), clock: str = "lockstep",
              seconds: float = 10.0, profile: bool = True) -> dict:
    """Run every size; print and write the results (module doc); returns ``scale.json``'s content."""
    out = BenchOutput(out_dir)
    robots_list = list(robots_list)
    rows = []
    profiler = prof_row = None
    progress(f"bench scale: clock {clock}, {seconds:g} s simulated per size, sizes {robots_list}")
    for n in robots_list:
        is_largest = profile and n == max(robots_list)
        row, prof = run_one(n, out.path(f"n{n}"), clock, seconds, out.dir if is_largest else None)
        rows.append(row)
        if is_largest:
            profiler, prof_row = prof, row
        progress(_size_line(row))
    table = format_table(rows)
    print(table)
    print(LEGEND)
    targets = targets_of(rows, clock)
    for k, v in targets.items():
        print(f"target {k}: {'MET' if v['met'] else 'NOT MET'} (measured {v['measured']})")
    result = {"clock": clock, "seconds": seconds, "world_m": WORLD_M, "comm_radius_m": COMM_RADIUS_M,
              "profiled": profile, "rows": rows, "targets": targets, "table": table}
    out.write_json("scale.json", result)
    out.write_figure("scale.png", lambda path: plot_scale(rows, path, clock))
    if profile:
        write_profile(out.path("profile.txt"), profiler, prof_row, clock)
        print(f"profile: {out.path('profile.txt')}")
    return result


def _size_line(row: dict) -> str:
    n = row["robots"]
    return (f"  N={n}: {row['ticks']} ticks, {row['ticks_per_s']} ticks/s, late {row['late_tick_fraction']}, "
            f"robot CPU {row['robot_cpu_pct_mean']} %, deaths {row['deaths']}, end {row['end_reason']}, "
            f"wall {row['wall_s']} s (first tick after {row['launch_to_first_tick_s']} s)"
            + (f", ERROR {row['error']}" if row["error"] else "")
            + (f", mass liveliness loss at tick {row['mass_death_tick']}, {row['ticks_without_robots']} ticks "
               "with no live robot" if row["mass_death_tick"] is not None else "")
            + "".join(f"\n    robot {e['robot']} exited early (tick {e['at_tick']}): {e['log_tail']}"
                      for e in row["robots_exited_early"]))
