"""The delta census: regrouping over a base view without shipping the view again.

Contract. Each robot connected to the census answers with a ``DeltaEntry``: its adjacency at the
new snapshot as a diff against its adjacency in the base view (or, outside the view, in full with
its position). An entry is a pure function of the robot's past and the base view, so concurrent
epochs with the same snapshot and base share one census. Members and completeness are the full
census's (``mutual_closure``); a member of the base view keeps its position there. docs/gossip.md §4.
"""

from __future__ import annotations

from collections.abc import Collection, Iterable
from dataclasses import dataclass, field
from typing import Annotated

from agent.core.gossip.census import mutual_closure
from agent.core.gossip.schema import (
    CM_XY,
    COUNT,
    LIST_MAX,
    ROBOT,
    ROBOT_IDS,
    Forms,
    Nested,
    Rest,
    SignedRest,
    gossip_record,
)
from agent.core.gossip.views import Position, View
from wire.messages import RecordList

DELTAS_KEPT = 6  # delta censuses kept (mine and the last offered ones: I may adopt them later)


@gossip_record(layout=Forms(("robot", SignedRest("added", "removed")),  # [robot, added..., -1 - removed...]
                            (Nested("robot", "position"), Rest("added"))))  # [[robot, x_cm, y_cm], nbrs...]
@dataclass(frozen=True)
class DeltaEntry:
    """A robot's answer to a delta census. Diff form (``position`` None): its adjacency is its
    base-view adjacency minus ``removed`` plus ``added``. Full form: ``added`` is its whole
    adjacency (``removed`` empty) and ``position`` where it was at the snapshot."""

    robot: Annotated[int, ROBOT]
    added: Annotated[tuple[int, ...], ROBOT_IDS]
    removed: Annotated[tuple[int, ...], ROBOT_IDS] = ()
    position: Annotated[Position | None, CM_XY] = None

    @staticmethod
    def of(robot: int, heard: Iterable[int], base: View | None, position: Position) -> DeltaEntry:
        """My entry: the diff form when ``base`` holds me, else the full form."""
        heard = tuple(sorted(set(heard)))
        was = base.nbrs_of().get(robot) if base is not None else None
        if was is None:
            return DeltaEntry(robot, heard, (), position)
        return DeltaEntry(robot, tuple(sorted(set(heard) - set(was))), tuple(sorted(set(was) - set(heard))))

    def nbrs(self, base: View | None) -> tuple[int, ...] | None:
        """The adjacency this entry stands for, or None when it is a diff and ``base`` is unknown
        (or does not hold the robot)."""
        if self.position is not None:
            return self.added
        was = base.nbrs_of().get(self.robot) if base is not None else None
        if was is None:
            return None
        return tuple(sorted((set(was) - set(self.removed)) | set(self.added)))


@gossip_record
@dataclass(frozen=True)
class DeltaBlock:
    """What one beacon carries of the delta census of snapshot ``snap`` over view id ``base``.
    Wire: ``[snap, base, [entry...]]``."""

    snap: Annotated[int, COUNT]
    base: Annotated[int, COUNT]
    entries: Annotated[tuple[DeltaEntry, ...], RecordList(DeltaEntry, LIST_MAX)]


@dataclass
class DeltaCensus:
    """One robot's entries of the delta census ``key`` = (snapshot tick, base view id), and what
    it has not forwarded yet."""

    key: tuple[int, int]
    entries: dict[int, DeltaEntry] = field(default_factory=dict)
    _fresh: dict[int, DeltaEntry] = field(default_factory=dict)
    _decoded: tuple[int, int, dict] | None = None  # (entries held, base view id, adjacency)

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

    def take_fresh(self, everything: bool = False) -> DeltaBlock | None:
        """The block to send now (what I have not forwarded yet, or all of it), or None."""
        out = self.entries if everything else self._fresh
        block = DeltaBlock(*self.key, tuple(out[r] for r in sorted(out))) if out else None
        self._fresh = {}
        return block

    def adjacency(self, base: View | None) -> dict[int, tuple[int, ...]]:
        """Decoded adjacency of every entry that can be decoded here, by robot id (kept until an
        entry arrives or the base changes; entries are never replaced, so their count says when)."""
        vid = base.view_id if base is not None else -1
        if self._decoded is not None and self._decoded[:2] == (len(self.entries), vid):
            return self._decoded[2]
        out = {}
        for r in sorted(self.entries):
            n = self.entries[r].nbrs(base)
            if n is not None:
                out[r] = n
        self._decoded = (len(self.entries), vid, out)
        return out

    def members(self, initiator: int, base: View | None,
                absent: Collection[int] = ()) -> tuple[tuple[int, ...] | None, set[int]]:
        """(the members if the census is complete here else None, the robots whose entries I
        still lack or cannot decode): the closure over mutual edges from ``initiator``."""
        return mutual_closure(initiator, self.adjacency(base), absent)

    def linked(self, me: int, heard: Iterable[int], base: View | None) -> bool:
        """Whether a robot I heard at the snapshot answered and lists me (I am in the census)."""
        adj = self.adjacency(base)
        return any(me in adj.get(j, ()) for j in heard)

    def positions(self, members: Iterable[int], base: View) -> dict[int, Position] | None:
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


class DeltaCensuses:
    """The delta censuses I follow, by key; the oldest beyond ``DELTAS_KEPT`` are dropped as new
    ones come."""

    def __init__(self) -> None:
        self._censuses: dict[tuple[int, int], DeltaCensus] = {}  # in the order first seen (oldest first)

    def get(self, key: tuple[int, int]) -> DeltaCensus | None:
        return self._censuses.get(key)

    def census(self, key: tuple[int, int], protected: Iterable[tuple[int, int]]) -> DeltaCensus:
        """My state of the census ``key``, made if new; making one drops the oldest beyond
        ``DELTAS_KEPT``, never ``key`` nor a ``protected`` one (my epoch's, the one offered to me)."""
        st = self._censuses.get(key)
        if st is None:
            st = self._censuses[key] = DeltaCensus(key)
            keep = {key, *protected}
            for k in list(self._censuses)[:-DELTAS_KEPT]:
                if k not in keep:
                    del self._censuses[k]
        return st
