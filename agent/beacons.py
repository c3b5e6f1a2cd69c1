"""Beacons on the wire: ``agent.core.robot.BeaconOut`` <-> ``wire.messages.Beacon`` bytes.

The gossip blob inside a beacon is validated here too (``agent.core.gossip.parse_payload``), so a
beacon whose gossip is malformed is rejected whole, counted like any other bad payload.
"""

from __future__ import annotations

import math
from typing import Optional

from agent.core.gossip import GossipFormatError, parse_payload
from agent.core.robot import BeaconOut, PilotSighting
from wire import codec
from wire.codec import WireError
from wire.messages import Beacon


def _wrap(angle: float) -> float:
    return math.atan2(math.sin(angle), math.cos(angle)) if not -math.pi <= angle <= math.pi else angle


def to_message(b: BeaconOut, sent_ns: int = 0) -> Beacon:
    p = b.pilot
    return Beacon(sender=b.sender, tick=b.tick, x_m=b.x_m, y_m=b.y_m, heading_rad=_wrap(b.heading_rad),
                  epoch=b.epoch, group=b.group, is_pilot=b.is_pilot,
                  pilot_id=p.pilot_id if p else -1, pilot_epoch=p.epoch if p else -1,
                  pilot_tick=p.tick if p else -1, pilot_x_m=p.x_m if p else 0.0,
                  pilot_y_m=p.y_m if p else 0.0, gossip=b.gossip, sent_ns=sent_ns)


def from_message(m: Beacon) -> BeaconOut:
    payload = None
    if m.gossip:
        try:
            payload = parse_payload(m.gossip)
        except GossipFormatError as exc:
            raise WireError("bad_gossip", str(exc)) from None
    pilot: Optional[PilotSighting] = None
    if m.pilot_id >= 0:
        pilot = PilotSighting(m.pilot_id, m.pilot_epoch, m.pilot_tick, m.pilot_x_m, m.pilot_y_m)
    return BeaconOut(m.sender, m.tick, m.x_m, m.y_m, m.heading_rad, m.epoch, m.group, m.is_pilot,
                     pilot, m.gossip, payload)


def encode(b: BeaconOut, sent_ns: int = 0) -> bytes:
    """``sent_ns``: the publisher's CLOCK_MONOTONIC, for latency only (0 in-process, so the
    bytes stay a pure function of the beacon)."""
    return codec.encode(to_message(b, sent_ns))


def decode_timed(payload: bytes, key: Optional[str] = None, tick_window=None) -> tuple[BeaconOut, int]:
    """(beacon, sent_ns). Raises ``WireError`` for anything malformed, the gossip blob included."""
    m = codec.decode(payload, key, expect=Beacon, tick_window=tick_window)
    return from_message(m), m.sent_ns


def decode(payload: bytes, key: Optional[str] = None, tick_window=None) -> BeaconOut:
    return decode_timed(payload, key, tick_window)[0]
