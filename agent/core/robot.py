"""One robot's whole mind, pure: a brain (shoal or FIRA), its grouping state, and what it tells
its neighbours. The same object runs in a robot process and in the in-process runner, always
inside ``agent.node.RobotNode``.

Per tick ``t`` the node calls, in this order:

1. ``beacon(sense)`` -> ``wire.messages.Beacon``: what the robot publishes on its pose key for
   tick ``t`` (its pose of tick ``t`` plus its group claim, its freshest pilot sighting and its
   gossip).
2. ``decide(sense, beacons)`` -> ``Decision``: ``beacons`` are the tick-``t`` beacons of the robots
   simworld reports in range (``sense.in_range``). The decision holds the command for tick ``t``
   and what the robot believes (epoch, group, pilot) for the tick log.

Canonical order: every input collection is put in a defined order here, at the boundary (beacons
by sender, then tick; targets by id), whatever order a runtime delivered it in, so no reduction
behind it (forces, gossip, sightings) can depend on arrival order. Determinism: the output is a
pure function of the constructor arguments and the inputs so far.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Collection, Optional, Protocol, Sequence

import numpy as np

from agent.core.epoch import epoch_counter
from agent.core.params import BrainParams
from agent.core.percept import Command, NeighbourPose, Observation, Role
from wire.messages import Beacon, Body, Sense, Target
from wire.physics import Physics


SILENT_BODY_TICKS = 100  # how long a silent robot in range is still treated as a body (10 s at 10 Hz)
HOLD_WINDOW = 10  # real time: the hold of a command is the largest gap of my last this many decisions
HOLD_MAX_TICKS = 6  # ... at most this (simworld decays a command older than its stale_ticks, 5, to a stop)
LAG_MAX_TICKS = 10  # real time: the lag read off the newest beacon heard is at most this


@dataclass(frozen=True)
class PilotSighting:
    """The freshest pose of a group's pilot a robot knows: relayed hop by hop inside the group."""

    pilot_id: int
    epoch: int
    tick: int
    x_m: float
    y_m: float


def sighting_of(b: Beacon) -> Optional[PilotSighting]:
    """The pilot sighting a beacon relays (None when it carries none)."""
    if b.pilot_id < 0:
        return None
    return PilotSighting(b.pilot_id, b.pilot_epoch, b.pilot_tick, b.pilot_x_m, b.pilot_y_m)


def canonical_beacons(beacons: Sequence[Beacon]) -> tuple[Beacon, ...]:
    """``beacons`` sorted by (sender, tick), one per (sender, tick): the order every reduction
    over neighbours runs in. Of two different beacons for one (sender, tick) (only a forger
    sends those) the one with the smaller field tuple is kept, whatever order they came in."""
    beacons = tuple(beacons)
    keys = [(b.sender, b.tick) for b in beacons]
    if all(k < k1 for k, k1 in zip(keys, keys[1:])):  # in order already (as the node hands them over)
        return beacons
    unique: dict[tuple[int, int], Beacon] = {}
    for b in beacons:
        k = (b.sender, b.tick)
        old = unique.get(k)
        if old is None or (old != b and dataclasses.astuple(b) < dataclasses.astuple(old)):
            unique[k] = b
    return tuple(unique[k] for k in sorted(unique))


def canonical_targets(targets: Sequence[Target]) -> tuple[Target, ...]:
    return tuple(sorted(targets, key=lambda t: t.id))


def obstacle_cells_of(sense: Sense) -> np.ndarray:
    """``Sense.obstacle_cells`` (flat x, y pairs) as an int array (k, 2)."""
    return np.array(sense.obstacle_cells, dtype=np.int64).reshape(-1, 2)


class Brain(Protocol):
    """A robot controller: one ``Observation`` in, one ``Command`` out, per tick."""

    def step(self, obs: Observation) -> Command: ...


@dataclass(frozen=True)
class Decision:
    command: Command
    epoch: int
    group: int  # -1: no group
    is_pilot: bool
    pilot_id: int  # -1: none
    followed_epoch: int  # epoch of the pilot sighting obeyed (-1: none)


@dataclass(frozen=True)
class Assignment:
    """A grouping as the robot holds it: ``group_of`` robot -> target id, ``pilot_of`` target ->
    robot, valid from ``epoch``."""

    epoch: int
    group_of: dict[int, int]
    pilot_of: dict[int, int]


class Grouping(Protocol):
    """The sub-group state machine a shoal robot runs (``agent.core.gossip.GossipGrouping``)."""

    def outgoing(self, sense: Sense) -> bytes: ...

    def incoming(self, sense: Sense, beacons: Sequence[Beacon], backlog: Sequence[Beacon] = (),
                 gone: Collection[int] = ()) -> None: ...

    def assignment(self) -> Optional["Assignment"]: ...


class RobotAgent:
    """A robot: ``method`` "shoal" (the paper) or "fira" (the baseline)."""

    def __init__(self, robot_id: int, params: BrainParams, world_size_cells: tuple[int, int], dt_s: float,
                 run_seed: int, method: str = "shoal", grouping: Optional[Grouping] = None,
                 physics: Physics = Physics(), realtime: bool = False):
        """``realtime``: the real-time clock (``RobotConfig.clock``): beacons of different ticks
        are extrapolated to mine and the command knows how long it may stay in force
        (``agent.core.brain``); lockstep reads none of it."""
        self.robot_id = robot_id
        self.params = params
        self.physics = physics
        self.dt_s = dt_s
        self.method = method
        rng = np.random.default_rng(np.random.SeedSequence(run_seed, spawn_key=(robot_id,)))
        self.brain: Brain
        if method == "shoal":
            from agent.core.brain import ShoalBrain

            self.brain = ShoalBrain(robot_id, params, world_size_cells, dt_s, physics=physics, realtime=realtime)
        elif method == "fira":
            from agent.core.fira import FiraBrain

            self.brain = FiraBrain(robot_id, params, world_size_cells, dt_s, rng, physics=physics)
        else:
            raise ValueError(f"unknown method {method!r} (expected 'shoal' or 'fira')")
        self.grouping = grouping  # a gossip state machine, or None for central assignment
        self.assignment: Optional[Assignment] = None
        self.sighting: Optional[PilotSighting] = None
        self._last_heard: dict[int, Beacon] = {}
        self._last_body: dict[int, tuple[int, Body]] = {}  # robot -> (my tick, the body I last sensed of it)
        self.realtime = realtime
        self._speed_mps = 0.0  # my last command's speed: what my next beacon says I drive at
        self._decided: list[int] = []  # real time: the ticks of my last decisions (HOLD_WINDOW + 1)
        # the epoch in which I last heard a neighbour claim a newer epoch: a pilot of it steps down
        self._superseded_epoch = -1
        self._mates: tuple[Optional[Assignment], int, tuple[int, ...]] = (None, -1, ())  # (of, group, mates)

    # -- central path (tests, oracle) ----------------------------------------------------------
    def assign(self, assignment: Assignment) -> None:
        """Set the grouping directly (central SOM oracle; the gossip state machine replaces it)."""
        self.assignment = assignment

    # -- per tick ------------------------------------------------------------------------------
    def beacon(self, sense: Sense, sent_ns: int = 0) -> Beacon:
        """My beacon of tick ``sense.tick``, stamped ``sent_ns`` (the node's publish time; 0 in
        the pure core and in-process)."""
        a = self.current_assignment()
        epoch, group, is_pilot = self._claim(a)
        gossip = self.grouping.outgoing(sense) if self.grouping is not None else b""
        sighting = self.sighting
        if is_pilot:
            sighting = PilotSighting(self.robot_id, epoch, sense.tick, sense.x_m, sense.y_m)
        p = sighting
        return Beacon(sender=self.robot_id, tick=sense.tick, x_m=sense.x_m, y_m=sense.y_m,
                      heading_rad=sense.heading_rad, epoch=epoch, group=group, is_pilot=is_pilot,
                      pilot_id=p.pilot_id if p else -1, pilot_epoch=p.epoch if p else -1,
                      pilot_tick=p.tick if p else -1, pilot_x_m=p.x_m if p else 0.0,
                      pilot_y_m=p.y_m if p else 0.0, gossip=gossip, sent_ns=sent_ns, speed_mps=self._speed_mps)

    def decide(self, sense: Sense, beacons: Sequence[Beacon],
               gossip_backlog: Sequence[Beacon] = (), gone: Collection[int] = ()) -> Decision:
        """``beacons``: this tick's, any order (put in canonical order here). ``gossip_backlog``:
        beacons superseded before this decision (real time); only their gossip is used. ``gone``:
        robots whose liveliness the runtime sees lost (see ``GossipGrouping.incoming``)."""
        beacons = canonical_beacons(beacons)
        backlog = canonical_beacons(gossip_backlog)
        targets = canonical_targets(sense.targets)
        if self.grouping is not None:
            self.grouping.incoming(sense, beacons, backlog, frozenset(gone))
        a = self.current_assignment()
        mine = a.epoch if a is not None else -1
        self._superseded_epoch = mine if self._newer_epoch_heard(mine, beacons) else -1
        epoch, group, is_pilot = self._claim(a)
        role = None
        pilot_id = -1
        followed = -1
        if a is not None and group >= 0:
            pilot_id = a.pilot_of.get(group, -1)
            self._update_sighting(a.epoch, pilot_id, sense, beacons)
            target = next((t for t in targets if t.id == group), None)
            if target is not None:
                pilot_xy = None
                if self.sighting is not None and self.sighting.pilot_id == pilot_id:
                    pilot_xy = (self.sighting.x_m, self.sighting.y_m)
                    followed = self.sighting.epoch
                mates = self._mates_of(a, group)
                role = Role(a.epoch, group, pilot_id, group, (target.x_m, target.y_m),
                            holding=not target.open, pilot_xy_m=pilot_xy, mates=mates)
        lag, hold = self._lag_and_hold(sense.tick, beacons) if self.realtime else (0, 1)
        obs = Observation(
            tick=sense.tick, x_m=sense.x_m, y_m=sense.y_m, heading_rad=sense.heading_rad,
            obstacle_cells=obstacle_cells_of(sense), targets=targets,
            neighbours=self._neighbours(sense, beacons), role=role, lag_ticks=lag, hold_ticks=hold)
        command = self.brain.step(obs)  # the shoal brain holds still while it has no role
        self._speed_mps = min(max(float(command.speed_mps), 0.0), self.physics.V_max_mps)
        return Decision(command, epoch, group, is_pilot, pilot_id, followed)

    # -- helpers -------------------------------------------------------------------------------
    def _neighbours(self, sense: Sense, beacons: Sequence[Beacon]) -> tuple[NeighbourPose, ...]:
        """This tick's beacons, plus robots in range that fell silent (paused, hung): a silent
        robot is still a body where it was last heard, for repulsion and the robot guard, for up
        to ``SILENT_BODY_TICKS`` ticks. Each with its beacon's age (my tick minus its tick) and
        speed. Plus the bodies my proximity sensing reports (``Sense.bodies``: robots I do not
        hear, dropped from the run or cut off by a partition): where they are at my Sense's tick
        (age 0), speed unknown (0), whatever I last heard of them. A silent robot in range that
        I sensed as a body more recently than I heard it (it was dropped and is live again, its
        first beacon not in yet) is that body, of its age: a dropped robot is held still, so that
        is where it stands, not where its last beacon put it. Sorted by id."""
        t = sense.tick
        for b in beacons:
            old = self._last_heard.get(b.sender)
            if old is None or b.tick >= old.tick:
                self._last_heard[b.sender] = b
        for body in sense.bodies:
            self._last_body[body.id] = (t, body)
        fresh = {b.sender for b in beacons}
        out = [NeighbourPose(b.sender, b.x_m, b.y_m, b.heading_rad, t - b.tick, b.speed_mps) for b in beacons]
        for rid in sorted(sense.in_range):
            if rid in fresh:
                continue
            old = self._last_heard.get(rid)
            sensed = self._last_body.get(rid)
            if sensed is not None and (old is None or sensed[0] >= old.tick) and t - sensed[0] <= SILENT_BODY_TICKS:
                body = sensed[1]
                out.append(NeighbourPose(rid, body.x_m, body.y_m, body.heading_rad, t - sensed[0], 0.0))
            elif old is not None and t - old.tick <= SILENT_BODY_TICKS:
                out.append(NeighbourPose(rid, old.x_m, old.y_m, old.heading_rad, t - old.tick, old.speed_mps))
        listed = {n.robot_id for n in out}
        out += [NeighbourPose(b.id, b.x_m, b.y_m, b.heading_rad, 0, 0.0) for b in sense.bodies
                if b.id not in listed and b.id != self.robot_id]
        return tuple(sorted(out, key=lambda n: n.robot_id))

    def _lag_and_hold(self, tick: int, beacons: Sequence[Beacon]) -> tuple[int, int]:
        """Real time: (how many ticks the newest beacon heard is ahead of my sensing, how many
        ticks my command may stay in force: the largest gap between my last decisions), bounded
        by ``LAG_MAX_TICKS`` and ``HOLD_MAX_TICKS``."""
        newest = max((b.tick for b in beacons), default=tick)
        lag = min(max(newest - tick, 0), LAG_MAX_TICKS)
        self._decided = (self._decided + [tick])[-(HOLD_WINDOW + 1):]
        gaps = [b - a for a, b in zip(self._decided, self._decided[1:])]
        hold = min(max(gaps, default=1), HOLD_MAX_TICKS)
        return lag, max(hold, 1)

    def _mates_of(self, a: Assignment, group: int) -> tuple[int, ...]:
        """The other members of ``group`` in ``a``, sorted; kept while the assignment object and
        the group are the same (an assignment is made once per epoch, and never changed)."""
        of, g, mates = self._mates
        if of is not a or g != group:
            mates = tuple(sorted(r for r, gr in a.group_of.items() if gr == group and r != self.robot_id))
            self._mates = (a, group, mates)
        return mates

    def current_assignment(self) -> Optional[Assignment]:
        if self.grouping is not None:
            return self.grouping.assignment()
        return self.assignment

    def _claim(self, a: Optional[Assignment]) -> tuple[int, int, bool]:
        """(epoch, group, is_pilot) I claim. A pilot steps down (claims no pilot) while its epoch
        is one in which it last heard a neighbour claim a newer epoch: a pilot paused or cut off
        while the others regrouped must not lead on a superseded grouping until it catches up."""
        if a is None or self.robot_id not in a.group_of:
            return (a.epoch if a else -1), -1, False
        group = a.group_of[self.robot_id]
        return a.epoch, group, a.pilot_of.get(group) == self.robot_id and self._superseded_epoch != a.epoch

    @staticmethod
    def _newer_epoch_heard(epoch: int, beacons: Sequence[Beacon]) -> bool:
        """Did a neighbour claim an epoch with a higher counter than ``epoch`` this tick?"""
        mine = epoch_counter(epoch)
        return any(epoch_counter(b.epoch) > mine for b in beacons)

    def _update_sighting(self, epoch: int, pilot_id: int, sense: Sense, beacons: Sequence[Beacon]) -> None:
        """Keep the freshest sighting of my pilot in my epoch: its own beacon, else a relay.
        Sightings of an older epoch or of another pilot are ignored (epoch fencing). ``beacons``
        in canonical order: of two sightings of the same tick, the lower sender's wins."""
        best = self.sighting
        if best is not None and (best.pilot_id != pilot_id or best.epoch < epoch):
            best = None
        if pilot_id == self.robot_id:
            best = PilotSighting(pilot_id, epoch, sense.tick, sense.x_m, sense.y_m)
        for b in beacons:  # (a sighting is made only when it beats the best so far)
            if b.sender == pilot_id and b.is_pilot and b.epoch == epoch:
                if best is None or b.tick > best.tick:
                    best = PilotSighting(pilot_id, b.epoch, b.tick, b.x_m, b.y_m)
            elif b.pilot_id >= 0 and b.pilot_id == pilot_id and b.pilot_epoch == epoch:  # a relay
                if best is None or b.pilot_tick > best.tick:
                    best = sighting_of(b)
        self.sighting = best
