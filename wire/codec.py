"""MessagePack encode/decode of ``wire.messages`` with strict validation.

``decode`` raises exactly one exception type, :class:`WireError`, whose ``reason`` is one of
the stable codes in :data:`REASONS`. :class:`RejectCounter` is the guard a process puts between
the bus and its core: it decodes, counts every rejection per reason, logs the first few of each
reason and never raises.

Rejection reasons, in the order they are checked:

=================  ===============================================================
``too_large``      payload (or a bytes/list field) longer than its declared maximum
``malformed``      not msgpack, trailing bytes, bad UTF-8, ext types, not [tag, ver, ...]
``unknown_tag``    no message registered under the tag
``unknown_version`` tag known, version not
``unexpected_kind`` a valid message, but not the type the caller expects
``bad_key``        the key it came on is not a well-formed Shoal key
``wrong_channel``  message type does not travel on that key's channel
``missing_field``  fewer fields than the message type has
``extra_field``    more fields than the message type has
``bad_type``       a field of the wrong type (bool is not int; int is not float)
``nan``            NaN or +-inf in a float field
``range``          a value outside its declared range or choices
``shape``          a list whose shape is wrong (odd length for flat pairs)
``spoofed_sender`` the sender/robot field differs from the robot id in the key
``stale_tick``     tick < tick_window[0]
``future_tick``    tick > tick_window[1]
=================  ===============================================================
"""

from __future__ import annotations

import functools
import logging
import math
import threading
from typing import Any, Callable, Iterable

import msgpack

from . import keys as _keys
from . import messages as _m

log = logging.getLogger("shoal.wire")

REASONS = (
    "too_large", "malformed", "unknown_tag", "unknown_version", "unexpected_kind", "bad_key",
    "wrong_channel", "missing_field", "extra_field", "bad_type", "nan", "range", "shape",
    "spoofed_sender", "stale_tick", "future_tick",
)


class WireError(Exception):
    """A payload or message that violates the wire contract. ``reason`` is a stable code."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason
        self.detail = detail


# ---------------------------------------------------------------------------------------
# per-domain checkers: check(value, encoding) -> normalised value, or raise WireError

Checker = Callable[[Any, bool], Any]


def _int_checker(d: _m.Int, where: str) -> Checker:
    lo, hi = d.lo, d.hi

    def check(v: Any, encoding: bool) -> int:
        if type(v) is not int:
            raise WireError("bad_type", f"{where}: expected int, got {type(v).__name__}")
        if not lo <= v <= hi:
            raise WireError("range", f"{where}: {v} not in [{lo}, {hi}]")
        return v

    return check


def _float_checker(d: _m.Float, where: str) -> Checker:
    lo, hi = d.lo, d.hi

    def check(v: Any, encoding: bool) -> float:
        t = type(v)
        if t is not float:
            if encoding and t is int:
                v = float(v)
            elif encoding and isinstance(v, float):  # numpy.float64 and friends
                v = float(v)
            else:
                raise WireError("bad_type", f"{where}: expected float, got {t.__name__}")
        if not math.isfinite(v):
            raise WireError("nan", f"{where}: {v!r}")
        if not lo <= v <= hi:
            raise WireError("range", f"{where}: {v!r} not in [{lo}, {hi}]")
        return v

    return check


def _bool_checker(d: _m.Bool, where: str) -> Checker:
    def check(v: Any, encoding: bool) -> bool:
        if type(v) is not bool:
            raise WireError("bad_type", f"{where}: expected bool, got {type(v).__name__}")
        return v

    return check


def _str_checker(d: _m.Str, where: str) -> Checker:
    max_len, choices = d.max_len, d.choices

    def check(v: Any, encoding: bool) -> str:
        if type(v) is not str:
            raise WireError("bad_type", f"{where}: expected str, got {type(v).__name__}")
        if len(v) > max_len:
            raise WireError("too_large", f"{where}: {len(v)} chars > {max_len}")
        if choices is not None and v not in choices:
            raise WireError("range", f"{where}: {v!r} not in {sorted(choices)}")
        return v

    return check


def _bytes_checker(d: _m.Bytes, where: str) -> Checker:
    max_len = d.max_len

    def check(v: Any, encoding: bool) -> bytes:
        if type(v) is not bytes:
            if encoding and isinstance(v, (bytearray, memoryview)):
                v = bytes(v)
            else:
                raise WireError("bad_type", f"{where}: expected bytes, got {type(v).__name__}")
        if len(v) > max_len:
            raise WireError("too_large", f"{where}: {len(v)} bytes > {max_len}")
        return v

    return check


def _seq(v: Any, encoding: bool, where: str) -> tuple:
    if type(v) is tuple:
        return v
    if encoding and type(v) is list:
        return tuple(v)
    raise WireError("bad_type", f"{where}: expected a sequence, got {type(v).__name__}")


def _intlist_checker(d: _m.IntList, where: str) -> Checker:
    lo, hi, max_len, even = d.item.lo, d.item.hi, d.max_len, d.even

    def check(v: Any, encoding: bool) -> tuple:
        v = _seq(v, encoding, where)
        if len(v) > max_len:
            raise WireError("too_large", f"{where}: {len(v)} items > {max_len}")
        if even and len(v) % 2:
            raise WireError("shape", f"{where}: odd length {len(v)} for flat pairs")
        for x in v:
            if type(x) is not int:
                raise WireError("bad_type", f"{where}: item {type(x).__name__} is not int")
            if not lo <= x <= hi:
                raise WireError("range", f"{where}: item {x} not in [{lo}, {hi}]")
        return v

    return check


def _record_checker(cls: type, where: str) -> Checker:
    specs = cls.WIRE_FIELDS
    checks = [_checker(s.domain, f"{where}.{s.name}") for s in specs]
    n = len(checks)

    def check(v: Any, encoding: bool) -> Any:
        if encoding:
            if type(v) is not cls:
                raise WireError("bad_type", f"{where}: expected {cls.__name__}, got {type(v).__name__}")
            return tuple(c(getattr(v, s.name), True) for c, s in zip(checks, specs))
        if type(v) is not tuple:
            raise WireError("bad_type", f"{where}: expected an array, got {type(v).__name__}")
        if len(v) != n:
            raise WireError("missing_field" if len(v) < n else "extra_field", f"{where}: {len(v)} fields, want {n}")
        return cls(*[c(x, False) for c, x in zip(checks, v)])

    return check


def _recordlist_checker(d: _m.RecordList, where: str) -> Checker:
    item = _record_checker(d.record, f"{where}[]")
    max_len = d.max_len

    def check(v: Any, encoding: bool) -> tuple:
        v = _seq(v, encoding, where)
        if len(v) > max_len:
            raise WireError("too_large", f"{where}: {len(v)} items > {max_len}")
        return tuple(item(x, encoding) for x in v)

    return check


def _dict_checker(d: _m.Dict, where: str) -> Checker:
    by_type: dict[type, Checker] = {}
    for dom in d.values:
        t = {_m.Int: int, _m.Float: float, _m.Str: str}[type(dom)]
        by_type[t] = _checker(dom, f"{where}{{}}")
    max_len, key_max = d.max_len, d.key_max_len

    def check(v: Any, encoding: bool) -> dict:
        if type(v) is not dict:
            raise WireError("bad_type", f"{where}: expected a map, got {type(v).__name__}")
        if len(v) > max_len:
            raise WireError("too_large", f"{where}: {len(v)} entries > {max_len}")
        out = {}
        for k, x in v.items():
            if type(k) is not str:
                raise WireError("bad_type", f"{where}: key {type(k).__name__} is not str")
            if len(k) > key_max:
                raise WireError("too_large", f"{where}: key of {len(k)} chars > {key_max}")
            c = by_type.get(type(x))
            if c is None:
                raise WireError("bad_type", f"{where}[{k!r}]: {type(x).__name__} not allowed")
            out[k] = c(x, encoding)
        return out

    return check


def _checker(dom: Any, where: str) -> Checker:
    if isinstance(dom, _m.Int):
        return _int_checker(dom, where)
    if isinstance(dom, _m.Float):
        return _float_checker(dom, where)
    if isinstance(dom, _m.Bool):
        return _bool_checker(dom, where)
    if isinstance(dom, _m.Str):
        return _str_checker(dom, where)
    if isinstance(dom, _m.Bytes):
        return _bytes_checker(dom, where)
    if isinstance(dom, _m.IntList):
        return _intlist_checker(dom, where)
    if isinstance(dom, _m.RecordList):
        return _recordlist_checker(dom, where)
    if isinstance(dom, _m.Dict):
        return _dict_checker(dom, where)
    raise TypeError(f"{where}: unknown wire domain {dom!r}")


class _Compiled:
    __slots__ = ("cls", "names", "checks", "n", "key_id_index", "tick_index", "channel")

    def __init__(self, cls: type) -> None:
        self.cls = cls
        specs = cls.WIRE_FIELDS
        self.names = [s.name for s in specs]
        self.checks = [_checker(s.domain, f"{cls.__name__}.{s.name}") for s in specs]
        self.n = len(specs)
        self.key_id_index = self.names.index(cls.WIRE_KEY_ID) if cls.WIRE_KEY_ID else None
        self.tick_index = self.names.index("tick")
        self.channel = cls.WIRE_CHANNEL


_COMPILED: dict[tuple[int, int], _Compiled] = {}


def _compiled(tag: int, version: int) -> _Compiled:
    c = _COMPILED.get((tag, version))
    if c is None:
        cls = _m.REGISTRY.get((tag, version))
        if cls is None:
            known_tag = any(t == tag for t, _ in _m.REGISTRY)
            raise WireError("unknown_version" if known_tag else "unknown_tag", f"tag {tag} version {version}")
        c = _COMPILED[(tag, version)] = _Compiled(cls)
    return c


# ---------------------------------------------------------------------------------------
# encode / decode


def encode(msg: Any) -> bytes:
    """Validate ``msg`` against its declared domains and pack it. Raises WireError."""
    cls = type(msg)
    tag, version = getattr(cls, "WIRE_TAG", None), getattr(cls, "WIRE_VERSION", None)
    if tag is None:
        raise WireError("unknown_tag", f"{cls.__name__} is not a registered message")
    c = _compiled(tag, version)
    out = [tag, version]
    for name, check in zip(c.names, c.checks):
        out.append(check(getattr(msg, name), True))
    try:
        data = msgpack.packb(out, use_bin_type=True)
    except (UnicodeEncodeError, OverflowError, TypeError, ValueError) as e:  # e.g. a lone surrogate in a str
        raise WireError("bad_type", f"{cls.__name__}: {type(e).__name__}: {e}") from None
    if len(data) > _m.MAX_PAYLOAD_BYTES:
        raise WireError("too_large", f"{len(data)} bytes > {_m.MAX_PAYLOAD_BYTES}")
    return data


def _ext_hook(code: int, data: bytes) -> Any:
    raise ValueError("msgpack ext types are not part of the protocol")


def decode(
    payload: bytes,
    key: str | None = None,
    *,
    expect: type | tuple[type, ...] | None = None,
    tick_window: tuple[int, int] | None = None,
) -> Any:
    """Decode and validate one payload received on ``key``.

    key: if given, it must be a well-formed Shoal key of the message's channel, and the robot
    id it names must equal the message's sender (or addressee) field.
    expect: message type(s) the caller accepts (``unexpected_kind`` otherwise).
    tick_window: inclusive (lo, hi) of acceptable ticks.
    Raises WireError(reason); never anything else.
    """
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise WireError("malformed", f"payload is {type(payload).__name__}, not bytes")
    c, msg, late_error = _content(bytes(payload))  # cached: one parse per distinct payload
    if expect is not None and not (c.cls in expect if isinstance(expect, tuple) else c.cls is expect):
        raise WireError("unexpected_kind", f"got {c.cls.__name__}")
    key_fields = None
    if key is not None:
        try:
            key_fields = _keys.parse_key(key)
        except _keys.MalformedKey as e:
            raise WireError("bad_key", str(e)) from None
        if c.channel is not None and key_fields[0] != c.channel:
            raise WireError("wrong_channel", f"{c.cls.__name__} on a {key_fields[0]!r} key")
    if late_error is not None:
        raise WireError(late_error.reason, late_error.detail)
    if key_fields is not None and c.key_id_index is not None:
        rid = key_fields[-1]
        value = getattr(msg, c.names[c.key_id_index])
        if value != rid:
            raise WireError("spoofed_sender", f"{c.cls.__name__}.{c.names[c.key_id_index]}={value} on key of robot {rid}")
    if tick_window is not None:
        t = getattr(msg, c.names[c.tick_index])
        if t < tick_window[0]:
            raise WireError("stale_tick", f"tick {t} < {tick_window[0]}")
        if t > tick_window[1]:
            raise WireError("future_tick", f"tick {t} > {tick_window[1]}")
    return msg


# Distinct payloads whose parse is kept. A payload is reused only in one process holding many
# receivers (the in-process runtime: every neighbour decodes the same beacon within its tick,
# ~3 N distinct payloads a tick), so 1024 keeps every hit up to N ~ 300; a robot process decodes
# each payload once and gains nothing from it. An entry holds ~1.1 kB (payload, decoded message,
# cache node): 1.1 MB when full, where 4096 entries held 4.6 MB that filled within minutes.
DECODE_CACHE_ENTRIES = 1024


@functools.lru_cache(maxsize=DECODE_CACHE_ENTRIES)
def _content(payload: bytes) -> tuple[Any, Any, WireError | None]:
    """What a payload says, whatever key it came on: (compiled type, message or None, the field
    error to raise after the key checks or None). Errors that come before the key checks in
    ``REASONS`` order (size, msgpack, tag, version) are raised here. Messages are frozen, so one
    parse serves every receiver of the same payload (in one process: every robot in range)."""
    if len(payload) > _m.MAX_PAYLOAD_BYTES:
        raise WireError("too_large", f"{len(payload)} bytes > {_m.MAX_PAYLOAD_BYTES}")
    try:
        obj = msgpack.unpackb(
            payload, raw=False, use_list=False, strict_map_key=True, ext_hook=_ext_hook,
        )
    except Exception as e:  # msgpack raises a zoo of types (ValueError, ExtraData, UnicodeDecodeError...)
        raise WireError("malformed", f"{type(e).__name__}: {e}") from None
    if type(obj) is not tuple or len(obj) < 2 or type(obj[0]) is not int or type(obj[1]) is not int:
        raise WireError("malformed", "not an array [tag, version, ...]")
    c = _compiled(obj[0], obj[1])
    n = len(obj) - 2
    if n != c.n:
        return c, None, WireError("missing_field" if n < c.n else "extra_field",
                                  f"{c.cls.__name__}: {n} fields, want {c.n}")
    try:
        values = [check(v, False) for check, v in zip(c.checks, obj[2:])]
    except WireError as e:
        return c, None, e
    return c, c.cls(*values), None


# ---------------------------------------------------------------------------------------
# the guard


class RejectCounter:
    """Decode guard: counts rejections per reason, logs the first ``log_first`` of each, never raises.

    ``counts`` maps reason -> number of rejected payloads; ``accepted`` counts good ones.
    Thread-safe.
    """

    def __init__(self, name: str = "", log_first: int = 3, logger: logging.Logger | None = None) -> None:
        self.name = name
        self.log_first = log_first
        self.log = logger or log
        self.counts: dict[str, int] = {}
        self.accepted = 0
        self._lock = threading.Lock()

    @property
    def rejected(self) -> int:
        return sum(self.counts.values())

    def count(self, reason: str, key: str | None = None, detail: str = "") -> None:
        with self._lock:
            n = self.counts.get(reason, 0) + 1
            self.counts[reason] = n
        if n <= self.log_first:
            self.log.warning("%s rejected payload on %s: %s %s%s", self.name or "wire", key, reason, detail,
                             " (further rejections for this reason are only counted)" if n == self.log_first else "")

    def decode(self, payload: bytes, key: str | None = None, **kw: Any) -> Any | None:
        """``codec.decode`` that returns None (and counts) instead of raising."""
        try:
            msg = decode(payload, key, **kw)
        except WireError as e:
            self.count(e.reason, key, e.detail)
            return None
        except Exception as e:  # a bug in the codec must not kill the process either
            self.count("internal", key, f"{type(e).__name__}: {e}")
            return None
        with self._lock:
            self.accepted += 1
        return msg

    def decode_all(self, items: Iterable[tuple[str, bytes]], **kw: Any) -> list[tuple[str, Any]]:
        """Decode drained ``(key, payload)`` pairs; returns ``(key, msg)`` for the good ones."""
        out = []
        for key, payload in items:
            msg = self.decode(payload, key, **kw)
            if msg is not None:
                out.append((key, msg))
        return out

    def snapshot(self) -> dict[str, int]:
        """Counts for a Report: ``{"rx_ok": n, "rx_reject_<reason>": m, ...}``."""
        with self._lock:
            d = {f"rx_reject_{r}": n for r, n in self.counts.items()}
            d["rx_ok"] = self.accepted
        return d
