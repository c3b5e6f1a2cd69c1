"""The scale and re-election benches end to end, small (real processes and a zenoh router)."""

from __future__ import annotations

import json

import pytest

from agent.core.gossip import quiet_payload_bound_bytes
from coordinator.bench.reelect import nearest_rank, run_reelect
from coordinator.bench.scale.bench import broken, run_scale
from coordinator.bench.scale.breakdown import (ThreadSnapshots, breakdown_fields, format_breakdown,
                                               format_robot_threads, thread_kind)
from coordinator.bench.scale.profile_text import summarise_stacks
from coordinator.bench.scale.scenario import scale_scenario
from coordinator.bench.scale.table import format_table
from coordinator.bench.scale.timeline import tick_timeline

ROW_KEYS = {"robots", "ticks", "ticks_per_s", "late_tick_fraction", "robot_cpu_pct_mean", "robot_cpu_pct_max",
            "robot_rss_mb", "router_cpu_pct", "simworld_cpu_pct", "msgs_out_per_robot_tick",
            "bytes_out_per_robot_tick", "msgs_in_per_robot_tick", "bytes_in_per_robot_tick",
            "pose_latency_p50_ms", "pose_latency_p99_ms", "pose_received_per_robot_tick",
            "in_range_per_robot_tick", "gossip_bytes_per_robot_tick", "steady_bytes_out_per_robot_tick"}


def test_scale_scenario_shape():
    sc = scale_scenario(30, 5.0)
    assert (sc.width_m, sc.height_m) == (200, 200)
    assert len(sc.robots) == 30 and sc.max_ticks == 50
    assert sc.physics().comm_radius_m == 25.0
    # every target is far from every robot: nobody forages within a short run
    for t in sc.targets:
        assert min(((x - t.x_m) ** 2 + (y - t.y_m) ** 2) ** 0.5 for x, y in sc.robots) > 20


def test_helpers():
    assert nearest_rank([3.0, 1.0, 2.0], 0.5) == 2.0
    assert nearest_rank([1.0, 2.0, 3.0], 0.99) == 3.0
    assert nearest_rank([], 0.5) is None
    lines = summarise_stacks([(["main (process.py:1)", "step (process.py:2)"], 3), (["main (process.py:1)"], 1)])
    assert any("75.0 %" in line and "step (process.py:2)" in line for line in lines)
    assert tick_timeline([], 0) is None
    assert "tick/s" in format_table([{"robots": 4, "ticks": 10, "ticks_per_s": 5.0}])


@pytest.mark.slow
def test_run_scale_small(tmp_path):
    out = tmp_path / "scale"
    result = run_scale(out, [4, 8], seconds=3.0)
    data = json.loads((out / "scale.json").read_text())
    assert [r["robots"] for r in data["rows"]] == [4, 8]
    for row in data["rows"]:
        assert ROW_KEYS <= row.keys(), ROW_KEYS - row.keys()
        assert row["error"] is None
        assert row["ticks"] >= 15
        assert row["ticks_per_s"] > 0
        assert row["robot_cpu_pct_mean"] is not None and row["robot_cpu_pct_mean"] > 0
        assert row["robot_rss_mb"] > 5
        assert row["msgs_out_per_robot_tick"] >= 2  # a beacon and a command per tick, at least
        quiet = row["steady_gossip_quiet_bytes_per_beacon"]
        assert quiet is None or 0 < quiet <= quiet_payload_bound_bytes(4)
    assert (out / "scale.png").stat().st_size > 0
    assert (out / "profile.txt").read_text().startswith("Profile of the scale bench")
    assert result["rows"][0]["robots"] == 4


def test_breakdown_splits_a_robot_tick_by_thread_and_phase():
    assert [thread_kind(t) for t in ("python", "rx-0", "tx-1", "net-0", "app-2", "acc-0", "parent-watch")] == \
        ["main", "zenoh", "zenoh", "zenoh", "zenoh", "zenoh", "py_threads"]
    snaps = ThreadSnapshots()
    robot = {"python": (1.0, 0.1, 100), "rx-0": (0.2, 0.0, 50), "Thread-2 (pyo3-": (0.0, 0.0, 1)}
    snaps.first = {"tick": 10, "mono": 0.0, "procs": {1: ("robot", robot), 2: ("robot", robot),
                                                       3: ("router", {"rx-0": (1.0, 0.0, 0)}),
                                                       4: ("simworld", {"python": (2.0, 0.0, 0)})}}
    later = {"python": (1.2, 0.12, 120), "rx-0": (0.25, 0.0, 60), "Thread-2 (pyo3-": (0.0, 0.0, 1)}
    snaps.last = {"tick": 20, "mono": 2.0, "procs": {1: ("robot", later), 2: ("robot", later),
                                                      3: ("router", {"rx-0": (1.2, 0.0, 0)}),
                                                      4: ("simworld", {"python": (2.1, 0.0, 0)})}}
    steady = {"cpu_ms_sense": 1.0, "cpu_ms_begin": 2.0, "cpu_ms_intake": 3.0, "cpu_ms_decide": 10.0,
              "cpu_ms_publish": 1.0, "driver_wakeups": 2.5}
    b = breakdown_fields(snaps, steady, 2)
    assert b["ticks"] == 10 and b["robots"] == 2
    ms = b["ms"]  # 20 robot ticks: main 0.4 s, zenoh 0.1 s, router 0.2 s, simworld 0.1 s
    assert (ms["main"], ms["zenoh"], ms["router"], ms["simworld"]) == (20.0, 5.0, 10.0, 5.0)
    assert ms["total"] == 40.0 and ms["main_decide"] == 10.0 and ms["main_other"] == 3.0
    assert b["main_switches_per_tick"] == 2.0 and b["main_runq_ms_per_tick"] == 2.0
    assert b["driver_wakeups_per_tick"] == 2.5
    # by thread name: rx-0 took 0.1 s and was scheduled in 20 times over the 20 robot ticks
    assert b["robot_threads"]["rx-0"] == {"ms": 5.0, "switches": 1.0}
    assert b["robot_threads"]["python"]["ms"] == 20.0
    line = format_robot_threads({"breakdown": b})
    assert line.index("python 20.000 ms") < line.index("rx-0 5.000 ms / 1.0 sw")
    table = format_breakdown([{"robots": 2, "delivery": "broadcast", "security": "tls", "breakdown": b}])
    assert "2 broadcast tls" in table and "40.00" in table
    assert breakdown_fields(ThreadSnapshots(), steady, 2) == {}
    assert broken({"ticks_per_s": 9.0}) and broken({"ticks_per_s": 10.0, "late_tick_fraction": 0.06})
    assert not broken({"ticks_per_s": 9.99, "late_tick_fraction": 0.01, "error": None})


@pytest.mark.slow
def test_run_scale_delivery_and_security_columns(tmp_path):
    """Neighbour-only cells against broadcast, insecure: every robot hears more with broadcast,
    and each row has its CPU breakdown and delivery latency."""
    out = tmp_path / "scale"
    result = run_scale(out, [8], seconds=10.0, profile=False, deliveries=("cells", "broadcast"),
                       securities=("insecure",))
    cells, bcast = result["rows"]
    assert (cells["delivery"], bcast["delivery"]) == ("cells", "broadcast")
    assert cells["security"] == bcast["security"] == "insecure"
    for row in (cells, bcast):
        assert row["error"] is None and row["ticks"] >= 30
        assert row["breakdown"]["ms"]["total"] > 0 and row["breakdown"]["ms"]["main_decide"] > 0
        assert row["steady_pose_delivery_p50_ms"] is not None and row["launcher"] == "warm"
    assert bcast["pose_received_per_robot_tick"] > cells["pose_received_per_robot_tick"]
    assert "broadcast" in result["breakdown"] and (out / "scale.png").stat().st_size > 0


@pytest.mark.slow
def test_run_reelect_one_trial(tmp_path):
    out = tmp_path / "reelect"
    run_reelect(out, trials=1, max_time_s=8.0)
    data = json.loads((out / "reelect.json").read_text())
    assert len(data["rows"]) == 1
    row = data["rows"][0]
    assert row["error"] is None and row["fault_applied"]
    assert {"recovered_after_s", "recovered_after_wall_s", "all_foraged", "violations"} <= row.keys()
    assert {"recovered_after_s", "recovered_after_wall_s", "target_within_1s"} <= data["summary"].keys()
    assert (out / "reelect.png").stat().st_size > 0


def test_a_main_thread_is_main_whatever_the_interpreter_is_called(tmp_path):
    """A robot forked from ``shoal``'s console script runs as ``python3.11`` (its shebang), from
    ``python -m`` as ``python``: the breakdown must count its main thread as the main thread
    either way (it read 0 ms and the main thread's CPU went to "other Python threads")."""
    import os
    import subprocess
    import sys

    from coordinator.bench.scale import proc_stats

    exe = tmp_path / "python3.11"
    os.symlink(sys.executable, exe)
    child = subprocess.Popen([str(exe), "-c", "import threading, time; "
                              "threading.Thread(target=time.sleep, args=(30,), name='t', daemon=True).start(); "
                              "print('up', flush=True); time.sleep(30)"], stdout=subprocess.PIPE)
    try:
        assert child.stdout.readline() == b"up\n"
        names = proc_stats.thread_sched(child.pid)
        assert thread_kind(proc_stats.MAIN_THREAD) == "main" and proc_stats.MAIN_THREAD in names
        assert [thread_kind(n) for n in names].count("main") == 1
    finally:
        child.kill()
        child.wait()
