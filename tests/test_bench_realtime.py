"""``shoal bench realtime``: its dense scenarios, its summary and table, its CLI entry (the runs
themselves are real time with robot processes: see the README's "Real time" section)."""

from __future__ import annotations

import math

from coordinator.bench.realtime import (AGE_LABELS, DEFAULT_SCENARIOS, dense_scenario, format_table, plot,
                                        robot_counters, scenario_by_name, summarise)
from coordinator.cli import build_parser


def test_dense_scenarios_are_seeded_close_together_and_far_from_their_target():
    for n in (25, 50):
        a, b = dense_scenario(n, 1), dense_scenario(n, 1)
        assert a.to_toml() == b.to_toml() and len(a.robots) == n
        assert dense_scenario(n, 2).robots != a.robots
        xs, ys = [p[0] for p in a.robots], [p[1] for p in a.robots]
        assert (max(xs) - min(xs)) * (max(ys) - min(ys)) <= 14 * n  # about 13 m^2 per robot
        assert min(math.dist(p, q) for i, p in enumerate(a.robots) for q in a.robots[i + 1:]) >= 1.0
        t = a.targets[0]
        assert min(math.dist((t.x_m, t.y_m), p) for p in a.robots) > 3.0
    assert scenario_by_name("dense25-s3").to_toml() == dense_scenario(25, 3).to_toml()
    assert scenario_by_name("paper-4.2").name == "paper-4.2"
    assert {"paper-4.1", "paper-4.2", "paper-4.3", "dense25-s1", "dense50-s1"} <= set(DEFAULT_SCENARIOS)


def _row(ok=True, mission=11.0, late=0.05):
    return {"success": ok, "all_foraged": ok, "mission_time_s": mission if ok else None,
            "robot_collisions": 0 if ok else 2, "obstacle_collisions": 0, "min_separation_m": 0.6 if ok else 0.3,
            "violation_count": 0 if ok else 1, "late_tick_fraction": late, "late_command_fraction": late / 5,
            "beacon_age": {"0": 30, "1": 60, "2": 10, "3-4": 0, "5+": 0, "newer": 0},
            "held_fraction": 0.02, "capped_fraction": 0.01}


def test_summary_and_table(tmp_path):
    lock = {"mission_time_s": 10.0}
    runs = [_row(), _row(mission=12.0, late=0.1), _row(ok=False)]
    s = summarise(lock, runs)
    assert (s["runs"], s["successes"], s["robot_collisions"], s["violations"]) == (3, 2, 2, 1)
    assert s["mission_ratio_mean"] == 1.15 and s["mission_ratio_max"] == 1.2
    assert s["beacon_age"]["1"] == 180 and abs(sum(s["beacon_age_fraction"].values()) - 1) < 1e-12
    result = {"config": {"runs": 3, "hog": True},
              "scenarios": {"paper-4.2": {"robots": 9, "lockstep": lock, "runs": runs, "summary": s}}}
    table = format_table(result)
    assert "with a CPU hog" in table and "| paper-4.2 | 9 | 2/3 | 2 / 0 |" in table
    plot(result, tmp_path / "realtime.png")
    assert (tmp_path / "realtime.png").stat().st_size > 10_000


def test_robot_counters_sum_the_nodes_real_time_counters():
    reports = {0: {"ticks": 10, "age_used_0": 5, "age_used_1": 4, "decisions_held": 1, "decisions_capped": 2},
               1: {"ticks": 10, "age_used_1": 9, "age_used_negative": 1, "ticks_skipped": 3}}
    c = robot_counters(reports)
    assert c["beacon_age"] == dict(zip(AGE_LABELS, (1, 5, 13, 0, 0, 0)))
    assert (c["held_fraction"], c["capped_fraction"], c["skipped_ticks"]) == (0.05, 0.1, 3)


def test_cli_knows_the_bench():
    args = build_parser().parse_args(["bench", "realtime", "--runs", "10", "--hog", "--scenarios", "paper-4.2"])
    assert (args.bench, args.runs, args.hog, args.scenarios) == ("realtime", 10, True, "paper-4.2")
