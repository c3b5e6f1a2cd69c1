"""The simworld driver and the simworld process (``python -m simworld``): the only holder of
ground truth.

``SimworldDriver`` connects one ``simworld.node.SimworldNode`` to a bus: subscriptions to every
robot's command and to control, a watch on the robots' liveliness tokens, its own token, and the
tick-log sink (``ticks.log`` plus the live stream on ``Keys.log()``). It never blocks; the
in-process runner calls it tick by tick, and ``run`` below loops it on zenoh:

- lockstep: tick ``t`` advances when every live robot's ``Cmd(t)`` is in or the tick deadline
  passed (missed robots are counted late for that tick);
- real time: tick 0 is a lockstep tick (the mission clock starts once every robot has decided
  once: process boot and the first field warm-up are not mission time), then ticks run at a
  fixed wall rate (``dt_s``) on each robot's latest command.

Nothing lost in lockstep: while the router link is down (and for the grace after it is back,
``wire.liveliness``) the tick deadline does not run and liveliness losses are not taken as
deaths; while it waits, the ``Sense`` of the robots whose command is missing is sent again on a
``wire.resend.ResendSchedule`` (0.5 s into the wait, or 1.5 x the recent tick periods if longer,
then at doubling intervals up to 2 s; a robot keeps one ``Sense`` per tick). The outage is noted in the tick log
(``router_lost``, ``router_back``). A restarted simworld (``--resume``) rebuilds its world from
its own tick log and goes on from the last tick it logged completely (``simworld.recovery``).

simworld never relays one robot's pose to another.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path
from typing import Optional

from simworld.node import Outgoing, SimworldNode
from simworld.recovery import resume_session
from simworld.scenario import load_scenario
from simworld.session import WorldSession
from wire.bus import Bus, Inbox
from wire.keys import Keys
from wire.lifecycle import parent_gone, sigterm_as_keyboard_interrupt, watch_parent
from wire.liveliness import LOCKSTEP_COMMAND_WAIT_S, StableLiveliness
from wire.resend import WaitPace
from wire.startup import StartupStamps
from wire.ticklog import TickLogWriter, encode_record

log = logging.getLogger("shoal.simworld")

COORDINATOR_GRACE_S = 2.0  # [edges #13] the world holds still this long for a vanished coordinator


class SimworldDriver:
    """One simworld node on one bus. Liveliness callbacks may come from a bus thread: they are
    queued and handed to the node from the driving thread.

    ``watch_coordinator`` [edges #13]: the coordinator holds a liveliness token
    (``Keys.alive_coordinator``); once seen, its loss (steady news: a router outage is none,
    ``wire.liveliness``) holds the world still (no tick advances) and, unless it is back within
    ``COORDINATOR_GRACE_S``, ends the run with end reason ``coordinator_lost``, instead of
    ticking an empty world after the robots died with it."""

    def __init__(self, node: SimworldNode, bus: Bus, watch_coordinator: bool = False):
        self.node, self.bus = node, bus
        keys = node.keys
        self.watch_coordinator = watch_coordinator
        self._coordinator_key = keys.alive_coordinator()
        self.coordinator_seen = False
        self.coordinator_gone_since: Optional[float] = None  # monotonic time its token vanished
        self.cmd_inbox, self.ctl_inbox = Inbox(), Inbox()
        self.liveliness = StableLiveliness(bus.connected, settle_s=bus.liveliness_settle_s)
        self._outages_noted = 0
        self._lost = False  # a router outage noted, its end not yet
        self._senses: dict[str, bytes] = {}  # this tick's Sense payloads by key, for resending
        self.pace = WaitPace()  # the ticks' periods: a wait as long as a tick is no gap (wire.resend)
        self.stamps = StartupStamps()  # when each robot's token was first seen (wire.startup)
        self._subs = [bus.subscribe(keys.cmd_all(), self.cmd_inbox),
                      bus.subscribe(keys.ctl(), self.ctl_inbox),
                      bus.watch_liveliness(keys.alive_all(), self._on_liveliness, history=True)]
        self.token = bus.declare_token(keys.alive_simworld())

    def _on_liveliness(self, key: str, alive: bool) -> None:  # a bus thread
        if alive:
            try:
                self.stamps.token_seen(self.node.keys.robot_of(key))
            except ValueError:
                pass  # simworld's or the coordinator's token
        self.liveliness.on_change(key, alive)

    def take_inputs(self) -> None:
        """Hand liveliness news (only while the link is steady), control and command payloads
        to the node; note router outages in the tick log."""
        self.liveliness.steady()  # counts outages
        if self.liveliness.outages > self._outages_noted:
            self._outages_noted = self.liveliness.outages
            self.node.session.note("router_lost")
            self._lost = True
        if self._lost and self.bus.connected():
            self._lost = False
            self.node.session.note("router_back")
        for key, alive in self.liveliness.take():
            if key == self._coordinator_key:
                self._coordinator(alive)
                continue
            self.node.on_liveliness(key, alive)
        for key, payload in self.ctl_inbox.drain():
            self.node.on_control(key, payload)
        for key, payload in self.cmd_inbox.drain():
            self.node.on_cmd(key, payload)

    def _coordinator(self, alive: bool) -> None:
        if alive:
            self.coordinator_seen, self.coordinator_gone_since = True, None
        elif self.coordinator_seen and self.coordinator_gone_since is None:
            self.coordinator_gone_since = time.monotonic()

    def coordinator_lost(self) -> bool:
        """Watching, the coordinator's token vanished: hold the world until it is back (False) or
        the grace is over (True)."""
        if not self.watch_coordinator or self.coordinator_gone_since is None:
            return False
        while time.monotonic() - self.coordinator_gone_since < COORDINATOR_GRACE_S:
            time.sleep(0.01)
            self.take_inputs()
            if self.coordinator_gone_since is None or self.node.stop_requested:
                return False
        return True

    def publish(self, out: Outgoing) -> None:
        for key, payload in out:
            self.bus.publish(key, payload)

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self.token.undeclare()

    # -- the blocking loop of the simworld process ---------------------------------------------
    def wait_for_robots(self, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self.take_inputs()
            if self.node.stop_requested or self.coordinator_lost():
                return False
            if self.node.robots_up():
                return True
            time.sleep(0.01)
        return False

    def run(self, deadline_s: float, dt_s: float) -> str:
        node = self.node
        next_wall = time.monotonic()
        while node.finished is None:
            self.take_inputs()
            if node.stop_requested:
                return node.close("interrupted")
            if self.coordinator_lost():
                return node.close("coordinator_lost")
            tick = node.tick
            senses = node.begin_tick()
            self._senses = dict(senses)
            self.pace.tick_started(time.monotonic())
            self.publish(senses)
            if node.clock == "lockstep" or tick == 0:
                self._wait_ready(time.monotonic() + deadline_s)
                self.publish(node.advance())
                next_wall = time.monotonic()
                if tick == 0 and "tick0" not in self.stamps.marks:  # tick 0 is done (wire.startup)
                    self.stamps.mark("tick0")
                    self.stamps.write(sys.stdout)
            else:
                # fixed wall rate; after an overrun, resynchronise instead of bursting to catch up
                next_wall = max(next_wall + dt_s, time.monotonic())
                while (remaining := next_wall - time.monotonic()) > 0:
                    self.take_inputs()
                    time.sleep(min(remaining, 0.005))
                self.take_inputs()
                self.publish(node.advance_realtime())
        return node.close()

    def _wait_ready(self, deadline: float) -> None:
        budget = deadline - time.monotonic()
        resends = self.pace.schedule(time.monotonic())
        while True:
            self.take_inputs()
            now = time.monotonic()
            if not self.liveliness.steady():
                deadline = max(deadline, now + budget)  # the deadline runs only while the link is up
            if self.node.ready() or now >= deadline:
                return
            if resends.take(now):
                keys = self.node.keys
                self.publish([(keys.sense(r), self._senses[keys.sense(r)]) for r in self.node.missing()
                              if keys.sense(r) in self._senses])
            item = self.cmd_inbox.get(timeout_s=min(0.02, max(deadline - time.monotonic(), 0)))
            if item is not None:
                self.node.on_cmd(*item)


def main(argv=None) -> int:
    from wire.zenoh_bus import add_client_arguments, open_client_or_exit

    p = argparse.ArgumentParser(prog="python -m simworld", description="the Shoal world process")
    p.add_argument("--run-dir", type=Path, required=True)
    p.add_argument("--run-id", required=True)
    add_client_arguments(p)
    p.add_argument("--clock", choices=["lockstep", "realtime"], default="lockstep")
    p.add_argument("--header", default="-",
                   help="extra tick-log header fields as a JSON object: '-' (stdin, default) or a file")
    p.add_argument("--deadline-s", type=float, default=LOCKSTEP_COMMAND_WAIT_S,
                   help="lockstep: wait at most this for commands (longer than a robot's beacon wait)")
    p.add_argument("--start-timeout-s", type=float, default=120.0)
    p.add_argument("--watch-coordinator", action="store_true",
                   help="end the run (coordinator_lost) when the coordinator's liveliness token is lost")
    p.add_argument("--resume", action="store_true",
                   help="a restart: rebuild the world from RUN_DIR/ticks.log and go on from its last tick")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="simworld %(levelname)s %(message)s")
    sigterm_as_keyboard_interrupt()
    watch_parent()
    header = json.loads(sys.stdin.read() if args.header == "-" else Path(args.header).read_text())
    scenario = load_scenario(args.run_dir / "scenario.toml")
    # simworld's own lease is longer than a robot's: robots are detected by *their* lease (2 s);
    # a starved simworld must not lose its own session and with it every token
    bus = open_client_or_exit(args, "simworld", lease_ms=3000)
    keys = Keys(args.run_id)
    t0 = time.monotonic()  # CLOCK_MONOTONIC is system-wide: comparable across processes
    def wall_clock() -> float:
        return time.monotonic() - t0

    if args.resume:
        session = resume_session(scenario, args.run_dir / "ticks.log", lambda rec: writer.write(rec), wall_clock)
        writer = TickLogWriter(args.run_dir / "ticks.log", append=True)  # goes on with the CRC chain
    else:
        writer = TickLogWriter(args.run_dir / "ticks.log")
        session = WorldSession(scenario, writer.write, {**header, "clock": args.clock}, wall_clock=wall_clock)
    log_key = keys.log()
    writer.on_frame = lambda body: bus.publish(log_key, body)  # the live stream, header aside
    node = SimworldNode(session, keys, args.clock, wall_clock=session.wall_clock, t0_monotonic=t0)
    driver = SimworldDriver(node, bus, watch_coordinator=args.watch_coordinator)
    reason = "error"
    try:
        if not driver.wait_for_robots(args.start_timeout_s):
            reason = node.close("interrupted" if node.stop_requested else
                                "coordinator_lost" if driver.coordinator_lost() else "no_robots")
        else:
            driver.stamps.mark("robots_up")
            driver.stamps.write(sys.stdout)
            bus.publish(log_key, encode_record(session.header))  # live viewers: the header first
            reason = driver.run(args.deadline_s, scenario.dt_s)
    except KeyboardInterrupt:  # [edges #13] SIGTERM from the parent watch: the coordinator died
        reason = node.close("coordinator_lost" if parent_gone() else "interrupted")
    except BaseException:
        node.close("error")
        raise
    finally:
        writer.close()
        driver.close()
        bus.close()
    print(f"simworld ended: {reason}", flush=True)
    return 0
