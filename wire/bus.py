"""The bus port: what every Shoal process needs from the network, and nothing more.

Two adapters implement it: ``wire.memory_bus`` (in-process, deterministic, for tests and the
in-process runner) and ``wire.zenoh_bus`` (the real thing). ``tests/test_bus_contract.py``
runs one suite against both.

Receiving model: a subscription delivers ``(key, payload_bytes)`` into an :class:`Inbox` that
its owner drains from its own loop (or, for rare events, to a cheap callback). Nothing heavy
ever runs on a network thread; decoding happens in the owner's loop through
``wire.codec.RejectCounter``.

Key expressions follow zenoh (docs/zenoh.md section 2): chunks are separated by ``/``;
``*`` is exactly one chunk, ``**`` zero or more chunks, ``$*`` any run of characters inside a
chunk; chunks starting with ``@`` are verbatim and only matched literally.
"""

from __future__ import annotations

import abc
import queue
import threading
from functools import lru_cache
from typing import Any, Callable, Iterable, Union

# ---------------------------------------------------------------------------------------
# key expressions


class BadKeyExpr(ValueError):
    """A key expression zenoh would refuse (or a wildcard where a concrete key is required)."""


def _check_chunk(chunk: str, expr: str) -> None:
    if not chunk:
        raise BadKeyExpr(f"{expr!r}: empty chunk (no leading, trailing or double '/')")
    if "?" in chunk or "#" in chunk:
        raise BadKeyExpr(f"{expr!r}: '?' and '#' are forbidden")
    if chunk in ("*", "**"):
        return
    if chunk == "$*":
        raise BadKeyExpr(f"{expr!r}: a chunk of only '$*' must be written '*'")
    i, n = 0, len(chunk)
    while i < n:
        ch = chunk[i]
        if ch == "$":
            if i + 1 >= n or chunk[i + 1] != "*":
                raise BadKeyExpr(f"{expr!r}: '$' is only allowed in '$*'")
            if i + 2 < n and chunk[i + 2] == "$":
                raise BadKeyExpr(f"{expr!r}: '$' is not allowed right after '$*'")
            i += 2
            continue
        if ch == "*":
            raise BadKeyExpr(f"{expr!r}: '*' inside a chunk must be '$*'")
        i += 1


# expressions and keys checked (publish keys, cell subscriptions) whose verdict is kept: those in
# use now; a roaming robot meets a new one per cell, so a big cache is one more slow grower
KEY_EXPR_CACHE_ENTRIES = 1024


@lru_cache(maxsize=KEY_EXPR_CACHE_ENTRIES)
def check_key_expr(expr: str) -> str:
    """Validate a (possibly wildcard) key expression in zenoh's canonical form; returns it."""
    if not isinstance(expr, str) or not expr:
        raise BadKeyExpr(f"key expression must be a non-empty str, got {expr!r}")
    chunks = expr.split("/")
    for c in chunks:
        _check_chunk(c, expr)
    for a, b in zip(chunks, chunks[1:]):
        if a == "**" and b == "*":
            raise BadKeyExpr(f"{expr!r}: '**/*' must be written '*/**'")
        if a == "**" and b == "**":
            raise BadKeyExpr(f"{expr!r}: '**/**' must be written '**'")
    return expr


def is_wild(expr: str) -> bool:
    return "*" in expr


def check_key(key: str) -> str:
    """Validate a concrete key (no wildcards), as needed for publish and liveliness tokens."""
    check_key_expr(key)
    if is_wild(key):
        raise BadKeyExpr(f"{key!r}: a concrete key may not contain wildcards")
    return key


def _glob(pat: str, chunk: str) -> bool:
    parts = pat.split("$*")
    if len(parts) == 1:
        return pat == chunk
    first, last = parts[0], parts[-1]
    if not chunk.startswith(first):
        return False
    pos = len(first)
    end = len(chunk) - len(last)
    if end < pos or not chunk.endswith(last):
        return False
    for mid in parts[1:-1]:
        j = chunk.find(mid, pos, end)
        if j < 0:
            return False
        pos = j + len(mid)
    return True


def _chunk_matches(pat: str, chunk: str) -> bool:
    if chunk.startswith("@") and not pat.startswith("@"):
        return False  # verbatim chunks are never matched by a wildcard
    if pat == "*":
        return True
    return _glob(pat, chunk)


def literal_head(key_expr: str) -> str:
    """The chunks of ``key_expr`` before its first chunk with a wildcard, joined by '/' ('' if
    the first chunk has one; the whole expression if none does). Every key the expression
    matches starts with these chunks: the in-memory bus routes by it (``wire.memory_bus``)."""
    chunks = key_expr.split("/")
    for i, chunk in enumerate(chunks):
        if "*" in chunk:
            return "/".join(chunks[:i])
    return key_expr


@lru_cache(maxsize=65536)
def key_matches(expr: str, key: str) -> bool:
    """True if concrete ``key`` is matched by key expression ``expr`` (zenoh semantics)."""
    e, k = expr.split("/"), key.split("/")
    ne, nk = len(e), len(k)
    # reach[j] == True: the first i expression chunks can match the first j key chunks
    reach = [True] + [False] * nk
    for i in range(ne):
        pat = e[i]
        nxt = [False] * (nk + 1)
        if pat == "**":
            ok = False
            for j in range(nk + 1):
                ok = ok or reach[j]
                nxt[j] = ok
                if j < nk and k[j].startswith("@"):
                    ok = False  # '**' cannot span a verbatim chunk
        else:
            for j in range(nk):
                if reach[j] and _chunk_matches(pat, k[j]):
                    nxt[j + 1] = True
        reach = nxt
        if not any(reach):
            return False
    return reach[nk]


# ---------------------------------------------------------------------------------------
# receiving


class Inbox:
    """Thread-safe FIFO of ``(key, payload)`` pairs, filled by the bus, drained by its owner.

    Many subscriptions may share one inbox. ``max_items`` bounds memory: beyond it, new items
    are dropped and counted in ``overflowed`` (a stalled owner must not eat the host).
    """

    def __init__(self, max_items: int = 1_000_000) -> None:
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self.max_items = max_items
        self.overflowed = 0

    def put(self, key: str, payload: Any) -> None:
        if self._q.qsize() >= self.max_items:
            self.overflowed += 1
            return
        self._q.put((key, payload))

    def get(self, timeout_s: float | None = None) -> tuple[str, Any] | None:
        """Next item, waiting up to ``timeout_s`` (None = forever, 0 = don't wait); None if none."""
        try:
            if timeout_s is not None and timeout_s <= 0:
                return self._q.get_nowait()
            return self._q.get(timeout=timeout_s)
        except queue.Empty:
            return None

    def drain(self, max_items: int | None = None) -> list[tuple[str, Any]]:
        """Everything queued now (at most ``max_items``), without waiting."""
        out = []
        get = self._q.get_nowait
        try:
            while max_items is None or len(out) < max_items:
                out.append(get())
        except queue.Empty:
            pass
        return out

    def __len__(self) -> int:
        return self._q.qsize()


#: a subscription target: an Inbox, or a cheap callable(key, payload) run on a bus thread
Target = Union[Inbox, Callable[[str, bytes], None]]
#: liveliness callback: on_change(key, alive) run on a bus thread; keep it cheap
LivelinessCallback = Callable[[str, bool], None]
QueryHandler = Callable[[str, bytes], "bytes | None"]  # (key, query payload) -> reply payload


class BusError(RuntimeError):
    """The network refused an operation (the adapter's translation of its foreign errors)."""


class BusClosed(BusError):
    """The endpoint was closed; it can no longer publish or declare."""


class Subscription(abc.ABC):
    key_expr: str

    @abc.abstractmethod
    def undeclare(self) -> None:
        """Stop delivery. Idempotent."""


class Token(abc.ABC):
    key: str

    @abc.abstractmethod
    def undeclare(self) -> None:
        """Withdraw the liveliness token. Idempotent."""


class Bus(abc.ABC):
    """One process's endpoint on the network. Use as a context manager, or call ``close()``."""

    @abc.abstractmethod
    def publish(self, key: str, payload: bytes) -> None:
        """Best-effort publish (never blocks on a slow subscriber; may be dropped)."""

    @abc.abstractmethod
    def subscribe(self, key_expr: str, target: Target, *, remote_only: bool = False) -> Subscription:
        """Deliver every sample whose key matches ``key_expr`` to ``target``.

        remote_only: do not deliver this endpoint's own publications.
        """

    @abc.abstractmethod
    def declare_token(self, key: str) -> Token:
        """Declare a liveliness token; it vanishes when undeclared, closed, or the process dies."""

    @abc.abstractmethod
    def watch_liveliness(self, key_expr: str, on_change: LivelinessCallback, *, history: bool = True) -> Subscription:
        """Call ``on_change(key, True)`` when a token appears, ``(key, False)`` when it goes.

        history: first report the tokens already alive.
        """

    @abc.abstractmethod
    def close(self) -> None:
        """Undeclare everything and leave. Idempotent; never hangs."""

    #: How long a liveliness loss must last before it is news (``wire.liveliness``): 0 where
    #: loss news and the link's state change together (the in-memory bus).
    liveliness_settle_s: float = 0.0

    def connected(self) -> bool:
        """Is the link to the network up now (a zenoh client: to its router)? Cheap to call."""
        return True

    @abc.abstractmethod
    def declare_queryable(self, key_expr: str, handler: QueryHandler) -> Subscription:
        """Answer queries on keys matching ``key_expr``: ``handler(key, payload)`` returns the
        reply's payload (sent on ``key``) or None for no reply. It runs on a bus thread: keep it
        quick, never block; an exception in it is logged, never delivered."""

    @abc.abstractmethod
    def query(self, key: str, payload: bytes = b"", timeout_s: float = 1.0) -> list[tuple[str, bytes]]:
        """Ask every queryable matching ``key``; returns the replies (key, payload) that came
        within ``timeout_s`` (none when nobody answers)."""

    def __enter__(self) -> "Bus":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class SubscriptionSet:
    """A set of subscriptions into one target, changed make-before-break.

    ``update(exprs)`` first declares the expressions that are new, then undeclares the ones no
    longer wanted, so a robot crossing a cell boundary loses nothing (it may see a duplicate
    while both overlap). Expressions kept are not touched.
    """

    def __init__(self, bus: Bus, target: Target, *, remote_only: bool = False) -> None:
        self.bus, self.target, self.remote_only = bus, target, remote_only
        self._subs: dict[str, Subscription] = {}
        self._lock = threading.Lock()

    @property
    def exprs(self) -> frozenset[str]:
        return frozenset(self._subs)

    def update(self, exprs: Iterable[str]) -> tuple[int, int]:
        """Make the set equal to ``exprs``; returns (declared, undeclared)."""
        want = list(dict.fromkeys(exprs))
        with self._lock:
            new = [e for e in want if e not in self._subs]
            for e in new:  # make ...
                self._subs[e] = self.bus.subscribe(e, self.target, remote_only=self.remote_only)
            wanted = set(want)
            old = [e for e in self._subs if e not in wanted]
            for e in old:  # ... before break
                self._subs.pop(e).undeclare()
        return len(new), len(old)

    def close(self) -> None:
        self.update(())
