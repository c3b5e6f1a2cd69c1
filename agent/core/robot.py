"""One robot's whole mind, pure: a brain (shoal or FIRA), its grouping state, and what it tells
its neighbours. The same object runs in a robot process and in the in-process runner.

Per tick ``t`` the runtime calls, in this order:

1. ``beacon(sensed)`` -> ``BeaconOut``: what the robot publishes on its pose key for tick ``t``
   (its pose of tick ``t`` plus its group claim, its freshest pilot sighting and its gossip).
2. ``decide(sensed, beacons)`` -> ``Decision``: ``beacons`` are the tick-``t`` beacons of exactly the
   robots simworld reports in range (``sensed.in_range``), sorted by sender. The decision holds the
   command for tick ``t`` and what the robot believes (epoch, group, pilot) for the tick log.

Determinism: the output is a pure function of the constructor arguments and the inputs so far.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Collection, Optional, Sequence

import numpy as np

from agent.core.epoch import epoch_counter
from agent.core.params import Params
from agent.core.percept import Command, NeighbourPose, Observation, Role, TargetInfo


SILENT_BODY_TICKS = 100  # how long a silent robot in range is still treated as a body (10 s at 10 Hz)


@dataclass(frozen=True)
class PilotSighting:
    """The freshest pose of a group's pilot a robot knows: relayed hop by hop inside the group."""

    pilot_id: int
    epoch: int
    tick: int
    x_m: float
    y_m: float


@dataclass(frozen=True)
class SensedInput:
    """What simworld tells a robot at tick ``tick`` (own pose, sensed obstacles, targets, who is
    in range). ``targets``: (id, x, y, open)."""

    tick: int
    x_m: float
    y_m: float
    heading_rad: float
    obstacle_cells: np.ndarray
    targets: tuple[tuple[int, float, float, bool], ...]
    in_range: tuple[int, ...]


@dataclass(frozen=True)
class BeaconOut:
    sender: int
    tick: int
    x_m: float
    y_m: float
    heading_rad: float
    epoch: int
    group: int
    is_pilot: bool
    pilot: Optional[PilotSighting] = None
    gossip: bytes = b""
    # the gossip blob already parsed by whoever decoded the beacon (so it is parsed once)
    gossip_payload: object = field(default=None, compare=False, repr=False)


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


class RobotAgent:
    """A robot: ``method`` "shoal" (the paper) or "fira" (the baseline)."""

    def __init__(self, robot_id: int, params: Params, world_size_cells: tuple[int, int], dt_s: float,
                 run_seed: int, method: str = "shoal", grouping=None):
        self.robot_id = robot_id
        self.params = params
        self.dt_s = dt_s
        self.method = method
        rng = np.random.default_rng(np.random.SeedSequence(run_seed, spawn_key=(robot_id,)))
        if method == "shoal":
            from agent.core.brain import ShoalBrain

            self.brain = ShoalBrain(robot_id, params, world_size_cells, dt_s)
        elif method == "fira":
            from agent.core.fira import FiraBrain

            self.brain = FiraBrain(robot_id, params, world_size_cells, dt_s, rng)
        else:
            raise ValueError(f"unknown method {method!r} (expected 'shoal' or 'fira')")
        self.grouping = grouping  # a gossip state machine, or None for central assignment
        self.assignment: Optional[Assignment] = None
        self.sighting: Optional[PilotSighting] = None
        self._last_heard: dict[int, BeaconOut] = {}
        # the epoch in which I last heard a neighbour claim a newer epoch: a pilot of it steps down
        self._superseded_epoch = -1

    # -- central path (tests, oracle) ----------------------------------------------------------
    def assign(self, assignment: Assignment) -> None:
        """Set the grouping directly (central SOM oracle; the gossip state machine replaces it)."""
        self.assignment = assignment

    # -- per tick ------------------------------------------------------------------------------
    def beacon(self, sensed: SensedInput) -> BeaconOut:
        a = self.current_assignment()
        epoch, group, is_pilot = self._claim(a)
        gossip = self.grouping.outgoing(sensed) if self.grouping is not None else b""
        sighting = self.sighting
        if is_pilot:
            sighting = PilotSighting(self.robot_id, epoch, sensed.tick, sensed.x_m, sensed.y_m)
        return BeaconOut(self.robot_id, sensed.tick, sensed.x_m, sensed.y_m, sensed.heading_rad,
                         epoch, group, is_pilot, sighting, gossip)

    def decide(self, sensed: SensedInput, beacons: Sequence[BeaconOut],
               gossip_backlog: Sequence[BeaconOut] = (), gone: Collection[int] = ()) -> Decision:
        """``gossip_backlog``: beacons superseded before this decision (real time); only their
        gossip is used. ``gone``: robots whose liveliness the runtime sees lost (see
        ``GossipGrouping.incoming``)."""
        if self.grouping is not None:
            self.grouping.incoming(sensed, beacons, gossip_backlog, gone)
        a = self.current_assignment()
        mine = a.epoch if a is not None else -1
        self._superseded_epoch = mine if self._newer_epoch_heard(mine, beacons) else -1
        epoch, group, is_pilot = self._claim(a)
        role = None
        pilot_id = -1
        followed = -1
        if a is not None and group >= 0:
            pilot_id = a.pilot_of.get(group, -1)
            self._update_sighting(a.epoch, pilot_id, sensed, beacons)
            target = next((t for t in sensed.targets if t[0] == group), None)
            if target is not None:
                pilot_xy = None
                if self.sighting is not None and self.sighting.pilot_id == pilot_id:
                    pilot_xy = (self.sighting.x_m, self.sighting.y_m)
                    followed = self.sighting.epoch
                mates = tuple(sorted(r for r, g in a.group_of.items() if g == group and r != self.robot_id))
                role = Role(a.epoch, group, pilot_id, group, (target[1], target[2]),
                            holding=not target[3], pilot_xy_m=pilot_xy, mates=mates)
        obs = Observation(
            tick=sensed.tick, x_m=sensed.x_m, y_m=sensed.y_m, heading_rad=sensed.heading_rad,
            obstacle_cells=sensed.obstacle_cells,
            targets=tuple(TargetInfo(t[0], t[1], t[2], t[3]) for t in sensed.targets),
            neighbours=self._neighbours(sensed, beacons), role=role)
        command = self.brain.step(obs)  # the shoal brain holds still while it has no role
        return Decision(command, epoch, group, is_pilot, pilot_id, followed)

    # -- helpers -------------------------------------------------------------------------------
    def _neighbours(self, sensed: SensedInput, beacons: Sequence[BeaconOut]) -> tuple[NeighbourPose, ...]:
        """This tick's beacons, plus robots in range that fell silent (paused, hung): a silent
        robot is still a body where it was last heard, for repulsion and the robot guard, for up
        to ``SILENT_BODY_TICKS`` ticks. Sorted by id."""
        for b in beacons:
            self._last_heard[b.sender] = b
        fresh = {b.sender for b in beacons}
        out = [NeighbourPose(b.sender, b.x_m, b.y_m, b.heading_rad) for b in beacons]
        for rid in sensed.in_range:
            old = self._last_heard.get(rid)
            if rid not in fresh and old is not None and sensed.tick - old.tick <= SILENT_BODY_TICKS:
                out.append(NeighbourPose(rid, old.x_m, old.y_m, old.heading_rad))
        return tuple(sorted(out, key=lambda n: n.robot_id))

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
    def _newer_epoch_heard(epoch: int, beacons: Sequence[BeaconOut]) -> bool:
        """Did a neighbour claim an epoch with a higher counter than ``epoch`` this tick?"""
        mine = epoch_counter(epoch)
        return any(epoch_counter(b.epoch) > mine for b in beacons)

    def _update_sighting(self, epoch: int, pilot_id: int, sensed: SensedInput,
                         beacons: Sequence[BeaconOut]) -> None:
        """Keep the freshest sighting of my pilot in my epoch: its own beacon, else a relay.
        Sightings of an older epoch or of another pilot are ignored (epoch fencing)."""
        best = self.sighting
        if best is not None and (best.pilot_id != pilot_id or best.epoch < epoch):
            best = None
        if pilot_id == self.robot_id:
            best = PilotSighting(pilot_id, epoch, sensed.tick, sensed.x_m, sensed.y_m)
        for b in beacons:
            cand = None
            if b.sender == pilot_id and b.is_pilot and b.epoch == epoch:
                cand = PilotSighting(pilot_id, b.epoch, b.tick, b.x_m, b.y_m)
            elif b.pilot is not None and b.pilot.pilot_id == pilot_id and b.pilot.epoch == epoch:
                cand = b.pilot
            if cand is not None and (best is None or cand.tick > best.tick):
                best = cand
        self.sighting = best
