"""The codec derived from a gossip record's declaration (``agent.core.gossip.schema``).

Contract. ``wire_form(record)`` is the array the record is sent as: a shape transform, with no
validation (the records the state machine makes are valid by construction, and a robot must not
fail while beaconing). ``parse_record(cls, array)`` is the strict validator: it returns the
record the array stands for or raises ``GossipFormatError``; it accepts exactly the arrays the
declaration describes, and ``parse_record(type(r), wire_form(r)) == r`` for every valid record
``r``. Compiled once per record type. docs/gossip.md §7.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from collections.abc import Callable
from itertools import pairwise
from typing import Any

from agent.core.gossip.schema import (
    LIST_MAX,
    POSITION_QUANTUM_M,
    XY,
    Centimetres,
    CentimetresOrFloat,
    FlatPairs,
    Forms,
    GossipFormatError,
    List,
    Nested,
    Nullable,
    Record,
    Rest,
    Rows,
    SignedRest,
    SortedIds,
    Tail,
    Tuple,
)
from wire.messages import Float, Int, RecordList

Encode = Callable[[Any], Any] | None  # None: the value is its own wire form
Parse = Callable[[Any], Any]


def _fail(where: str, what: str):
    raise GossipFormatError(f"{where}: {what}")


# -- one element ----------------------------------------------------------------------------------


def _int(d: Int, where: str) -> Parse:
    lo, hi = d.lo, d.hi

    def parse(v):
        if type(v) is not int or not lo <= v <= hi:
            _fail(where, f"not an integer in [{lo}, {hi}]")
        return v

    return parse


def _float(d: Float, where: str) -> Parse:
    lo, hi = d.lo, d.hi

    def parse(v):
        if type(v) not in (int, float) or not math.isfinite(v) or not lo <= v <= hi:
            _fail(where, f"not a finite number in [{lo}, {hi}]")
        return float(v)

    return parse


def _sorted_ids(d: SortedIds, where: str) -> Parse:
    max_len, hi = d.max_len, d.hi

    def parse(v):  # one pass: this is on every robot's hot path
        if type(v) is not list or len(v) > max_len:
            _fail(where, f"not a list of at most {max_len} ids")
        if v:
            if not all(type(i) is int for i in v) or v[0] < 0 or v[-1] > hi:
                _fail(where, "id out of range")
            if any(a >= b for a, b in pairwise(v)):
                _fail(where, "ids not sorted and distinct")
        return tuple(v)

    return parse


def _centimetres(d: Centimetres, where: str) -> tuple[Encode, Parse]:
    cm = _int(Int(-d.limit_cm, d.limit_cm), where)
    return (lambda v: round(v / POSITION_QUANTUM_M)), (lambda v: cm(v) * POSITION_QUANTUM_M)


def _centimetres_or_float(d: CentimetresOrFloat, where: str) -> tuple[Encode, Parse]:
    limit = d.limit_cm
    cm, exact = _int(Int(-limit, limit), where), _float(d.exact, where)

    def encode(v):
        k = round(v * 100)
        return k if abs(k) < limit and k / 100 == v else v

    return encode, (lambda v: cm(v) / 100 if type(v) is int else exact(v))  # a bool is neither


def _tuple(d: Tuple, where: str) -> tuple[Encode, Parse]:
    codecs = [_value(item, f"{where}[{k}]") for k, item in enumerate(d.items)]
    n = len(codecs)

    def parse(v):
        if type(v) is not list or len(v) != n:
            _fail(where, f"not an array of {n}")
        return tuple(p(x) for (_, p), x in zip(codecs, v))

    return (lambda v: [e(x) if e else x for (e, _), x in zip(codecs, v)]), parse


def _list(item: Any, max_len: int, sort: bool, where: str) -> tuple[Encode, Parse]:
    enc, parse_item = _value(item, f"{where}[]")

    def parse(v):
        if type(v) is not list or len(v) > max_len:
            _fail(where, f"not a list of at most {max_len}")
        out = [parse_item(x) for x in v]
        return tuple(sorted(out) if sort else out)

    return (lambda v: [enc(x) for x in v]) if enc else list, parse


def _flat_pairs(d: FlatPairs, where: str) -> tuple[Encode, Parse]:
    first, second = _int(d.first, f"{where}[even]"), _int(d.second, f"{where}[odd]")

    def parse(v):
        if type(v) is not list or len(v) > 2 * d.max_pairs or len(v) % 2:
            _fail(where, f"not a flat list of at most {d.max_pairs} pairs")
        return tuple((first(a), second(b)) for a, b in zip(v[0::2], v[1::2]))

    return (lambda v: [x for pair in v for x in pair]), parse


def _nullable(d: Nullable, where: str) -> tuple[Encode, Parse]:
    enc, parse = _value(d.domain, where)
    return ((lambda v: None if v is None else enc(v)) if enc else None), (lambda v: None if v is None else parse(v))


def _record(d: Record, where: str) -> tuple[Encode, Parse]:
    c = _record_codec(d.cls)
    return c.encode, _kept(d.cls, c.parse)


# Nested records parsed, kept by their array's repr: a record is forwarded by many neighbours and
# repeated tick after tick (9 in 10 arrays parsed at N = 100 were parsed before). The repr, not the
# array: a list is unhashable, and == would let a wrong type through (1, 1.0 and True are equal
# keys; only one is a robot id). Only successes of short arrays are kept (a hostile payload's huge
# record is parsed, never kept); cleared when full, as the payload cache (gossip.payload).
RECORD_CACHE_ENTRIES, RECORD_CACHE_MAX_REPR = 1024, 512  # entries; characters (a census record ~40)
_kept_records: dict[tuple[type, str], Any] = {}


def _kept(cls: type, parse: Parse) -> Parse:
    """``parse`` through ``_kept_records``: the very object parsed before for an equal array."""

    def parse_kept(v):
        text = repr(v)
        if len(text) > RECORD_CACHE_MAX_REPR:
            return parse(v)
        key = (cls, text)
        record = _kept_records.get(key)
        if record is None:
            record = parse(v)
            if len(_kept_records) >= RECORD_CACHE_ENTRIES:
                _kept_records.clear()
            _kept_records[key] = record
        return record

    return parse_kept


_MAKERS: dict[type, Callable[[Any, str], tuple[Encode, Parse]]] = {
    Int: lambda d, where: (None, _int(d, where)),
    Float: lambda d, where: (None, _float(d, where)),
    SortedIds: lambda d, where: (None, _sorted_ids(d, where)),
    Centimetres: _centimetres,
    CentimetresOrFloat: _centimetres_or_float,
    Tuple: _tuple,
    List: lambda d, where: _list(d.item, d.max_len, d.sort, where),
    RecordList: lambda d, where: _list(Record(d.record), d.max_len, False, where),
    FlatPairs: _flat_pairs,
    Nullable: _nullable,
    Record: _record,
}


def _value(dom: Any, where: str) -> tuple[Encode, Parse]:
    """(encode, parse) of a domain of one element."""
    if type(dom) not in _MAKERS:
        raise TypeError(f"{where}: unknown gossip domain {dom!r}")
    return _MAKERS[type(dom)](dom, where)


# -- slots of an array ----------------------------------------------------------------------------
# A compiled slot takes ``width`` elements of its array (``None``: all that remain); ``put(obj,
# out)`` appends the slot's elements for a record, ``take(items, i, into)`` reads them from
# ``items[i:]`` into a dict of field values.


class _Field:
    def __init__(self, name: str, dom: Any, where: str):
        self.name, self.names, self.width = name, (name,), 2 if isinstance(dom, XY) else 1
        self.enc, self.parse = _value(dom.axis if isinstance(dom, XY) else dom, where)

    def put(self, obj, out):
        v, enc = getattr(obj, self.name), self.enc
        if self.width == 1:  # the hot path: every field of every beacon
            out.append(enc(v) if enc else v)
        else:
            self.put_value(v, out)

    def take(self, items, i, into):
        into[self.name] = self.take_value(items, i)

    def put_value(self, v: Any, out: list) -> None:
        enc = self.enc
        if self.width == 2:
            out.extend((enc(v[0]), enc(v[1])))
        else:
            out.append(enc(v) if enc else v)

    def take_value(self, items: list, i: int) -> Any:
        p = self.parse
        return (p(items[i]), p(items[i + 1])) if self.width == 2 else p(items[i])


class _Array:
    """Fixed slots, then optionally a tail (``Tail``) or a rest (``Rest``, ``SignedRest``)."""

    def __init__(self, slots: tuple, doms: dict[str, Any], defaults: dict[str, Any], where: str):
        self.fixed, self.tail, self.rest, self.where = [], None, None, where
        for s in slots:
            if isinstance(s, Tail):
                self.tail = _Array(s.slots, doms, defaults, f"{where}.tail")
            elif isinstance(s, (Rest, SignedRest)):
                self.rest = _slot(s, doms, defaults, where)
            else:
                self.fixed.append(_slot(s, doms, defaults, where))
        self.width = sum(s.width for s in self.fixed)
        self.names = tuple(n for part in (*self.fixed, self.tail, self.rest) if part is not None
                           for n in part.names)
        self.absent = tuple((n, defaults[n]) for n in self.names)  # the values that leave a group out

    def holds_defaults(self, obj) -> bool:
        for n, d in self.absent:
            if getattr(obj, n) != d:
                return False
        return True

    def put(self, obj, out: list) -> None:
        for s in self.fixed:
            s.put(obj, out)
        if self.tail is not None and not self.tail.holds_defaults(obj):
            self.tail.put(obj, out)
        if self.rest is not None:
            self.rest.put(obj, out)

    def take(self, items: list, into: dict) -> None:
        n, w = len(items), self.width
        if not (n >= w if self.rest else n in (w, w + self.tail.width) if self.tail else n == w):
            lengths = f"{w} or more" if self.rest else f"{w} or {w + self.tail.width}" if self.tail else f"{w}"
            _fail(self.where, f"an array of {n} elements, want {lengths}")
        i = 0
        for s in self.fixed:
            s.take(items, i, into)
            i += s.width
        if self.tail is not None and n > w:
            self.tail.take(items[w:], into)
        if self.rest is not None:
            self.rest.take(items, i, into)


class _Nested:
    width = 1

    def __init__(self, spec: Nested, doms, defaults, where):
        self.array, self.nullable = _Array(spec.slots, doms, defaults, where), spec.nullable
        self.names = self.array.names

    def put(self, obj, out):
        if self.nullable and self.array.holds_defaults(obj):
            out.append(None)
            return
        sub: list = []
        self.array.put(obj, sub)
        out.append(sub)

    def take(self, items, i, into):
        v = items[i]
        if v is None and self.nullable:
            return
        if type(v) is not list:
            _fail(self.array.where, "not an array")
        self.array.take(v, into)


class _Rest:
    width = 0

    def __init__(self, spec: Rest, doms, where):
        self.name, self.names = spec.name, (spec.name,)
        self.parse = _value(doms[spec.name], where)[1]

    def put(self, obj, out):
        out.extend(getattr(obj, self.name))

    def take(self, items, i, into):
        into[self.name] = self.parse(items[i:])


class _SignedRest:
    width = 0

    def __init__(self, spec: SignedRest, doms, where):
        self.pos, self.neg = spec.positive, spec.negative
        self.names = (self.pos, self.neg)
        self.parse_pos, self.parse_neg = _value(doms[self.pos], where)[1], _value(doms[self.neg], where)[1]
        hi = max(doms[self.pos].hi, doms[self.neg].hi)
        self.signed = _int(Int(-hi - 1, hi), where)

    def put(self, obj, out):
        out.extend(getattr(obj, self.pos))
        out.extend(-1 - r for r in getattr(obj, self.neg))

    def take(self, items, i, into):
        ids = [self.signed(r) for r in items[i:]]
        into[self.pos] = self.parse_pos([r for r in ids if r >= 0])
        into[self.neg] = self.parse_neg(sorted(-1 - r for r in ids if r < 0))


class _Rows:
    width = 1

    def __init__(self, spec: Rows, doms, where):
        self.names, self.min_rows, self.where = spec.names, spec.min_rows, where
        self.cells = [_Field(n, doms[n], f"{where}.{n}") for n in spec.names]
        self.row_width = sum(c.width for c in self.cells)

    def put(self, obj, out):
        rows = []
        for row in zip(*(getattr(obj, n) for n in self.names)):
            cells: list = []
            for c, v in zip(self.cells, row):
                c.put_value(v, cells)
            rows.append(cells)
        out.append(rows)

    def take(self, items, i, into):
        v = items[i]
        if type(v) is not list or not self.min_rows <= len(v) <= LIST_MAX:
            _fail(self.where, f"not a list of {self.min_rows} to {LIST_MAX} rows")
        columns: dict[str, list] = {n: [] for n in self.names}
        for row in v:
            if type(row) is not list or len(row) != self.row_width:
                _fail(self.where, f"a row is not an array of {self.row_width}")
            k = 0
            for c in self.cells:
                columns[c.name].append(c.take_value(row, k))
                k += c.width
        key = columns[self.names[0]]
        if any(a >= b for a, b in pairwise(key)):
            _fail(self.where, f"rows not strictly ascending by {self.names[0]}")
        into.update((n, tuple(col)) for n, col in columns.items())


def _slot(s: Any, doms: dict[str, Any], defaults: dict[str, Any], where: str):
    if isinstance(s, str):
        return _Field(s, doms[s], f"{where}.{s}")
    if isinstance(s, Nested):
        return _Nested(s, doms, defaults, where)
    makers = {Rest: _Rest, SignedRest: _SignedRest, Rows: _Rows}
    if type(s) not in makers:
        raise TypeError(f"{where}: unknown slot {s!r}")
    return makers[type(s)](s, doms, where)


# -- records --------------------------------------------------------------------------------------


class _RecordCodec:
    def __init__(self, cls: type):
        hints = typing.get_type_hints(cls, include_extras=True)
        doms, defaults = {}, {}
        for f in dataclasses.fields(cls):
            meta = getattr(hints[f.name], "__metadata__", ())
            if not meta:
                raise TypeError(f"{cls.__name__}.{f.name}: annotate with Annotated[type, <domain>]")
            doms[f.name], defaults[f.name] = meta[0], f.default
        layout = cls.GOSSIP_LAYOUT
        layouts = layout.layouts if isinstance(layout, Forms) else (layout or tuple(doms),)
        self.forms = [_Array(slots, doms, defaults, cls.__name__) for slots in layouts]
        self.left_out = [tuple((n, defaults[n]) for n in doms if n not in a.names) for a in self.forms]
        self.starts_nested = [bool(a.fixed) and isinstance(a.fixed[0], _Nested) for a in self.forms]
        self.cls, self.invariant = cls, cls.GOSSIP_INVARIANT

    def encode(self, obj: Any) -> list:
        out: list = []
        if len(self.forms) == 1:
            self.forms[0].put(obj, out)
            return out
        for array, left_out in zip(self.forms, self.left_out):
            if all(getattr(obj, n) == d for n, d in left_out):
                array.put(obj, out)
                return out
        raise ValueError(f"{self.cls.__name__}: no wire form holds {obj!r}")

    def parse(self, v: Any) -> Any:
        name = self.cls.__name__
        if type(v) is not list:
            _fail(name, "not an array")
        array = self.forms[0]
        if len(self.forms) > 1:
            nested = bool(v) and type(v[0]) is list
            if not v or nested not in self.starts_nested:
                _fail(name, "no form starts like this array")
            array = self.forms[self.starts_nested.index(nested)]
        into: dict = {}
        array.take(v, into)
        obj = self.cls(**into)
        if self.invariant is not None and not self.invariant(obj):
            _fail(name, "fails its invariant")
        return obj


_CODECS: dict[type, _RecordCodec] = {}


def _record_codec(cls: type) -> _RecordCodec:
    c = _CODECS.get(cls)
    if c is None:
        c = _CODECS[cls] = _RecordCodec(cls)
    return c


def wire_form(record: Any) -> list:
    """The array ``record`` is sent as (msgpack it to get its bytes)."""
    return _record_codec(type(record)).encode(record)


def parse_record(cls: type, array: Any) -> Any:
    """The ``cls`` record ``array`` stands for, strictly validated; raises ``GossipFormatError``."""
    return _record_codec(cls).parse(array)
