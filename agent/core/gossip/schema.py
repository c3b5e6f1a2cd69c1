"""The gossip payload's schema language: the domains and layouts a gossip record is declared with.

Contract. A gossip record is a frozen dataclass decorated with :func:`gossip_record`; each field
is ``Annotated[type, domain]`` (``wire.messages`` style: ``wire.messages.Int``, ``Float`` and
``RecordList`` are reused; the compact gossip domains are below). Its wire form is a msgpack
array laid out by ``layout``: the fields in declaration order unless the record names its slots
(:class:`Nested`, :class:`Tail`, :class:`Rest`, :class:`SignedRest`, :class:`Rows`) or gives
alternative :class:`Forms`. A field the wire leaves out (an absent group, another form) takes
its dataclass default, which may lie outside its domain (``-1``, ``None``: "none").
``agent.core.gossip.codec`` derives the encoder and the strict validator from the declaration;
docs/gossip.md §7 shows the payload's whole layout.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from wire.messages import Float, Int


class GossipFormatError(ValueError):
    """A gossip payload that does not follow its declared schema."""


# -- domains of one wire element -----------------------------------------------------------------
# (and wire.messages.Int: an int in [lo, hi], bool excluded; Float: a finite float in [lo, hi];
#  RecordList: a list of at most max_len records of one gossip record type)


@dataclass(frozen=True)
class SortedIds:
    """A list of distinct ids in [0, hi], ascending (-> a tuple)."""

    max_len: int
    hi: int


@dataclass(frozen=True)
class Centimetres:
    """Metres as integer centimetres, |cm| <= limit_cm: encoded ``round(v / q)``, decoded ``cm * q``
    with q = 0.01 m (exact for a value quantised to q when it was made)."""

    limit_cm: int


@dataclass(frozen=True)
class CentimetresOrFloat:
    """Metres as integer centimetres when that is exact (``round(v * 100) / 100 == v`` and
    |cm| < limit_cm), else the float itself (within ``exact``); decoded bit for bit."""

    limit_cm: int
    exact: Float


@dataclass(frozen=True)
class XY:
    """A point (x, y) in metres as two consecutive elements of the enclosing array."""

    axis: Centimetres


@dataclass(frozen=True)
class Tuple:
    """A fixed array, one domain per element (-> a plain tuple)."""

    items: tuple


@dataclass(frozen=True)
class List:
    """A list of at most max_len items of one domain (-> a tuple), sorted on decode if ``sort``
    (the canonical order)."""

    item: Any
    max_len: int
    sort: bool = False


@dataclass(frozen=True)
class FlatPairs:
    """Pairs (a, b) stored flat, ``[a0, b0, a1, b1, ...]``, at most max_pairs of them."""

    first: Int
    second: Int
    max_pairs: int


@dataclass(frozen=True)
class Nullable:
    """``domain`` or None (nil)."""

    domain: Any


@dataclass(frozen=True)
class Record:
    """One nested gossip record of type ``cls``."""

    cls: type


# -- slots of a record's array (a field name alone is a slot of one field) ------------------------


@dataclass(frozen=True)
class Nested:
    """Several fields packed into one nested array; with ``nullable``, nil when every one of them
    holds its default."""

    slots: tuple
    nullable: bool = False

    def __init__(self, *slots, nullable: bool = False):
        object.__setattr__(self, "slots", slots)
        object.__setattr__(self, "nullable", nullable)


@dataclass(frozen=True)
class Tail:
    """Trailing slots, left out of the array when every field in them holds its default."""

    slots: tuple

    def __init__(self, *slots):
        object.__setattr__(self, "slots", slots)


@dataclass(frozen=True)
class Rest:
    """The remaining elements of the array: the field's list domain (``SortedIds``), spread."""

    name: str


@dataclass(frozen=True)
class SignedRest:
    """The remaining elements: two ``SortedIds`` fields spread, the second stored as ``-1 - r``
    (decoded by sign, so the two may interleave)."""

    positive: str
    negative: str


@dataclass(frozen=True)
class Rows:
    """One element: a list of at least ``min_rows`` rows, the named fields its columns (each
    field's domain is that of one cell: ``Int``, ``XY``, ``SortedIds``); the first column strictly
    ascending."""

    names: tuple
    min_rows: int = 1

    def __init__(self, *names, min_rows: int = 1):
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "min_rows", min_rows)


@dataclass(frozen=True)
class Forms:
    """Alternative layouts (tuples of slots). Decoding tells them apart by the first element (an
    array for the form that starts with ``Nested``); encoding takes the first form whose left-out
    fields all hold their defaults."""

    layouts: tuple

    def __init__(self, *layouts):
        object.__setattr__(self, "layouts", layouts)


def gossip_record(cls: type | None = None, *, layout: Any = None,
                  invariant: Callable[[Any], bool] | None = None):
    """Declare a dataclass a gossip record: ``layout`` a tuple of slots (default: the fields in
    order) or a :class:`Forms`; ``invariant`` a check across fields that a decoded record must
    pass."""

    def deco(c: type) -> type:
        c.GOSSIP_LAYOUT = layout
        c.GOSSIP_INVARIANT = invariant
        return c

    return deco(cls) if cls is not None else deco


# -- the domains the gossip records share ---------------------------------------------------------

POSITION_QUANTUM_M = 0.01  # census positions are whole centimetres (the SOM needs no finer)
MAX_ID = 1 << 20  # robot ids the gossip accepts (above wire.messages.MAX_ROBOT_ID: gossip is lenient)
MAX_CM = 10**9  # positions within +-10,000 km
LIST_MAX = 1 << 20  # the longest array msgpack unpacks here (parse_payload's max_array_len)

ROBOT = Int(0, MAX_ID)
COUNT = Int(0, (1 << 63) - 1)  # ticks, versions, epoch and view ids
ROBOT_IDS = SortedIds(MAX_ID, MAX_ID)
CM = Centimetres(MAX_CM)
CM_XY = XY(CM)


def quantise_m(v: float) -> float:
    """``v`` rounded to the census position quantum; ``quantise_m(k * q) == k * q`` on the wire."""
    return round(v / POSITION_QUANTUM_M) * POSITION_QUANTUM_M
