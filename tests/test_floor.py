"""``shoal bench floor``: the plan of a floor run, its report, and small runs end to end (real
processes on a real zenoh router, usrpwd with the run's ACL)."""

from __future__ import annotations

import csv
import json

import pytest

from coordinator.bench.floor.bench import run_floor
from coordinator.bench.floor.measure import run_one
from coordinator.bench.floor.plan import (BEACON_BYTES, MARK, STOP, RobotPlan, floor_plan, payload, plan_at,
                                          tick_of)
from coordinator.bench.floor.report import budget_ms, flat, format_floor_table
from coordinator.bench.scale.scenario import scale_scenario
from wire.bus import key_matches
from wire.keys import CellGrid, Keys, parse_pose_key

# six robots in a row 6 m apart, R = 10 m: each hears its one or two neighbours, and the cells of
# R/2 around it also hold a robot beyond R (delivered, not waited for)
LINE = [(10.0 + 6 * i, 10.0) for i in range(6)]


def line_plan(run_id: str = "floor-test"):
    return plan_at(LINE, 10.0, 10.56, 2, run_id)


def test_a_floor_robot_holds_what_a_shoal_robot_at_its_position_holds():
    n = 50
    plan = floor_plan(n, 5)
    sc = scale_scenario(n, 1.0)
    keys, radius = Keys(plan.run_id), sc.physics().comm_radius_m
    assert plan.hear_radius_m == pytest.approx(radius + 4 * sc.physics().V_max_mps * sc.dt_s)
    grid = CellGrid.for_comm_radius(radius)  # Shoal's cells
    for r, (x, y) in zip(plan.robots, sc.robots):
        assert (r.x_m, r.y_m) == (x, y)
        assert r.pose_key == keys.pose(*grid.cell_of(x, y), r.robot)
        assert r.cell_exprs == tuple(keys.cell_subscription(*c) for c in grid.cells_covering(x, y, plan.hear_radius_m))
        hears = {j for j, (u, v) in enumerate(sc.robots) if j != r.robot and (u - x) ** 2 + (v - y) ** 2 <= radius ** 2}
        assert set(r.hears) == hears
        # the router delivers exactly the beacons whose key one of my cell subscriptions matches
        delivered = [o for o in plan.robots if o.robot != r.robot and any(key_matches(e, o.pose_key) for e in r.cell_exprs)]
        assert r.deliveries == len(delivered)
        assert hears <= {o.robot for o in delivered}
        assert (r.sense_key, r.cmd_key, r.alive_key) == (keys.sense(r.robot), keys.cmd(r.robot), keys.alive(r.robot))
    assert 100 < plan.per_robot("cell_exprs") < 110  # keys.py's table: ~100-109 subscriptions at R/5
    assert floor_plan(n, 2).per_robot("cell_exprs") < 25  # coarser cells, fewer subscriptions


def test_plans_and_payloads_round_trip(tmp_path):
    r = line_plan().robots[2]
    assert RobotPlan.read(r.write(tmp_path / "r.json")) == r
    assert parse_pose_key(r.pose_key)[2] == 2
    data = payload(1234, BEACON_BYTES, MARK)
    assert len(data) == BEACON_BYTES and tick_of(data) == (1234, MARK)
    assert tick_of(payload(7, 3, STOP)) == (7, STOP)  # never shorter than its head


def test_the_budget_of_issue_16s_targets():
    assert budget_ms(100, 10.0, cores=2) == pytest.approx(2.0)
    assert budget_ms(200, 4.0, cores=2) == pytest.approx(2.5)


def _row(**over):
    row = {"variant": "shoal", "divisions": 5, "robots": 100, "security": "usrpwd", "cells_per_robot": 103.6,
           "hears_per_robot": 7.76, "deliveries_per_robot_tick": 9.92, "ticks": 50, "window_s": 5.0,
           "ticks_per_s": 10.0, "complete": True,
           "ms": {"main": 0.5, "zenoh": 0.8, "py_threads": 0.0, "router": 0.2, "world": 0.1, "total": 1.6},
           "robot_threads": {"rx-0": {"ms": 0.3, "switches": 5.0}, "rx-1": {"ms": 0.3, "switches": 4.0}},
           "per_robot_tick": {"samples_in": 10.92, "wakeups": 2.0}, "main_switches_per_tick": 3.0,
           "loadavg_before": ["1.5", "1", "1"], "loadavg_after": ["2.0", "1", "1"]}
    row.update(over)
    return row


def test_the_table_and_the_flat_row():
    f = flat(_row())
    assert f["ms_rx"] == pytest.approx(0.6) and f["rx_switches_per_tick"] == pytest.approx(9.0)
    assert f["target_ticks_per_s"] == 10.0 and f["budget_ms"] == pytest.approx(budget_ms(100, 10.0))
    assert f["left_ms"] == pytest.approx(f["budget_ms"] - 1.6)
    assert flat(_row(robots=200))["target_ticks_per_s"] == 4.0
    text = format_floor_table([_row(), _row(complete=False, divisions=2)])
    assert "ticks/s" in text.splitlines()[0] and text.splitlines()[1].endswith("yes")
    assert text.splitlines()[2].endswith("NO")


@pytest.mark.slow
def test_a_small_floor_run_delivers_every_beacon_of_every_tick(tmp_path):
    plan = line_plan()
    n = len(plan.robots)
    row = run_one(plan, tmp_path / "run", seconds=2.0, warmup_s=0.5, progress=lambda line: None)
    assert row["complete"], (row["mismatches"], row["problems"])
    ticks = row["ticks"]
    assert ticks >= 5 and row["ticks_per_s"] == pytest.approx(ticks / row["window_s"], rel=1e-3)
    per = row["per_robot_tick"]
    hears = sum(len(r.hears) for r in plan.robots) / n
    deliveries = sum(r.deliveries for r in plan.robots) / n
    assert deliveries > hears  # some delivered beacons come from beyond R
    assert per["ticks"] == per["senses"] == 1.0
    assert per["beacons_heard"] == pytest.approx(hears)  # every beacon a tick waits for, every tick
    assert per["beacons_in"] == pytest.approx(deliveries)  # every delivery the cells predict, never my own
    assert per["beacons_beyond_range"] == pytest.approx(deliveries - hears)
    assert per["samples_in"] == pytest.approx(1 + deliveries)
    assert per["beacon_timeouts"] == per["beacons_missing"] == per["beacons_other_tick"] == 0
    assert 1.0 <= per["wakeups"] <= 3.0  # one for the Sense, at most one for the last beacon (Wakeup)
    assert row["world"]["cmds_in"] == n * ticks and row["world"]["cmds_late"] == 0
    ms = row["ms"]
    assert ms["main"] > 0 and ms["zenoh"] > 0 and ms["router"] > 0 and ms["world"] > 0
    assert ms["total"] == pytest.approx(sum(ms[k] for k in ("main", "zenoh", "py_threads", "router", "world")), abs=2e-3)
    assert any(k.startswith("rx-") for k in row["robot_threads"])


@pytest.mark.slow
def test_the_bench_writes_its_files_for_both_variants(tmp_path, capsys):
    out = tmp_path / "floor"
    result = run_floor(out, [4], seconds=1.0, divisions=(2,), variants=("shoal", "bare"), warmup_s=0.5)
    assert [(r["variant"], r["robots"]) for r in result["rows"]] == [("shoal", 4), ("bare", 4)]
    assert all(r["complete"] for r in result["rows"]), [(r["mismatches"], r["problems"]) for r in result["rows"]]
    data = json.loads((out / "floor.json").read_text())
    assert len(data["rows"]) == 2 and data["rows"][0]["cells_per_robot"] < 25
    with open(out / "floor.csv") as fh:
        assert [r["variant"] for r in csv.DictReader(fh)] == ["shoal", "bare"]
    assert (out / "floor.png").stat().st_size > 1000
    assert "ticks/s" in capsys.readouterr().out


def test_the_cli_reads_the_floor_options(monkeypatch, tmp_path):
    import coordinator.bench.floor.bench as floor_bench
    from coordinator.cli import main

    seen = {}
    monkeypatch.setattr(floor_bench, "run_floor", lambda out, sizes, **kw: seen.update(out=out, sizes=sizes, **kw) or {})
    assert main(["bench", "floor", "--robots", "25,100", "--cell-divisions", "2,5", "--seconds", "3", "--bare",
                 "--security", "insecure", "--out", str(tmp_path)]) == 0
    assert seen["sizes"] == [25, 100] and seen["divisions"] == [2, 5] and seen["seconds"] == 3.0
    assert seen["variants"] == ["shoal", "bare"] and seen["security"] == "insecure"
    assert seen["beacon_bytes"] == BEACON_BYTES and seen["warmup_s"] == 2.0
    with pytest.raises(SystemExit):
        main(["bench", "floor", "--cell-divisions", "0"])
