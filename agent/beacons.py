"""Beacons on the wire: ``agent.core.robot.BeaconOut`` <-> bytes (temporary msgpack stand-in)."""
from __future__ import annotations

from agent.core.robot import BeaconOut


def encode(b: BeaconOut) -> BeaconOut:
    return b


def decode(b: BeaconOut) -> BeaconOut:
    return b
