"""The census digest every beacon carries, and the repair a stuck mismatch triggers.

Contract. ``census_digest`` is a 64-bit hash of (my epoch, the census of it as far as I hold
it): two robots that agree on both have equal digests. ``MismatchWatch`` counts, per neighbour,
for how many ticks in a row the same pair of differing digests was seen; the state machine
resends its epoch record at 2 and its whole view at ``repair_after_ticks``. docs/gossip.md §6.
"""

from __future__ import annotations

import hashlib
import struct
from collections.abc import Mapping

import msgpack

from agent.core.gossip.census import MemberRecord
from agent.core.gossip.codec import wire_form
from agent.core.gossip.delta_census import DeltaCensus
from agent.core.gossip.epochs import EpochRecord


def census_digest(epoch: EpochRecord | None, assigned_members: tuple[int, ...] | None,
                  delta: DeltaCensus | None, records: Mapping[int, MemberRecord]) -> int:
    """The digest of ``epoch`` and its census: once assigned, its ``assigned_members`` (with their
    record versions for a full census); before, the robots whose entries (delta census) or records
    of its snapshot (full census) I hold."""
    h = hashlib.blake2b(digest_size=8)
    h.update(msgpack.packb(wire_form(epoch) if epoch else None))
    if epoch is not None and epoch.base >= 0:
        if assigned_members is not None:
            h.update(msgpack.packb(list(assigned_members)))
        elif delta is not None:
            h.update(msgpack.packb(sorted(delta.entries)))
    elif epoch is not None:
        census = assigned_members
        if census is None:
            census = sorted(r for r, rec in records.items() if rec.snap_tick == epoch.snapshot_tick)
        for r in census:
            h.update(struct.pack("<qq", r, records[r].version))
    return int.from_bytes(h.digest(), "little")


class MismatchWatch:
    """Per neighbour: the pair (my digest, its digest) last seen to differ, and for how many
    ticks in a row. While a census floods the digests change every tick, so only a stuck pair
    counts up."""

    def __init__(self) -> None:
        self._seen: dict[int, tuple[tuple[int, int], int]] = {}  # neighbour -> (pair, ticks it lasted)

    def lasted(self, neighbour: int, mine: int, theirs: int) -> int:
        """How many ticks in a row ``neighbour``'s digest has differed from mine as now (0: equal)."""
        if mine == theirs:
            self._seen.pop(neighbour, None)
            return 0
        pair = (mine, theirs)
        seen_pair, count = self._seen.get(neighbour, (None, 0))
        count = count + 1 if seen_pair == pair else 1
        self._seen[neighbour] = (pair, count)
        return count

    def clear(self) -> None:
        """Forget every count (I am pushing my whole view to everyone)."""
        self._seen.clear()
