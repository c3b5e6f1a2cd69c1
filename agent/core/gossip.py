"""Sub-groups and pilots with no one in charge: a gossip-replicated SOM (pure state machine).

Every robot keeps a *view* and exchanges it with the robots it hears, as deltas:

- **Member records** (link state): ``(robot, version, nbrs, snap_tick, x, y)`` — whom the robot
  hears (its adjacency, from beacons heard in the last ``silence_ticks`` ticks) and its position
  at the snapshot tick of the epoch it is in. A robot bumps ``version`` when either changes.
  Records flood hop by hop (each robot forwards a record version once), so they spread
  multi-hop to robots out of range of each other.
- **The epoch record**: ``(epoch, snapshot_tick, members, targets)`` — the SOM's inputs: who
  takes part and which open targets are assigned. ``epoch = counter << 16 | min(members)``, so
  the two sides of a partition never share an epoch id; a higher ``key`` wins everywhere.

The *component* of a robot is the set of robots reachable from it over mutual edges (both ends
list each other) of the records it has; the link-state view is *complete* when every robot of the
component has a record and every edge it lists is mutual (else a record is still in transit). A robot starts a new epoch
(counter + 1, snapshot = now, members = its component, targets = open targets now) when

- a target appears that the epoch does not assign (all robots learn targets at the same tick), or
- its view is complete and its component differs from the epoch's members (a death or pause —
  its neighbours stop hearing it —, an arrival, a partition or a healed partition).

A captured target does not start an epoch: its group holds still (``Role.holding``) until the
next epoch re-runs the SOM over the open targets (a new target, a membership change).

When the robot has every member's record at the epoch's snapshot tick it runs the core's
deterministic SOM (``agent.core.som``) with the epoch's seed, so every member of a component
computes the same grouping and pilots; until then it keeps the previous assignment (whose epoch
its claims carry, so robots in the newer epoch ignore them). Each beacon carries a digest of the
view; a neighbour whose digest differs for ``repair_after_ticks`` ticks gets the whole view once.

Steady-state cost per beacon: the digest (a few bytes), independent of N.
"""

from __future__ import annotations

import hashlib
import math
import struct
from dataclasses import dataclass
from typing import Optional, Sequence

import msgpack

from agent.core.params import Params
from agent.core.robot import Assignment

EPOCH_SHIFT = 16
_HISTORY_TICKS = 6000


class GossipFormatError(ValueError):
    """A gossip payload that does not follow the format below."""


@dataclass(frozen=True)
class MemberRecord:
    robot: int
    version: int
    nbrs: tuple[int, ...]
    snap_tick: int
    x_m: float
    y_m: float

    def wire(self) -> list:
        return [self.robot, self.version, list(self.nbrs), self.snap_tick, self.x_m, self.y_m]


@dataclass(frozen=True)
class EpochRecord:
    epoch: int
    snapshot_tick: int
    members: tuple[int, ...]
    targets: tuple[tuple[int, float, float], ...]

    @property
    def counter(self) -> int:
        return self.epoch >> EPOCH_SHIFT

    def key(self) -> tuple:
        """Total order: newer counter first, then earlier snapshot, then content."""
        return (self.counter, -self.snapshot_tick, self.members, self.targets)

    def wire(self) -> list:
        return [self.epoch, self.snapshot_tick, list(self.members), [list(t) for t in self.targets]]


@dataclass(frozen=True)
class GossipPayload:
    digest: int
    records: tuple[MemberRecord, ...]
    epoch: Optional[EpochRecord]


# ---------------------------------------------------------------------------------------------
# payload format: msgpack [digest:u64, records:[[robot, version, [nbrs], snap_tick, x, y]...],
#                          epoch: null | [epoch, snapshot_tick, [members], [[id, x, y]...]]]

_MAX_ID = 1 << 20


def _int(v, lo=0, hi=(1 << 63) - 1) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise GossipFormatError("integer out of range")
    return v


def _float(v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or abs(v) > 1e7:
        raise GossipFormatError("bad number")
    return float(v)


def _ids(v) -> tuple[int, ...]:
    """A sorted list of distinct robot ids (one pass; this is on every robot's hot path)."""
    if not isinstance(v, list) or len(v) > _MAX_ID:
        raise GossipFormatError("bad id list")
    if v:
        if not all(type(i) is int for i in v) or v[0] < 0 or v[-1] > _MAX_ID:
            raise GossipFormatError("id out of range")
        if any(a >= b for a, b in zip(v, v[1:])):
            raise GossipFormatError("id list not sorted and unique")
    return tuple(v)


def encode_payload(p: GossipPayload) -> bytes:
    return msgpack.packb([p.digest, [r.wire() for r in p.records], p.epoch.wire() if p.epoch else None],
                         use_bin_type=True)


def parse_payload(blob: bytes) -> GossipPayload:
    """Strictly validated decode; raises ``GossipFormatError``."""
    try:
        raw = msgpack.unpackb(blob, raw=False, strict_map_key=True, max_array_len=1 << 20)
    except Exception as exc:  # msgpack raises several types
        raise GossipFormatError(f"not msgpack: {type(exc).__name__}") from None
    if not isinstance(raw, list) or len(raw) != 3:
        raise GossipFormatError("payload must be [digest, records, epoch]")
    digest = _int(raw[0], 0, (1 << 64) - 1)
    if not isinstance(raw[1], list):
        raise GossipFormatError("records must be a list")
    records = []
    for r in raw[1]:
        if not isinstance(r, list) or len(r) != 6:
            raise GossipFormatError("record must have 6 fields")
        records.append(MemberRecord(_int(r[0], 0, _MAX_ID), _int(r[1]), _ids(r[2]), _int(r[3]),
                                    _float(r[4]), _float(r[5])))
    epoch = None
    if raw[2] is not None:
        e = raw[2]
        if not isinstance(e, list) or len(e) != 4 or not isinstance(e[3], list):
            raise GossipFormatError("epoch must be [epoch, snapshot_tick, members, targets]")
        targets = []
        for t in e[3]:
            if not isinstance(t, list) or len(t) != 3:
                raise GossipFormatError("target must be [id, x, y]")
            targets.append((_int(t[0], 0, _MAX_ID), _float(t[1]), _float(t[2])))
        members = _ids(e[2])
        epoch = EpochRecord(_int(e[0]), _int(e[1]), members, tuple(sorted(targets)))
        if not members or (epoch.epoch & 0xFFFF) != (members[0] & 0xFFFF):
            raise GossipFormatError("epoch id does not match its members")
    return GossipPayload(digest, tuple(records), epoch)


# ---------------------------------------------------------------------------------------------


class GossipGrouping:
    """The per-robot state machine. Driven by ``RobotAgent``: ``outgoing`` when the robot
    beacons at tick t, ``incoming`` with the tick-t beacons it heard, ``assignment`` any time."""

    def __init__(self, robot_id: int, params: Params, run_seed: int, dt_s: float):
        self.robot_id = robot_id
        self.params = params
        self.run_seed = run_seed
        self.records: dict[int, MemberRecord] = {}
        self.epoch: Optional[EpochRecord] = None
        self._assignment: Optional[Assignment] = None
        self._assigned_epoch: Optional[int] = None
        self._history: dict[int, tuple[float, float]] = {}
        self._first_tick: Optional[int] = None
        self._last_heard: dict[int, int] = {}
        self._fresh: dict[int, MemberRecord] = {}  # records to forward in the next beacon
        self._fresh_epoch = False
        self._push_full = False
        self._mismatch: dict[int, tuple] = {}  # neighbour -> ((mine, theirs), ticks it lasted)
        self._rev = 0  # bumped on every change of records or epoch: keys the caches below
        self._digest_cache: Optional[tuple[int, int]] = None
        self._component_cache: Optional[tuple[int, tuple]] = None
        self.rejected = 0  # gossip payloads that failed validation (counted, dropped)
        self.bytes_out = 0
        self.epochs_started = 0

    # -- runtime hooks -------------------------------------------------------------------------
    def outgoing(self, sensed) -> bytes:
        self._note_pose(sensed.tick, sensed.x_m, sensed.y_m)
        if self.robot_id not in self.records:
            rec = MemberRecord(self.robot_id, 0, (), sensed.tick, sensed.x_m, sensed.y_m)
            self.records[self.robot_id] = rec
            self._fresh[self.robot_id] = rec
            self._rev += 1
        if self._push_full:
            records = tuple(self.records[r] for r in sorted(self.records))
            epoch = self.epoch
        else:
            records = tuple(self._fresh[r] for r in sorted(self._fresh))
            epoch = self.epoch if self._fresh_epoch else None
        self._fresh.clear()
        self._fresh_epoch = False
        self._push_full = False
        blob = encode_payload(GossipPayload(self.digest(), records, epoch))
        self.bytes_out += len(blob)
        return blob

    def incoming(self, sensed, beacons: Sequence) -> None:
        tick = sensed.tick
        self._note_pose(tick, sensed.x_m, sensed.y_m)
        my_digest = self.digest()
        for b in beacons:
            self._last_heard[b.sender] = tick
            payload = getattr(b, "gossip_payload", None)
            if payload is None and b.gossip:
                try:
                    payload = parse_payload(b.gossip)
                except GossipFormatError:
                    self.rejected += 1
                    continue
            if payload is None:
                continue
            for rec in payload.records:
                if rec.robot == self.robot_id:
                    continue  # nobody speaks for me but me
                have = self.records.get(rec.robot)
                if have is None or rec.version > have.version:
                    self.records[rec.robot] = rec
                    self._fresh[rec.robot] = rec
                    self._rev += 1
            if payload.epoch is not None and (self.epoch is None or payload.epoch.key() > self.epoch.key()):
                self._adopt(payload.epoch, tick)
            if payload.digest != my_digest:
                # repair only a *stuck* mismatch: the same pair of digests for repair_after_ticks
                # ticks (in a moving swarm digests change while deltas still flow: no push then)
                pair = (my_digest, payload.digest)
                seen_pair, count = self._mismatch.get(b.sender, (None, 0))
                count = count + 1 if seen_pair == pair else 1
                self._mismatch[b.sender] = (pair, count)
                if count >= self.params.gossip.repair_after_ticks:
                    self._push_full = True
                    self._mismatch.clear()
            else:
                self._mismatch.pop(b.sender, None)
        silence = self.params.gossip.silence_ticks
        nbrs = tuple(sorted(j for j, t in self._last_heard.items() if tick - t < silence))
        mine = self.records[self.robot_id]
        if nbrs != mine.nbrs:
            self._set_own(nbrs=nbrs)
        self._maybe_new_epoch(tick, sensed.targets)
        self._maybe_assign()

    def assignment(self) -> Optional[Assignment]:
        return self._assignment

    # -- view ----------------------------------------------------------------------------------
    def component(self) -> tuple[frozenset[int], bool]:
        """(robots reachable from me over mutual edges, whether the link-state view is complete)."""
        if self._component_cache is not None and self._component_cache[0] == self._rev:
            return self._component_cache[1]
        result = self._component()
        self._component_cache = (self._rev, result)
        return result

    def _component(self) -> tuple[frozenset[int], bool]:
        seen = {self.robot_id}
        stack = [self.robot_id]
        complete = True
        while stack:
            a = stack.pop()
            ra = self.records.get(a)
            if ra is None:
                complete = False
                continue
            for b in ra.nbrs:
                rb = self.records.get(b)
                if rb is None or a not in rb.nbrs:
                    complete = False  # a record missing or not yet mutual: the view is in transit
                    continue
                if b not in seen:
                    seen.add(b)
                    stack.append(b)
        return frozenset(seen), complete

    def digest(self) -> int:
        """64-bit digest of (epoch, versions of the records of my component)."""
        if self._digest_cache is not None and self._digest_cache[0] == self._rev:
            return self._digest_cache[1]
        members, _ = self.component()
        h = hashlib.blake2b(digest_size=8)
        h.update(msgpack.packb(self.epoch.wire() if self.epoch else None))
        for r in sorted(members):
            rec = self.records.get(r)
            h.update(struct.pack("<qq", r, rec.version if rec else -1))
        value = int.from_bytes(h.digest(), "little")
        self._digest_cache = (self._rev, value)
        return value

    # -- internals -----------------------------------------------------------------------------
    def _note_pose(self, tick: int, x: float, y: float) -> None:
        if self._first_tick is None:
            self._first_tick = tick
        self._history[tick] = (x, y)
        old = tick - _HISTORY_TICKS
        if old in self._history:
            del self._history[old]

    def _pose_at(self, tick: int) -> tuple[float, float]:
        """My position at ``tick``: the latest pose I had at or before it, else my earliest."""
        if tick in self._history:
            return self._history[tick]
        earlier = [t for t in self._history if t <= tick]
        return self._history[max(earlier)] if earlier else self._history[min(self._history)]

    def _set_own(self, **changes) -> None:
        mine = self.records[self.robot_id]
        fields = dict(nbrs=mine.nbrs, snap_tick=mine.snap_tick, x_m=mine.x_m, y_m=mine.y_m)
        fields.update(changes)
        rec = MemberRecord(self.robot_id, mine.version + 1, **fields)
        self.records[self.robot_id] = rec
        self._fresh[self.robot_id] = rec
        self._rev += 1

    def _adopt(self, epoch: EpochRecord, tick: int) -> None:
        self.epoch = epoch
        self._rev += 1
        self._fresh_epoch = True
        mine = self.records[self.robot_id]
        if self.robot_id in epoch.members and mine.snap_tick != epoch.snapshot_tick:
            x, y = self._pose_at(epoch.snapshot_tick)
            self._set_own(snap_tick=epoch.snapshot_tick, x_m=x, y_m=y)

    def _maybe_new_epoch(self, tick: int, targets) -> None:
        open_targets = tuple(sorted((t[0], float(t[1]), float(t[2])) for t in targets if t[3]))
        members, complete = self.component()
        members_t = tuple(sorted(members))
        if self.epoch is None:
            if not complete:
                return
            snap = min(self.records[m].snap_tick for m in members_t)
            counter = 0
        else:
            assigned = {t[0] for t in self.epoch.targets}
            new_target = any(t[0] not in assigned for t in open_targets)
            if not new_target and (not complete or members_t == self.epoch.members):
                return
            snap = tick
            counter = self.epoch.counter + 1
        epoch = EpochRecord((counter << EPOCH_SHIFT) | (members_t[0] & 0xFFFF), snap, members_t, open_targets)
        if self.epoch is None or epoch.key() > self.epoch.key():
            self.epochs_started += 1
            self._adopt(epoch, tick)

    def _maybe_assign(self) -> None:
        e = self.epoch
        if e is None or self._assigned_epoch == e.epoch and self._assignment is not None:
            return
        positions = {}
        for m in e.members:
            rec = self.records.get(m)
            if rec is None or rec.snap_tick != e.snapshot_tick:
                return  # still gathering the snapshot
            positions[m] = (rec.x_m, rec.y_m)
        self._assignment = central_assignment(e, positions, self.params, self.run_seed)
        self._assigned_epoch = e.epoch


def central_assignment(epoch: EpochRecord, positions: dict[int, tuple[float, float]], params: Params,
                       run_seed: int) -> Assignment:
    """The SOM over an epoch's snapshot: what every member computes, and the oracle of tests."""
    from agent.core.som import som_partition, som_rng

    if not epoch.targets:
        return Assignment(epoch.epoch, {}, {})
    grouping = som_partition(positions, {t[0]: (t[1], t[2]) for t in epoch.targets}, params.som,
                             params.sensing.capture_radius_m, som_rng(run_seed, epoch.epoch))
    return Assignment(epoch.epoch, dict(grouping.group_of), dict(grouping.pilot_of))
