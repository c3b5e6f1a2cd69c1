"""In-process bus: many endpoints on one deterministic, seeded network.

``MemoryNetwork(seed)`` is the shared medium; ``net.endpoint("r3")`` returns a
:class:`MemoryBus` that implements the bus port exactly as the zenoh adapter does (same key
expressions via ``wire.bus.key_matches``; payloads are bytes, decoded by the owner through
``wire.codec``). Delivery is synchronous in the publisher's thread unless a delay rule holds
it; then it is delivered by ``net.step()``.

Fault rules (each returns a :class:`Rule` with ``remove()``):

* ``net.drop(key_expr, p)``: drop each matching delivery with probability p (seeded).
* ``net.delay(key_expr, steps, jitter_steps=0)``: hold matching deliveries for ``steps``
  (+ a seeded uniform 0..jitter_steps) calls of ``net.step()``; jitter reorders.
* ``net.partition(blocked)``: ``blocked(sender_name, receiver_name) -> bool`` cuts deliveries
  and makes the sender's liveliness tokens vanish for the receiver (as a lease expiry would),
  until the rule is removed (heal: tokens reappear). ``net.split(a, b)`` cuts two name sets.

Given the seed and the same sequence of calls, every drop, delay and delivery order is the
same. Liveliness tokens vanish when their endpoint is closed or ``kill()``-ed.
"""

from __future__ import annotations

import itertools
import logging
import random
import threading
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Optional

from .bus import (
    Bus,
    BusClosed,
    Inbox,
    LivelinessCallback,
    QueryHandler,
    Subscription,
    Target,
    Token,
    check_key,
    check_key_expr,
    key_matches,
    literal_head,
)

log = logging.getLogger("shoal.wire.memory")


class Rule:
    def __init__(self, net: "MemoryNetwork", kind: str, **params: Any) -> None:
        self.net, self.kind, self.params = net, kind, params

    def remove(self) -> None:
        self.net._remove_rule(self)

    def __repr__(self) -> str:
        return f"Rule({self.kind}, {self.params})"


@dataclass(eq=False)
class _Sub(Subscription):
    bus: "MemoryBus"
    key_expr: str
    target: Target
    remote_only: bool
    seq: int
    active: bool = True

    def undeclare(self) -> None:
        self.bus.net._undeclare_sub(self)


@dataclass(eq=False)
class _Token(Token):
    bus: "MemoryBus"
    key: str
    active: bool = True

    def undeclare(self) -> None:
        self.bus.net._undeclare_token(self)


@dataclass(eq=False)
class _Watcher(Subscription):
    bus: "MemoryBus"
    key_expr: str
    on_change: LivelinessCallback
    visible: set = field(default_factory=set)
    active: bool = True

    def undeclare(self) -> None:
        self.bus.net._undeclare_watcher(self)


def _deliver(target: Target, key: str, payload: Any) -> None:
    try:
        if isinstance(target, Inbox):
            target.put(key, payload)
        else:
            target(key, payload)
    except Exception:  # like zenoh: a failing callback is reported, the bus keeps going
        log.exception("subscriber callback failed on %s", key)


@dataclass(eq=False)
class _Queryable(Subscription):
    bus: "MemoryBus"
    key_expr: str
    handler: QueryHandler
    active: bool = True

    def undeclare(self) -> None:
        self.bus.net._undeclare_queryable(self)


class MemoryNetwork:
    """The shared medium of many :class:`MemoryBus` endpoints; deterministic given ``seed``."""

    def __init__(self, seed: int = 0) -> None:
        self.rng = random.Random(seed)
        self._lock = threading.RLock()
        self._names = itertools.count()
        self._seq = itertools.count()
        self._endpoints: dict[str, MemoryBus] = {}
        self._subs: list[_Sub] = []
        self._by_head: dict[str, dict[int, _Sub]] = {}  # literal_head(expr) -> {seq: subscription}
        self._tokens: list[_Token] = []
        self._watchers: list[_Watcher] = []
        self._queryables: list[_Queryable] = []
        self._drops: list[Rule] = []
        self._delays: list[Rule] = []
        self._partitions: list[Rule] = []
        self._pending: list[tuple[int, int, _Sub, str, bytes]] = []
        self.now_step = 0
        self.stats = {"published": 0, "delivered": 0, "dropped": 0, "partitioned": 0, "delayed": 0}

    # -- endpoints -----------------------------------------------------------------------
    def endpoint(self, name: str | None = None) -> "MemoryBus":
        with self._lock:
            if name is None:
                name = f"ep{next(self._names)}"
            if name in self._endpoints and not self._endpoints[name].closed:
                raise ValueError(f"endpoint {name!r} already open")
            bus = MemoryBus(self, name)
            self._endpoints[name] = bus
            return bus

    def kill(self, name: str) -> None:
        """Abrupt death of an endpoint: its subscriptions stop, its tokens vanish."""
        bus = self._endpoints.get(name)
        if bus is not None:
            bus.kill()

    # -- rules ---------------------------------------------------------------------------
    def drop(self, key_expr: str, probability: float) -> Rule:
        check_key_expr(key_expr)
        if not 0.0 <= probability <= 1.0:
            raise ValueError(f"probability must be in [0, 1], got {probability!r}")
        r = Rule(self, "drop", key_expr=key_expr, probability=probability)
        with self._lock:
            self._drops.append(r)
        return r

    def delay(self, key_expr: str, steps: int, jitter_steps: int = 0) -> Rule:
        check_key_expr(key_expr)
        if steps < 0 or jitter_steps < 0:
            raise ValueError("steps and jitter_steps must be >= 0")
        r = Rule(self, "delay", key_expr=key_expr, steps=steps, jitter_steps=jitter_steps)
        with self._lock:
            self._delays.append(r)
        return r

    def partition(self, blocked: Callable[[str, str], bool]) -> Rule:
        r = Rule(self, "partition", blocked=blocked)
        with self._lock:
            self._partitions.append(r)
        self._refresh_liveliness()
        return r

    def split(self, side_a: Iterable[str], side_b: Iterable[str]) -> Rule:
        """Partition between two sets of endpoint names (both directions)."""
        a, b = frozenset(side_a), frozenset(side_b)
        return self.partition(lambda s, r: (s in a and r in b) or (s in b and r in a))

    def _remove_rule(self, rule: Rule) -> None:
        with self._lock:
            for lst in (self._drops, self._delays, self._partitions):
                if rule in lst:
                    lst.remove(rule)
        if rule.kind == "partition":
            self._refresh_liveliness()

    def _blocked(self, sender: str, receiver: str) -> bool:
        return any(r.params["blocked"](sender, receiver) for r in self._partitions)

    # -- data path -----------------------------------------------------------------------
    def _publish(self, sender: "MemoryBus", key: str, payload: bytes) -> None:
        now: list[tuple[Target, str, bytes]] = []
        with self._lock:
            self.stats["published"] += 1
            for sub in self._route(key):
                if sub.remote_only and sub.bus is sender:
                    continue
                if self._partitions and self._blocked(sender.name, sub.bus.name):
                    self.stats["partitioned"] += 1
                    continue
                if self._drops and any(key_matches(r.params["key_expr"], key)
                                       and self.rng.random() < r.params["probability"] for r in self._drops):
                    self.stats["dropped"] += 1
                    continue
                d = 0
                for r in self._delays:
                    if key_matches(r.params["key_expr"], key):
                        d += r.params["steps"]
                        if r.params["jitter_steps"]:
                            d += self.rng.randint(0, r.params["jitter_steps"])
                if d > 0:
                    self.stats["delayed"] += 1
                    self._pending.append((self.now_step + d, next(self._seq), sub, key, payload))
                else:
                    self.stats["delivered"] += 1
                    now.append((sub.target, key, payload))
        for target, k, p in now:
            _deliver(target, k, p)

    def step(self, n: int = 1) -> int:
        """Advance the network clock by n steps, delivering what falls due; returns the count."""
        delivered = 0
        for _ in range(n):
            with self._lock:
                self.now_step += 1
                due = sorted(x for x in self._pending if x[0] <= self.now_step)
                self._pending = [x for x in self._pending if x[0] > self.now_step]
                batch = [(sub.target, k, p) for _, _, sub, k, p in due if sub.active]
                self.stats["delivered"] += len(batch)
            for target, k, p in batch:
                _deliver(target, k, p)
            delivered += len(batch)
        return delivered

    def flush(self) -> int:
        """Deliver everything pending, in due order."""
        delivered = 0
        while True:
            with self._lock:
                if not self._pending:
                    return delivered
            delivered += self.step()

    @property
    def pending(self) -> int:
        return len(self._pending)

    def _route(self, key: str) -> list[_Sub]:
        """The subscriptions matching concrete ``key``, in declaration order. Only those whose
        literal head (``literal_head``) is a chunk prefix of ``key`` can match it, so the index
        is looked up once per prefix: no scan of every subscription per key."""
        index = self._by_head
        found = list(index.get("", {}).values())
        pos = key.find("/")
        while pos >= 0:
            found += index.get(key[:pos], {}).values()
            pos = key.find("/", pos + 1)
        found += index.get(key, {}).values()
        route = [s for s in found if key_matches(s.key_expr, key)]
        route.sort(key=lambda s: s.seq)
        return route

    # -- declarations --------------------------------------------------------------------
    def _subscribe(self, bus: "MemoryBus", key_expr: str, target: Target, remote_only: bool) -> _Sub:
        check_key_expr(key_expr)
        if not (isinstance(target, Inbox) or callable(target)):
            raise TypeError("target must be an Inbox or a callable(key, payload)")
        with self._lock:
            bus._check_open()
            sub = _Sub(bus, key_expr, target, remote_only, next(self._seq))
            self._subs.append(sub)
            self._by_head.setdefault(literal_head(key_expr), {})[sub.seq] = sub
            return sub

    def _unindex(self, sub: _Sub) -> None:
        head = literal_head(sub.key_expr)
        subs = self._by_head.get(head)
        if subs is not None:
            subs.pop(sub.seq, None)
            if not subs:
                del self._by_head[head]

    def _undeclare_sub(self, sub: _Sub) -> None:
        with self._lock:
            if sub.active:
                sub.active = False
                self._subs.remove(sub)
                self._unindex(sub)

    def _declare_token(self, bus: "MemoryBus", key: str) -> _Token:
        check_key(key)
        with self._lock:
            bus._check_open()
            tok = _Token(bus, key)
            self._tokens.append(tok)
        self._refresh_liveliness(key=key)
        return tok

    def _undeclare_token(self, tok: _Token) -> None:
        with self._lock:
            if not tok.active:
                return
            tok.active = False
            self._tokens.remove(tok)
        self._refresh_liveliness(key=tok.key)

    def _watch(self, bus: "MemoryBus", key_expr: str, on_change: LivelinessCallback, history: bool) -> _Watcher:
        check_key_expr(key_expr)
        with self._lock:
            bus._check_open()
            w = _Watcher(bus, key_expr, on_change)
            if not history:
                w.visible = self._visible_to(w)
            self._watchers.append(w)
        self._refresh_liveliness(watcher=w)
        return w

    def _declare_queryable(self, bus: "MemoryBus", key_expr: str, handler: QueryHandler) -> _Queryable:
        check_key_expr(key_expr)
        with self._lock:
            bus._check_open()
            q = _Queryable(bus, key_expr, handler)
            self._queryables.append(q)
            return q

    def _undeclare_queryable(self, q: _Queryable) -> None:
        with self._lock:
            if q.active:
                q.active = False
                self._queryables.remove(q)

    def _query(self, asker: "MemoryBus", key: str, payload: bytes) -> list[tuple[str, bytes]]:
        """Every matching queryable answers at once, in declaration order (partitions cut them)."""
        check_key(key)
        with self._lock:
            targets = [q for q in self._queryables if key_matches(q.key_expr, key)
                       and not self._blocked(q.bus.name, asker.name) and not self._blocked(asker.name, q.bus.name)]
        out = []
        for q in targets:
            try:
                reply = q.handler(key, payload)
            except Exception:
                log.exception("queryable handler failed on %s", key)
                continue
            if reply is not None:
                out.append((key, bytes(reply)))
        return out

    def _undeclare_watcher(self, w: _Watcher) -> None:
        with self._lock:
            if w.active:
                w.active = False
                self._watchers.remove(w)

    def _visible_to(self, w: _Watcher) -> set:
        return {t.key for t in self._tokens
                if key_matches(w.key_expr, t.key) and not self._blocked(t.bus.name, w.bus.name)}

    def _refresh_liveliness(self, key: Optional[str] = None, watcher: Optional[_Watcher] = None) -> None:
        """Tell watchers what they now see and no longer see: all of them (a rule or an endpoint
        changed), or only about the tokens on ``key`` (one came or went), or only a new ``watcher``:
        the full refresh's events either way, in its order (watchers by declaration, keys sorted),
        since a token changes only its key's visibility and a watcher only its own."""
        events: list[tuple[LivelinessCallback, str, bool]] = []
        with self._lock:
            holders = None if key is None else [t for t in self._tokens if t.key == key]
            for w in (self._watchers if watcher is None else [watcher]):
                if holders is None:
                    vis = self._visible_to(w)
                    events += [(w.on_change, k, True) for k in sorted(vis - w.visible)]
                    events += [(w.on_change, k, False) for k in sorted(w.visible - vis)]
                    w.visible = vis
                elif key_matches(w.key_expr, key):
                    seen = any(not self._blocked(t.bus.name, w.bus.name) for t in holders)
                    if seen != (key in w.visible):
                        (w.visible.add if seen else w.visible.discard)(key)
                        events.append((w.on_change, key, seen))
        for cb, k, alive in events:
            try:
                cb(k, alive)
            except Exception:
                log.exception("liveliness callback failed on %s", k)

    def _drop_endpoint(self, bus: "MemoryBus") -> None:
        with self._lock:
            for held in (self._subs, self._watchers, self._queryables, self._tokens):
                for item in [x for x in held if x.bus is bus]:
                    item.active = False
                    held.remove(item)
                    if held is self._subs:
                        self._unindex(item)
        self._refresh_liveliness()


class MemoryBus(Bus):
    """One endpoint of a :class:`MemoryNetwork`. Create with ``net.endpoint(name)``."""

    def __init__(self, net: MemoryNetwork, name: str) -> None:
        self.net, self.name = net, name
        self.closed = False
        self.killed = False

    def _check_open(self) -> None:
        if self.closed:
            raise BusClosed(f"endpoint {self.name!r} is closed")

    def publish(self, key: str, payload: bytes) -> None:
        check_key(key)
        if not isinstance(payload, (bytes, bytearray, memoryview)):
            raise TypeError(f"payload must be bytes, got {type(payload).__name__}")
        if self.killed:
            return  # a dead process says nothing
        self._check_open()
        self.net._publish(self, key, bytes(payload))

    def subscribe(self, key_expr: str, target: Target, *, remote_only: bool = False) -> Subscription:
        return self.net._subscribe(self, key_expr, target, remote_only)

    def declare_token(self, key: str) -> Token:
        return self.net._declare_token(self, key)

    def watch_liveliness(self, key_expr: str, on_change: LivelinessCallback, *, history: bool = True) -> Subscription:
        return self.net._watch(self, key_expr, on_change, history)

    def declare_queryable(self, key_expr: str, handler: QueryHandler) -> Subscription:
        return self.net._declare_queryable(self, key_expr, handler)

    def query(self, key: str, payload: bytes = b"", timeout_s: float = 1.0) -> list[tuple[str, bytes]]:
        self._check_open()
        return self.net._query(self, key, payload)

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        self.net._drop_endpoint(self)

    def kill(self) -> None:
        """Simulate the process dying: like close, but later publishes are silently lost."""
        self.killed = True
        self.close()

    def __repr__(self) -> str:
        return f"MemoryBus({self.name!r}{', closed' if self.closed else ''})"
