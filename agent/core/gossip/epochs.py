"""Epochs: which epoch wins, what starts a new one, and what the new one is.

Contract. An ``EpochRecord`` says: the robots connected to ``initiator`` at ``snapshot_tick``
regroup over ``targets`` (by a full census, or by a delta census over the view ``base``). Of two
records the higher ``key()`` wins everywhere. ``EpochTriggers.cause`` is the one place that
decides whether a robot starts an epoch now and why (``EVENT_CAUSES``), each cause noticed
locally; ``EpochTriggers.new_epoch`` makes the record. docs/gossip.md §2.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass
from typing import Annotated

from agent.core.epoch import epoch_counter, epoch_id
from agent.core.gossip.heartbeats import Heartbeats
from agent.core.gossip.history import Neighbourhood
from agent.core.gossip.schema import (
    COUNT,
    LIST_MAX,
    MAX_CM,
    MAX_ID,
    ROBOT,
    CentimetresOrFloat,
    List,
    Tail,
    Tuple,
    gossip_record,
)
from agent.core.gossip.views import View
from agent.core.params import GossipParams
from wire.messages import Beacon, Float, Int, Target
from wire.physics import Physics

EVENT_CAUSES = ("start", "target", "silent", "gone", "arrival", "beat", "census_stall")
# events a delta census over my grouping's view can settle (the others need fresh positions)
DELTA_CAUSES = ("silent", "gone", "arrival", "beat")  # a stalled census takes a full one: it always completes

TARGET_ID = Int(0, MAX_ID)
TARGET_COORD_M = CentimetresOrFloat(MAX_CM, Float(-1e7, 1e7))
TARGETS = List(Tuple((TARGET_ID, TARGET_COORD_M, TARGET_COORD_M)), LIST_MAX, sort=True)  # (id, x_m, y_m), by id


def _names_its_initiator(e: EpochRecord) -> bool:
    return e.epoch == epoch_id(epoch_counter(e.epoch), e.initiator)


@gossip_record(layout=("epoch", "snapshot_tick", "initiator", "targets", Tail("base", "base_size")),
               invariant=_names_its_initiator)
@dataclass(frozen=True)
class EpochRecord:
    """``base`` < 0: a full census settles the epoch; else a delta census over the view with id
    ``base`` (``agent.core.gossip.delta_census``) of ``base_size`` members. Wire: ``[epoch,
    snapshot_tick, initiator, [[id, x, y]...](, base, base_size)]``, a target coordinate in
    integer centimetres when that is exact, else a float; the epoch id must name its initiator."""

    epoch: Annotated[int, COUNT]
    snapshot_tick: Annotated[int, COUNT]
    initiator: Annotated[int, ROBOT]
    targets: Annotated[tuple[tuple[int, float, float], ...], TARGETS]
    base: Annotated[int, COUNT] = -1
    base_size: Annotated[int, Int(1, MAX_ID)] = 0  # of two concurrent merges the larger base wins

    @property
    def counter(self) -> int:
        return epoch_counter(self.epoch)

    def key(self) -> tuple:
        """Total order: newer counter first, then the larger base view (when two components meet,
        the smaller one joins the larger one's delta census, not the other way round), then
        earlier snapshot, then initiator, then content."""
        return (self.counter, self.base_size, -self.snapshot_tick, self.initiator, self.targets, self.base)


def stay_radius_m(physics: Physics, gossip: GossipParams, dt_s: float, silence_ticks: int | None = None) -> float:
    """A neighbour that fell silent closer than this cannot have driven out of my range: the radio
    range, less a margin, less what both of us can drive while it is counted silent
    (``silence_ticks``, default ``gossip.silence_ticks``)."""
    s = gossip.silence_ticks if silence_ticks is None else silence_ticks
    return physics.comm_radius_m - gossip.range_margin_m - 2.0 * physics.V_max_mps * s * dt_s


@dataclass(frozen=True)
class Patience:
    """How long the real-time clock's rules wait for what travels in beacons (docs/gossip.md
    §10). In lockstep a tick's beacons are all in when a robot decides and the plain rules hold
    (no ``Patience``). In real time a beacon may come ticks late, so a neighbour is silent only
    once its newest beacon is ``late_ticks`` old (``patient_ticks`` while its liveliness token
    is up: a robot whose loop stalls is alive), and the waits for census answers and for an
    offer to include me grow by as much."""

    late_ticks: int  # a neighbour whose newest beacon is this old is silent ...
    patient_ticks: int  # ... unless its liveliness token is up: then this old
    offer_ticks: int  # an epoch offered to me that does not include me after this long: an arrival
    stall_extra_ticks: int  # added to census_stall_ticks (and to the wait of a robot alone)

    @classmethod
    def for_realtime(cls, g: GossipParams) -> "Patience":
        """``late_ticks`` = max(silence_ticks, beat_silence_ticks): a silence is noticed within the
        same max(s, h) - 1 ticks ``shoal check``'s bound allows for noticing a change."""
        late = max(g.silence_ticks, g.beat_silence_ticks)
        return cls(late_ticks=late, patient_ticks=4 * late, offer_ticks=2 + late - g.silence_ticks,
                   stall_extra_ticks=late)


class EpochTriggers:
    """What starts an epoch (the rules of docs/gossip.md §2, in order), and the counter the next
    one takes. Holds the two facts the rules remember: the highest counter of a foreign epoch
    seen, and since when I have been alone in my grouping while hearing others."""

    def __init__(self, me: int, stay_radius_m: float) -> None:
        self.me = me
        self.stay_radius_m = stay_radius_m
        self.foreign_counter = -1  # highest counter of an epoch offered to me that excluded me
        self._lone_since: int | None = None  # alone in my grouping, I have heard others since
        self._members: tuple[int, ...] = ()  # the members last passed to ``cause``, and as a set
        self._member_set: frozenset[int] = frozenset()

    def note_foreign(self, counter: int) -> None:
        self.foreign_counter = max(self.foreign_counter, counter)

    def assigned(self) -> None:
        """I computed an assignment: I am no longer waiting alone."""
        self._lone_since = None

    def cause(self, g: GossipParams, tick: int, x_m: float, y_m: float, targets: Sequence[Target],
              beacons: Sequence[Beacon], lost: Sequence[int], epoch: EpochRecord | None, *, first_tick: int,
              neighbours: Neighbourhood, assigned: bool, census_moved: int, base_held: bool,
              members: tuple[int, ...], gone_since: Mapping[int, int], heartbeats: Heartbeats,
              patience: Patience | None = None) -> str | None:
        """The cause of an epoch I must start at ``tick``, or None, under the gossip parameters ``g``
        (read at each call: they may be swapped). ``beacons``: this tick's, by
        sender; ``lost``: neighbours I stopped hearing now; ``assigned``: I hold ``epoch``'s
        assignment (of ``members``); ``census_moved``: the tick ``epoch``'s census last grew;
        ``base_held``: I hold the view ``epoch`` is based on; ``gone_since``: robots whose
        liveliness is lost -> the tick I was told; ``patience``: the real-time clock's (None:
        lockstep's, the plain rules)."""
        e = epoch
        if e is None:
            # not before I could hear anyone: in real time tick-t beacons may arrive after my tick t
            waited = tick - first_tick >= g.silence_ticks - 1
            return "start" if beacons or waited else None
        if e.snapshot_tick >= tick:
            return None  # a census of this very tick is under way: it covers whatever I saw
        assigned_targets = {t[0] for t in e.targets}
        if any(t.open and t.id not in assigned_targets for t in targets):
            return "target"
        # (a lost robot last heard before my epoch's snapshot does not count: that census goes without it)
        if lost and neighbours.lost_within(lost, e.snapshot_tick, x_m, y_m, self.stay_radius_m):
            return "silent"
        rt = patience is not None
        extra = patience.stall_extra_ticks if rt else 0
        if not assigned:
            stall = g.census_stall_ticks + extra
            if e.base >= 0 and not base_held:
                stall *= 3  # the base view floods in from the side that holds it, one hop a tick
            return "census_stall" if tick - census_moved >= stall else None
        if gone_since and any(gone_since.get(r, -1) >= e.snapshot_tick for r in members):
            return "gone"  # my grouping's census may hold a robot that died since
        if rt:  # a stranger's beacon older than my census's snapshot is late news, not an arrival
            beacons = [b for b in beacons if b.tick > e.snapshot_tick]
        if members is not self._members:  # a new grouping: its members as a set (one per epoch)
            self._members, self._member_set = members, frozenset(members)
        in_group = self._member_set
        if beacons and (self.me not in in_group or any(b.sender not in in_group for b in beacons)):
            # the epoch the others claim: both sides of a meeting then start the same counter, and
            # the key's base size decides which census the other joins
            for b in beacons:
                if b.sender not in in_group and b.epoch >= 0:
                    self.note_foreign(epoch_counter(b.epoch))
            # alone, I let the others add me to their census over their (larger) view
            if members == (self.me,):
                self._lone_since = tick if self._lone_since is None else self._lone_since
                if tick - self._lone_since < g.census_stall_ticks + extra:
                    return None
            return "arrival"
        self._lone_since = None
        return "beat" if heartbeats.stopped(tick, g.beat_silence_ticks, neighbours.nbrs if rt else ()) else None

    def new_epoch(self, g: GossipParams, tick: int, targets: Collection[Target], cause: str,
                  current: EpochRecord | None, view: View | None) -> EpochRecord:
        """The epoch I start at ``tick`` for ``cause``: counter past mine and any foreign one seen,
        snapshot now, over the open ``targets``; a delta census over ``view`` (my grouping's view,
        else the base of the census I am in) when the cause allows it, the targets are the same
        and the view is younger than ``view_refresh_ticks``, else a full census."""
        open_targets = tuple(sorted((t.id, float(t.x_m), float(t.y_m)) for t in targets if t.open))
        counter = 0 if current is None else current.counter + 1
        counter = max(counter, self.foreign_counter + 1)
        base = -1
        if (cause in DELTA_CAUSES and view is not None and open_targets == current.targets
                and tick - view.born_tick <= g.view_refresh_ticks):
            base = view.view_id
        return EpochRecord(epoch_id(counter, self.me), tick, self.me, open_targets, base,
                           len(view.members) if base >= 0 else 0)
