"""Sub-groups and pilots with no one in charge: a gossip-replicated SOM (pure state machine).

The protocol is described in docs/gossip.md. Modules, one concept each:

- ``schema``, ``codec``: the declarative schema language of gossip records and the codec derived from it;
- ``payload``: the payload a beacon carries (``GossipPayload``, ``encode_payload``, ``parse_payload``);
- ``epochs``: epoch records, which epoch wins, what starts a new one;
- ``history``: where I was and whom I heard, per tick; ``heartbeats``: pilots' and root's beats;
- ``census``: the full census; ``delta_census``: the delta census; ``views``: their base views;
- ``digest``: the census digest and mismatch repair; ``assignment``: the SOM over a snapshot;
- ``grouping``: ``GossipGrouping``, the per-robot state machine composing them.
"""

from agent.core.gossip.assignment import central_assignment
from agent.core.gossip.census import MemberRecord, mutual_closure
from agent.core.gossip.delta_census import DeltaBlock, DeltaCensus, DeltaEntry
from agent.core.gossip.epochs import DELTA_CAUSES, EVENT_CAUSES, EpochRecord
from agent.core.gossip.grouping import GossipGrouping
from agent.core.gossip.payload import GossipPayload, encode_payload, parse_payload, quiet_payload_bound_bytes
from agent.core.gossip.schema import POSITION_QUANTUM_M, GossipFormatError, quantise_m
from agent.core.gossip.views import View, view_id

__all__ = [
    "DELTA_CAUSES", "EVENT_CAUSES", "POSITION_QUANTUM_M", "DeltaBlock", "DeltaCensus", "DeltaEntry", "EpochRecord",
    "GossipFormatError", "GossipGrouping", "GossipPayload", "MemberRecord", "View",
    "central_assignment", "encode_payload", "mutual_closure", "parse_payload",
    "quantise_m", "quiet_payload_bound_bytes", "view_id",
]
