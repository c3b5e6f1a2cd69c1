"""A floor robot process (``python -m coordinator.bench.floor.robot``): Shoal's lockstep message
pattern and waiting, with none of its brain.

It holds what a Shoal robot at its position holds (``plan.RobotPlan``) through Shoal's own parts:
a ``wire.zenoh_bus.ZenohBus`` client session; its Sense and control subscriptions into
``agent.wakeup.SignalInbox(wakeup, Wakeup.SENSE)``; its cell subscriptions, ``remote_only``, in a
``wire.bus.SubscriptionSet`` into a ``SignalInbox(wakeup, Wakeup.BEACON)``; a liveliness token
(the world starts tick 0 once every robot's token is up, as simworld does). Per tick, the loop of
``agent.process.RobotDriver.run``:

1. wait for Sense(t) (``begin_round``, drain, ``wait``);
2. publish beacon(t) on my cell's pose key;
3. until the beacons of tick t of every robot within R are in: ``begin_round``, ``expect`` the
   missing senders, drain (telling ``beacon_from`` of each), check, ``wait``;
4. publish Cmd(t).

What it leaves out: decoding and validation (a payload's 5-byte head is read, ``plan.tick_of``),
the brain and gossip, reports, resends, the liveliness watch (no news comes in a steady run).
The counters (``tally``) go to ``--stats`` when the world's STOP Sense comes.
"""

from __future__ import annotations

import argparse
import sys
import time

from agent.wakeup import SignalInbox, Wakeup
from coordinator.bench.floor.plan import MARK, STOP, RobotPlan, payload, tick_of
from coordinator.bench.floor.tally import Tally
from wire.bus import Bus, SubscriptionSet
from wire.lifecycle import sigterm_as_keyboard_interrupt, watch_parent
from wire.liveliness import LOCKSTEP_BEACON_WAIT_S

FIRST_SENSE_WAIT_S = 300.0  # 200 processes starting on 2 cores, then the warm-up's first tick
SENSE_WAIT_S = 120.0  # the world pauses while the bench reads /proc
STOP_DRAIN_S = 0.5  # after the window, before the last look at the pose inbox (``tally``)


class FloorRobot:
    """One floor robot on ``bus`` (module doc); ``run`` ticks until the STOP Sense."""

    def __init__(self, bus: Bus, plan: RobotPlan) -> None:
        self.bus, self.plan = bus, plan
        self.tally = Tally()
        self.wakeup = wake = Wakeup()
        self.sense_inbox, self.ctl_inbox = SignalInbox(wake, Wakeup.SENSE), SignalInbox(wake, Wakeup.SENSE)
        self.pose_inbox = SignalInbox(wake, Wakeup.BEACON)
        self._subs = [bus.subscribe(plan.sense_key, self.sense_inbox), bus.subscribe(plan.ctl_key, self.ctl_inbox)]
        self.pose_subs = SubscriptionSet(bus, self.pose_inbox, remote_only=True)
        self.pose_subs.update(plan.cell_exprs)
        self.token = bus.declare_token(plan.alive_key)  # after the subscriptions, as a Shoal robot
        self.hears = frozenset(str(r) for r in plan.hears)  # sender ids as in keys
        self._heard: dict[int, set[str]] = {}  # tick -> senders within R heard
        self._senses: dict[int, int] = {}  # tick -> flag
        self._beacon = lambda t: payload(t, plan.beacon_bytes)
        self.tick = -1

    def run(self) -> None:
        clock, count = time.thread_time_ns, self.tally.add
        first = True
        while True:
            t, flag = self._wait_sense(FIRST_SENSE_WAIT_S if first else SENSE_WAIT_S)
            first = False
            if flag & (MARK | STOP):
                self._note_waits()
                (self.tally.mark if flag & MARK else self.tally.end)(t)
            if flag & STOP:
                time.sleep(STOP_DRAIN_S)  # beacons from beyond R of the last tick may be on their way
                self._take_beacons(t)
                return
            self.tick = t
            t0 = clock()
            self.bus.publish(self.plan.pose_key, self._beacon(t))
            count("cpu_us_beacon", (clock() - t0) // 1000)
            self._wait_beacons(t)
            t0 = clock()
            self.bus.publish(self.plan.cmd_key, payload(t, self.plan.cmd_bytes))
            count("cpu_us_cmd", (clock() - t0) // 1000)
            count("ticks")

    def _note_waits(self) -> None:
        self.tally.counts["wakeups"] = self.wakeup.wakeups
        self.tally.counts["wait_timeouts"] = self.wakeup.timeouts

    def _wait_sense(self, timeout_s: float) -> tuple[int, int]:
        clock, count, wake = time.thread_time_ns, self.tally.add, self.wakeup
        deadline = time.monotonic() + timeout_s
        while True:
            t0 = clock()
            wake.begin_round()
            for _key, data in self.sense_inbox.drain():
                t, flag = tick_of(data)
                self._senses[t] = flag
                count("senses")
            self.ctl_inbox.drain()
            flag = self._senses.pop(self.tick + 1, None)
            count("cpu_us_sense", (clock() - t0) // 1000)
            if flag is not None:
                return self.tick + 1, flag
            now = time.monotonic()
            if now >= deadline:
                raise TimeoutError(f"no Sense for tick {self.tick + 1} within {timeout_s:g} s")
            wake.wait(deadline - now)

    def _wait_beacons(self, t: int) -> None:
        clock, count, wake = time.thread_time_ns, self.tally.add, self.wakeup
        heard = self._heard.setdefault(t, set())  # filled by ``_take_beacons``
        deadline = time.monotonic() + LOCKSTEP_BEACON_WAIT_S
        while True:
            t0 = clock()
            wake.begin_round()
            wake.expect(self.hears - heard)
            self._take_beacons(t)
            missing = len(self.hears) - len(heard)
            count("cpu_us_intake", (clock() - t0) // 1000)
            now = time.monotonic()
            if not missing or now >= deadline:
                wake.stop_expecting()
                del self._heard[t]
                if missing:
                    count("beacon_timeouts")
                    count("beacons_missing", missing)
                return
            wake.wait(deadline - now)

    def _take_beacons(self, t: int) -> None:
        """Drain the pose inbox into the beacons heard per tick (tick ``t`` in progress)."""
        wake, beacon = self.wakeup, self.tally.beacon
        items = self.pose_inbox.drain()
        for key, _data, _at in items:  # what the wake-up expects may have come before ``expect``
            wake.beacon_from(key)
        for key, data, _at in items:
            bt = tick_of(data)[0]
            sender = key[key.rfind("/") + 1:]
            if sender not in self.hears:
                beacon(bt, "beacons_beyond_range")
                continue
            beacon(bt, "beacons_heard")
            self._heard.setdefault(bt, set()).add(sender)
            if bt != t:
                self.tally.add("beacons_other_tick")

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self.pose_subs.close()
        self.token.undeclare()


def main(argv=None) -> int:
    from wire.zenoh_bus import add_client_arguments, open_client_or_exit

    p = argparse.ArgumentParser(prog="python -m coordinator.bench.floor.robot", description=__doc__.split("\n")[0])
    p.add_argument("--plan", required=True, help="this robot's plan (JSON, coordinator.bench.floor.plan.RobotPlan)")
    p.add_argument("--stats", required=True, help="where to write the counters at the end (JSON)")
    add_client_arguments(p)
    args = p.parse_args(argv)
    sigterm_as_keyboard_interrupt()
    watch_parent()
    plan = RobotPlan.read(args.plan)
    bus = open_client_or_exit(args, f"floor-r{plan.robot}")
    return run_to_the_end(lambda: FloorRobot(bus, plan), bus, plan, args.stats, "floor robot")


def run_to_the_end(make_robot, transport, plan: RobotPlan, stats_path: str, name: str) -> int:
    """Run the robot ``make_robot()`` builds (a ``FloorRobot`` or a bare one) until the world's
    STOP, a wait that runs out or an interrupt; then write its tally to ``stats_path``, close it
    and ``transport`` (its bus or session). 0 when it ended without an error, else 1 (the error on
    standard error, after ``name`` and the robot id)."""
    robot, error = None, None
    try:
        robot = make_robot()
        robot.run()
    except (TimeoutError, KeyboardInterrupt) as exc:
        error = f"{type(exc).__name__}: {exc}"
    finally:
        if robot is not None:
            robot.tally.write(stats_path, plan.robot, error)
            robot.close()
        transport.close()
    if error:
        print(f"{name} {plan.robot}: {error}", file=sys.stderr, flush=True)
    return 0 if error is None else 1


if __name__ == "__main__":
    sys.exit(main())
