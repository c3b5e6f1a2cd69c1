"""The resend schedule of a lockstep wait (``wire.resend``): first resend 0.5 s into the wait, then
at doubling intervals up to 2 s, so a slow tick does not turn into a storm of resends."""

from __future__ import annotations

import pytest

from wire.resend import RESEND_FIRST_S, RESEND_MAX_S, ResendSchedule


def _resend_times(wait_s: float) -> list[float]:
    """When a wait of ``wait_s`` resends, looked at every 10 ms."""
    schedule = ResendSchedule(0.0)
    looks = (i / 100 for i in range(int(wait_s * 100) + 1))
    return [now for now in looks if schedule.take(now)]


def test_the_first_resend_comes_half_a_second_into_the_wait_then_at_doubling_intervals_up_to_two_seconds():
    assert (RESEND_FIRST_S, RESEND_MAX_S) == (0.5, 2.0)
    assert _resend_times(10.0) == [0.5, 1.5, 3.5, 5.5, 7.5, 9.5]


def test_nothing_is_due_before_its_time_and_a_late_look_schedules_from_then():
    s = ResendSchedule(100.0)
    assert not s.take(100.49) and s.due_s == 100.5
    assert s.take(103.0) and s.due_s == 104.0  # looked at late: the next is an interval after the look
    assert not s.take(103.9)


def test_a_six_second_wait_resends_four_times_not_twelve():
    """At 200 robots a lockstep tick took seconds and a fixed 0.5 s period resent every beacon
    about 12 times a tick."""
    assert len(_resend_times(6.0)) == 4


@pytest.mark.parametrize("first, most", [(0.0, 2.0), (3.0, 2.0), (-1.0, 1.0)])
def test_a_schedule_that_cannot_work_is_refused(first, most):
    with pytest.raises(ValueError, match="resend schedule"):
        ResendSchedule(0.0, first, most)


def test_a_waiting_robot_resends_on_the_schedule():
    """A robot waiting for a ``Sense`` that does not come sends its last beacon and command again
    on the schedule: in a 3.8 s wait at 0.5, 1.5 and 3.5 s (a fixed 0.5 s period: 7 times)."""
    from agent.node import RobotNode
    from agent.process import RobotDriver
    from coordinator.runtime.configs import robot_configs
    from simworld.scenario import load_scenario
    from wire.keys import Keys
    from wire.memory_bus import MemoryNetwork

    keys = Keys("run1")
    net = MemoryNetwork(0)
    net.endpoint("simworld").declare_token(keys.alive_simworld())  # the world is there: the wait keeps its bound
    node = RobotNode(robot_configs(load_scenario("paper-4.2"), "shoal", "lockstep")[0], keys)
    driver = RobotDriver(node, net.endpoint("r0"))
    resent: list[str] = []
    send_again = driver.resend
    driver.resend = lambda what: (resent.append(what), send_again(what))
    assert driver.run(beacon_wait_s=4.5, start_timeout_s=3.8) == "no_sense"
    driver.close()
    assert resent.count("beacon") == resent.count("cmd") == 3


def test_a_wait_as_long_as_the_recent_ticks_is_no_gap():
    """At 200 robots lockstep ticks took 0.5-1 s, and every wait for a Sense resent at 0.5 s:
    6.4 duplicate beacons per robot tick. The first resend waits 1.5 x the longest of the last
    8 tick periods, from 0.5 s up to 2 s; fast ticks keep the 0.5 s."""
    from wire.resend import PACE_FACTOR, PACE_WINDOW, WaitPace

    assert (PACE_FACTOR, PACE_WINDOW) == (1.5, 8)
    pace = WaitPace()
    assert pace.first_resend_s() == RESEND_FIRST_S  # no tick yet
    for t in range(10):  # ticks of 0.1 s: unchanged
        pace.tick_started(0.1 * t)
    assert pace.first_resend_s() == RESEND_FIRST_S
    for t in range(10):
        pace.tick_started(1.0 + 0.6 * t)  # 200 robots: 0.6 s ticks
    assert pace.first_resend_s() == pytest.approx(0.9)
    schedule = pace.schedule(10.0)
    assert not schedule.take(10.8) and schedule.take(10.9)
    pace.tick_started(100.0)  # one long outage tick: capped
    assert pace.first_resend_s() == RESEND_MAX_S
    for t in range(1, PACE_WINDOW + 1):  # forgotten after the window
        pace.tick_started(100.0 + 0.1 * t)
    assert pace.first_resend_s() == RESEND_FIRST_S


def test_a_wait_pace_without_a_window_is_refused():
    from wire.resend import WaitPace

    with pytest.raises(ValueError, match="window"):
        WaitPace(0)
