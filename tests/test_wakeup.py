"""The robot driver's wake-ups (agent.wakeup): one per awaited input, none lost, none per message."""

from __future__ import annotations

import threading
import time

from agent.wakeup import SignalInbox, Wakeup

KEY = "shoal/v1/run/pose/3/4/{}"


def test_the_event_is_set_once_every_expected_sender_is_in():
    w = Wakeup()
    inbox = SignalInbox(w, Wakeup.BEACON)
    w.begin_round()
    w.expect({2, 7})
    inbox.put(KEY.format(2), b"a")
    inbox.put(KEY.format(9), b"b")  # not expected: no wake-up
    assert w.wait(0.0) == 0 and w.timeouts == 1
    inbox.put(KEY.format(7), b"c")
    assert w.wait(1.0) == Wakeup.BEACON and w.wakeups == 1
    items = inbox.drain()
    assert [k for k, _p, _t in items] == [KEY.format(r) for r in (2, 9, 7)]
    assert all(isinstance(t, int) and t > 0 for _k, _p, t in items)  # arrival stamps


def test_a_beacon_that_came_before_expect_is_counted_when_drained():
    w = Wakeup()
    inbox = SignalInbox(w, Wakeup.BEACON)
    inbox.put(KEY.format(2), b"early")  # before the driver said what it waits for
    w.begin_round()
    w.expect({2, 5})
    for key, _p, _t in inbox.drain():
        w.beacon_from(key)  # as RobotDriver.take_beacons does
    threading.Timer(0.05, inbox.put, (KEY.format(5), b"late")).start()
    t0 = time.monotonic()
    assert w.wait(5.0) == Wakeup.BEACON
    assert time.monotonic() - t0 < 2.0  # woken by the last one, not by the timeout


def test_nothing_expected_wakes_at_once_and_other_inboxes_wake_on_every_item():
    w = Wakeup()
    w.begin_round()
    w.expect(())
    assert w.wait(5.0) == Wakeup.BEACON
    sense = SignalInbox(w, Wakeup.SENSE)
    w.begin_round()
    sense.put("shoal/v1/run/sense/1", b"s")
    w.notify(Wakeup.LIVELINESS)
    assert w.wait(5.0) == Wakeup.SENSE | Wakeup.LIVELINESS
    assert sense.drain() == [("shoal/v1/run/sense/1", b"s")]
    w.begin_round()
    assert w.wait(0.01) == 0  # begin_round forgot the old notification


def test_stop_expecting_ignores_late_beacons():
    w = Wakeup()
    inbox = SignalInbox(w, Wakeup.BEACON)
    w.begin_round()
    w.expect({1})
    w.stop_expecting()
    inbox.put(KEY.format(1), b"x")
    assert w.wait(0.0) == 0


def test_a_quiet_reason_wakes_nobody_but_is_returned_with_the_next_wait():
    w = Wakeup()
    w.quiet = Wakeup.LIVELINESS
    w.begin_round()
    w.notify(Wakeup.LIVELINESS)
    assert w.wait(0.0) == Wakeup.LIVELINESS and w.timeouts == 1 and w.wakeups == 0  # noted, ran out
    w.begin_round()
    w.notify(Wakeup.LIVELINESS)
    w.notify(Wakeup.SENSE)  # a loud reason ends the wait, and brings the quiet one along
    assert w.wait(1.0) == Wakeup.SENSE | Wakeup.LIVELINESS and w.wakeups == 1
