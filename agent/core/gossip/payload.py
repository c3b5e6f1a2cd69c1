"""The gossip payload a beacon carries (``wire.messages.Beacon.gossip``): its schema and codec.

Contract. ``GossipPayload`` is declared once, field by field, with the records it nests
(``MemberRecord``, ``EpochRecord``, ``DeltaBlock`` of ``DeltaEntry``, ``View``);
``encode_payload`` and the strict ``parse_payload`` are derived from that declaration
(``agent.core.gossip.codec``). ``parse_payload`` raises ``GossipFormatError`` and nothing else;
``encode_payload(parse_payload(b)) == b`` for every payload the state machine emits.
Layout and bounds: docs/gossip.md §7.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Annotated

import msgpack

from agent.core.gossip.census import MemberRecord
from agent.core.gossip.codec import parse_record, wire_form
from agent.core.gossip.delta_census import DeltaBlock
from agent.core.gossip.epochs import EpochRecord
from agent.core.gossip.heartbeats import AGE_UNKNOWN
from agent.core.gossip.schema import (
    COUNT,
    LIST_MAX,
    MAX_ID,
    ROBOT,
    FlatPairs,
    GossipFormatError,
    Nested,
    Nullable,
    Record,
    SortedIds,
    Tail,
    gossip_record,
)
from agent.core.gossip.views import View
from wire.messages import MAX_TARGETS, Int, RecordList

MAX_WANT = 16  # census records one beacon may ask for
# one (source, age) pair per pilot and the root: at most MAX_TARGETS + 1 pairs, whatever N is
BEATS = FlatPairs(ROBOT, Int(0, AGE_UNKNOWN), MAX_TARGETS + 1)


@gossip_record(layout=("digest", "records", "epoch", "beats",
                       Nested("want_snap", "want", nullable=True),  # [want_snap, [robot...]] | nil
                       Tail(Nested("delta", "view", "want_view"))))  # left out when all three are empty
@dataclass(frozen=True)
class GossipPayload:
    """What one beacon carries of the gossip: the sender's census digest, the census records it
    forwards, an epoch record (new to the sender or resent), its heartbeat ages, the census
    records it lacks (``want`` of snapshot ``want_snap``), entries of its delta census, a base
    view pushed to a neighbour that asked, and the id of a view it lacks itself."""

    digest: Annotated[int, Int(0, (1 << 64) - 1)]
    records: Annotated[tuple[MemberRecord, ...], RecordList(MemberRecord, LIST_MAX)]
    epoch: Annotated[EpochRecord | None, Nullable(Record(EpochRecord))]
    beats: Annotated[tuple[tuple[int, int], ...], BEATS] = ()  # (source robot, age in ticks of its freshest beat)
    want_snap: Annotated[int, COUNT] = -1
    want: Annotated[tuple[int, ...], SortedIds(MAX_WANT, MAX_ID)] = ()
    delta: Annotated[DeltaBlock | None, Nullable(Record(DeltaBlock))] = None
    view: Annotated[View | None, Nullable(Record(View))] = None
    want_view: Annotated[int, Int(-1, COUNT.hi)] = -1  # -1: none

    def is_quiet(self) -> bool:
        """Nothing in flight: only the digest and heartbeats (the steady state)."""
        return (not self.records and self.epoch is None and not self.want and self.delta is None
                and self.view is None and self.want_view < 0)


def quiet_payload_bound_bytes(targets: int) -> int:
    """Largest steady-state payload (nothing in flight) for robot ids < 2^16: msgpack array 1,
    digest 9, empty records 1, nil epoch 1, nil want 1, beats array 3 + (targets + 1) pairs of at
    most 3 + 1 bytes (an id, an age below 128). Independent of N."""
    return 16 + 4 * (targets + 1)


def encode_payload(p: GossipPayload) -> bytes:
    """The bytes of ``p`` on the wire (msgpack of its declared layout)."""
    return msgpack.packb(wire_form(p), use_bin_type=True)


# Distinct gossip blobs whose parse is kept: a blob is read twice in its tick (the edge's check,
# then the state machine) and a sender repeats an unchanged blob tick after tick, so the cache
# needs the current blob of every robot heard (every robot, in one in-process run): 1024 keeps
# all of them up to N ~ 500. An entry holds ~1.2 kB: 1.2 MB when full, where 4096 entries held
# 4.8 MB and took a robot process 5-15 minutes to fill (soak growth, docs/zenoh.md section 13).
PARSE_CACHE_ENTRIES = 1024


@functools.lru_cache(maxsize=PARSE_CACHE_ENTRIES)
def parse_payload(blob: bytes) -> GossipPayload:
    """Strictly validated decode; raises ``GossipFormatError``. Cached: the edge validates every
    beacon's blob and the state machine reads it again; a payload is immutable, so one parse
    serves both (and, in one process, every receiver of the same blob)."""
    try:
        raw = msgpack.unpackb(blob, raw=False, strict_map_key=True, max_array_len=LIST_MAX)
    except Exception as exc:  # noqa: BLE001 (msgpack raises several types: every one is a malformed payload)
        raise GossipFormatError(f"not msgpack: {type(exc).__name__}") from None
    return parse_record(GossipPayload, raw)
