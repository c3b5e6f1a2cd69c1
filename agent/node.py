"""The robot node: one robot's protocol state machine, without I/O (h11's shape).

Messages in, decisions and messages out; time is an argument. A driver moves bytes between the
node and a bus: ``agent.process`` on zenoh (one OS process per robot) and the in-process runner
on the in-memory bus drive this same class, so both runtimes run one tick loop.

Inputs (``key`` is the key a payload came on; every payload is validated here, and a rejected
one is counted and dropped, never fatal):

- ``on_control(key, payload)``: run control (``stop`` ends the robot: ``stopped`` turns True);
- ``on_sense(key, payload)``: simworld's ``Sense`` for me; kept until ``next_sense`` takes it;
- ``on_beacon(key, payload, now_ns, arrived_ns)``: a neighbour's beacon (pose key); with the
  monotonic times it is taken now and it arrived (for the age-at-use and delivery histograms);
- ``on_liveliness(key, alive)``: a robot's liveliness token appeared or vanished.

Per tick ``t``:

1. ``next_sense()`` -> the ``Sense`` to act on (lockstep: the next tick; real time: the newest);
2. ``begin_tick(sense, now_ns)`` -> what to publish (my beacon on ``pose/<cx>/<cy>/<me>``); then
   ``pose_exprs`` are the cell subscriptions that cover my hearing disc (make-before-break is the
   driver's ``SubscriptionSet``);
3. feed beacons with ``on_beacon`` until ``ready()`` (lockstep: the tick-``t`` beacons of exactly
   the robots ``Sense(t).in_range`` names are in, except robots whose liveliness is gone; real
   time: at once, but for tick 0, simworld's boot barrier, which waits as lockstep does so that
   the first census runs over everyone) or the driver's wait runs out;
4. ``decide(timed_out)`` -> what to publish (``Cmd(t)`` on ``cmd/<me>``, every 20 ticks a report).

Lockstep determinism: the decision of tick ``t`` reads exactly the beacons of tick ``t`` from the
robots simworld had in range, whatever order they arrived in (``agent.core.robot`` puts them in
canonical order), so a run is a function of (scenario, seed) while no wait runs out.

Real time: the decision of tick ``t`` reads each in-range robot's latest beacon younger than
``hear_ticks`` (the gossip's ``late_ticks``: a late beacon is still heard, with its own tick, and
the core extrapolates it), each beacon's gossip once (a beacon decided on before is passed again
for its pose only), and the gossip of the beacons superseded before it was decided on
(``backlog``).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Optional

from agent.config import RobotConfig
from agent.core.gossip import GossipFormatError, GossipGrouping, parse_payload
from agent.core.gossip.epochs import Patience
from agent.core.robot import RobotAgent
from wire import codec
from wire.codec import RejectCounter, WireError
from wire.keys import CellGrid, Keys
from wire.latency import LatencyHistogram
from wire.messages import MAX_TICK, Beacon, Cmd, Control, Report, Sense, wrap_heading_rad

Outgoing = list[tuple[str, bytes]]  # (key, payload) to publish, in order

POSE_SLACK = 0.01  # relative slack on V_max x ticks x dt for a neighbour's pose jump
POSE_TOLERANCE_M = 1e-6
SENSE_WINDOW_TICKS = 50  # a Sense this far ahead of my tick is hostile (or I was paused that long)
SENSE_RESYNC_COUNT = 10  # ... unless this many come in a row and none within the window: I was away
REPORT_EVERY_TICKS = 20
CELL_EXPR_CACHE = 4096  # cell subscription expressions kept (a few times the cells of a hearing disc)
BACKLOG_RANGE_TICKS = 8  # real time: whom I had in range is remembered this long
# real time: the ages (my tick minus the beacon's) of the beacons a decision used, counted in bins
AGE_BINS = ((0, 0, "age_used_0"), (1, 1, "age_used_1"), (2, 2, "age_used_2"), (3, 4, "age_used_3_4"),
            (5, math.inf, "age_used_5_plus"))


class RobotNode:
    def __init__(self, config: RobotConfig, keys: Keys):
        self.config = config
        self.robot_id = rid = config.robot_id
        self.keys = keys
        self.clock = config.clock
        realtime = config.clock == "realtime"
        grouping = None
        if config.method == "shoal":
            grouping = GossipGrouping(rid, config.brain, config.run_seed, config.dt_s, config.physics, realtime)
        self.agent = RobotAgent(rid, config.brain, config.world_size_m, config.dt_s, config.run_seed,
                                config.method, grouping, config.physics, realtime)
        self.hear_ticks = Patience.for_realtime(config.brain.gossip).late_ticks  # real time
        radius = config.physics.comm_radius_m
        self.grid = CellGrid.for_comm_radius(radius)
        # hearing disc margin: both robots may move V_max*dt per tick; two ticks of slack
        self.hear_radius_m = radius + 4 * config.physics.V_max_mps * config.dt_s
        self.guard = RejectCounter(f"r{rid}")
        self.counts = {"tx_msgs": 0, "tx_bytes": 0, "rx_msgs": 0, "rx_bytes": 0, "rx_pose": 0,
                       "rx_pose_outside_cells": 0, "rx_pose_late": 0, "rx_pose_unwanted": 0, "beacon_timeouts": 0,
                       "beacons_used": 0, "ticks": 0, "gossip_tx_bytes": 0, "waits_cut_by_liveliness": 0,
                       "gossip_backlog_used": 0}
        if config.clock == "realtime":
            self.counts.update({k: 0 for *_r, k in AGE_BINS}, age_used_negative=0, decisions_capped=0,
                               decisions_held=0, ticks_skipped=0)
        self.latency = LatencyHistogram()  # a beacon's age when taken (publish -> on_beacon)
        self.delivery = LatencyHistogram()  # publish -> arrival in my process (the bus's callback)
        self.stopped = False
        self.tick = -1
        self.gone: frozenset[int] = frozenset()  # robots whose liveliness token vanished
        self.simworld_alive = False  # simworld's liveliness token is up
        self._senses: dict[int, Sense] = {}  # accepted, not yet acted on: tick -> Sense
        self._ahead: list[Sense] = []  # Senses beyond the window since the last one within it
        self._world_back = False  # simworld's token changed since the last Sense I took
        self._sense: Optional[Sense] = None  # the tick in progress (between begin and decide)
        self._want: frozenset[int] = frozenset()
        self._early: dict[int, dict[int, Beacon]] = {}  # lockstep: tick -> sender -> beacon
        self._latest: dict[int, Beacon] = {}  # real time: latest beacon per sender
        self._used: dict[int, int] = {}  # real time: sender -> tick of its latest beacon I decided on
        self._used_tick = -1  # real time: the tick of my last decision
        self._gossip_backlog: list[Beacon] = []  # real time: superseded unused beacons with gossip
        self._in_range_at: dict[int, frozenset[int]] = {}  # real time: tick -> whom simworld had in my range
        self._columns: tuple[tuple[int, int, int], ...] = ()  # CellGrid.columns_covering of my cells
        self._cells: frozenset[tuple[int, int]] = frozenset()
        self._previous_cells: frozenset[tuple[int, int]] = frozenset()
        self.pose_exprs: tuple[str, ...] = ()
        self._cell_exprs: dict[tuple[int, int], str] = {}  # cell -> its subscription expression
        self._move_subscriptions(*config.start_xy_m)
        self._step_m = config.physics.V_max_mps * config.dt_s  # the furthest a robot moves in a tick
        self._pose_seen: dict[int, tuple[int, float, float]] = {}  # sender -> (tick, x, y) last accepted

    # -- inputs --------------------------------------------------------------------------------
    def _received(self, payload: bytes) -> None:
        self.counts["rx_msgs"] += 1
        self.counts["rx_bytes"] += len(payload)

    def on_control(self, key: str, payload: bytes) -> None:
        self._received(payload)
        msg = self.guard.decode(payload, key, expect=Control)
        if msg is not None and msg.kind == "stop":
            self.stopped = True

    def on_sense(self, key: str, payload: bytes) -> None:
        """Keep a ``Sense`` for me of a tick after mine, not far ahead: a far-future tick is
        hostile (it would make me reject every genuine one), unless I was away while the world
        went on (paused, or my host cut off, in real time; or in lockstep without me). Then I take
        the first one beyond the window if simworld's token changed since the last Sense I took
        (my host was cut off and its link is back: the token reappears), else the earliest of
        ``SENSE_RESYNC_COUNT`` of them in a row with none within the window in between (I was
        paused and heard nothing). Under the run's ACL only simworld publishes Senses; a forger's
        far-future ones beside the genuine stream never add up to a row (each genuine one resets
        the count)."""
        self._received(payload)
        lo = max(self.tick + 1, 0)
        msg = self.guard.decode(payload, key, expect=Sense, tick_window=(lo, lo + SENSE_WINDOW_TICKS))
        if msg is not None:
            if msg.robot == self.robot_id:
                self._ahead, self._world_back = [], False
                self._senses.setdefault(msg.tick, msg)
            return
        try:  # counted as future_tick (or worse) already; is it one?
            msg = codec.decode(payload, key, expect=Sense, tick_window=(lo + SENSE_WINDOW_TICKS + 1, MAX_TICK))
        except WireError:
            return
        self._ahead.append(msg)
        if self._world_back or len(self._ahead) >= SENSE_RESYNC_COUNT:
            first = min(self._ahead, key=lambda m: m.tick)
            self._ahead, self._world_back = [], False
            self._senses.setdefault(first.tick, first)
            self.counts["sense_resyncs"] = self.counts.get("sense_resyncs", 0) + 1

    def on_liveliness(self, key: str, alive: bool) -> None:
        if key == self.keys.alive_simworld():
            self.simworld_alive = alive
            self._world_back = True  # it went, or (re)appeared: a link to the world came back
            return
        try:
            rid = self.keys.robot_of(key)
        except ValueError:
            return  # garbage
        # replace, never mutate: a driver may read the set from another thread
        self.gone = (self.gone - {rid}) if alive else (self.gone | {rid})

    def on_beacon(self, key: str, payload: bytes, now_ns: int = 0, arrived_ns: int = 0) -> None:
        """A beacon, taken during a tick (between ``begin_tick`` and ``decide``).

        Lockstep: a beacon on the key of a robot simworld does not have in my range this tick
        is counted (``rx_pose_unwanted``) and dropped unread. A lockstep decision reads only the
        tick's beacons of the robots in ``Sense.in_range`` (``decide``), and no beacon of a later
        tick can be here yet (simworld sends ``Sense(t + 1)`` only once my ``Cmd(t)`` is in), so
        decoding it would change nothing but the cost: my cells cover a disc larger than my
        range (about one beacon in four at N = 100). Its sender's pose is then not remembered for
        the teleport guard (``_implausible``), which compares the next beacon with an older pose
        over as many more ticks. Real time keeps every beacon (its ``_latest`` serves later ticks).
        Lockstep times (``latency``, ``delivery``) only the first copy of a beacon of this tick:
        a resend carries the stamp of its first send (``wire.resend``)."""
        self._received(payload)
        self.counts["rx_pose"] += 1
        try:
            cx, cy, sender = self.keys.parse_pose_key(key)
            if (cx, cy) not in self._cells and (cx, cy) not in self._previous_cells:
                self.counts["rx_pose_outside_cells"] += 1  # the router delivered a cell I never held
            if self.clock == "lockstep" and sender not in self._want:
                self.counts["rx_pose_unwanted"] += 1
                return
        except ValueError:
            pass  # a malformed key: the codec names it (bad_key)
        t = self.tick
        window = (t - 1, t + 1) if self.clock == "lockstep" else (max(t - 20, 0), t + 20)
        try:
            b = codec.decode(payload, key, expect=Beacon, tick_window=window)
            if b.gossip:
                parse_payload(b.gossip)  # a beacon whose gossip is malformed is rejected whole
        except WireError as exc:
            self.guard.count(exc.reason, key, exc.detail)
            return
        except GossipFormatError as exc:
            self.guard.count("bad_gossip", key, str(exc))
            return
        timed = bool(b.sent_ns and now_ns)
        if timed and self.clock != "lockstep":
            self._time(b, now_ns, arrived_ns)
        if b.sender == self.robot_id:
            return
        implausible = self._implausible(b)
        if implausible is not None:
            self.guard.count(implausible, key, f"r{b.sender} tick {b.tick}")
            return
        self._pose_seen[b.sender] = (b.tick, b.x_m, b.y_m)
        if self.clock == "lockstep":
            if b.tick < t:
                self.counts["rx_pose_late"] += 1
                return
            slot = self._early.setdefault(b.tick, {})
            old = slot.get(b.sender)  # two different beacons of one tick: keep one by value, not arrival
            if old is None and timed:  # a resend carries its first send's stamp: time the first only
                self._time(b, now_ns, arrived_ns)
            if old is None or (old != b and dataclasses.astuple(b) < dataclasses.astuple(old)):
                slot[b.sender] = b
            return
        old = self._latest.get(b.sender)
        superseded: Optional[Beacon] = b
        if old is None or b.tick > old.tick:
            self._latest[b.sender] = b
            superseded = old
        # a beacon superseded before I used it keeps its gossip (census records, epochs)
        if superseded is not None and superseded.tick > self._used.get(superseded.sender, -1) and superseded.gossip:
            p = parse_payload(superseded.gossip)
            if p.records or p.epoch is not None or p.want:
                self._gossip_backlog.append(superseded)

    def _time(self, b: Beacon, now_ns: int, arrived_ns: int) -> None:
        """Its age when taken (``latency``) and its publish -> arrival time (``delivery``)."""
        self.latency.add((now_ns - b.sent_ns) / 1e3)
        if arrived_ns:
            self.delivery.add((arrived_ns - b.sent_ns) / 1e3)

    def _implausible(self, b: Beacon) -> Optional[str]:
        """Why a well-formed beacon cannot be true, or None. Guards no ACL can give: a pilot
        sighting newer than the beacon carrying it; a pose further from the sender's last one
        than V_max allows over the ticks between them (or a second, different pose for the same
        tick); a robot simworld has in my range whose pose lies outside my hearing disc."""
        if b.pilot_id >= 0 and b.pilot_tick > b.tick:
            return "future_sighting"
        seen = self._pose_seen.get(b.sender)
        if seen is not None:
            ticks = abs(b.tick - seen[0])
            reach = self._step_m * ticks * (1 + POSE_SLACK) + POSE_TOLERANCE_M
            if math.hypot(b.x_m - seen[1], b.y_m - seen[2]) > reach:
                return "teleport"
        sense = self._sense
        if sense is not None and b.sender in self._want and b.tick == sense.tick and \
                math.hypot(b.x_m - sense.x_m, b.y_m - sense.y_m) > self.hear_radius_m:
            return "out_of_range"
        return None

    # -- the tick ------------------------------------------------------------------------------
    def next_sense(self) -> Optional[Sense]:
        """The ``Sense`` to act on next, or None: lockstep the earliest tick after mine (others
        stay for later), real time the newest (older ones are dropped)."""
        lo = self.tick + 1
        for old in [k for k in self._senses if k < lo]:
            del self._senses[old]
        if not self._senses:
            return None
        tick = min(self._senses) if self.clock == "lockstep" else max(self._senses)
        sense = self._senses.pop(tick)
        if self.clock == "realtime":
            self._senses.clear()
        return sense

    def begin_tick(self, sense: Sense, now_ns: int = 0) -> Outgoing:
        """Start tick ``sense.tick``: returns my beacon to publish. ``now_ns``: CLOCK_MONOTONIC
        at publish, for latency only (0 in-process, so the bytes stay a function of the run)."""
        self.tick = sense.tick
        self._sense = sense
        self._want = frozenset(sense.in_range) - {self.robot_id}
        self._move_subscriptions(sense.x_m, sense.y_m)
        beacon = self.agent.beacon(sense, sent_ns=now_ns)
        self.counts["gossip_tx_bytes"] += len(beacon.gossip)
        cx, cy = self.grid.cell_of(sense.x_m, sense.y_m)
        return [self._out(self.keys.pose(cx, cy, self.robot_id), codec.encode(beacon))]

    def ready(self) -> bool:
        """Lockstep: the beacons this tick's decision reads are all in (a robot whose liveliness
        is gone is not waited for: its beacon will not come). Real time: always, but for tick 0
        (simworld's boot barrier, a lockstep tick): then every in-range robot's first beacon, so
        that the first census runs over everyone (a census over the few beacons that happened to
        be in left robots out, and each of them then started an arrival census)."""
        if self.clock != "lockstep":
            return self.tick != 0 or self._want - self.gone <= self._latest.keys()
        have = self._early.get(self.tick, {})
        return self._want - self.gone <= have.keys()

    def missing(self) -> frozenset[int]:
        """The robots whose beacon of this tick ``ready`` still waits for (lockstep; real time
        waits for none): what the driver can sleep until."""
        if self.clock != "lockstep":
            return frozenset()
        return frozenset(self._want - self.gone - self._early.get(self.tick, {}).keys())

    def decide(self, timed_out: bool = False) -> Outgoing:
        """Decide tick ``t`` on what is in; returns ``Cmd(t)`` (and a report every 20 ticks).
        ``timed_out``: the driver's wait for ``ready()`` ran out (counted)."""
        sense, t = self._sense, self.tick
        assert sense is not None, "decide() without begin_tick()"
        want = self._want
        if self.clock == "lockstep":
            have = self._early.pop(t, {})
            for old in [k for k in self._early if k < t]:
                del self._early[old]
            if timed_out:
                self.counts["beacon_timeouts"] += 1
            elif not want <= have.keys():
                self.counts["waits_cut_by_liveliness"] += 1
            heard = [have[s] for s in sorted(want) if s in have]
        else:
            heard = self._heard_realtime(t, want)
        # a superseded beacon counts only if its sender was in my range at its tick: the bus
        # delivers whatever my cells hold, the radio model (range, partitions) is simworld's
        # in_range; a tick I skipped or forgot gives no range, so its beacons do not count
        self._in_range_at[t] = want
        for old in [k for k in self._in_range_at if k < t - BACKLOG_RANGE_TICKS]:
            del self._in_range_at[old]
        backlog = [b for b in self._gossip_backlog if b.sender in self._in_range_at.get(b.tick, ())]
        self._gossip_backlog = []
        for b in heard:
            self._used[b.sender] = b.tick
        self.counts["beacons_used"] += len(heard)
        self.counts["gossip_backlog_used"] += len(backlog)
        d = self.agent.decide(sense, heard, backlog, self.gone)
        if self.clock == "realtime":
            brain = self.agent.brain
            self.counts["decisions_capped"] += getattr(brain, "speed_cap", None) is not None
            self.counts["decisions_held"] += getattr(brain, "hold_ticks", 1) > 1
        cmd = Cmd(sender=self.robot_id, tick=t, heading_rad=wrap_heading_rad(d.command.heading_rad),
                  speed_mps=max(d.command.speed_mps, 0.0), epoch=d.epoch, group=d.group,
                  is_pilot=d.is_pilot, pilot_id=d.pilot_id, followed_epoch=d.followed_epoch)
        out = [self._out(self.keys.cmd(self.robot_id), codec.encode(cmd))]
        self._sense = None
        self.counts["ticks"] += 1
        if t % REPORT_EVERY_TICKS == 0:
            out.append(self.report())
        return out

    def _heard_realtime(self, t: int, want: frozenset[int]) -> list[Beacon]:
        """Real time: each in-range robot's latest beacon younger than ``hear_ticks``; one whose
        gossip an earlier decision took is passed for its pose alone (its gossip was taken once:
        again it would count a digest mismatch twice and resend what was asked for)."""
        heard = []
        for s, b in sorted(self._latest.items()):
            if s not in want or t - b.tick >= self.hear_ticks:
                continue
            if b.tick <= self._used.get(s, -1) and b.gossip:
                b = dataclasses.replace(b, gossip=b"")
            heard.append(b)
            age = t - b.tick
            if age < 0:
                self.counts["age_used_negative"] += 1
            else:
                self.counts[next(k for lo, hi, k in AGE_BINS if lo <= age <= hi)] += 1
        if self._used_tick >= 0 and t - self._used_tick > 1:
            self.counts["ticks_skipped"] += t - self._used_tick - 1
        self._used_tick = t
        return heard

    def report(self) -> tuple[str, bytes]:
        """My counters as a ``Report`` (key, payload)."""
        counts = dict(self.counts)
        counts.update(self.guard.snapshot())
        counts["rx_rejected"] = self.guard.rejected
        counts.update(self.latency.as_counts())
        counts.update(self.delivery.as_counts("dlv_b"))
        g = self.agent.grouping
        if isinstance(g, GossipGrouping):
            counts["gossip_rejected"] = g.rejected
            counts["gossip_quiet_beacons"] = g.quiet_beacons
            counts["gossip_quiet_bytes"] = g.quiet_bytes
            counts["gossip_epochs_started"] = g.epochs_started
            counts.update({f"gossip_ev_{cause}": n for cause, n in g.events.items()})
        report = Report(sender=self.robot_id, tick=max(self.tick, 0), counts=counts)
        return self._out(self.keys.report(self.robot_id), codec.encode(report))

    # -- internals -----------------------------------------------------------------------------
    def _out(self, key: str, payload: bytes) -> tuple[str, bytes]:
        self.counts["tx_msgs"] += 1
        self.counts["tx_bytes"] += len(payload)
        return key, payload

    def _move_subscriptions(self, x_m: float, y_m: float) -> None:
        """The cells covering my hearing disc; samples of a cell just dropped may still be in
        flight, so the previous set still counts as mine for ``rx_pose_outside_cells``. Looked
        at every tick as the grid's column runs (a few float tests a column); the cells, their
        set and expressions are made only when the runs change (about one tick in three at
        N = 100, cells of R/5)."""
        columns = self.grid.columns_covering(x_m, y_m, self.hear_radius_m)
        if columns == self._columns:
            return
        self._columns = columns
        cells = self.grid.cells_of(columns)
        self._previous_cells = self._cells
        self._cells = frozenset(cells)
        exprs = self._cell_exprs
        if len(exprs) > CELL_EXPR_CACHE:
            exprs.clear()
        for cell in cells:
            if cell not in exprs:
                exprs[cell] = self.keys.cell_subscription(*cell)
        self.pose_exprs = tuple(exprs[cell] for cell in cells)  # a new tuple only when the cells change
