"""The start-up window (coordinator.runtime.startwindow) and the start-up stamps (wire.startup)
that the scale bench reads back (coordinator.bench.scale.startup)."""

from __future__ import annotations

import json
import threading

from coordinator.bench.scale.startup import startup_timeline
from coordinator.runtime.startwindow import StartWindow
from wire.keys import Keys
from wire.startup import STARTUP_PREFIX, StartupStamps, read_stamps

KEYS = Keys("run1")


def test_the_window_has_room_again_when_a_started_robots_token_comes_up():
    window = StartWindow(KEYS, size=2)
    for rid in (0, 1):
        assert window.wait_room(timeout_s=0.0)
        window.asked(rid)
    assert not window.wait_room(timeout_s=0.0)  # two starting: full
    window.on_liveliness(KEYS.alive_simworld(), True)  # not a robot: no room
    window.on_liveliness(KEYS.alive(1), False)  # a loss is no start
    assert window.starting() == 2
    threading.Timer(0.05, window.on_liveliness, (KEYS.alive(1), True)).start()
    assert window.wait_room(timeout_s=30.0)  # woken by the token, not by the timeout
    assert window.starting() == 1


def test_stamps_are_read_back_from_a_log_the_last_line_winning(tmp_path):
    early, late = StartupStamps(), StartupStamps()
    early.mark("main")
    late.marks, late.cpu_s = {"main": 1.0, "tick0": 2.0}, {"main": 0.1, "tick0": 0.2}
    late.count("config_queries")
    log = tmp_path / "robot-0.log"
    log.write_text("r0 WARNING noise\n" + early.line() + "\n" + late.line() + "\n")
    assert read_stamps(log) == {"main": 1.0, "tick0": 2.0, "cpu_s": {"main": 0.1, "tick0": 0.2},
                                "counts": {"config_queries": 1}}
    assert read_stamps(tmp_path / "absent.log") is None


def test_the_timeline_puts_every_robot_phase_after_launch(tmp_path):
    logs = tmp_path / "logs"
    logs.mkdir()
    for rid, t0 in ((0, 10.0), (1, 11.0)):
        body = {"main": t0, "session": t0 + 0.1, "config": t0 + 0.2, "declared": t0 + 0.5, "tick0": 14.0,
                "cpu_s": {"main": 0.0, "session": 0.006, "config": 0.008, "declared": 0.02, "tick0": 0.03}}
        (logs / f"robot-{rid}.log").write_text(STARTUP_PREFIX + json.dumps(body) + "\n")
    world = {"robots_up": 12.0, "tick0": 14.5, "tokens": {"0": 10.6, "1": 11.7}}
    (logs / "simworld.log").write_text(STARTUP_PREFIX + json.dumps(world) + "\nsimworld ended: max_time\n")
    tl = startup_timeline(tmp_path, launch_s=9.0, first_tick_s=15.0)
    assert tl["robots"] == 2
    assert tl["at_s"]["main"] == [2.0, 2.0] and tl["at_s"]["token_seen"] == [2.7, 2.7]
    assert tl["at_s"]["world_robots_up"] == 3.0 and tl["at_s"]["world_tick0"] == 5.5
    assert tl["at_s"]["first_tick"] == 6.0
    assert tl["phase_s"]["open"] == [0.1, 0.1] and tl["phase_s"]["seen"] == [0.2, 0.2]
    assert tl["phase_cpu_s"]["declare"] == [0.012, 0.012] and tl["phase_cpu_s"]["to_tick0"] == [0.03, 0.03]


def test_an_early_exit_is_told_by_its_logs_last_line_not_by_its_stamps(tmp_path):
    from types import SimpleNamespace

    from coordinator.bench.scale.row import early_exits

    (tmp_path / "logs").mkdir()
    (tmp_path / "logs" / "robot-3.log").write_text("r3: error: config: no config\n" + StartupStamps().line() + "\n")
    gone = SimpleNamespace(robot=3, gone=True, gone_progress=None)
    sampler = SimpleNamespace(by_role=lambda role: [gone] if role == "robot" else [])
    assert early_exits(sampler, tmp_path, last_tick=10) == [
        {"robot": 3, "at_tick": None, "log_tail": "r3: error: config: no config"}]
