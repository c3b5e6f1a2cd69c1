"""Every message on the wire, defined once.

A message is a frozen dataclass registered with :func:`message`, which gives it a stable int
``tag``, a ``version``, the key channel it travels on (see ``wire.keys``) and, if the key names
a robot, the field that must equal that robot id (a mismatch is a spoofed sender). Each field
is ``Annotated`` with its wire domain (:class:`Int`, :class:`Float`, :class:`Bool`,
:class:`Str`, :class:`Bytes`, :class:`IntList`, :class:`RecordList`, :class:`Dict`); the codec
(``wire.codec``) enforces it on encode and on decode.

Adding a message is a few lines::

    @message(tag=7, version=1, channel="gossip", key_id="sender")
    @dataclass(frozen=True, slots=True)
    class GossipDigest:
        sender: Annotated[int, ROBOT_ID]
        tick: Annotated[int, TICK]
        digest: Annotated[bytes, Bytes(max_len=4096)]

Tags are never reused; a changed layout gets a new ``version`` (keep the old class registered
while old peers may still speak it). Sequences are tuples (immutable); lists are accepted when
constructing a message and encoded the same way.

Wire layout: a msgpack array ``[tag, version, field_1, ..., field_n]`` in field declaration
order; floats are float64 so they round-trip bit-exactly; records (``Target``) are nested
arrays.
"""

from __future__ import annotations

import math
import typing
from dataclasses import dataclass, fields
from typing import Annotated, Any

# ---------------------------------------------------------------------------------------
# field domains


@dataclass(frozen=True)
class Int:
    lo: int
    hi: int


@dataclass(frozen=True)
class Float:
    """A finite float64 in [lo, hi] (NaN and +-inf are always rejected)."""

    lo: float
    hi: float


@dataclass(frozen=True)
class Bool:
    pass


@dataclass(frozen=True)
class Str:
    max_len: int = 256
    choices: frozenset[str] | None = None


@dataclass(frozen=True)
class Bytes:
    max_len: int


@dataclass(frozen=True)
class IntList:
    item: Int
    max_len: int
    even: bool = False  # flat (x, y) pairs


@dataclass(frozen=True)
class RecordList:
    record: type
    max_len: int


@dataclass(frozen=True)
class Dict:
    """str -> value; a value must fit one of ``values`` (dispatch on Python type int/float/str)."""

    values: tuple  # of Int | Float | Str
    max_len: int
    key_max_len: int = 64


# ---------------------------------------------------------------------------------------
# common domains

MAX_ROBOT_ID = 65_535
MAX_TICK = 2**53
MAX_PAYLOAD_BYTES = 256 * 1024  # any message, checked before unpacking
MAX_GOSSIP_BYTES = 64 * 1024
# a beacon carries one gossip heartbeat per pilot and the root: a run has at most this many targets
MAX_TARGETS = 255

ROBOT_ID = Int(0, MAX_ROBOT_ID)
OPT_ROBOT_ID = Int(-1, MAX_ROBOT_ID)  # -1 = none
TICK = Int(0, MAX_TICK)
EPOCH = Int(0, MAX_TICK)
OPT_EPOCH = Int(-1, MAX_TICK)  # -1 = none
GROUP = Int(-1, MAX_ROBOT_ID)  # -1 = no group
COORD_M = Float(-1e6, 1e6)
HEADING_RAD = Float(-math.tau, math.tau)  # wrap to [-pi, pi] before sending (wrap_heading_rad)
SPEED_MPS = Float(0.0, 100.0)
TIME_S = Float(0.0, 1e9)
COUNT = Int(0, 2**63 - 1)
CELL_INDEX = Int(-(2**31), 2**31 - 1)
ROBOT_IDS = IntList(ROBOT_ID, max_len=MAX_ROBOT_ID + 1)



def wrap_heading_rad(angle: float) -> float:
    """``angle`` in [-pi, pi]: unchanged when it already is (bit for bit), else wrapped."""
    return angle if -math.pi <= angle <= math.pi else math.atan2(math.sin(angle), math.cos(angle))


# ---------------------------------------------------------------------------------------
# registry


@dataclass(frozen=True)
class FieldSpec:
    name: str
    domain: Any


#: (tag, version) -> message class
REGISTRY: dict[tuple[int, int], type] = {}
#: tag -> newest version
LATEST: dict[int, int] = {}


def _specs(cls: type) -> tuple[FieldSpec, ...]:
    hints = typing.get_type_hints(cls, include_extras=True)
    out = []
    for f in fields(cls):
        h = hints[f.name]
        meta = getattr(h, "__metadata__", ())
        if not meta:
            raise TypeError(f"{cls.__name__}.{f.name}: annotate with Annotated[type, <domain>]")
        out.append(FieldSpec(f.name, meta[0]))
    return tuple(out)


def record(cls: type) -> type:
    """Register a nested record type (encoded as an array, no tag)."""
    cls.WIRE_FIELDS = _specs(cls)
    return cls


def message(*, tag: int, version: int, channel: str | None, key_id: str | None = None):
    """Register a message class.

    channel: the ``wire.keys`` channel it travels on (checked against the key on decode;
    None = any channel). key_id: the field that must equal the robot id in the key.
    """

    def deco(cls: type) -> type:
        if (tag, version) in REGISTRY:
            raise ValueError(f"duplicate message tag/version {tag}/{version}")
        specs = _specs(cls)
        names = [s.name for s in specs]
        if "tick" not in names:
            raise TypeError(f"{cls.__name__}: every message carries a 'tick' field")
        if key_id is not None and key_id not in names:
            raise TypeError(f"{cls.__name__}: key_id {key_id!r} is not a field")
        cls.WIRE_TAG = tag
        cls.WIRE_VERSION = version
        cls.WIRE_CHANNEL = channel
        cls.WIRE_KEY_ID = key_id
        cls.WIRE_FIELDS = specs
        REGISTRY[(tag, version)] = cls
        LATEST[tag] = max(LATEST.get(tag, version), version)
        return cls

    return deco


# ---------------------------------------------------------------------------------------
# messages


@message(tag=1, version=2, channel="pose", key_id="sender")
@dataclass(frozen=True, slots=True)
class Beacon:
    """A robot's pose and swarm state, published every tick on its cell key. Version 2 adds
    ``speed_mps``: with the heading, a receiver extrapolates a beacon of an older tick to its own
    (the real-time clock, ``agent.core.brain``)."""

    sender: Annotated[int, ROBOT_ID]
    tick: Annotated[int, TICK]
    x_m: Annotated[float, COORD_M]
    y_m: Annotated[float, COORD_M]
    heading_rad: Annotated[float, HEADING_RAD]
    epoch: Annotated[int, OPT_EPOCH]  # epoch of the grouping the sender follows (-1: none yet)
    group: Annotated[int, GROUP]
    is_pilot: Annotated[bool, Bool()]
    # the freshest sighting of the sender's group pilot it knows (relayed hop by hop; -1: none)
    pilot_id: Annotated[int, OPT_ROBOT_ID] = -1
    pilot_epoch: Annotated[int, OPT_EPOCH] = -1
    pilot_tick: Annotated[int, Int(-1, MAX_TICK)] = -1
    pilot_x_m: Annotated[float, COORD_M] = 0.0
    pilot_y_m: Annotated[float, COORD_M] = 0.0
    gossip: Annotated[bytes, Bytes(max_len=MAX_GOSSIP_BYTES)] = b""  # validated by agent.core.gossip
    sent_ns: Annotated[int, Int(0, 2**63 - 1)] = 0  # CLOCK_MONOTONIC at publish (same-host latency); not in any decision
    speed_mps: Annotated[float, SPEED_MPS] = 0.0  # the speed the sender is driving at (its last command's)


@record
@dataclass(frozen=True, slots=True)
class Target:
    id: Annotated[int, Int(0, 2**31 - 1)]
    x_m: Annotated[float, COORD_M]
    y_m: Annotated[float, COORD_M]
    open: Annotated[bool, Bool()]


@record
@dataclass(frozen=True, slots=True)
class Body:
    """A robot body a robot's proximity sensing reports (``Sense.bodies``): where another robot
    is, by ground truth, at the Sense's tick."""

    id: Annotated[int, ROBOT_ID]
    x_m: Annotated[float, COORD_M]
    y_m: Annotated[float, COORD_M]
    heading_rad: Annotated[float, HEADING_RAD]


@message(tag=2, version=2, channel="sense", key_id="robot")
@dataclass(frozen=True, slots=True)
class Sense:
    """What robot ``robot``'s sensors report at ``tick`` (simworld -> robot). Version 2 adds
    ``bodies``: the robots within the sensing radius that the robot does not hear (not in
    ``in_range``: dropped from the run while their bodies stand in the world, or cut off by a
    partition), sorted by id (``simworld.world.World.sense``)."""

    robot: Annotated[int, ROBOT_ID]
    tick: Annotated[int, TICK]
    time_s: Annotated[float, TIME_S]
    x_m: Annotated[float, COORD_M]
    y_m: Annotated[float, COORD_M]
    heading_rad: Annotated[float, HEADING_RAD]
    obstacle_cells: Annotated[tuple[int, ...], IntList(CELL_INDEX, max_len=2 * 16_384, even=True)]  # flat (cx, cy) pairs
    targets: Annotated[tuple[Target, ...], RecordList(Target, max_len=MAX_TARGETS)]
    in_range: Annotated[tuple[int, ...], ROBOT_IDS]  # robots within comm range (simworld's range model)
    alive: Annotated[bool, Bool()]
    bodies: Annotated[tuple[Body, ...], RecordList(Body, max_len=MAX_ROBOT_ID + 1)] = ()


@message(tag=3, version=1, channel="cmd", key_id="sender")
@dataclass(frozen=True, slots=True)
class Cmd:
    """A robot's motion command for ``tick`` (robot -> simworld)."""

    sender: Annotated[int, ROBOT_ID]
    tick: Annotated[int, TICK]
    heading_rad: Annotated[float, HEADING_RAD]
    speed_mps: Annotated[float, SPEED_MPS]
    epoch: Annotated[int, OPT_EPOCH]
    group: Annotated[int, GROUP]
    is_pilot: Annotated[bool, Bool()]
    pilot_id: Annotated[int, OPT_ROBOT_ID]
    followed_epoch: Annotated[int, OPT_EPOCH]


CONTROL_KINDS = frozenset({"start", "stop", "fault", "partition"})


@message(tag=4, version=1, channel="ctl")
@dataclass(frozen=True, slots=True)
class Control:
    """Coordinator -> everyone: run control and injected faults."""

    kind: Annotated[str, Str(max_len=16, choices=CONTROL_KINDS)]
    tick: Annotated[int, TICK]
    args: Annotated[dict, Dict((Int(-(2**63), 2**63 - 1), Float(-1e18, 1e18), Str(max_len=1024)), max_len=64)]


SIGNALS = frozenset({"kill", "pause", "resume"})


@message(tag=8, version=1, channel="signal", key_id="robot")
@dataclass(frozen=True, slots=True)
class Signal:
    """Coordinator -> the agents launcher on robot ``robot``'s host: a process fault for a robot
    of another host (``kill``: SIGKILL, ``pause``: SIGSTOP, ``resume``: SIGCONT), sent at the
    run's tick ``tick``."""

    robot: Annotated[int, ROBOT_ID]
    tick: Annotated[int, TICK]
    signal: Annotated[str, Str(max_len=8, choices=SIGNALS)]


@message(tag=5, version=1, channel="report", key_id="sender")
@dataclass(frozen=True, slots=True)
class Report:
    """Robot -> coordinator: message counters (sent, received, rejected per reason, ...)."""

    sender: Annotated[int, ROBOT_ID]
    tick: Annotated[int, TICK]
    counts: Annotated[dict, Dict((COUNT,), max_len=256)]


@message(tag=6, version=1, channel="tick")
@dataclass(frozen=True, slots=True)
class TickEvent:
    """simworld -> coordinator/recorder: tick ``tick`` was integrated."""

    tick: Annotated[int, TICK]
    time_s: Annotated[float, TIME_S]
    live: Annotated[tuple[int, ...], ROBOT_IDS]
    late: Annotated[int, COUNT]  # robots whose command missed this tick's deadline
    captures: Annotated[int, COUNT] = 0  # targets foraged so far


ALL_MESSAGES: tuple[type, ...] = (Beacon, Sense, Cmd, Control, Report, TickEvent)
