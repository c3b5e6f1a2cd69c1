"""Hostile or odd input at the runtime edges (robot process, simworld process), over the
in-memory bus: far-future ticks must not take over a run, faults naming unknown robots fail at start."""

from __future__ import annotations

import time

import pytest

from agent.process import RobotProcess
from coordinator.faults import FaultPlan, FaultSpecError
from simworld.process import SimworldProcess
from simworld.scenario import load_scenario
from wire import codec
from wire.memory_bus import MemoryNetwork
from wire.messages import Cmd, Sense


@pytest.fixture
def run_dir(tmp_path):
    (tmp_path / "scenario.toml").write_text(load_scenario("paper-4.2").to_toml())
    return tmp_path


def _sense(tick: int) -> bytes:
    return codec.encode(Sense(0, tick, tick * 0.1, 1.0, 1.0, 0.0, (), (), (), True))


def test_realtime_robot_ignores_a_far_future_sense_among_the_newer_ones(run_dir):
    net = MemoryNetwork(seed=0)
    robot = RobotProcess(0, run_dir, "run1", "", "shoal", "realtime", 0.5, bus=net.endpoint("r0"))
    robot.tick = 4
    key = robot.keys.sense(0)
    robot.sense_inbox.put(key, _sense(5))
    robot.sense_inbox.put(key, _sense(100_005))  # hostile: would make every genuine Sense stale
    robot.sense_inbox.put(key, _sense(6))
    msg = robot._next_sense(0.1)
    assert msg.tick == 6
    assert robot.guard.counts.get("future_tick") == 1
    assert robot.counts["rx_msgs"] == 3  # every message received is counted, drained ones too


def test_realtime_simworld_ignores_a_command_for_a_tick_not_yet_sensed(run_dir):
    net = MemoryNetwork(seed=0)
    sim = SimworldProcess(run_dir, "run1", "", "shoal", "realtime", 3.0, bus=net.endpoint("sim"))
    key = sim.keys.cmd(0)
    sim.cmd_inbox.put(key, codec.encode(Cmd(0, 100_000, 0.0, 1.4, 0, 0, False, -1, -1)))
    for t in range(1, 4):
        sim.cmd_inbox.put(key, codec.encode(Cmd(0, t, 2.0, 0.3, 1, 1, True, 0, 1)))
        cmds, late = sim._realtime_commands(t, time.monotonic() + 0.01)
        assert cmds[0][:2] == (2.0, 0.3) and 0 not in late  # the genuine command of tick t
    assert sim.guard.counts.get("future_tick") == 1


def test_a_fault_naming_a_robot_the_scenario_lacks_fails_at_start():
    with pytest.raises(FaultSpecError, match=r"robot 99 does not exist \(the scenario has robots 0..8\)"):
        FaultPlan.parse(["kill:r99@0.5"], robot_ids=range(9))
    assert FaultPlan.parse(["kill:r8@0.5", "kill:pilot@1"], robot_ids=range(9)).faults[0].target == "r8"


@pytest.mark.parametrize("back_at", [11, 12, 40])
def test_realtime_backlog_never_holds_a_beacon_sent_out_of_range(run_dir, back_at):
    """Zenoh delivers a beacon of robot 5 at tick 3, while simworld has 5 out of my range; when 5
    comes back in range (ticks later), that old beacon must not feed my gossip as backlog."""
    import dataclasses

    import numpy as np

    from agent import beacons as beacon_codec
    from agent.core.gossip import GossipGrouping
    from agent.core.robot import RobotAgent, SensedInput
    from wire.messages import Target

    sc = load_scenario(run_dir / "scenario.toml")
    params = sc.params()
    other = RobotAgent(5, params, (sc.width_m, sc.height_m), sc.dt_s, sc.seed, "shoal",
                       GossipGrouping(5, params, sc.seed, sc.dt_s))
    targets = tuple((g.target_id, g.x_m, g.y_m, True) for g in sc.targets)
    for t in range(4):  # robot 5 alone: its beacon of tick 3 carries its census
        s = SensedInput(t, *sc.robots[5], 0.0, np.zeros((0, 2), np.int64), targets, ())
        b3 = other.beacon(s)
        other.decide(s, [])
    assert b3.gossip

    net = MemoryNetwork(seed=0)
    robot = RobotProcess(0, run_dir, "run1", "", "shoal", "realtime", 0.5, bus=net.endpoint("r0"))
    seen = {}
    decide = robot.agent.decide

    def spy(sensed, heard, backlog, gone):
        seen[sensed.tick] = [(b.sender, b.tick) for b in backlog]
        return decide(sensed, heard, backlog, gone)

    robot.agent.decide = spy
    x, y = sc.robots[0]
    key5 = robot.keys.pose(*robot.grid.cell_of(x, y), 5)
    for t in range(back_at + 1):
        if t == 3:
            robot.pose_inbox.put(key5, beacon_codec.encode(b3))
        if t == back_at:
            robot.pose_inbox.put(key5, beacon_codec.encode(dataclasses.replace(b3, tick=t, gossip=b"")))
        robot.step(Sense(0, t, t * sc.dt_s, x, y, 0.0, (), tuple(Target(*g) for g in targets),
                         (5,) if t == back_at else (), True))
    assert seen[back_at] == []
