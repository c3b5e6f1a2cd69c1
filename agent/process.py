"""The robot driver and the robot process (``python -m agent``).

``RobotDriver`` connects one ``agent.node.RobotNode`` to a bus: it holds the node's
subscriptions (sense, control, liveliness, and the pose cells the node asks for, moved
make-before-break), its liveliness token, and moves payloads between inboxes and the node. It
never blocks and keeps no tick logic: the in-process runner calls it tick by tick on the
in-memory bus, and ``run`` below loops it on zenoh, waiting where a process must:

1. wait for a ``Sense`` (``start_timeout_s`` for the first, then 30 s of a present world; until the
   first, liveliness news wakes nobody: ``Wakeup.quiet``);
2. ``begin_tick``: publish my beacon, move my cell subscriptions;
3. wait, bounded by ``beacon_wait_s``, until the node is ``ready()`` (lockstep), taking beacons;
4. ``decide``: publish ``Cmd(t)``.

The waits never poll and never wake per message: the inboxes tell one ``agent.wakeup.Wakeup``
what came, and the main thread is woken when its ``Sense`` (or a control message, or liveliness
news) is in and when the last beacon the node is missing is in: about two wake-ups a tick, plus
one per resend of a wait (``wire.resend``). Each phase's CPU time (``time.thread_time``: the main thread
only) and the wake-ups are counted in the report (``cpu_us_<phase>``, ``wakeups``,
``wait_timeouts``), so ``shoal bench scale`` can say where a robot's tick goes.

Nothing lost in lockstep: zenoh keeps nothing for a peer that is away, so while the world is
absent (my router link is down, or simworld's liveliness token is gone: a restart) the waits of
steps 1 and 3 do not run out, and what I sent last (my beacon while I wait for beacons, my
beacon and command while I wait for the next ``Sense``) is sent again, byte for byte, on a
``wire.resend.ResendSchedule`` (0.5 s into the wait, or 1.5 x my recent tick periods if longer,
then at doubling intervals up to 2 s):
receivers keep one beacon per (sender, tick) and one command per tick, so duplicates change
nothing. Liveliness news is taken through ``wire.liveliness.StableLiveliness``, so a router
outage does not look like every robot dying.

A robot is started with its ``RobotConfig`` (``agent.config``) as JSON on standard input (or a
file), the router endpoint and the run id: it reads no world or scenario file.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from pathlib import Path
from typing import Optional

from agent.config import ConfigError, RobotConfig
from agent.node import Outgoing, RobotNode
from agent.wakeup import SignalInbox, Wakeup
from wire.bus import Bus, SubscriptionSet
from wire.keys import Keys
from wire.lifecycle import sigterm_as_keyboard_interrupt, watch_parent
from wire.liveliness import LOCKSTEP_BEACON_WAIT_S, StableLiveliness
from wire.resend import WaitPace
from wire.startup import StartupStamps

log = logging.getLogger("shoal.agent")

WORLD_CHECK_S = 0.1  # a wait looks at the router link and simworld's token at most this often
OUTAGE_CAP_S = 120.0  # a world absent this long is gone for good: stop waiting for it


class RobotDriver:
    """One node on one bus. The caller owns the bus (``close`` closes subscriptions and the
    token, not the bus)."""

    def __init__(self, node: RobotNode, bus: Bus, delivery: str = "cells"):
        """``delivery``: "cells" (the node's cell subscriptions, moved as it moves) or
        "broadcast" (every robot's pose, one subscription: the scale bench's comparison)."""
        if delivery not in ("cells", "broadcast"):
            raise ValueError(f"delivery must be 'cells' or 'broadcast', not {delivery!r}")
        self.node, self.bus = node, bus
        self.broadcast = delivery == "broadcast"
        keys = node.keys
        self.wakeup = wake = Wakeup()
        self.sense_inbox, self.ctl_inbox = SignalInbox(wake, Wakeup.SENSE), SignalInbox(wake, Wakeup.SENSE)
        self.pose_inbox = SignalInbox(wake, Wakeup.BEACON)
        self.pose_subs = SubscriptionSet(bus, self.pose_inbox, remote_only=True)
        self.liveliness = StableLiveliness(bus.connected, settle_s=bus.liveliness_settle_s)
        self.cpu_us: dict[str, int] = {}  # main-thread CPU per phase of ``run`` (module doc)
        self.stamp_time = False  # processes stamp beacons with CLOCK_MONOTONIC (latency); in-process: 0
        self.startup: Optional[StartupStamps] = None  # a process's start-up stamps, written after tick 0
        self._last: dict[str, tuple[str, bytes]] = {}  # "beacon" / "cmd" -> what I published last
        self.pace = WaitPace()  # my ticks' periods: a wait as long as a tick is no gap (wire.resend)
        # liveliness with history: a loss is news only of a token I was told of (StableLiveliness),
        # and simworld's and the earlier robots' tokens were declared before I subscribed
        self._subs = [bus.subscribe(keys.sense(node.robot_id), self.sense_inbox),
                      bus.subscribe(keys.ctl(), self.ctl_inbox),
                      bus.watch_liveliness(keys.alive_all(), self._on_liveliness, history=True)]
        # hear the start neighbourhood before announcing myself: simworld starts tick 0 only once
        # every robot's token is up, and the bus has these subscriptions by then
        self.pose_subs.update((keys.pose_cells(),) if self.broadcast else node.pose_exprs)
        self._pose_exprs = node.pose_exprs  # what pose_subs holds (cells)
        self.token = None
        self.announce()

    def _on_liveliness(self, key: str, alive: bool) -> None:  # a bus thread
        self.liveliness.on_change(key, alive)
        self.wakeup.notify(Wakeup.LIVELINESS)

    def announce(self) -> None:
        """Declare my liveliness token (again, after ``withdraw``)."""
        if self.token is None:
            self.token = self.bus.declare_token(self.node.keys.alive(self.node.robot_id))

    def withdraw(self) -> None:
        """Withdraw my liveliness token, as a lease running out would."""
        if self.token is not None:
            self.token.undeclare()
            self.token = None

    def publish(self, out: Outgoing) -> None:
        for key, payload in out:
            self.bus.publish(key, payload)

    def take_liveliness(self) -> None:
        for key, alive in self.liveliness.take():
            self.node.on_liveliness(key, alive)

    def world_present(self) -> bool:
        """My router link is steady and simworld's token is up: the world is there to wait for."""
        return self.liveliness.steady() and self.node.simworld_alive

    def take_control_and_senses(self, liveliness: bool = True) -> None:
        """Liveliness news (unless ``liveliness`` is False), then control, then senses."""
        if liveliness:
            self.take_liveliness()
        for key, payload in self.ctl_inbox.drain():
            self.node.on_control(key, payload)
        for key, payload in self.sense_inbox.drain():
            self.node.on_sense(key, payload)

    def take_beacons(self) -> None:
        items = self.pose_inbox.drain()
        for key, _payload, _at in items:  # what the wake-up expects may have come before ``expect``
            self.wakeup.beacon_from(key)
        stamp = self.stamp_time
        now_ns = time.monotonic_ns() if stamp else 0
        for key, payload, arrived_ns in items:
            self.node.on_beacon(key, payload, now_ns, arrived_ns if stamp else 0)

    def begin(self, sense) -> None:
        """Start the node's tick on ``sense``: publish the beacon, follow the node's cells."""
        out = self.node.begin_tick(sense, time.monotonic_ns() if self.stamp_time else 0)
        if not self.broadcast and self.node.pose_exprs is not self._pose_exprs:
            self.pose_subs.update(self.node.pose_exprs)  # the node makes a new tuple when its cells change
            self._pose_exprs = self.node.pose_exprs
        self.publish(out)
        self._last["beacon"] = out[0]

    def finish(self, timed_out: bool = False) -> None:
        out = self.node.decide(timed_out)
        self.publish(out)
        self._last["cmd"] = out[0]

    def resend(self, what: str) -> None:
        """Send my last beacon or command again, byte for byte."""
        if what in self._last:
            self.publish([self._last[what]])

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self.pose_subs.close()
        self.withdraw()

    # -- the blocking loop of a robot process --------------------------------------------------
    def run(self, beacon_wait_s: float, start_timeout_s: float = 120.0) -> str:
        """Tick until stopped or no ``Sense`` comes; returns why it ended."""
        first = True
        clock = time.thread_time_ns
        try:
            while True:
                # before tick 0 the swarm's tokens come up one by one and nothing waits on them:
                # they are taken when a wait runs out (at each resend) or the Sense comes
                self.wakeup.quiet = Wakeup.LIVELINESS if first else 0
                sense = self._wait_sense(start_timeout_s if first else 30.0)
                self.wakeup.quiet = 0
                if self.node.stopped:
                    return "stopped"
                if sense is None:
                    return "no_sense"
                first = False
                if self.node.clock == "lockstep":  # real time's ticks are the wall clock's: resends stay at 0.5 s
                    self.pace.tick_started(time.monotonic())
                t0 = clock()
                self.begin(sense)
                self._count("begin", clock() - t0)
                self._wait_ready(beacon_wait_s)
                if self.startup is not None:
                    self.startup.mark("tick0")
                    self.startup.write()
                    self.startup = None
        finally:
            self.publish([self.node.report()])

    def _count(self, phase: str, ns: int) -> None:
        """Add ``ns`` of main-thread CPU to ``phase``; into the node's report counters."""
        counts = self.node.counts
        key = "cpu_us_" + phase
        counts[key] = counts.get(key, 0) + ns // 1000
        counts["wakeups"] = self.wakeup.wakeups
        counts["wait_timeouts"] = self.wakeup.timeouts

    def _wait_sense(self, timeout_s: float):
        start = time.monotonic()
        deadline = start + timeout_s
        resends = self.pace.schedule(start)
        world = _WorldWatch(self, start)
        clock = time.thread_time_ns
        wake = self.wakeup
        reasons = Wakeup.LIVELINESS  # look at liveliness once on entry
        while True:
            t0 = clock()
            wake.begin_round()
            self.take_control_and_senses(liveliness=bool(reasons & Wakeup.LIVELINESS or not reasons))
            sense = None if self.node.stopped else self.node.next_sense()
            self._count("sense", clock() - t0)
            if self.node.stopped:
                return None
            if sense is not None:
                return sense
            now = time.monotonic()
            if resends.take(now):  # my beacon or command may have gone into a gap
                self.resend("beacon")  # a neighbour may still wait for it
                self.resend("cmd")
            deadline = world.extend(deadline, now, timeout_s)
            if now >= deadline:
                return None
            reasons = wake.wait(self._wait_s(min(deadline, resends.due_s) - now))

    def _wait_s(self, wait_s: float) -> float:
        """A wait no longer than ``wait_s`` nor past the moment a held liveliness loss is due."""
        due = self.liveliness.next_news_in_s()
        return wait_s if due is None else min(wait_s, due + 0.001)

    def _wait_ready(self, beacon_wait_s: float) -> None:
        start = time.monotonic()
        deadline = start + beacon_wait_s
        resends = self.pace.schedule(start)
        world = _WorldWatch(self, start)
        clock = time.thread_time_ns
        wake = self.wakeup
        reasons = 0
        while True:
            t0 = clock()
            wake.begin_round()
            wake.expect(self.node.missing())
            self.take_beacons()
            if reasons & Wakeup.LIVELINESS or not reasons:
                self.take_liveliness()
            ready = self.node.ready()
            self._count("intake", clock() - t0)
            if ready:
                wake.stop_expecting()
                self._finish_counted()
                return
            now = time.monotonic()
            if resends.take(now):  # my beacon may have gone into a gap
                self.resend("beacon")
            deadline = world.extend(deadline, now, beacon_wait_s)
            if now >= deadline:
                wake.stop_expecting()
                self._finish_counted(timed_out=True)
                return
            reasons = wake.wait(self._wait_s(min(deadline, resends.due_s) - now))

    def _finish_counted(self, timed_out: bool = False) -> None:
        clock = time.thread_time_ns
        t0 = clock()
        out = self.node.decide(timed_out)
        t1 = clock()
        self.publish(out)
        self._last["cmd"] = out[0]
        self._count("decide", t1 - t0)
        self._count("publish", clock() - t1)


class _WorldWatch:
    """A wait's view of the world's presence: while my router link is not steady or simworld's
    token is gone (and for at most ``OUTAGE_CAP_S``), a wait's deadline moves on. Looked at no
    more often than ``WORLD_CHECK_S`` (``Bus.connected`` asks zenoh)."""

    def __init__(self, driver: RobotDriver, start: float) -> None:
        self.driver, self.start = driver, start
        self.checked: Optional[float] = None

    def extend(self, deadline: float, now: float, timeout_s: float) -> float:
        if self.checked is not None and now - self.checked < WORLD_CHECK_S and now < deadline:
            return deadline
        self.checked = now
        if not self.driver.world_present() and now - self.start < OUTAGE_CAP_S:
            return max(deadline, now + timeout_s)  # an absent world is waited for
        return deadline


def read_config(source: str) -> RobotConfig:
    """A ``RobotConfig`` from JSON: ``-`` reads standard input, anything else is a file path."""
    text = sys.stdin.read() if source == "-" else Path(source).read_text(encoding="utf-8")
    return RobotConfig.from_dict(json.loads(text))


def fetch_config(bus: Bus, keys: Keys, robot_id: int, timeout_s: float = 60.0,
                 stamps: Optional[StartupStamps] = None) -> RobotConfig:
    """My ``RobotConfig`` from the coordinator's queryable (``Keys.config``), asked again until it
    answers or ``timeout_s`` passes (the coordinator may still be starting; the processes runtime
    serves the configs before it starts a robot). Each query is counted in ``stamps``
    (``config_queries``)."""
    deadline = time.monotonic() + timeout_s
    while True:
        if stamps is not None:
            stamps.count("config_queries")
        replies = bus.query(keys.config(robot_id), timeout_s=1.0)
        if replies:
            config = RobotConfig.from_bytes(replies[0][1])
            if config.robot_id != robot_id:
                raise ConfigError(f"the run served robot {config.robot_id}'s config on robot {robot_id}'s key")
            return config
        if time.monotonic() >= deadline:
            raise ConfigError(f"no config for robot {robot_id} on {keys.config(robot_id)} within {timeout_s:.0f} s")
        time.sleep(0.2)


def main(argv=None) -> int:
    from wire.zenoh_bus import add_client_arguments

    p = argparse.ArgumentParser(prog="python -m agent", description="one Shoal robot process")
    p.add_argument("--config", default="query",
                   help="where my RobotConfig comes from: 'query' (the run serves it over zenoh, default), "
                        "'-' (JSON on stdin) or a JSON file")
    p.add_argument("--robot", type=int, required=True,
                   help="my robot id: must be the config's (and names the process in ps)")
    p.add_argument("--run-id", required=True)
    add_client_arguments(p)
    # lockstep is deterministic only while no wait runs out (timeouts are counted): wire.liveliness
    p.add_argument("--beacon-wait-s", type=float, default=LOCKSTEP_BEACON_WAIT_S)
    p.add_argument("--start-timeout-s", type=float, default=120.0,
                   help="wait at most this for the first Sense (robots of other hosts may still be joining)")
    p.add_argument("--delivery", choices=["cells", "broadcast"], default=os.environ.get("SHOAL_DELIVERY", "cells"),
                   help="pose subscriptions: the cells of my hearing disc (default) or every pose "
                        "(broadcast: shoal bench scale's comparison; default from SHOAL_DELIVERY)")
    args = p.parse_args(argv)
    stamps = StartupStamps()  # for shoal bench scale only (wire.startup)
    stamps.mark("main")
    logging.basicConfig(level=logging.WARNING, format=f"r{args.robot} %(levelname)s %(message)s")
    sigterm_as_keyboard_interrupt()
    watch_parent()
    from wire.zenoh_bus import open_client_or_exit

    keys = Keys(args.run_id)
    bus = open_client_or_exit(args, f"r{args.robot}")
    stamps.mark("session")
    try:
        config = fetch_config(bus, keys, args.robot, stamps=stamps) if args.config == "query" else read_config(args.config)
        stamps.mark("config")
        if config.robot_id != args.robot:
            raise ConfigError(f"--robot {args.robot} but the config is robot {config.robot_id}'s")
    except (ConfigError, OSError, ValueError) as exc:
        print(f"r{args.robot}: error: config: {exc}", file=sys.stderr, flush=True)
        bus.close()
        return 2
    driver = RobotDriver(RobotNode(config, keys), bus, args.delivery)
    driver.stamp_time = True
    stamps.mark("declared")
    stamps.write()
    driver.startup = stamps
    try:
        reason = driver.run(args.beacon_wait_s, args.start_timeout_s)
    except KeyboardInterrupt:
        reason = "terminated"
    finally:
        driver.close()
        bus.close()
    log.info("robot %d ends: %s", config.robot_id, reason)
    return 0
