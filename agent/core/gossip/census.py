"""The full census: each robot's record of the snapshot, and who the members are.

Contract. A ``MemberRecord`` is a pure function of its robot's past (any two records of one robot
for one snapshot are equal), so records flood hop by hop and each robot forwards a version once.
An epoch's members are the robots reachable from its initiator over *mutual* edges (both ends
list each other); the census is complete when every robot so reached, and every robot it lists,
has answered (``mutual_closure``, shared with the delta census). docs/gossip.md §3.
"""

from __future__ import annotations

from collections.abc import Collection, Iterable, Mapping
from dataclasses import dataclass
from typing import Annotated

from agent.core.gossip.schema import CM, COUNT, ROBOT, ROBOT_IDS, gossip_record


@gossip_record
@dataclass(frozen=True)
class MemberRecord:
    """A robot's census answer for the snapshot ``snap_tick``: whom it heard then and where it was
    (quantised to centimetres when made, so the wire form is exact). Wire: ``[robot, version,
    [nbrs...], snap_tick, x_cm, y_cm]``."""

    robot: Annotated[int, ROBOT]
    version: Annotated[int, COUNT]
    nbrs: Annotated[tuple[int, ...], ROBOT_IDS]
    snap_tick: Annotated[int, COUNT]
    x_m: Annotated[float, CM]
    y_m: Annotated[float, CM]


def mutual_closure(initiator: int, adjacency: Mapping[int, Iterable[int]],
                   absent: Collection[int] = ()) -> tuple[tuple[int, ...] | None, set[int]]:
    """A census's members: (the robots reachable from ``initiator`` over mutual edges, sorted, if
    the census is complete else None; the robots listed by a reached robot that have no entry in
    ``adjacency``). Complete means that set is empty. Full and delta censuses both use it.
    ``absent``: robots known never to answer (real time, ``GossipGrouping._absent``): listed
    without an entry, they are no member and not waited for."""
    if initiator not in adjacency:
        return None, {initiator}
    seen, stack, missing = {initiator}, [initiator], set()
    while stack:
        a = stack.pop()
        for b in adjacency[a]:
            if b not in adjacency:
                if b not in absent:
                    missing.add(b)  # a listed robot has not answered this census (here) yet
            elif a in adjacency[b] and b not in seen:
                seen.add(b)
                stack.append(b)
    return (None if missing else tuple(sorted(seen))), missing


def hop_distances(me: int, adjacency: Mapping[int, tuple[int, ...]], members: Iterable[int]) -> dict[int, int]:
    """Hop distances from ``me`` to the ``members`` over the mutual edges of a census's ``adjacency``
    (breadth first in adjacency order: each robot's list is sorted)."""
    inside = set(members)
    dist = {me: 0}
    frontier = [me]
    while frontier:
        nxt = []
        for a in frontier:
            for b in adjacency.get(a, ()):  # I may not be a member myself
                if b in inside and b not in dist and a in adjacency.get(b, ()):
                    dist[b] = dist[a] + 1
                    nxt.append(b)
        frontier = nxt
    return dist


class FullCensus:
    """The census records one robot holds (each robot's latest version, whatever its snapshot)
    and those it has not forwarded yet."""

    def __init__(self, me: int) -> None:
        self.me = me
        self.records: dict[int, MemberRecord] = {}
        self._fresh: dict[int, MemberRecord] = {}

    def take(self, rec: MemberRecord) -> bool:
        """Keep a heard record if it is a newer version (never one about me: nobody speaks for me
        but me); True when it was news."""
        if rec.robot == self.me:
            return False
        have = self.records.get(rec.robot)
        if have is not None and rec.version <= have.version:
            return False
        self.records[rec.robot] = self._fresh[rec.robot] = rec
        return True

    def answer(self, snap_tick: int, x_m: float, y_m: float, nbrs: tuple[int, ...]) -> None:
        """My record for ``snap_tick`` (a new version unless I made it already); positions are
        already quantised."""
        mine = self.records.get(self.me)
        if mine is None or mine.snap_tick != snap_tick:
            rec = MemberRecord(self.me, mine.version + 1 if mine else 0, nbrs, snap_tick, x_m, y_m)
            self.records[self.me] = self._fresh[self.me] = rec

    def resend(self, robots: Iterable[int], snap_tick: int) -> None:
        """Forward the records of ``robots`` for ``snap_tick`` again (a neighbour asked for them)."""
        for r in robots:
            rec = self.records.get(r)
            if rec is not None and rec.snap_tick == snap_tick:
                self._fresh[r] = rec

    def take_fresh(self, everything: bool = False) -> tuple[MemberRecord, ...]:
        """The records to send now, by robot id: what I have not forwarded yet, or all of them."""
        out = self.records if everything else self._fresh
        sent = tuple(out[r] for r in sorted(out))
        self._fresh = {}
        return sent

    def at(self, snap_tick: int) -> dict[int, MemberRecord]:
        """The records I hold of the snapshot ``snap_tick``, by robot id."""
        return {r: rec for r, rec in sorted(self.records.items()) if rec.snap_tick == snap_tick}

    def members(self, initiator: int, snap_tick: int,
                absent: Collection[int] = ()) -> tuple[tuple[int, ...] | None, set[int]]:
        """(the members of the census of ``snap_tick`` started by ``initiator`` if it is complete
        here else None, the robots whose records I still lack as far as I can see)."""
        return mutual_closure(initiator, {r: rec.nbrs for r, rec in self.at(snap_tick).items()}, absent)

    def lists(self, me: int, heard: Iterable[int], snap_tick: int) -> bool:
        """Whether a robot I heard at ``snap_tick`` answered that census and lists me."""
        for j in heard:
            rec = self.records.get(j)
            if rec is not None and rec.snap_tick == snap_tick and me in rec.nbrs:
                return True
        return False
