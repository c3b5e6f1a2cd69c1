"""The robot driver and the robot process (``python -m agent``).

``RobotDriver`` connects one ``agent.node.RobotNode`` to a bus: it holds the node's
subscriptions (sense, control, liveliness, and the pose cells the node asks for, moved
make-before-break), its liveliness token, and moves payloads between inboxes and the node. It
never blocks and keeps no tick logic: the in-process runner calls it tick by tick on the
in-memory bus, and ``run`` below loops it on zenoh, waiting where a process must:

1. wait for a ``Sense`` (``start_timeout_s`` for the first, then 30 s of a present world);
2. ``begin_tick``: publish my beacon, move my cell subscriptions;
3. wait, bounded by ``beacon_wait_s``, until the node is ``ready()`` (lockstep), taking beacons;
4. ``decide``: publish ``Cmd(t)``.

Nothing lost in lockstep: zenoh keeps nothing for a peer that is away, so while the world is
absent (my router link is down, or simworld's liveliness token is gone: a restart) the waits of
steps 1 and 3 do not run out, and what I sent last (my beacon while I wait for beacons, my
beacon and command while I wait for the next ``Sense``) is sent again every ``RESEND_S``, byte for byte:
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
import sys
import time
from pathlib import Path

from agent.config import ConfigError, RobotConfig
from agent.node import Outgoing, RobotNode
from wire.bus import Bus, Inbox, SubscriptionSet
from wire.keys import Keys
from wire.lifecycle import sigterm_as_keyboard_interrupt, watch_parent
from wire.liveliness import StableLiveliness

log = logging.getLogger("shoal.agent")

POLL_S = 0.05  # longest sleep between checks for control messages while waiting
RESEND_S = 0.5  # a wait this long sends my last beacon or command again (idempotent)
OUTAGE_CAP_S = 120.0  # a world absent this long is gone for good: stop waiting for it


class RobotDriver:
    """One node on one bus. The caller owns the bus (``close`` closes subscriptions and the
    token, not the bus)."""

    def __init__(self, node: RobotNode, bus: Bus):
        self.node, self.bus = node, bus
        keys = node.keys
        self.sense_inbox, self.pose_inbox, self.ctl_inbox = Inbox(), Inbox(), Inbox()
        self.pose_subs = SubscriptionSet(bus, self.pose_inbox, remote_only=True)
        self.liveliness = StableLiveliness(bus.connected)
        self.stamp_time = False  # processes stamp beacons with CLOCK_MONOTONIC (latency); in-process: 0
        self._last: dict[str, tuple[str, bytes]] = {}  # "beacon" / "cmd" -> what I published last
        self._subs = [bus.subscribe(keys.sense(node.robot_id), self.sense_inbox),
                      bus.subscribe(keys.ctl(), self.ctl_inbox),
                      bus.watch_liveliness(keys.alive_all(), self.liveliness.on_change, history=False)]
        # hear the start neighbourhood before announcing myself: simworld starts tick 0 only once
        # every robot's token is up, and the bus has these subscriptions by then
        self.pose_subs.update(node.pose_exprs)
        self.token = None
        self.announce()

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

    def take_control_and_senses(self) -> None:
        self.take_liveliness()
        for key, payload in self.ctl_inbox.drain():
            self.node.on_control(key, payload)
        for key, payload in self.sense_inbox.drain():
            self.node.on_sense(key, payload)

    def take_beacons(self, first=None) -> None:
        items = ([first] if first is not None else []) + self.pose_inbox.drain()
        now_ns = time.monotonic_ns() if self.stamp_time else 0
        for key, payload in items:
            self.node.on_beacon(key, payload, now_ns)

    def begin(self, sense) -> None:
        """Start the node's tick on ``sense``: publish the beacon, follow the node's cells."""
        out = self.node.begin_tick(sense, time.monotonic_ns() if self.stamp_time else 0)
        self.pose_subs.update(self.node.pose_exprs)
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
        try:
            while True:
                sense = self._wait_sense(start_timeout_s if first else 30.0)
                if self.node.stopped:
                    return "stopped"
                if sense is None:
                    return "no_sense"
                first = False
                self.begin(sense)
                self._wait_ready(beacon_wait_s)
        finally:
            self.publish([self.node.report()])

    def _wait_sense(self, timeout_s: float):
        start = time.monotonic()
        deadline = start + timeout_s
        next_resend = start + RESEND_S
        while True:
            self.take_control_and_senses()
            if self.node.stopped:
                return None
            sense = self.node.next_sense()
            if sense is not None:
                return sense
            now = time.monotonic()
            if now >= next_resend:  # my beacon or command may have gone into a gap
                self.resend("beacon")  # a neighbour may still wait for it
                self.resend("cmd")
                next_resend = now + RESEND_S
            if not self.world_present() and now - start < OUTAGE_CAP_S:
                deadline = max(deadline, now + timeout_s)  # an absent world is waited for
            remaining = deadline - now
            if remaining <= 0:
                return None
            item = self.sense_inbox.get(timeout_s=min(POLL_S, remaining))
            if item is not None:
                self.node.on_sense(*item)

    def _wait_ready(self, beacon_wait_s: float) -> None:
        start = time.monotonic()
        deadline = start + beacon_wait_s
        next_resend = start + RESEND_S
        item = None
        while True:
            self.take_beacons(item)
            self.take_liveliness()
            if self.node.ready():
                self.finish()
                return
            now = time.monotonic()
            if now >= next_resend:  # my beacon may have gone into a gap
                self.resend("beacon")
                next_resend = now + RESEND_S
            if not self.world_present() and now - start < OUTAGE_CAP_S:
                deadline = max(deadline, now + beacon_wait_s)
            remaining = deadline - now
            if remaining <= 0:
                self.finish(timed_out=True)
                return
            item = self.pose_inbox.get(timeout_s=min(remaining, POLL_S))


def read_config(source: str) -> RobotConfig:
    """A ``RobotConfig`` from JSON: ``-`` reads standard input, anything else is a file path."""
    text = sys.stdin.read() if source == "-" else Path(source).read_text(encoding="utf-8")
    return RobotConfig.from_dict(json.loads(text))


def fetch_config(bus: Bus, keys: Keys, robot_id: int, timeout_s: float = 60.0) -> RobotConfig:
    """My ``RobotConfig`` from the coordinator's queryable (``Keys.config``), asked again until it
    answers or ``timeout_s`` passes (the coordinator may still be starting)."""
    deadline = time.monotonic() + timeout_s
    while True:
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
    # lockstep is deterministic only while no wait runs out (timeouts are counted): generous bounds;
    # garbage:all at 280 KB/robot/tick made 0.5 s run out on 2 cores
    p.add_argument("--beacon-wait-s", type=float, default=2.0)
    p.add_argument("--start-timeout-s", type=float, default=120.0,
                   help="wait at most this for the first Sense (robots of other hosts may still be joining)")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format=f"r{args.robot} %(levelname)s %(message)s")
    sigterm_as_keyboard_interrupt()
    watch_parent()
    from wire.zenoh_bus import open_client_or_exit

    keys = Keys(args.run_id)
    bus = open_client_or_exit(args, f"r{args.robot}")
    try:
        config = fetch_config(bus, keys, args.robot) if args.config == "query" else read_config(args.config)
        if config.robot_id != args.robot:
            raise ConfigError(f"--robot {args.robot} but the config is robot {config.robot_id}'s")
    except (ConfigError, OSError, ValueError) as exc:
        print(f"r{args.robot}: error: config: {exc}", file=sys.stderr, flush=True)
        bus.close()
        return 2
    driver = RobotDriver(RobotNode(config, keys), bus)
    driver.stamp_time = True
    try:
        reason = driver.run(args.beacon_wait_s, args.start_timeout_s)
    except KeyboardInterrupt:
        reason = "terminated"
    finally:
        driver.close()
        bus.close()
    log.info("robot %d ends: %s", config.robot_id, reason)
    return 0
