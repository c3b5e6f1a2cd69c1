"""The bare floor robot (``python -m coordinator.bench.floor.bare``): the floor robot's ticks on
plain zenoh-python, without Shoal's bus adapter or wake-up.

The same plan, keys, subscriptions (``remote_only``: ``allowed_origin=Locality.REMOTE``), token,
payloads and counters as ``robot``, and the same zenoh config (``wire.zenoh_bus.load_config`` of
the run's client config), but every sample goes through one plain callback that appends
``(key, bytes)`` to a deque and sets one ``threading.Event``; the main thread clears the event,
drains the deque, checks, and waits on the event again: it is woken by any sample, not only by
the last one it waits for. The callbacks are ``Callback(f, indirect=False)`` as Shoal's: a plain
callable would start one Python thread per subscription (``docs/zenoh.md`` section 7), ~100 here.
Puts are ``session.put`` with ``CongestionControl.DROP``, as Shoal's. So the difference between
this and ``robot`` is what Shoal's adapter and wake-up add to zenoh itself.
"""

from __future__ import annotations

import argparse
import collections
import sys
import threading
import time

import zenoh

from coordinator.bench.floor.plan import MARK, STOP, RobotPlan, payload, tick_of
from coordinator.bench.floor.robot import FIRST_SENSE_WAIT_S, SENSE_WAIT_S, STOP_DRAIN_S, run_to_the_end
from coordinator.bench.floor.tally import Tally
from wire.lifecycle import sigterm_as_keyboard_interrupt, watch_parent
from wire.liveliness import LOCKSTEP_BEACON_WAIT_S
from wire.zenoh_bus import CLIENT_CONFIG, load_config


class BareRobot:
    def __init__(self, session: "zenoh.Session", plan: RobotPlan) -> None:
        self.session, self.plan = session, plan
        self.tally = Tally()
        self.items: collections.deque = collections.deque()
        self.event = threading.Event()
        items, event = self.items, self.event

        def on_sample(sample) -> None:
            items.append((str(sample.key_expr), sample.payload.to_bytes()))
            event.set()

        handler = zenoh.handlers.Callback(on_sample, indirect=False)
        self.subs = [session.declare_subscriber(plan.sense_key, handler),
                     session.declare_subscriber(plan.ctl_key, handler)]
        remote = zenoh.Locality.REMOTE
        self.subs += [session.declare_subscriber(e, zenoh.handlers.Callback(on_sample, indirect=False),
                                                 allowed_origin=remote) for e in plan.cell_exprs]
        self.token = session.liveliness().declare_token(plan.alive_key)
        self.hears = frozenset(str(r) for r in plan.hears)
        self._heard: dict[int, set[str]] = {}
        self._senses: dict[int, int] = {}
        self.tick = -1
        self.wakeups = self.timeouts = 0

    def put(self, key: str, data: bytes) -> None:
        self.session.put(key, data, congestion_control=zenoh.CongestionControl.DROP)

    def _wait(self, timeout_s: float) -> None:
        if self.event.wait(max(timeout_s, 0.0)):
            self.wakeups += 1
        else:
            self.timeouts += 1

    def _take(self) -> None:
        """Everything received, sorted into Senses and beacons of a tick."""
        count, items = self.tally.add, self.items
        sense_prefix = self.plan.sense_key
        while items:
            key, data = items.popleft()
            t, flag = tick_of(data)
            if key == sense_prefix:
                self._senses[t] = flag
                count("senses")
                continue
            if "/pose/" not in key:
                continue
            sender = key[key.rfind("/") + 1:]
            if sender not in self.hears:
                self.tally.beacon(t, "beacons_beyond_range")
                continue
            self.tally.beacon(t, "beacons_heard")
            self._heard.setdefault(t, set()).add(sender)
            if t != self.tick and t != self.tick + 1:  # the next tick's may come before my Sense
                count("beacons_other_tick")

    def run(self) -> None:
        clock, count = time.thread_time_ns, self.tally.add
        first = True
        while True:
            deadline = time.monotonic() + (FIRST_SENSE_WAIT_S if first else SENSE_WAIT_S)
            first = False
            while True:
                t0 = clock()
                self.event.clear()
                self._take()
                flag = self._senses.pop(self.tick + 1, None)
                count("cpu_us_sense", (clock() - t0) // 1000)
                if flag is not None:
                    break
                if time.monotonic() >= deadline:
                    raise TimeoutError(f"no Sense for tick {self.tick + 1}")
                self._wait(deadline - time.monotonic())
            t = self.tick + 1
            if flag & (MARK | STOP):
                self.tally.counts["wakeups"], self.tally.counts["wait_timeouts"] = self.wakeups, self.timeouts
                (self.tally.mark if flag & MARK else self.tally.end)(t)
            if flag & STOP:
                time.sleep(STOP_DRAIN_S)  # beacons from beyond R of the last tick may be on their way
                self._take()
                return
            self.tick = t
            t0 = clock()
            self.put(self.plan.pose_key, payload(t, self.plan.beacon_bytes))
            count("cpu_us_beacon", (clock() - t0) // 1000)
            self._beacons(t)
            t0 = clock()
            self.put(self.plan.cmd_key, payload(t, self.plan.cmd_bytes))
            count("cpu_us_cmd", (clock() - t0) // 1000)
            count("ticks")

    def _beacons(self, t: int) -> None:
        clock, count = time.thread_time_ns, self.tally.add
        self._heard.setdefault(t, set())  # beacons of tick t may have come before Sense(t)
        deadline = time.monotonic() + LOCKSTEP_BEACON_WAIT_S
        while True:
            t0 = clock()
            self.event.clear()
            self._take()
            missing = len(self.hears) - len(self._heard[t])
            count("cpu_us_intake", (clock() - t0) // 1000)
            if not missing or time.monotonic() >= deadline:
                del self._heard[t]
                if missing:
                    count("beacon_timeouts")
                    count("beacons_missing", missing)
                return
            self._wait(deadline - time.monotonic())

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        self.token.undeclare()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m coordinator.bench.floor.bare", description=__doc__.split("\n")[0])
    p.add_argument("--plan", required=True)
    p.add_argument("--stats", required=True)
    p.add_argument("--connect", required=True)
    p.add_argument("--zenoh-config", default=None)
    args = p.parse_args(argv)
    sigterm_as_keyboard_interrupt()
    watch_parent()
    plan = RobotPlan.read(args.plan)
    session = zenoh.open(load_config(args.zenoh_config or CLIENT_CONFIG, {"connect/endpoints": [args.connect]}))
    return run_to_the_end(lambda: BareRobot(session, plan), session, plan, args.stats, "bare floor robot")

if __name__ == "__main__":
    sys.exit(main())
