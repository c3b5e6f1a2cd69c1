"""Delta census: regrouping over a base view without shipping the view again (pure).

A full census (``agent.core.gossip``) floods one record per member: its adjacency and its
position, about 20 bytes. Most membership events change little: a pilot died, a robot arrived, the
swarm split. A *delta census* settles such an epoch over a **base view**: the SOM input of the
grouping its initiator held (members, their positions, and whom each heard at that view's
snapshot). Every robot that computed that grouping holds the same view: it is deterministic.

**Entries.** Each robot connected to the census answers with an entry: whom it heard at the new
snapshot, as the ids added to and removed from its adjacency in the base view. Most robots' links
barely change between events, so an entry is a few bytes. A robot outside the base view (an arrival,
the far side of a healed partition), or one that lacks the view, sends its whole adjacency and its
position instead (the *full form*).

**Members and positions.** As in the full census: the robots reachable from the initiator over
mutual edges, complete when every robot so reached and every robot it lists has an entry (so
agreement needs no assumption about delivery: a robot knows which entries it lacks, and asks for
them). A member of the base view keeps its position there; the SOM's input moves only at full
censuses, which new targets and ``GossipParams.view_refresh_ticks`` force. Any other member gives
its position in its entry.

**Sharing.** An entry is a pure function of the robot's past and the base view, so concurrent
epochs with the same snapshot and base (every robot that noticed a death at once starts one) share
one census, as full censuses share the records of a snapshot.
"""

from __future__ import annotations

import hashlib
import struct
from dataclasses import dataclass, field
from functools import cached_property
from typing import Iterable, Mapping, Optional

Position = tuple[float, float]


def mutual_closure(initiator: int, adjacency: Mapping[int, Iterable[int]]) -> tuple[Optional[tuple[int, ...]], set[int]]:
    """A census's members: (the robots reachable from ``initiator`` over mutual edges, sorted, if
    the census is complete else None; the robots listed by a reached robot that have no entry in
    ``adjacency``). Complete means that set is empty. Full and delta censuses both use it."""
    if initiator not in adjacency:
        return None, {initiator}
    seen, stack, missing = {initiator}, [initiator], set()
    while stack:
        a = stack.pop()
        for b in adjacency[a]:
            if b not in adjacency:
                missing.add(b)  # a listed robot has not answered this census (here) yet
            elif a in adjacency[b] and b not in seen:
                seen.add(b)
                stack.append(b)
    return (None if missing else tuple(sorted(seen))), missing


def view_id(snapshot_tick: int, lowest_member: int, base: int) -> int:
    """The id of the view an assignment computes (32 bits: a robot holds a handful of views at a
    time, so a clash is a one-in-a-billion event per census): the same for every epoch that settles
    the same census (concurrent epochs of one snapshot, whichever initiator won), since their
    members, positions and adjacency are the same; ``base`` is the view a delta census ran over
    (-1 for a full census), because positions come from it."""
    h = hashlib.blake2b(struct.pack("<qqq", snapshot_tick, lowest_member, base), digest_size=4)
    return int.from_bytes(h.digest(), "little")


@dataclass(frozen=True)
class View:
    """The SOM input of an assigned epoch: ``members`` (sorted), their ``positions`` in metres and
    whom each heard at the epoch's snapshot (``nbrs``), aligned with ``members``. ``born_tick``:
    the snapshot tick of the full census its oldest positions come from. ``view_id``: see
    ``view_id``."""

    view_id: int
    members: tuple[int, ...]
    positions: tuple[Position, ...]
    nbrs: tuple[tuple[int, ...], ...]
    born_tick: int

    @cached_property
    def _maps(self) -> tuple[dict[int, Position], dict[int, tuple[int, ...]]]:
        return dict(zip(self.members, self.positions)), dict(zip(self.members, self.nbrs))

    def position_of(self) -> dict[int, Position]:
        """member -> position; built once and shared: read-only by contract."""
        return self._maps[0]

    def nbrs_of(self) -> dict[int, tuple[int, ...]]:
        """member -> adjacency; built once and shared: read-only by contract."""
        return self._maps[1]


@dataclass(frozen=True)
class DeltaEntry:
    """A robot's answer to a delta census. Diff form (``position`` None): its adjacency is its
    base-view adjacency minus ``removed`` plus ``added``. Full form: ``added`` is its whole
    adjacency (``removed`` empty) and ``position`` where it was at the snapshot."""

    robot: int
    added: tuple[int, ...]
    removed: tuple[int, ...] = ()
    position: Optional[Position] = None

    @staticmethod
    def of(robot: int, heard: Iterable[int], base: Optional[View], position: Position) -> "DeltaEntry":
        """My entry: the diff form when ``base`` holds me, else the full form."""
        heard = tuple(sorted(set(heard)))
        was = base.nbrs_of().get(robot) if base is not None else None
        if was is None:
            return DeltaEntry(robot, heard, (), position)
        return DeltaEntry(robot, tuple(sorted(set(heard) - set(was))), tuple(sorted(set(was) - set(heard))))

    def nbrs(self, base: Optional[View]) -> Optional[tuple[int, ...]]:
        """The adjacency this entry stands for, or None when it is a diff and ``base`` is unknown
        (or does not hold the robot)."""
        if self.position is not None:
            return self.added
        was = base.nbrs_of().get(self.robot) if base is not None else None
        if was is None:
            return None
        return tuple(sorted((set(was) - set(self.removed)) | set(self.added)))


@dataclass(frozen=True)
class DeltaBlock:
    """What one beacon carries of the delta census of snapshot ``snap`` over view id ``base``."""

    snap: int
    base: int
    entries: tuple[DeltaEntry, ...]


@dataclass
class DeltaCensus:
    """One robot's entries of the delta census ``key`` = (snapshot tick, base view id), and what
    it has not forwarded yet."""

    key: tuple[int, int]
    entries: dict[int, DeltaEntry] = field(default_factory=dict)
    _fresh: dict[int, DeltaEntry] = field(default_factory=dict)
    _decoded: Optional[tuple[int, int, dict]] = None  # (entries held, base view id, adjacency)

    def add(self, entry: DeltaEntry) -> bool:
        """Keep ``entry`` unless I hold one of its robot (both stand for the same adjacency);
        True when it was news."""
        if entry.robot in self.entries:
            return False
        self.entries[entry.robot] = entry
        self._fresh[entry.robot] = entry
        return True

    def resend(self, robots: Iterable[int]) -> None:
        """Forward the entries of ``robots`` again (a neighbour asked for them)."""
        for r in robots:
            if r in self.entries:
                self._fresh[r] = self.entries[r]

    def take_fresh(self, everything: bool = False) -> Optional[DeltaBlock]:
        """The block to send now (what I have not forwarded yet, or all of it), or None."""
        out = self.entries if everything else self._fresh
        block = DeltaBlock(*self.key, tuple(out[r] for r in sorted(out))) if out else None
        self._fresh = {}
        return block

    def adjacency(self, base: Optional[View]) -> dict[int, tuple[int, ...]]:
        """Decoded adjacency of every entry that can be decoded here (kept until an entry arrives
        or the base changes; entries are never replaced, so their count says when)."""
        vid = base.view_id if base is not None else -1
        if self._decoded is not None and self._decoded[:2] == (len(self.entries), vid):
            return self._decoded[2]
        out = {}
        for r, e in self.entries.items():
            n = e.nbrs(base)
            if n is not None:
                out[r] = n
        self._decoded = (len(self.entries), vid, out)
        return out

    def members(self, initiator: int, base: Optional[View]) -> tuple[Optional[tuple[int, ...]], set[int]]:
        """(the members if the census is complete here else None, the robots whose entries I
        still lack or cannot decode): the closure over mutual edges from ``initiator``."""
        return mutual_closure(initiator, self.adjacency(base))

    def linked(self, me: int, heard: Iterable[int], base: Optional[View]) -> bool:
        """Whether a robot I heard at the snapshot answered and lists me (I am in the census)."""
        adj = self.adjacency(base)
        return any(me in adj.get(j, ()) for j in heard)

    def positions(self, members: Iterable[int], base: View) -> Optional[dict[int, Position]]:
        """The members' SOM positions: the base view's, else the entry's (None if one is unknown)."""
        of = base.position_of()
        out = {}
        for r in members:
            p = of.get(r)
            if p is None:
                e = self.entries.get(r)
                p = e.position if e is not None else None
            if p is None:
                return None
            out[r] = p
        return out
