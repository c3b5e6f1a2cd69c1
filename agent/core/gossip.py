"""Sub-groups and pilots with no one in charge: a gossip-replicated SOM (pure state machine).

Membership is *event-driven*: nothing about the swarm's links is gossiped while nothing happens,
so a beacon in steady state carries a digest and a few heartbeat ages, whatever N is.

**Epochs and censuses.** An epoch record ``(epoch, snapshot_tick, initiator, targets)`` says: the
robots connected to ``initiator`` at ``snapshot_tick`` regroup over ``targets`` (the open targets
then). ``epoch = counter << 16 | initiator``; a higher ``key`` (counter, then the earlier
snapshot, then the initiator) wins everywhere. A robot that adopts an epoch answers with its
*census record* ``(robot, version, nbrs, snap_tick, x, y)``: whom it heard at the snapshot tick
(their beacons of that tick) and where it was then (both from its own history,
so a record is a pure function of the robot's past: any two records of one robot for one
snapshot are equal). Epoch records and census records flood hop by hop (each robot forwards a
record version once), so they reach robots out of each other's range.

The epoch's *members* are the robots reachable from the initiator over mutual edges (both ends
list each other) of census records of that snapshot; the census is *complete* when every robot
so reached has a record and so has every robot it lists. Then the robot runs the core's
deterministic SOM (``agent.core.som``) over the members' snapshot positions with the epoch's
seed: every member computes the same grouping and pilots. Until then it keeps the previous
assignment (whose epoch its claims carry, so robots in the newer epoch ignore them).

**Delta censuses.** A *full* census (above) ships every member's record: O(N) records per robot
per event. Deaths, arrivals and splits (*silent*, *gone*, *arrival*, *beat* below) are settled by a
*delta census* instead (``agent.core.delta_census``): the epoch names the **view** of the
grouping its initiator held (members, positions, adjacency: the same at every robot that computed
it), and each robot answers with its adjacency as a diff against that view (2-3 bytes when it did
not change; 8.3 on average measured at N = 100, against 20 for a record). Members
and completeness are the full census's (closure over mutual edges); the base view's members keep
their positions there, others send theirs. A robot that lacks the view asks for it (``want_view``)
and a neighbour pushes it; the initiator of an arrival pushes it at once. New targets, a census
that stalled, and views older than ``view_refresh_ticks`` take a full census (fresh positions).
Two components that meet start delta censuses over their own views; the epoch key prefers the
larger base, so the smaller side joins the larger one's census. A robot alone in its grouping
does not start the arrival census itself: it waits ``census_stall_ticks`` for the others to add it.

**What starts an epoch** (counter + 1, snapshot = now, initiator = me), each noticed locally:

- *start*: I have no epoch yet, and I heard someone or waited ``silence_ticks - 1`` ticks;
- *target*: an open target the epoch does not assign (every robot learns targets at one tick);
  a captured target does not: its group holds (``Role.holding``) until the next epoch;
- *silent*: a neighbour fell silent (``silence_ticks``) while it was closer than
  ``comm_radius_m - range_margin_m`` minus what both of us can drive in that time: it cannot
  have left my range by moving, so it died, hung, or a partition cut us (unless I last heard it
  before my epoch's snapshot: that census already goes without it);
- *gone*: the runtime reports that a member's liveliness was lost (its process died, or hung
  past its lease) after my epoch's snapshot: wherever it was, even at the edge of range;
- *arrival*: once my census is complete, I hear a robot that is not a member (an arrival, a
  resumed robot, a healed partition), or I am not a member myself;
- *beat*: a heartbeat stopped (below): a pilot or the root left my component, typically a split
  by motion that no *silent* event sees (the last link broke at the edge of range);
- *census stall*: my census is incomplete and no new record of it arrived for
  ``census_stall_ticks`` ticks: a link it flooded over broke (the swarm split while it ran) or a
  robot it lists died before answering. In a fixed graph records arrive at most 2 ticks apart;
  after 2 ticks without one I ask my neighbours for the records I lack (``want``: a flood over a
  graph that changes while it runs misses robots that link up after their neighbours forwarded).

An event is ignored when the epoch I hold already has a snapshot at or after it (someone else
started the census for it). Concurrent starts resolve by ``key``.

**Heartbeats.** The epoch's *sources* are its pilots and its root (lowest member). Each source
beats with its tick; every member forwards the freshest beat tick it knows of each of its sources
as ``(source, age)`` in its beacon (at most targets + 1 pairs, not N). A beat is a fact about a
robot ("alive at tick t"), valid in any epoch, so a source that stays a source across epochs
(the root usually does) keeps being watched without a gap. A source whose beat has not advanced for
``beat_silence_ticks`` ticks (counted from when its first beat can arrive: twice its hop distance
in the census after my assignment), plus the age its beat had when it last advanced (my hop
distance from it: the robot nearest a break notices first and its census reaches the farther
ones before they would start their own), has left my component.

Each beacon carries a digest of (epoch, census versions); a neighbour whose digest differs for
2 ticks gets my epoch record again (concurrent epochs of one census: the higher one may not have
reached it), and for ``repair_after_ticks`` ticks the whole view once.

Costs: steady state a digest plus one heartbeat age per source, independent of N; each event
costs every robot one forward of each member's entry: a 20-byte record for a full census, a
few-byte adjacency diff for a delta census (O(N) bytes once, as any agreement on an N-member
snapshot must; the delta census shrinks the constant).

Limits (by design): without liveliness (*gone*), a member that dies while every neighbour has it
at the edge of range, and that is neither a pilot nor the root, is not noticed until the next
epoch (its group goes on without it); the *silent* rule trusts ``comm_radius_m`` as the robot's
model of its radio. A split by motion right after an assignment is noticed up to 2·hops (in the
old component) later than ``shoal check``'s bound assumes: a new source's first beat is waited for
that long. Hearing is assumed symmetric: a one-way link (a custom hearing filter) makes the robot
that is listed but never heard restart its census every ``census_stall_ticks``.
"""

from __future__ import annotations

import functools

import hashlib
import math
import struct
from dataclasses import dataclass
from typing import Collection, Optional, Sequence

import msgpack

from agent.core.epoch import epoch_counter, epoch_id
from agent.core.params import BrainParams
from wire.messages import MAX_TARGETS
from wire.physics import Physics
from agent.core.delta_census import DeltaBlock, DeltaCensus, DeltaEntry, View, mutual_closure, view_id
from agent.core.robot import Assignment

_HISTORY_TICKS = 6000
_AGE_UNKNOWN = 0xFFFF  # heartbeat ages are clamped below this; a clamped age is no beat
EVENT_CAUSES = ("start", "target", "silent", "gone", "arrival", "beat", "census_stall")
# events a delta census over my grouping's view can settle (the others need fresh positions)
DELTA_CAUSES = ("silent", "gone", "arrival", "beat")  # a stalled census takes a full one: it always completes
_VIEWS_KEPT = 4  # views of the last assigned epochs kept as bases of delta censuses
_DELTAS_KEPT = 6  # delta censuses kept (mine and the last offered ones: I may adopt them later)


class GossipFormatError(ValueError):
    """A gossip payload that does not follow the format below."""


POSITION_QUANTUM_M = 0.01  # census positions are whole centimetres (the SOM needs no finer)


def quantise_m(v: float) -> float:
    """``v`` rounded to the census position quantum; ``quantise_m(k * q) == k * q`` on the wire."""
    return round(v / POSITION_QUANTUM_M) * POSITION_QUANTUM_M


@dataclass(frozen=True)
class MemberRecord:
    """A robot's census answer for the snapshot ``snap_tick``: its adjacency then and its position."""

    robot: int
    version: int
    nbrs: tuple[int, ...]
    snap_tick: int
    x_m: float
    y_m: float

    def wire(self) -> list:
        """Positions go as integer centimetres (3 bytes each instead of 9): a record's position is
        quantised to ``POSITION_QUANTUM_M`` when it is made, so the wire form is exact."""
        return [self.robot, self.version, list(self.nbrs), self.snap_tick,
                round(self.x_m / POSITION_QUANTUM_M), round(self.y_m / POSITION_QUANTUM_M)]


@dataclass(frozen=True)
class EpochRecord:
    """``base`` < 0: a full census settles the epoch; else a delta census over the view with id
    ``base`` (``agent.core.delta_census``)."""

    epoch: int
    snapshot_tick: int
    initiator: int
    targets: tuple[tuple[int, float, float], ...]
    base: int = -1
    base_size: int = 0  # members of the base view: of two concurrent merges the larger base wins

    @property
    def counter(self) -> int:
        return epoch_counter(self.epoch)

    def key(self) -> tuple:
        """Total order: newer counter first, then the larger base view (when two components meet,
        the smaller one joins the larger one's delta census, not the other way round), then
        earlier snapshot, then initiator, then content."""
        return (self.counter, self.base_size, -self.snapshot_tick, self.initiator, self.targets, self.base)

    def wire(self) -> list:
        out = [self.epoch, self.snapshot_tick, self.initiator,
               [[k, _coordinate_wire(x), _coordinate_wire(y)] for k, x, y in self.targets]]
        return out + [self.base, self.base_size] if self.base >= 0 else out


def _coordinate_wire(v: float):
    """A target coordinate as integer centimetres when that is exact (``k / 100 == v``: 3 bytes
    instead of 9), else the float itself. ``_coordinate`` inverts it bit for bit."""
    k = round(v * 100)
    return k if abs(k) < _MAX_CM and k / 100 == v else v


def _coordinate(v) -> float:
    return _int(v, -_MAX_CM, _MAX_CM) / 100 if isinstance(v, int) and not isinstance(v, bool) else _float(v)


@dataclass(frozen=True)
class GossipPayload:
    digest: int
    records: tuple[MemberRecord, ...]
    epoch: Optional[EpochRecord]
    beats: tuple[tuple[int, int], ...] = ()  # (source robot, age in ticks of its freshest beat known)
    want_snap: int = -1  # census records the sender lacks: robots ``want`` at snapshot ``want_snap``
    want: tuple[int, ...] = ()
    delta: Optional[DeltaBlock] = None  # entries of the sender's delta census
    view: Optional[View] = None  # a base view pushed to a neighbour that asked for it
    want_view: int = -1  # the id of a view the sender lacks (-1: none)


# ---------------------------------------------------------------------------------------------
# payload format: msgpack [digest:u64, records:[[robot, version, [nbrs], snap_tick, x_cm, y_cm]...],
#                          epoch: null | [epoch, snapshot_tick, initiator, [[id, x, y]...] (, base, base_size)],
#                                 (a target coordinate is an int in cm when that is exact, else a float)
#                          beats: [source, age:u16, source, age...], want: null | [snap_tick, [robot...]]
#                          (, [delta: null | [snap_tick, base, [[robot, added..., ~removed...]
#                                                              | [[robot, x_cm, y_cm], nbrs...]...]],
#                                 (~r = -1 - r: a removed id is stored negative, one flat list an entry)
#                              view: null | [view_id, born_tick, [[robot, x_cm, y_cm, [nbrs...]]...]],
#                              want_view: view_id | -1])]
# the sixth element is left out when it would be [null, null, -1] (a quiet beacon stays small)

_MAX_ID = 1 << 20
_MAX_CM = 10**9  # positions within +-10,000 km
_MAX_WANT = 16  # census records one beacon may ask for


def quiet_payload_bound_bytes(targets: int) -> int:
    """Largest steady-state payload (nothing in flight) for robot ids < 2^16: msgpack array 1,
    digest 9, empty records 1, nil epoch 1, nil want 1, beats array 3 + (targets + 1) pairs of at
    most 3 + 1 bytes (an id, an age below 128). Independent of N."""
    return 16 + 4 * (targets + 1)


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


def _cm(v: float) -> int:
    return round(v / POSITION_QUANTUM_M)


def encode_payload(p: GossipPayload) -> bytes:
    want = [p.want_snap, list(p.want)] if p.want else None
    out = [p.digest, [r.wire() for r in p.records], p.epoch.wire() if p.epoch else None,
           [v for b in p.beats for v in b], want]
    if p.delta is not None or p.view is not None or p.want_view >= 0:
        delta = None
        if p.delta is not None:
            delta = [p.delta.snap, p.delta.base,
                     [[e.robot, *e.added, *(-1 - r for r in e.removed)] if e.position is None
                      else [[e.robot, _cm(e.position[0]), _cm(e.position[1])], *e.added]
                      for e in p.delta.entries]]
        view = None
        if p.view is not None:
            view = [p.view.view_id, p.view.born_tick,
                    [[r, _cm(x), _cm(y), list(n)] for r, (x, y), n in zip(p.view.members, p.view.positions,
                                                                          p.view.nbrs)]]
        out.append([delta, view, p.want_view])
    return msgpack.packb(out, use_bin_type=True)


def _position(x_cm, y_cm) -> tuple[float, float]:
    return (_int(x_cm, -_MAX_CM, _MAX_CM) * POSITION_QUANTUM_M, _int(y_cm, -_MAX_CM, _MAX_CM) * POSITION_QUANTUM_M)


def _parse_delta(v) -> Optional[DeltaBlock]:
    if v is None:
        return None
    if not isinstance(v, list) or len(v) != 3 or not isinstance(v[2], list):
        raise GossipFormatError("delta must be [snap_tick, base, [entry...]]")
    entries = []
    for e in v[2]:
        if not isinstance(e, list) or not e:
            raise GossipFormatError("a delta entry must be [robot, added..., ~removed...] or [[robot, x_cm, y_cm], nbrs...]")
        if isinstance(e[0], list):
            if len(e[0]) != 3:
                raise GossipFormatError("a full-form delta entry starts with [robot, x_cm, y_cm]")
            entries.append(DeltaEntry(_int(e[0][0], 0, _MAX_ID), _ids(e[1:]), (), _position(e[0][1], e[0][2])))
            continue
        ids = [_int(r, -_MAX_ID - 1, _MAX_ID) for r in e[1:]]
        added = _ids([r for r in ids if r >= 0])  # in order, no repeats
        removed = _ids(sorted(-1 - r for r in ids if r < 0))
        entries.append(DeltaEntry(_int(e[0], 0, _MAX_ID), added, removed))
    return DeltaBlock(_int(v[0]), _int(v[1]), tuple(entries))


def _parse_view(v) -> Optional[View]:
    if v is None:
        return None
    if not isinstance(v, list) or len(v) != 3 or not isinstance(v[2], list) or not v[2]:
        raise GossipFormatError("view must be [view_id, born_tick, [[robot, x_cm, y_cm, [nbrs]]...]] (not empty)")
    members, positions, nbrs = [], [], []
    for e in v[2]:
        if not isinstance(e, list) or len(e) != 4:
            raise GossipFormatError("a view entry must be [robot, x_cm, y_cm, [nbrs]]")
        members.append(_int(e[0], 0, _MAX_ID))
        positions.append(_position(e[1], e[2]))
        nbrs.append(_ids(e[3]))
    if any(a >= b for a, b in zip(members, members[1:])):
        raise GossipFormatError("view members not sorted and unique")
    return View(_int(v[0]), tuple(members), tuple(positions), tuple(nbrs), _int(v[1]))


@functools.lru_cache(maxsize=4096)
def parse_payload(blob: bytes) -> GossipPayload:
    """Strictly validated decode; raises ``GossipFormatError``. Cached: the edge validates every
    beacon's blob and the state machine reads it again; a payload is immutable, so one parse
    serves both (and, in one process, every receiver of the same blob)."""
    try:
        raw = msgpack.unpackb(blob, raw=False, strict_map_key=True, max_array_len=1 << 20)
    except Exception as exc:  # msgpack raises several types
        raise GossipFormatError(f"not msgpack: {type(exc).__name__}") from None
    if not isinstance(raw, list) or len(raw) not in (5, 6):
        raise GossipFormatError("payload must be [digest, records, epoch, beats, want(, census ext)]")
    digest = _int(raw[0], 0, (1 << 64) - 1)
    if not isinstance(raw[1], list):
        raise GossipFormatError("records must be a list")
    records = []
    for r in raw[1]:
        if not isinstance(r, list) or len(r) != 6:
            raise GossipFormatError("record must have 6 fields")
        records.append(MemberRecord(_int(r[0], 0, _MAX_ID), _int(r[1]), _ids(r[2]), _int(r[3]),
                                    _int(r[4], -_MAX_CM, _MAX_CM) * POSITION_QUANTUM_M,
                                    _int(r[5], -_MAX_CM, _MAX_CM) * POSITION_QUANTUM_M))
    epoch = None
    if raw[2] is not None:
        e = raw[2]
        if not isinstance(e, list) or len(e) not in (4, 6) or not isinstance(e[3], list):
            raise GossipFormatError("epoch must be [epoch, snapshot_tick, initiator, targets(, base, base_size)]")
        targets = []
        for t in e[3]:
            if not isinstance(t, list) or len(t) != 3:
                raise GossipFormatError("target must be [id, x, y]")
            targets.append((_int(t[0], 0, _MAX_ID), _coordinate(t[1]), _coordinate(t[2])))
        epoch = EpochRecord(_int(e[0]), _int(e[1]), _int(e[2], 0, _MAX_ID), tuple(sorted(targets)),
                            _int(e[4]) if len(e) == 6 else -1, _int(e[5], 1, _MAX_ID) if len(e) == 6 else 0)
        if epoch.epoch != epoch_id(epoch_counter(epoch.epoch), epoch.initiator):
            raise GossipFormatError("epoch id does not match its initiator")
    if not isinstance(raw[3], list) or len(raw[3]) > 2 * (MAX_TARGETS + 1) or len(raw[3]) % 2:
        raise GossipFormatError("beats must be a short list of (source, age) pairs")
    beats = []
    for source, age in zip(raw[3][0::2], raw[3][1::2]):
        beats.append((_int(source, 0, _MAX_ID), _int(age, 0, _AGE_UNKNOWN)))
    want_snap, want = -1, ()
    if raw[4] is not None:
        w = raw[4]
        if not isinstance(w, list) or len(w) != 2 or not isinstance(w[1], list) or len(w[1]) > _MAX_WANT:
            raise GossipFormatError(f"want must be [snap_tick, [robot...]] with at most {_MAX_WANT} robots")
        want_snap, want = _int(w[0]), _ids(w[1])
    delta, view, want_view = None, None, -1
    if len(raw) == 6:
        x = raw[5]
        if not isinstance(x, list) or len(x) != 3:
            raise GossipFormatError("census ext must be [delta, view, want_view]")
        delta, view = _parse_delta(x[0]), _parse_view(x[1])
        want_view = -1 if x[2] == -1 else _int(x[2])
    return GossipPayload(digest, tuple(records), epoch, tuple(beats), want_snap, want, delta, view, want_view)


# ---------------------------------------------------------------------------------------------


class GossipGrouping:
    """The per-robot state machine. Driven by ``RobotAgent``: ``outgoing`` when the robot
    beacons at tick t, ``incoming`` with the tick-t beacons it heard (each with the sender's
    position), ``assignment`` any time."""

    def __init__(self, robot_id: int, params: BrainParams, run_seed: int, dt_s: float,
                 physics: Physics = Physics()):
        self.robot_id = robot_id
        self.params = params
        self.physics = physics
        self.run_seed = run_seed
        g = params.gossip
        # a neighbour silent closer than this cannot have driven out of range (module doc, *silent*)
        self._stay_radius_m = (physics.comm_radius_m - g.range_margin_m
                               - 2.0 * physics.V_max_mps * g.silence_ticks * dt_s)
        self.records: dict[int, MemberRecord] = {}
        self.epoch: Optional[EpochRecord] = None
        self._census_moved = 0  # tick a record of my current census last arrived (or I adopted it)
        self._assignment: Optional[Assignment] = None
        self._assigned_epoch: Optional[int] = None
        self._members: tuple[int, ...] = ()
        self._history: dict[int, tuple[float, float, tuple[int, ...]]] = {}  # tick -> (x, y, nbrs)
        self._first_tick: Optional[int] = None
        self._last_heard: dict[int, int] = {}
        self._last_xy: dict[int, tuple[float, float]] = {}
        self._nbrs: tuple[int, ...] = ()
        self._want: tuple[int, ...] = ()  # census records I lack and ask my neighbours for
        self._pending: Optional[tuple[EpochRecord, int]] = None  # an offered epoch, when offered
        self._foreign_counter = -1  # highest counter of an epoch offered to me that excluded me
        self._fresh: dict[int, MemberRecord] = {}  # records to forward in the next beacon
        self._fresh_epoch = False
        self._push_full = False
        self._mismatch: dict[int, tuple] = {}  # neighbour -> ((mine, theirs), ticks it lasted)
        # heartbeats of the assigned epoch's sources (pilots and root)
        self._sources: tuple[int, ...] = ()
        self._beat: dict[int, int] = {}  # source -> freshest beat tick known
        self._beat_moved: dict[int, int] = {}  # source -> tick its beat last advanced here
        self._beat_age: dict[int, int] = {}  # source -> age of its beat then (~ my hops from it)
        self._watch_from: dict[int, int] = {}  # source -> tick from which its silence counts
        self._gone_since: dict[int, int] = {}  # robot whose liveliness is lost -> tick I was told
        self._views: dict[int, View] = {}  # view id -> SOM input of my last assigned epochs (bases)
        self._view_id = -1  # the view of my assignment
        self._settled: Optional[View] = None  # my epoch's result, pushed by a neighbour (I lack its base)
        self._deltas: dict[tuple[int, int], DeltaCensus] = {}  # (snapshot, base) -> census: mine, offered
        self._want_view = -1  # the base view I lack and ask my neighbours for
        self._push_view = -1  # a view a neighbour asked for, sent in my next beacon
        self._lone_since: Optional[int] = None  # alone in my grouping, I have heard others since
        self._rev = 0  # bumped on every change of records or epoch: keys the digest cache
        self._digest_cache: Optional[tuple[int, int]] = None
        self.rejected = 0  # gossip payloads that failed validation (counted, dropped)
        self.bytes_out = 0
        self.quiet_beacons = 0  # beacons with nothing in flight (no record, epoch or want): steady state
        self.quiet_bytes = 0
        self.epochs_started = 0
        self.events: dict[str, int] = {c: 0 for c in EVENT_CAUSES}  # epochs I started, by cause

    # -- runtime hooks -------------------------------------------------------------------------
    def outgoing(self, sensed) -> bytes:
        if self._push_full:
            records = tuple(self.records[r] for r in sorted(self.records))
            epoch = self.epoch
        else:
            records = tuple(self._fresh[r] for r in sorted(self._fresh))
            epoch = self.epoch if self._fresh_epoch else None
        st = self._my_delta()
        delta = st.take_fresh(everything=self._push_full) if st is not None else None
        view = self._views.get(self._push_view)
        self._push_view = -1
        self._fresh.clear()
        self._fresh_epoch = False
        self._push_full = False
        if self.robot_id in self._sources:
            self._beat[self.robot_id] = sensed.tick
        beats = tuple((s, min(max(sensed.tick - self._beat[s], 0), _AGE_UNKNOWN - 1))
                      for s in self._sources if s in self._beat)
        want_snap = self.epoch.snapshot_tick if self._want else -1
        blob = encode_payload(GossipPayload(self.digest(), records, epoch, beats, want_snap, self._want,
                                            delta, view, self._want_view))
        self.bytes_out += len(blob)
        if not records and epoch is None and not self._want and delta is None and view is None \
                and self._want_view < 0:
            self.quiet_beacons += 1
            self.quiet_bytes += len(blob)
        return blob

    def incoming(self, sensed, beacons: Sequence, backlog: Sequence = (), gone: Collection[int] = ()) -> None:
        """``beacons``: this tick's, one per robot heard. ``backlog``: older beacons the runtime
        received but superseded before this decision (real time): their gossip is taken, their
        hearing is not (adjacency and liveness come from ``beacons`` only). ``gone``: the robots
        whose liveliness the runtime sees lost now (all of them, not only new ones; a robot that
        comes back leaves the set)."""
        tick = sensed.tick
        self._gone_since = {r: self._gone_since.get(r, tick) for r in gone if r != self.robot_id}
        my_digest = self.digest()
        before = dict(self._beat)
        best: Optional[EpochRecord] = None
        new_snaps: set[int] = set()
        blocks: list[DeltaBlock] = []
        wants: list[tuple[int, tuple[int, ...]]] = []  # (snap, robots)
        views: list[View] = []
        for b, current in [(b, False) for b in backlog] + [(b, True) for b in beacons]:
            if current:
                self._last_heard[b.sender] = tick
                self._last_xy[b.sender] = (b.x_m, b.y_m)
            payload = None
            if b.gossip:  # validated at the edge already (the node); a parse is cached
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
                    new_snaps.add(rec.snap_tick)
            e = payload.epoch
            if e is not None and (self.epoch is None or e.key() > self.epoch.key()) and (
                    best is None or e.key() > best.key()):
                best = e
            for r in payload.want:  # a neighbour's census is stuck without these: send mine
                rec = self.records.get(r)
                if rec is not None and rec.snap_tick == payload.want_snap:
                    self._fresh[r] = rec
            if payload.want:
                wants.append((payload.want_snap, payload.want))
            if payload.delta is not None:
                blocks.append(payload.delta)
            if payload.view is not None:
                views.append(payload.view)
            if payload.want_view >= 0:
                if payload.want_view in self._views:
                    self._push_view = payload.want_view
                elif (self.epoch is not None and self.epoch.base == payload.want_view
                      and self._assigned_current()):
                    self._push_view = self._view_id  # the census's result stands in for its base
            for s, age in payload.beats:  # "s was alive at tick b.tick - age": true in any epoch
                if age >= _AGE_UNKNOWN - 1:  # clamped: too old to be a beat (never "advances" one)
                    continue
                if b.tick - age > self._beat.get(s, -1):
                    self._beat[s] = b.tick - age
            if not current:
                continue
            if payload.digest == my_digest:
                self._mismatch.pop(b.sender, None)
            else:
                # repair only a *stuck* mismatch: the same pair of digests for repair_after_ticks
                # ticks (while a census floods digests change: no push then)
                pair = (my_digest, payload.digest)
                seen_pair, count = self._mismatch.get(b.sender, (None, 0))
                count = count + 1 if seen_pair == pair else 1
                self._mismatch[b.sender] = (pair, count)
                if count == 2 and self.epoch is not None:
                    self._fresh_epoch = True  # cheap first: a sibling epoch the flood did not carry here
                if count >= self.params.gossip.repair_after_ticks:
                    self._push_full = True
                    self._mismatch.clear()
        for s, t in self._beat.items():
            if t > before.get(s, -1):
                self._beat_moved[s] = tick
                self._beat_age[s] = tick - t
        silence = self.params.gossip.silence_ticks
        nbrs = tuple(sorted(j for j, t in self._last_heard.items() if tick - t < silence))
        lost = [j for j in self._nbrs if j not in nbrs]
        self._nbrs = nbrs
        self._note(tick, sensed.x_m, sensed.y_m, tuple(sorted(b.sender for b in beacons)))
        if best is not None and (self._pending is None or best.key() > self._pending[0].key()):
            self._pending = (best, tick)
        self._take_deltas(tick, blocks, views)
        cause = None
        if self._pending is not None:
            offered, since = self._pending
            if self.epoch is not None and offered.key() <= self.epoch.key():
                self._pending = None
            elif (self.epoch is None and offered.base < 0) or self._in_census(offered):
                self._pending = None
                self._adopt(offered, tick)
            elif tick - since >= 2:
                # an epoch whose snapshot does not include me: its robots and mine have met since
                self._pending = None
                self._foreign_counter = max(self._foreign_counter, offered.counter)
                cause = "arrival"
        if self.epoch is not None and self.epoch.snapshot_tick in new_snaps:
            self._census_moved = tick
        st = self._my_delta()
        if st is not None:
            for snap, robots in wants:  # a neighbour's delta census is stuck without these
                if snap == self.epoch.snapshot_tick:
                    st.resend(robots)
        cause = cause or self._event(tick, sensed, beacons, lost)
        if cause is not None:
            self._start_epoch(tick, sensed.targets, cause)
        self._maybe_assign(tick)

    def assignment(self) -> Optional[Assignment]:
        return self._assignment

    def view(self) -> Optional[View]:
        """The SOM input of the epoch I last computed an assignment for (members and positions)."""
        return self._views.get(self._view_id)

    def members(self) -> tuple[int, ...]:
        """The members of the epoch I last computed an assignment for (sorted)."""
        return self._members

    def digest(self) -> int:
        """64-bit digest of (epoch, versions of its census records I hold)."""
        if self._digest_cache is not None and self._digest_cache[0] == self._rev:
            return self._digest_cache[1]
        h = hashlib.blake2b(digest_size=8)
        h.update(msgpack.packb(self.epoch.wire() if self.epoch else None))
        if self.epoch is not None and self.epoch.base >= 0:
            if self._assigned_current():
                h.update(msgpack.packb(list(self._members)))
            elif self._my_delta() is not None:
                h.update(msgpack.packb(sorted(self._my_delta().entries)))
        elif self.epoch is not None:
            if self._assigned_current():
                census = self._members
            else:
                snap = self.epoch.snapshot_tick
                census = sorted(r for r, rec in self.records.items() if rec.snap_tick == snap)
            for r in census:
                h.update(struct.pack("<qq", r, self.records[r].version))
        value = int.from_bytes(h.digest(), "little")
        self._digest_cache = (self._rev, value)
        return value

    # -- internals -----------------------------------------------------------------------------
    def _assigned_current(self) -> bool:
        return self.epoch is not None and self._assigned_epoch == self.epoch.epoch

    def _note(self, tick: int, x: float, y: float, nbrs: tuple[int, ...]) -> None:
        if self._first_tick is None:
            self._first_tick = tick
        self._history[tick] = (x, y, nbrs)
        while self._history:  # ticks in insertion order; a paused robot skips some
            oldest = next(iter(self._history))
            if oldest > tick - _HISTORY_TICKS:
                break
            del self._history[oldest]

    def _state_at(self, tick: int) -> tuple[float, float, tuple[int, ...]]:
        """My (x, y, nbrs) at ``tick``: the latest I had at or before it; before my first tick my
        earliest position and no neighbours (I was not there)."""
        if tick in self._history:
            return self._history[tick]
        earlier = [t for t in self._history if t <= tick]
        if earlier:
            return self._history[max(earlier)]
        x, y, _ = self._history[min(self._history)]
        return x, y, ()

    def _heard_at(self, tick: int) -> tuple[int, ...]:
        """Whom I heard at ``tick`` exactly (nobody if I did not run then: paused, or a skipped tick)."""
        h = self._history.get(tick)
        return h[2] if h is not None else ()

    def _event(self, tick: int, sensed, beacons: Sequence, lost: list[int]) -> Optional[str]:
        """The cause of a new epoch I must start now, or None (module doc, *what starts an epoch*)."""
        e = self.epoch
        if e is None:
            # not before I could hear anyone: in real time tick-t beacons may arrive after my tick t
            waited = tick - self._first_tick >= self.params.gossip.silence_ticks - 1
            return "start" if beacons or waited else None
        if e.snapshot_tick >= tick:
            return None  # a census of this very tick is under way: it covers whatever I saw
        assigned = {t[0] for t in e.targets}
        if any(t.open and t.id not in assigned for t in sensed.targets):
            return "target"
        if lost:
            mx, my = sensed.x_m, sensed.y_m
            r2 = self._stay_radius_m ** 2
            for j in lost:
                if self._last_heard[j] < e.snapshot_tick:
                    continue  # not heard at my epoch's snapshot: its census already goes without j
                x, y = self._last_xy[j]
                if (x - mx) ** 2 + (y - my) ** 2 < r2:
                    return "silent"
        if not self._assigned_current():
            stall = self.params.gossip.census_stall_ticks
            if e.base >= 0 and e.base not in self._views:
                stall *= 3  # the base view floods in from the side that holds it, one hop a tick
            if tick - self._census_moved >= stall:
                return "census_stall"
            return None
        members = self._members
        if any(self._gone_since.get(r, -1) >= e.snapshot_tick for r in members):
            return "gone"  # my grouping's census may hold a robot that died since
        if beacons and (self.robot_id not in members or any(b.sender not in members for b in beacons)):
            # the epoch the others claim: both sides of a meeting then start the same counter, and
            # the key's base size decides which census the other joins
            for b in beacons:
                if b.sender not in members and getattr(b, "epoch", -1) >= 0:
                    self._foreign_counter = max(self._foreign_counter, epoch_counter(b.epoch))
            # alone, I let the others add me to their census over their (larger) view
            if members == (self.robot_id,):
                self._lone_since = tick if self._lone_since is None else self._lone_since
                if tick - self._lone_since < self.params.gossip.census_stall_ticks:
                    return None
            return "arrival"
        self._lone_since = None
        limit = self.params.gossip.beat_silence_ticks
        for s, since in self._watch_from.items():
            # the robots nearest the break notice first; farther ones wait their distance more, by
            # which time the census of the nearest has reached them (no redundant census)
            if tick - max(since, self._beat_moved.get(s, -1)) >= limit + self._beat_age.get(s, 0):
                return "beat"
        return None

    def _in_census(self, e: EpochRecord) -> bool:
        """Whether my snapshot at ``e`` links me to a robot that answered ``e``'s census."""
        if e.initiator == self.robot_id:
            return True
        if e.base >= 0:
            st = self._deltas.get((e.snapshot_tick, e.base))
            if st is None:
                return False
            heard = self._heard_at(e.snapshot_tick)
            base = self._views.get(e.base)
            if base is None:  # I cannot read its entries yet: join if someone I heard answered (the
                return any(j in st.entries for j in heard)  # closure decides membership anyway)
            return st.linked(self.robot_id, heard, base)
        snap = e.snapshot_tick
        for j in self._state_at(snap)[2]:
            rec = self.records.get(j)
            if rec is not None and rec.snap_tick == snap and self.robot_id in rec.nbrs:
                return True
        return False

    def _start_epoch(self, tick: int, targets, cause: str) -> None:
        open_targets = tuple(sorted((t.id, float(t.x_m), float(t.y_m)) for t in targets if t.open))
        counter = 0 if self.epoch is None else self.epoch.counter + 1
        counter = max(counter, self._foreign_counter + 1)
        base = -1
        view = None  # the base: my grouping's view, else the one the census I am in runs over
        if self._assigned_current():
            view = self._views.get(self._view_id)
        elif self.epoch is not None and self.epoch.base >= 0:
            view = self._views.get(self.epoch.base)
        if (cause in DELTA_CAUSES and view is not None and open_targets == self.epoch.targets
                and tick - view.born_tick <= self.params.gossip.view_refresh_ticks):
            base = view.view_id
            if cause == "arrival":
                self._push_view = base  # the robots I heard arrive lack my view
        epoch = EpochRecord(epoch_id(counter, self.robot_id), tick, self.robot_id, open_targets, base,
                            len(view.members) if base >= 0 else 0)
        self.epochs_started += 1
        self.events[cause] += 1
        self._adopt(epoch, tick)

    def _adopt(self, epoch: EpochRecord, tick: int) -> None:
        self.epoch = epoch
        self._census_moved = tick
        self._rev += 1
        self._fresh_epoch = True
        if epoch.base >= 0:
            st = self._delta_census((epoch.snapshot_tick, epoch.base))
            x, y, _ = self._state_at(epoch.snapshot_tick)
            st.add(DeltaEntry.of(self.robot_id, self._heard_at(epoch.snapshot_tick), self._views.get(epoch.base),
                                 (quantise_m(x), quantise_m(y))))
            return
        mine = self.records.get(self.robot_id)
        if mine is None or mine.snap_tick != epoch.snapshot_tick:
            x, y, nbrs = self._state_at(epoch.snapshot_tick)
            rec = MemberRecord(self.robot_id, mine.version + 1 if mine else 0, nbrs, epoch.snapshot_tick,
                               quantise_m(x), quantise_m(y))
            self.records[self.robot_id] = rec
            self._fresh[self.robot_id] = rec

    def _census(self, e: EpochRecord) -> tuple[Optional[tuple[int, ...]], set[int]]:
        """(the epoch's members if its census is complete here else None, the robots whose
        census records I still lack as far as I can see)."""
        snap = e.snapshot_tick
        return mutual_closure(e.initiator, {r: rec.nbrs for r, rec in self.records.items() if rec.snap_tick == snap})

    def _hops(self, adjacency: dict[int, tuple[int, ...]], members: tuple[int, ...]) -> dict[int, int]:
        """Hop distances from me over the mutual edges of a census's ``adjacency``."""
        inside = set(members)
        dist = {self.robot_id: 0}
        frontier = [self.robot_id]
        while frontier:
            nxt = []
            for a in frontier:
                for b in adjacency.get(a, ()):  # I may not be a member myself
                    if b in inside and b not in dist and a in adjacency.get(b, ()):
                        dist[b] = dist[a] + 1
                        nxt.append(b)
            frontier = nxt
        return dist

    def _take_deltas(self, tick: int, blocks: list[DeltaBlock], views: list[View]) -> None:
        """Keep this tick's delta entries (of every census, not only my epoch's: I may adopt one
        of them), and cache a pushed view that my epoch or the one offered to me is based on."""
        offered = [e for e in (self.epoch, self._pending[0] if self._pending else None)
                   if e is not None and e.base >= 0]
        for e in offered:
            if e.base not in self._views:
                v = next((v for v in views if v.view_id == e.base), None)
                if v is not None:
                    self._keep_view(v)
                    self._push_view = v.view_id  # my neighbours on this side likely lack it too
                elif e is self.epoch:
                    # a neighbour that settled my census without the base still around sent the
                    # result: the view every member of the census computes (its id says so)
                    done = next((v for v in views if e.initiator in v.members
                                 and v.view_id == view_id(e.snapshot_tick, v.members[0], e.base)), None)
                    if done is not None:
                        self._keep_view(done)
                        self._settled = done
        mine = (self.epoch.snapshot_tick, self.epoch.base) if self.epoch is not None else None
        for blk in blocks:
            key = (blk.snap, blk.base)
            st = self._delta_census(key)
            grew = False
            for entry in blk.entries:
                if entry.robot != self.robot_id:  # nobody speaks for me but me
                    grew |= st.add(entry)
            if grew and key == mine:
                self._census_moved = tick
                self._rev += 1

    def _delta_census(self, key: tuple[int, int]) -> DeltaCensus:
        """My state of the delta census ``key``, made if new (the oldest others are dropped, never
        my epoch's or the one offered to me)."""
        st = self._deltas.get(key)
        if st is None:
            st = self._deltas[key] = DeltaCensus(key)
            keep = {key} | {(e.snapshot_tick, e.base) for e in (self.epoch, self._pending and self._pending[0])
                            if e and e.base >= 0}
            for k in list(self._deltas)[:-_DELTAS_KEPT]:
                if k not in keep:
                    del self._deltas[k]
        return st

    def _keep_view(self, view: View) -> None:
        """Cache ``view``; the oldest are dropped, never my grouping's or the base of my epoch or
        of the one offered to me."""
        self._views[view.view_id] = view
        keep = {view.view_id, self._view_id} | {e.base for e in (self.epoch, self._pending and self._pending[0])
                                                if e and e.base >= 0}
        for v in list(self._views)[:-_VIEWS_KEPT]:
            if v not in keep:
                del self._views[v]

    def _maybe_assign(self, tick: int) -> None:
        e = self.epoch
        self._want = ()
        self._want_view = -1
        if e is None or self._assigned_current():
            return
        if e.base >= 0:
            self._maybe_assign_delta(e, tick)
            return
        members, missing = self._census(e)
        if members is None:
            if tick - self._census_moved >= 2:  # no progress: ask my neighbours (pull repair)
                self._want = tuple(sorted(missing))[:_MAX_WANT]
            return
        positions = {m: (self.records[m].x_m, self.records[m].y_m) for m in members}
        adjacency = {m: self.records[m].nbrs for m in members}
        self._assign(e, members, positions, self._hops(adjacency, members), tick, e.snapshot_tick, adjacency)

    def _my_delta(self) -> Optional[DeltaCensus]:
        """The delta census my epoch is settled by, if it is one."""
        if self.epoch is None or self.epoch.base < 0:
            return None
        return self._deltas.get((self.epoch.snapshot_tick, self.epoch.base))

    def _maybe_assign_delta(self, e: EpochRecord, tick: int) -> None:
        st = self._my_delta()
        base = self._views.get(e.base)
        done, self._settled = self._settled, None
        if base is None and done is not None:
            adjacency = done.nbrs_of()
            self._assign(e, done.members, done.position_of(), self._hops(adjacency, done.members), tick,
                         done.born_tick, adjacency)
            return
        if base is None:
            self._want_view = e.base  # no entry in diff form can be read without it
            return
        members, missing = st.members(e.initiator, base)
        positions = st.positions(members, base) if members is not None else None
        if positions is None:
            if tick - self._census_moved >= 2:  # no progress: ask my neighbours (pull repair)
                self._want = tuple(sorted(missing))[:_MAX_WANT]
            return
        adjacency = st.adjacency(base)
        self._assign(e, members, positions, self._hops(adjacency, members), tick, base.born_tick,
                     {m: adjacency[m] for m in members})

    def _assign(self, e: EpochRecord, members: tuple[int, ...], positions: dict[int, tuple[float, float]],
                hops: dict[int, int], tick: int, born_tick: int, adjacency: dict[int, tuple[int, ...]]) -> None:
        """Compute and hold the grouping of ``e`` over ``positions`` (every member computes the same),
        and keep its view (with the members' ``adjacency``) as a base for delta censuses."""
        self._assignment = central_assignment(e, positions, self.params, self.run_seed, self.physics)
        self._assigned_epoch = e.epoch
        self._members = members
        self._lone_since = None
        self._view_id = view_id(e.snapshot_tick, members[0], e.base)
        self._keep_view(View(self._view_id, members, tuple(positions[m] for m in members),
                             tuple(adjacency[m] for m in members), born_tick))
        self._sources = tuple(sorted(set(self._assignment.pilot_of.values()) | {members[0]}))
        if self.robot_id in self._sources:
            self._beat[self.robot_id] = tick
        # every source is watched from now on; a source that was not beating here already may take
        # 2 d ticks for its first beat (it may complete the census up to d ticks after me, its beat
        # travels d more: d = its hops from me in the census)
        self._watch_from = {}
        for s in self._sources:
            if s != self.robot_id:
                beating = self._beat_moved.get(s, -1) >= tick - 2
                self._watch_from[s] = tick if beating else tick + 2 * hops.get(s, 0)
        self._rev += 1  # the digest now covers the members' records


def central_assignment(epoch: EpochRecord, positions: dict[int, tuple[float, float]], params: BrainParams,
                       run_seed: int, physics: Physics = Physics()) -> Assignment:
    """The SOM over an epoch's snapshot: what every member computes, and the oracle of tests."""
    from agent.core.som import som_partition, som_rng

    if not epoch.targets:
        return Assignment(epoch.epoch, {}, {})
    # the SOM's seed is (counter, lowest member): the same for every member, and independent of
    # which member happened to start the census (a race in real time)
    seed = epoch_id(epoch.counter, min(positions))
    grouping = som_partition(positions, {t[0]: (t[1], t[2]) for t in epoch.targets}, params.som,
                             physics.capture_radius_m, som_rng(run_seed, seed))
    return Assignment(epoch.epoch, dict(grouping.group_of), dict(grouping.pilot_of))
