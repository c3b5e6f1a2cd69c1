"""The robot process (``python -m agent``): one ``RobotAgent`` on a zenoh client session.

Per tick ``t`` (lockstep):

1. wait for ``Sense(t)`` on ``sense/<me>`` (simworld -> me);
2. move my pose subscriptions to the cells covering my hearing disc (radius R + margin),
   make-before-break; publish my beacon on ``pose/<cx>/<cy>/<me>``;
3. wait, bounded by ``beacon_wait_s``, for the tick-``t`` beacons of exactly the robots
   ``Sense(t).in_range`` names (beacons that arrive early are kept for their tick), except a
   robot whose liveliness token is gone (killed, or paused past its lease): its beacon will not
   come, and simworld drops it from the next ``Sense``;
4. ``decide`` and publish ``Cmd(t)`` on ``cmd/<me>``.

In the real-time clock the robot does not wait in step 3: it uses the latest beacon of each
robot in range, if at most two ticks old. Robots learn each other's poses only from pose keys.
Every message in and out and every rejected one is counted and reported on ``report/<me>``.
"""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path
from typing import Optional

import numpy as np

from agent import beacons as beacon_codec
from agent.core.gossip import GossipGrouping
from agent.core.robot import BeaconOut, RobotAgent, SensedInput
from simworld.scenario import load_scenario
from wire.latency import LatencyHistogram
from wire import codec
from wire.bus import Inbox, SubscriptionSet
from wire.codec import RejectCounter, WireError
from wire.lifecycle import sigterm_as_keyboard_interrupt, watch_parent
from wire.keys import CellGrid, Keys
from wire.messages import Cmd, Control, Report, Sense

log = logging.getLogger("shoal.agent")


class _Stop(Exception):
    pass


class RobotProcess:
    def __init__(self, robot_id: int, run_dir: Path, run_id: str, connect: str, method: str,
                 clock: str, beacon_wait_s: float, bus=None):
        self.robot_id = robot_id
        self.scenario = load_scenario(run_dir / "scenario.toml")
        self.params = self.scenario.params()
        sc = self.scenario
        grouping = GossipGrouping(robot_id, self.params, sc.seed, sc.dt_s) if method == "shoal" else None
        self.agent = RobotAgent(robot_id, self.params, (sc.width_m, sc.height_m), sc.dt_s, sc.seed,
                                method, grouping)
        self.keys = Keys(run_id)
        self.clock = clock
        self.beacon_wait_s = beacon_wait_s
        radius = self.params.sensing.comm_radius_m
        self.grid = CellGrid.for_comm_radius(radius)
        # hearing disc margin: both robots may move V_max*dt per tick; two ticks of slack
        self.hear_radius_m = radius + 4 * self.params.force.V_max_mps * sc.dt_s
        if bus is None:
            from wire.zenoh_bus import ZenohBus

            bus = ZenohBus(connect, name=f"r{robot_id}")
        self.bus = bus
        self.sense_inbox, self.pose_inbox, self.ctl_inbox = Inbox(), Inbox(), Inbox()
        self.guard = RejectCounter(f"r{robot_id}")
        self.counts = {"tx_msgs": 0, "tx_bytes": 0, "rx_msgs": 0, "rx_bytes": 0, "rx_pose": 0,
                       "rx_pose_outside_cells": 0, "rx_pose_late": 0, "beacon_timeouts": 0,
                       "beacons_used": 0, "ticks": 0, "gossip_tx_bytes": 0, "waits_cut_by_liveliness": 0,
                       "gossip_backlog_used": 0}
        self.latency = LatencyHistogram()
        self.pose_subs = SubscriptionSet(bus, self.pose_inbox, remote_only=True)
        self._gone: frozenset[int] = frozenset()  # robots whose liveliness token vanished (bus thread)
        self._subs = [bus.subscribe(self.keys.sense(robot_id), self.sense_inbox),
                      bus.subscribe(self.keys.ctl(), self.ctl_inbox),
                      bus.watch_liveliness(self.keys.alive_all(), self._on_alive, history=False)]
        self._cells: frozenset = frozenset()
        self._previous_cells: frozenset = frozenset()
        self._early: dict[int, dict[int, BeaconOut]] = {}  # tick -> sender -> beacon
        self._latest: dict[int, BeaconOut] = {}  # realtime: latest beacon per sender
        self._used: dict[int, int] = {}  # realtime: sender -> tick of its latest beacon I decided on
        self._gossip_backlog: list[BeaconOut] = []  # realtime: superseded unused beacons with gossip
        self._in_range_at: dict[int, frozenset] = {}  # realtime: tick -> whom simworld had in my range
        self.tick = -1
        # hear the start neighbourhood before announcing myself: simworld starts tick 0 only once
        # every robot's token is up, and the router has these subscriptions by then
        x0, y0 = sc.robots[robot_id]
        self._move_subscriptions(x0, y0)
        self.token = bus.declare_token(self.keys.alive(robot_id))

    def _on_alive(self, key: str, alive: bool) -> None:  # bus thread: keep it trivial
        try:
            rid = self.keys.robot_of(key)
        except ValueError:
            return  # simworld's token, or garbage
        # replace, never mutate: the main thread reads the set while this runs
        self._gone = (self._gone - {rid}) if alive else (self._gone | {rid})

    # -- I/O helpers ---------------------------------------------------------------------------
    def _publish(self, key: str, payload: bytes) -> None:
        self.bus.publish(key, payload)
        self.counts["tx_msgs"] += 1
        self.counts["tx_bytes"] += len(payload)

    def _control(self) -> None:
        for key, payload in self.ctl_inbox.drain():
            self.counts["rx_msgs"] += 1
            self.counts["rx_bytes"] += len(payload)
            msg = self.guard.decode(payload, key, expect=Control)
            if msg is not None and msg.kind == "stop":
                raise _Stop()

    def _next_sense(self, timeout_s: float) -> Optional[Sense]:
        deadline = time.monotonic() + timeout_s
        while True:
            self._control()
            item = self.sense_inbox.get(timeout_s=min(0.05, max(deadline - time.monotonic(), 0)))
            if item is not None:
                key, payload = item
                self.counts["rx_msgs"] += 1
                self.counts["rx_bytes"] += len(payload)
                # lockstep: the next tick (a few more if I missed some); real time: anything newer
                # than mine; never far ahead (a far-future tick is hostile)
                lo = max(self.tick + 1, 0)
                window = (lo, lo + 50)
                msg = self.guard.decode(payload, key, expect=Sense, tick_window=window)
                if msg is None or msg.robot != self.robot_id:
                    continue
                if self.clock == "realtime":  # keep only the newest (same window: none far ahead)
                    newer = []
                    for k, p in self.sense_inbox.drain():
                        self.counts["rx_msgs"] += 1
                        self.counts["rx_bytes"] += len(p)
                        m = self.guard.decode(p, k, expect=Sense, tick_window=window)
                        if m is not None and m.robot == self.robot_id and m.tick > msg.tick:
                            newer.append(m)
                    if newer:
                        msg = max(newer, key=lambda m: m.tick)
                return msg
            if time.monotonic() >= deadline:
                return None

    def _take_poses(self, now_tick: int, first: Optional[tuple] = None) -> None:
        items = ([first] if first is not None else []) + self.pose_inbox.drain()
        for key, payload in items:
            self.counts["rx_msgs"] += 1
            self.counts["rx_bytes"] += len(payload)
            self.counts["rx_pose"] += 1
            try:
                cx, cy, _rid = self.keys.parse_pose_key(key)
                if (cx, cy) not in self._cells and (cx, cy) not in self._previous_cells:
                    self.counts["rx_pose_outside_cells"] += 1  # the router delivered a cell I never held
            except ValueError:
                pass
            window = (now_tick - 1, now_tick + 1) if self.clock == "lockstep" else (max(now_tick - 20, 0), now_tick + 20)
            try:
                b, sent_ns = beacon_codec.decode_timed(payload, key, tick_window=window)
            except WireError as exc:
                self.guard.count(exc.reason, key, exc.detail)
                continue
            if sent_ns:
                self.latency.add((time.monotonic_ns() - sent_ns) / 1e3)
            if b.sender == self.robot_id:
                continue
            if self.clock == "lockstep":
                if b.tick < now_tick:
                    self.counts["rx_pose_late"] += 1
                    continue
                self._early.setdefault(b.tick, {}).setdefault(b.sender, b)
            else:
                old = self._latest.get(b.sender)
                if old is None or b.tick > old.tick:
                    self._latest[b.sender] = b
                    b, old = old, b  # the superseded one goes on below, if any
                # a beacon superseded before I used it keeps its gossip (census records, epochs)
                if b is not None and b.tick > self._used.get(b.sender, -1) and b.gossip_payload is not None:
                    p = b.gossip_payload
                    if p.records or p.epoch is not None or p.want:
                        self._gossip_backlog.append(b)

    # -- the loop ------------------------------------------------------------------------------
    def run(self, start_timeout_s: float = 120.0) -> str:
        first = True
        try:
            while True:
                sense = self._next_sense(start_timeout_s if first else 30.0)
                if sense is None:
                    return "no_sense"
                first = False
                self.step(sense)
        except _Stop:
            return "stopped"
        finally:
            self.report()

    def _move_subscriptions(self, x_m: float, y_m: float) -> None:
        """Subscribe to the cells covering my hearing disc, make-before-break."""
        cells = self.grid.cells_covering(x_m, y_m, self.hear_radius_m)
        cellset = frozenset(cells)
        if cellset != self._cells:
            # samples of a cell just dropped may still be in flight or queued: they were
            # delivered for a subscription I held, so the previous set still counts as mine
            self._previous_cells = self._cells
            self.pose_subs.update(self.keys.cell_subscription(cx, cy) for cx, cy in cells)
            self._cells = cellset

    def step(self, sense: Sense) -> None:
        t = sense.tick
        self.tick = t
        self._move_subscriptions(sense.x_m, sense.y_m)
        cells_arr = np.array(sense.obstacle_cells, dtype=np.int64).reshape(-1, 2)
        sensed = SensedInput(t, sense.x_m, sense.y_m, sense.heading_rad, cells_arr,
                             tuple((g.id, g.x_m, g.y_m, g.open) for g in sense.targets),
                             tuple(sense.in_range))
        beacon = self.agent.beacon(sensed)
        payload = beacon_codec.encode(beacon, time.monotonic_ns())
        self.counts["gossip_tx_bytes"] += len(beacon.gossip)
        cx, cy = self.grid.cell_of(sense.x_m, sense.y_m)
        self._publish(self.keys.pose(cx, cy, self.robot_id), payload)
        want = set(sense.in_range) - {self.robot_id}
        if self.clock == "lockstep":
            deadline = time.monotonic() + self.beacon_wait_s
            item = None
            while True:
                self._take_poses(t, item)
                have = self._early.get(t, {})
                if want <= have.keys():
                    break
                if want - self._gone <= have.keys():
                    self.counts["waits_cut_by_liveliness"] += 1
                    break
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    self.counts["beacon_timeouts"] += 1
                    break
                item = self.pose_inbox.get(timeout_s=min(remaining, 0.05))
            have = self._early.pop(t, {})
            for old in [k for k in self._early if k < t]:
                del self._early[old]
            heard = [have[s] for s in sorted(want) if s in have]
        else:
            self._take_poses(t)
            heard = [b for s, b in sorted(self._latest.items()) if s in want and b.tick >= t - 2]
        # a superseded beacon counts only if its sender was in my range at its tick: zenoh delivers
        # whatever my cells hold, the radio model (range, partitions) is simworld's in_range; a
        # tick I skipped or forgot (older than 8 ticks) gives no range, so its beacons do not count
        self._in_range_at[t] = frozenset(want)
        for old in [k for k in self._in_range_at if k < t - 8]:
            del self._in_range_at[old]
        backlog = [b for b in self._gossip_backlog if b.sender in self._in_range_at.get(b.tick, ())]
        self._gossip_backlog = []
        for b in heard:
            self._used[b.sender] = b.tick
        self.counts["beacons_used"] += len(heard)
        self.counts["gossip_backlog_used"] += len(backlog)
        d = self.agent.decide(sensed, heard, backlog, self._gone)
        cmd = Cmd(sender=self.robot_id, tick=t, heading_rad=beacon_codec._wrap(d.command.heading_rad),
                  speed_mps=max(d.command.speed_mps, 0.0), epoch=d.epoch, group=d.group,
                  is_pilot=d.is_pilot, pilot_id=d.pilot_id, followed_epoch=d.followed_epoch)
        self._publish(self.keys.cmd(self.robot_id), codec.encode(cmd))
        self.counts["ticks"] += 1
        if t % 20 == 0:
            self.report()

    def report(self) -> None:
        counts = dict(self.counts)
        counts.update(self.guard.snapshot())
        counts["rx_rejected"] = self.guard.rejected
        counts.update(self.latency.as_counts())
        g = self.agent.grouping
        if g is not None:
            counts["gossip_rejected"] = g.rejected
            counts["gossip_quiet_beacons"] = g.quiet_beacons
            counts["gossip_quiet_bytes"] = g.quiet_bytes
            counts["gossip_epochs_started"] = g.epochs_started
            counts.update({f"gossip_ev_{cause}": n for cause, n in g.events.items()})
        try:
            self._publish(self.keys.report(self.robot_id),
                          codec.encode(Report(sender=self.robot_id, tick=max(self.tick, 0), counts=counts)))
        except Exception as exc:  # reporting must never kill the robot
            log.warning("report failed: %s", exc)

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self.pose_subs.close()
        self.token.undeclare()
        self.bus.close()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m agent", description="one Shoal robot process")
    p.add_argument("--robot", type=int, required=True)
    p.add_argument("--run-dir", type=Path, required=True)
    p.add_argument("--run-id", required=True)
    p.add_argument("--connect", default="tcp/127.0.0.1:7447")
    p.add_argument("--method", choices=["shoal", "fira"], default="shoal")
    p.add_argument("--clock", choices=["lockstep", "realtime"], default="lockstep")
    # lockstep is deterministic only while no wait runs out (timeouts are counted): generous bounds;
    # garbage:all at 280 KB/robot/tick made 0.5 s run out on 2 cores
    p.add_argument("--beacon-wait-s", type=float, default=2.0)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format=f"r{args.robot} %(levelname)s %(message)s")
    sigterm_as_keyboard_interrupt()
    watch_parent()
    proc = RobotProcess(args.robot, args.run_dir, args.run_id, args.connect, args.method, args.clock,
                        args.beacon_wait_s)
    try:
        reason = proc.run()
    except KeyboardInterrupt:
        reason = "terminated"
    finally:
        proc.close()
    log.info("robot %d ends: %s", args.robot, reason)
    return 0
