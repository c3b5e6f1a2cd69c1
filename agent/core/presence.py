"""Presence census: regrouping over a base view without shipping the view again (pure).

A full census (``agent.core.gossip``) floods one record per member, its adjacency and its
position, so every membership event costs every member O(N) records. Most events change little:
a pilot died, a robot arrived, the swarm split. A *presence census* settles such an epoch over
a **base view**: the SOM input ``(members, positions)`` of the grouping its initiator held, which
every robot that computed that grouping holds too (it is deterministic).

**Members.** The robots connected to the initiator at the epoch's snapshot tick, as in the full
census. **Positions.** A member of the base view keeps its position there (the SOM's input moves
only at full censuses, which new targets and ``GossipParams.view_refresh_ticks`` force); any other
member (an *extra*: an arrival, the far side of a healed partition) gives its position at the
snapshot in its entry.

**Protocol.** Presence is a fact about a robot, a snapshot and a base: concurrent epochs with the
same snapshot and base (every robot that noticed a death at once starts one) share one census, as
full censuses share the records of a snapshot. A robot that adopts such an epoch is *present*: it floods its id (an extra floods
``[id, x_cm, y_cm]``). Once every robot it heard at the snapshot is present, it is *done* and
floods that. Each robot forwards each present and each done id once: O(1) bytes per member per
robot, instead of a whole record.

**Invitations.** A robot becomes present only when *invited*: a present robot names, in its own
beacon (not forwarded), the robots it heard at the snapshot that it waits for. So hearing need not
be symmetric (a real-time beacon that came late, a paused robot's stale history): whoever invited
me waits for me.

**Completeness.** The census is complete at a robot when every robot it knows to be present is
done. That fixes the member set: a robot becomes present only through an invitation from a present
robot that is not done until it is present, and a robot forwards the present ids it knows no later
than its own done. So once every present robot is done, no robot can be added, and every robot
that completes sees the same set.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Optional

Position = tuple[float, float]


@dataclass(frozen=True)
class View:
    """The SOM input of an assigned epoch: ``members`` (sorted) with ``positions`` in metres.
    ``born_tick``: the snapshot tick of the full census its oldest positions come from."""

    epoch: int
    members: tuple[int, ...]
    positions: tuple[Position, ...]  # aligned with members
    born_tick: int

    def position_of(self) -> dict[int, Position]:
        return dict(zip(self.members, self.positions))


@dataclass(frozen=True)
class PresenceBlock:
    """What one beacon says about the presence census of snapshot ``snap`` over view ``base``:
    ``present`` entries ``(robot, position or None)`` (a position only for a robot outside the
    base view) and ``done`` ids."""

    snap: int
    base: int
    present: tuple[tuple[int, Optional[Position]], ...]
    done: tuple[int, ...]
    invite: tuple[int, ...] = ()  # robots the sender heard at the snapshot and waits for (one hop)


@dataclass
class PresenceCensus:
    """One robot's state of the presence census of ``key`` = (snapshot tick, base epoch): which
    robots it knows to be present (with an extra's position) and done, and what it has not
    forwarded yet."""

    key: tuple[int, int]
    present: dict[int, Optional[Position]] = field(default_factory=dict)
    done: set[int] = field(default_factory=set)
    seen_tick: dict[int, int] = field(default_factory=dict)  # robot -> tick I learned it present
    invited: bool = False  # a present robot invited me
    _fresh_present: dict[int, Optional[Position]] = field(default_factory=dict)
    _fresh_done: set[int] = field(default_factory=set)

    def add_present(self, robot: int, position: Optional[Position], tick: int) -> bool:
        """Record ``robot`` present (learned at ``tick``); True when that is news. A later entry
        with a position fills a missing one (an extra's entry is the only one that carries it)."""
        if robot in self.present and (self.present[robot] is not None or position is None):
            return False
        self.seen_tick.setdefault(robot, tick)
        self.present[robot] = position
        self._fresh_present[robot] = position
        return True

    def add_done(self, robot: int) -> bool:
        if robot in self.done:
            return False
        self.done.add(robot)
        self._fresh_done.add(robot)
        return True

    def merge(self, block: PresenceBlock, tick: int) -> bool:
        """Take a neighbour's block (same key) at ``tick``; True when anything was news."""
        grew = False
        for robot, position in block.present:
            grew |= self.add_present(robot, position, tick)
        for robot in block.done:
            grew |= self.add_done(robot)
        return grew

    def resend(self, robots: Iterable[int]) -> None:
        """Forward what I know of ``robots`` again (a neighbour asked for it)."""
        for r in robots:
            if r in self.present:
                self._fresh_present[r] = self.present[r]
            if r in self.done:
                self._fresh_done.add(r)

    def take_fresh(self, everything: bool = False, invite: tuple[int, ...] = ()) -> Optional[PresenceBlock]:
        """The block to send now (what I have not forwarded yet, or all of it, and ``invite``), or None."""
        present = self.present if everything else self._fresh_present
        done = self.done if everything else self._fresh_done
        block = None
        if present or done or invite:
            block = PresenceBlock(*self.key, tuple(sorted(present.items())), tuple(sorted(done)), invite)
        self._fresh_present = {}
        self._fresh_done = set()
        return block

    def note_invites(self, block: PresenceBlock, me: int) -> None:
        if me in block.invite:
            self.invited = True

    def complete(self) -> bool:
        return bool(self.present) and self.done == set(self.present)

    def missing(self, my_nbrs: Iterable[int]) -> set[int]:
        """Robots whose presence or completion I wait for: my snapshot neighbours not present,
        present robots not done, done robots whose entry I lack."""
        out = {j for j in my_nbrs if j not in self.present}
        out |= {r for r in self.present if r not in self.done}
        out |= {r for r in self.done if r not in self.present}
        return out

    def positions(self, base: View) -> Optional[dict[int, Position]]:
        """The members' SOM positions, or None while an extra's position is unknown here."""
        of = base.position_of()
        out = {}
        for r, p in self.present.items():
            q = of.get(r, p)
            if q is None:
                return None
            out[r] = q
        return out
