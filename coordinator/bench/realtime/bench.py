"""``run_realtime_bench``: the lockstep references, then the real-time runs round robin."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Callable, Optional

from coordinator.bench.harness import BenchOutput, progress as print_line
from coordinator.bench.realtime.figure import plot
from coordinator.bench.realtime.runs import run_one
from coordinator.bench.realtime.scenarios import DEFAULT_SCENARIOS, scenario_by_name
from coordinator.bench.realtime.summary import format_table, num, pct, summarise


def render(out_dir: Path) -> str:
    """``realtime.md`` and ``realtime.png`` again from ``realtime.json`` (a bench cut short)."""
    out = BenchOutput(out_dir)
    result = json.loads(out.path("realtime.json").read_text())
    table = format_table(result)
    out.write_text("realtime.md", table)
    out.write_figure("realtime.png", lambda path: plot(result, path))
    return table


def run_realtime_bench(out_dir: Path, runs: int = 3, scenarios: Optional[list[str]] = None, hog: bool = False,
                       progress: Callable[[str], None] = print_line) -> dict:
    """The bench (the package doc); writes as it goes, so a bench cut short keeps its runs."""
    out = BenchOutput(out_dir)
    names = list(scenarios or DEFAULT_SCENARIOS)
    result = {"config": {"runs": runs, "hog": hog, "scenarios": names, "cpus": os.cpu_count(),
                         "loadavg_start": list(os.getloadavg())}, "scenarios": {}}

    def write() -> None:
        result["config"]["loadavg_end"] = list(os.getloadavg())
        out.write_json("realtime.json", result)

    scenarios_by_name = {name: scenario_by_name(name) for name in names}
    for name, scenario in scenarios_by_name.items():  # the lockstep references first
        lock = run_one(scenario, out.path(name) / "lockstep", "lockstep", "inproc")
        progress(f"{name}: lockstep {num(lock['mission_time_s'])} s, check {lock['violation_count']} violation(s)"
                 + (f", {lock['error']}" if lock.get("error") else ""))
        result["scenarios"][name] = {"robots": len(scenario.robots), "lockstep": lock, "runs": [], "summary": {}}
        write()
    for i in range(runs):  # round robin: every scenario's first run, then every second one, ...
        for name, scenario in scenarios_by_name.items():
            entry = result["scenarios"][name]
            row = run_one(scenario, out.path(name) / f"rt-{i}", "realtime", "processes", hog)
            entry["runs"].append(row)
            entry["summary"] = summarise(entry["lockstep"], entry["runs"])
            write()
            progress(f"{name} rt-{i}: {'ok' if row['success'] else 'FAIL'} mission {num(row['mission_time_s'])} s, "
                     f"collisions {row['robot_collisions']}/{row['obstacle_collisions']}, "
                     f"violations {row['violation_count']}, late ticks {pct(row['late_tick_fraction'])}, "
                     f"wall {row['wall_s']} s, load {os.getloadavg()[0]:.1f}"
                     + (f", {row['error']}" if row.get("error") else ""))
    write()
    table = format_table(result)
    out.write_text("realtime.md", table)
    out.write_figure("realtime.png", lambda path: plot(result, path))
    progress(table)
    progress(str(out.path("realtime.json")))
    return result
