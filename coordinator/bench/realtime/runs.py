"""One run of the bench (a lockstep reference or a real-time run) and its row of numbers."""

from __future__ import annotations

import shutil
import time
from pathlib import Path

from coordinator.bench.harness import run_case
from coordinator.bench.realtime.watch import Hog, ReportWatch
from coordinator.check.invariants import check_run
from simworld.scenario import Scenario
from wire.ticklog import load_run

AGE_KEYS = ("age_used_negative", "age_used_0", "age_used_1", "age_used_2", "age_used_3_4", "age_used_5_plus")
AGE_LABELS = ("newer", "0", "1", "2", "3-4", "5+")


def violations_of(run_dir: Path) -> list[str]:
    """``shoal check`` of the run: its violations as text (a checker crash is one, not fatal)."""
    try:
        return [str(v) for v in check_run(run_dir)]
    except Exception as exc:  # a crash of the checker is worth seeing, not fatal to the bench
        return [f"check_run raised {type(exc).__name__}: {exc}"]


def late_fractions(run_dir: Path) -> tuple[float, float]:
    """(ticks with a late robot, late robot ticks) as fractions of the ticks that had commands."""
    _header, ticks, _end = load_run(run_dir)
    done = [r for r in ticks if r["cmds"]]
    if not done:
        return 0.0, 0.0
    robot_ticks = sum(len(r["poses"]) for r in done)
    return (sum(1 for r in done if r.get("late")) / len(done),
            sum(len(r.get("late", ())) for r in done) / max(robot_ticks, 1))


def robot_counters(reports: dict[int, dict]) -> dict:
    """The real-time counters of ``agent.node`` summed over the robots."""
    def total(k: str) -> int:
        return sum(int(r.get(k, 0)) for r in reports.values())

    decisions = total("ticks")
    return {"robots_reporting": len(reports), "decisions": decisions,
            "beacon_age": {label: total(k) for label, k in zip(AGE_LABELS, AGE_KEYS)},
            "held_fraction": total("decisions_held") / decisions if decisions else None,
            "capped_fraction": total("decisions_capped") / decisions if decisions else None,
            "skipped_ticks": total("ticks_skipped"),
            "beacon_timeouts": total("beacon_timeouts")}


def run_one(scenario: Scenario, run_dir: Path, clock: str, runtime: str, hog: bool = False) -> dict:
    """One run into ``run_dir`` (emptied first) and its row (see the package doc); a run that
    raised is a row with ``error`` and ``success`` False."""
    if Path(run_dir).exists():  # before the watch starts: it must not read the last run's live.json
        shutil.rmtree(run_dir)
    watch = ReportWatch(run_dir) if runtime == "processes" else None
    hogger = Hog() if hog else None
    started = time.monotonic()
    try:
        run_dir, m, error = run_case(scenario, run_dir, ["bench", "realtime", clock], runtime=runtime,
                                     method="shoal", clock=clock)
    finally:
        if hogger is not None:
            hogger.stop()
        reports = watch.close() if watch is not None else {}
    wall_s = round(time.monotonic() - started, 1)
    if error is not None:
        return {"run_dir": str(run_dir), "clock": clock, "hog": hog, "wall_s": wall_s, "error": error,
                "success": False, "end_reason": None, "all_foraged": False, "mission_time_s": None,
                "robot_collisions": 0, "obstacle_collisions": 0, "min_separation_m": None, "epochs": 0,
                "epochs_by_cause": None, "violation_count": 0, "violations": [], "late_tick_fraction": None,
                "late_command_fraction": None}
    violations = violations_of(run_dir)
    late_ticks, late_cmds = late_fractions(run_dir)
    row = {"run_dir": str(run_dir), "clock": clock, "hog": hog, "wall_s": wall_s, "error": None,
           "end_reason": m["end_reason"], "all_foraged": m["all_foraged"], "mission_time_s": m["mission_time_s"],
           "robot_collisions": m["robot_collisions"], "obstacle_collisions": m["obstacle_collisions"],
           "min_separation_m": m["min_robot_separation_m"], "epochs": len(m["groups"]),
           "epochs_by_cause": m.get("messages", {}).get("gossip_epochs_started_by_cause"),
           "violation_count": len(violations), "violations": violations[:5],
           "late_tick_fraction": late_ticks, "late_command_fraction": late_cmds}
    row["success"] = bool(row["all_foraged"] and row["robot_collisions"] == 0 and row["obstacle_collisions"] == 0
                          and row["violation_count"] == 0)
    if watch is not None:
        row.update(robot_counters(reports))
        row["observer_error"] = watch.error
    return row
