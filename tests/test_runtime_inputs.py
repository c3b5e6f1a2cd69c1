"""Hostile or odd input at the runtime edges (the robot node, the simworld node): far-future
ticks must not take over a run, faults naming unknown robots fail at start."""

from __future__ import annotations

import time

import pytest

from agent.node import RobotNode
from conftest import beacon, sense, target
from coordinator.runtime.configs import header_fields, robot_configs
from coordinator.runtime.faults import FaultPlan, FaultSpecError
from simworld.node import SimworldNode
from simworld.scenario import load_scenario
from simworld.session import WorldSession
from wire import codec
from wire.keys import Keys
from wire.messages import Cmd

KEYS = Keys("run1")


def _sense(tick: int) -> bytes:
    return codec.encode(sense(robot=0, tick=tick, xy=(1.0, 1.0)))


def _robot(clock: str = "realtime", robot: int = 0) -> RobotNode:
    return RobotNode(robot_configs(load_scenario("paper-4.2"), "shoal", clock)[robot], KEYS)


def test_realtime_robot_ignores_a_far_future_sense_among_the_newer_ones():
    robot = _robot()
    robot.tick = 4
    key = KEYS.sense(0)
    robot.on_sense(key, _sense(5))
    robot.on_sense(key, _sense(100_005))  # hostile: would make every genuine Sense stale
    robot.on_sense(key, _sense(6))
    assert robot.next_sense().tick == 6
    assert robot.guard.counts.get("future_tick") == 1
    assert robot.counts["rx_msgs"] == 3  # every message received is counted, dropped ones too


def test_a_robot_that_was_away_resynchronises_to_the_world_not_to_a_forger():
    """Paused or cut off for more than the window while the world went on (real time), a robot
    receives only far-ahead Senses: after SENSE_RESYNC_COUNT of them in a row it takes the
    earliest; hostile far-future Senses between genuine ones never add up to that."""
    from agent.node import SENSE_RESYNC_COUNT, SENSE_WINDOW_TICKS

    robot = _robot()
    robot.tick = 52
    key = KEYS.sense(0)
    for k in range(SENSE_RESYNC_COUNT * 3):  # a forger beside the genuine stream: never taken
        robot.on_sense(key, _sense(53 + k) if k % 2 else _sense(10_000 + k))
    while robot.next_sense() is not None:
        pass
    assert robot.tick == 52 and "sense_resyncs" not in robot.counts
    far = 52 + SENSE_WINDOW_TICKS + 60  # back after 11 s: the world is 110 ticks on
    for k in range(SENSE_RESYNC_COUNT - 1):
        robot.on_sense(key, _sense(far + k))
        assert robot.next_sense() is None
    robot.on_sense(key, _sense(far + SENSE_RESYNC_COUNT))
    assert robot.next_sense().tick == far and robot.counts["sense_resyncs"] == 1
    robot.tick = far
    robot.on_liveliness(KEYS.alive_simworld(), True)  # my host was cut off; its link is back
    robot.on_sense(key, _sense(far + SENSE_WINDOW_TICKS + 61))
    assert robot.next_sense().tick == far + SENSE_WINDOW_TICKS + 61 and robot.counts["sense_resyncs"] == 2


def test_lockstep_robot_reads_only_the_beacons_of_the_robots_in_its_range():
    """Lockstep: a beacon on the key of a robot simworld does not have in my range this tick is
    dropped unread (counted, never decoded: garbage on such a key is no rejection); the beacons
    of the robots in range are decoded, validated and decided on as before."""
    robot = _robot("lockstep")
    robot.on_sense(KEYS.sense(0), codec.encode(sense(robot=0, tick=0, xy=(1.0, 1.0), in_range=(0, 1))))
    robot.begin_tick(robot.next_sense())
    near, far = KEYS.pose(0, 0, 1), KEYS.pose(0, 0, 2)
    robot.on_beacon(far, b"not msgpack")  # robot 2 is out of my range: not even parsed
    robot.on_beacon(far, codec.encode(beacon(sender=2, tick=0, xy=(2.0, 1.0))))
    assert robot.counts.get("rx_pose_unwanted", 0) == 2 and robot.guard.rejected == 0
    robot.on_beacon(near, b"not msgpack")  # robot 1 is in range: a malformed beacon is rejected
    assert robot.guard.rejected == 1
    robot.on_beacon(near, codec.encode(beacon(sender=1, tick=0, xy=(2.0, 1.0))))
    assert robot.ready() and robot.counts["rx_pose"] == 4
    robot.decide()
    assert robot.counts["beacons_used"] == 1 and robot.counts["beacon_timeouts"] == 0


def test_realtime_simworld_ignores_a_command_for_a_tick_not_yet_sensed():
    sc = load_scenario("paper-4.2")
    records: list[dict] = []
    sim = SimworldNode(WorldSession(sc, records.append, header_fields(sc, "shoal", "test", "realtime")),
                       KEYS, "realtime")
    key = KEYS.cmd(0)
    sim.begin_tick()
    sim.advance()  # tick 0: a lockstep tick
    sim.on_cmd(key, codec.encode(Cmd(sender=0, tick=100_000, heading_rad=0.0, speed_mps=1.4, epoch=0, group=0,
                                     is_pilot=False, pilot_id=-1, followed_epoch=-1)))
    for t in range(1, 4):
        sim.begin_tick()
        sim.on_cmd(key, codec.encode(Cmd(sender=0, tick=t, heading_rad=2.0, speed_mps=0.3, epoch=1, group=1,
                                         is_pilot=True, pilot_id=0, followed_epoch=1)))
        sim.advance_realtime()
        rec = records[-1]
        assert rec["t"] == t and rec["cmds"][0][:3] == [0, 2.0, 0.3] and 0 not in rec["late"]
    assert sim.guard.counts.get("future_tick") == 1


def test_a_fault_naming_a_robot_the_scenario_lacks_fails_at_start():
    with pytest.raises(FaultSpecError, match=r"robot 99 does not exist \(the scenario has robots 0..8\)"):
        FaultPlan.parse(["kill:r99@0.5"], robot_ids=range(9))
    assert FaultPlan.parse(["kill:r8@0.5", "kill:pilot@1"], robot_ids=range(9)).faults[0].target == "r8"


@pytest.mark.parametrize("back_at", [11, 12, 40])
def test_realtime_backlog_never_holds_a_beacon_sent_out_of_range(back_at):
    """The bus delivers a beacon of robot 5 at tick 3, while simworld has 5 out of my range; when
    5 comes back in range (ticks later), that old beacon must not feed my gossip as backlog."""
    import dataclasses

    sc = load_scenario("paper-4.2")
    other = _robot(robot=5)
    targets = tuple(target(g.target_id, g.x_m, g.y_m) for g in sc.targets)
    for t in range(4):  # robot 5 alone: its beacon of tick 3 carries its census
        s = sense(robot=5, tick=t, xy=sc.robots[5], targets=targets)
        b3 = other.agent.beacon(s)
        other.agent.decide(s, [])
    assert b3.gossip

    robot = _robot()
    seen = {}
    decide = robot.agent.decide

    def spy(sensed, heard, backlog, gone):
        seen[sensed.tick] = [(b.sender, b.tick) for b in backlog]
        return decide(sensed, heard, backlog, gone)

    robot.agent.decide = spy
    x, y = sc.robots[0]
    key5 = KEYS.pose(*robot.grid.cell_of(x, y), 5)
    for t in range(back_at + 1):
        robot.begin_tick(sense(robot=0, tick=t, xy=(x, y), targets=targets, in_range=(5,) if t == back_at else ()))
        if t == 3:
            robot.on_beacon(key5, codec.encode(b3))
        if t == back_at:
            robot.on_beacon(key5, codec.encode(dataclasses.replace(b3, tick=t, gossip=b"")))
        robot.decide()
    assert seen[back_at] == []


def test_a_robot_learns_the_tokens_declared_before_it_started_and_their_loss():
    """simworld's and the earlier robots' tokens exist before a robot subscribes: the robot is told
    of them (liveliness history), so the world counts as present (its waits keep their bound) and
    an earlier robot's lost token is news (``RobotNode.gone``: its beacon is not waited for).
    Without history a pause of such a robot left its neighbours waiting for its beacon, and
    simworld for them, for OUTAGE_CAP_S."""
    from agent.process import RobotDriver
    from wire.memory_bus import MemoryNetwork

    net = MemoryNetwork(0)
    world = net.endpoint("simworld").declare_token(KEYS.alive_simworld())
    early = net.endpoint("r5").declare_token(KEYS.alive(5))
    driver = RobotDriver(_robot("lockstep", robot=0), net.endpoint("r0"))
    driver.take_liveliness()
    assert driver.world_present() and 5 not in driver.node.gone
    early.undeclare()
    driver.take_liveliness()
    assert 5 in driver.node.gone
    world.undeclare()
    driver.take_liveliness()
    assert not driver.world_present()
    driver.close()


def test_a_robot_waiting_for_its_first_sense_is_not_woken_by_the_swarm_coming_up():
    """Before tick 0 the swarm's tokens come up one by one and a waiting robot acts on none of
    them: they wake nobody (``Wakeup.quiet``; N robots would wake each other N^2 / 2 times) and
    are taken when the wait runs out, so the robot still knows them, and their loss is news."""
    import threading

    from agent.process import RobotDriver
    from wire.memory_bus import MemoryNetwork

    net = MemoryNetwork(0)
    net.endpoint("simworld").declare_token(KEYS.alive_simworld())  # the world is there: waits keep their bound
    driver = RobotDriver(_robot("lockstep", robot=0), net.endpoint("r0"))
    swarm = net.endpoint("swarm")
    tokens = []

    def come_up() -> None:
        time.sleep(0.1)  # while the robot waits for its first Sense
        tokens.extend(swarm.declare_token(KEYS.alive(r)) for r in range(1, 31))

    threading.Thread(target=come_up).start()
    assert driver.run(beacon_wait_s=4.5, start_timeout_s=0.6) == "no_sense"
    assert driver.wakeup.wakeups == 0 and driver.wakeup.timeouts >= 1
    assert len(tokens) == 30
    tokens[4].undeclare()  # robot 5's token: news, it was taken
    time.sleep(driver.liveliness.settle_s)
    driver.take_liveliness()
    assert driver.node.gone == {5}
    driver.close()


def test_cell_subscriptions_follow_the_hearing_disc_and_are_touched_only_when_it_changes_cells():
    """The driver holds exactly the subscriptions of the cells covering the robot's hearing disc,
    moved as it moves; a tick that keeps the robot's cells asks the bus for nothing (each
    ``SubscriptionSet.update`` over ~100 expressions, and building them, costs every tick)."""
    from agent.process import RobotDriver
    from wire.memory_bus import MemoryNetwork

    net = MemoryNetwork(0)
    driver = RobotDriver(_robot("lockstep", robot=0), net.endpoint("r0"))
    node, calls = driver.node, []
    update = driver.pose_subs.update
    driver.pose_subs.update = lambda exprs: calls.append(tuple(exprs)) or update(exprs)
    held = driver.pose_subs.exprs
    for tick, x in enumerate([1.0, 1.01, 1.02, 9.0, 9.01, 30.0]):
        driver.begin(sense(robot=0, tick=tick, xy=(x, 1.0)))
        want = frozenset(KEYS.cell_subscription(cx, cy)
                         for cx, cy in node.grid.cells_covering(x, 1.0, node.hear_radius_m))
        assert driver.pose_subs.exprs == want
        if want == held:
            assert not calls, f"tick {tick}: cells unchanged, subscriptions updated"
        calls.clear()
        held = want
    driver.close()


def test_lockstep_times_only_the_first_copy_of_a_beacon_of_this_tick():
    """A resend carries the stamp of its first send: timing a duplicate, or a beacon of a tick
    gone by, would count the resend's wait as delivery latency (at 200 robots, p50 0.6 s)."""
    robot = _robot("lockstep")
    robot.on_sense(KEYS.sense(0), codec.encode(sense(robot=0, tick=1, xy=(1.0, 1.0), in_range=(1,))))
    robot.begin_tick(robot.next_sense())
    key = KEYS.pose(0, 0, 1)
    sent = 1_000_000
    old = codec.encode(beacon(sender=1, tick=0, xy=(2.0, 1.0), sent_ns=sent))
    now = codec.encode(beacon(sender=1, tick=1, xy=(2.0, 1.0), sent_ns=sent + 100_000_000))
    robot.on_beacon(key, old, now_ns=sent + 600_000_000, arrived_ns=sent + 600_000_000)  # last tick's, resent
    robot.on_beacon(key, now, now_ns=sent + 101_000_000, arrived_ns=sent + 100_500_000)
    robot.on_beacon(key, now, now_ns=sent + 700_000_000, arrived_ns=sent + 700_000_000)  # this tick's, resent
    assert robot.counts["rx_pose"] == 3 and robot.counts["rx_pose_late"] == 1
    assert sum(robot.delivery.counts) == sum(robot.latency.counts) == 1
    assert robot.delivery.as_counts() == _one_sample_histogram(500.0)
    assert robot.latency.as_counts() == _one_sample_histogram(1000.0)


def _one_sample_histogram(us: float) -> dict[str, int]:
    from wire.latency import LatencyHistogram

    h = LatencyHistogram()
    h.add(us)
    return h.as_counts()
