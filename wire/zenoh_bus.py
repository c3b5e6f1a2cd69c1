"""The zenoh adapter of the bus port: the only module in Shoal that imports zenoh.

Sessions are clients of a router (``deploy/client.json5``: connect/timeout_ms -1, fast retry,
no multicast scouting, lease 2000 ms so a killed process is noticed at once and a paused one
within ~2 s, while TCP's loss recovery on a lossy link is not taken for a death).
zenoh errors stop here: they surface as ``wire.bus.BusError`` / ``BadKeyExpr``.

Handler choice: a subscription into an
:class:`~wire.bus.Inbox` uses ``zenoh.handlers.Callback(f, indirect=False)``: ``f`` runs on
zenoh's own rx thread and does one thing, ``inbox.put((key, payload_bytes))`` (a few us, never
blocks: the Inbox is an unbounded SimpleQueue with a soft cap). So a robot holding ~70 cell
subscriptions costs no extra OS threads, where the default (indirect) callback starts one
Python thread per subscriber, each competing for the GIL. The risk of indirect=False is a slow
callback stalling the session; ours cannot be slow. A user-supplied callable target, whose
cost we don't control, gets the default indirect callback (its own thread and 256-deep FIFO).
Liveliness watchers too. We never set ZENOH_RUNTIME handover (zenoh.md section 7: fragile
with indirect=False). Measured (one publisher process -> router -> one subscriber process
draining its Inbox with ``get()``, 100 B payloads, loopback, a shared 2-vCPU VM at load ~2.5):
p50 0.3-0.5 ms for both handler kinds; p99 3-35 ms, dominated by the machine's load, and the
subscriber's CPU was 80-200 us per delivered message (it wakes once per message), with no
difference between the two handler kinds beyond run-to-run noise. The deciding factor is
threads: 0 extra with indirect=False against one Python thread per subscription.

Known zenoh 1.10.2 behaviour (measured here): swapping one subscription for a *different*
overlapping expression on the same key (e.g. ``pose/5/5/*`` -> ``pose/**``), declare-first,
still loses ~0.1-3 % of samples per swap; re-declaring the *same* expression make-before-break,
and churning other subscriptions while one is kept, lose nothing. ``SubscriptionSet`` never
re-declares a kept expression, so cell moves are loss-free for the cells a robot keeps.

Publishing: ``session.put`` on the key with CongestionControl.DROP, so a stalled subscriber never
blocks a publisher; no declared ``Publisher``. zenoh 1.10.2 keeps the key-expression resource of
every ``Publisher`` ever declared, in the client's session and in the router, after its
``undeclare()`` (zenoh#1518): measured ~3 KB of router RSS and ~1.9 KB of the publisher's per
distinct key, so a robot roaming over cells (one pose key per cell it visits) grew both with
every cell it entered, while ``put`` on a key no one declared leaves nothing behind (router flat after 30,000
distinct keys) at the same CPU per message (zenoh.md section 13).

Close: ``close()`` undeclares everything then closes the session; every open bus is also
closed by an ``atexit`` hook, because a session left open with a callback subscriber hangs
the interpreter at exit (zenoh-python#434, zenoh.md section 7).
"""

from __future__ import annotations

import atexit
import json
import logging
import os
import signal
import sys
import threading
import weakref
from pathlib import Path
from typing import Any, Sequence

import zenoh

from .liveliness import LOSS_SETTLE_S
from .bus import (
    BadKeyExpr,
    Bus,
    BusClosed,
    BusError,
    Inbox,
    LivelinessCallback,
    QueryHandler,
    Subscription,
    Target,
    Token,
    check_key,
    check_key_expr,
)

log = logging.getLogger("shoal.wire.zenoh")
_DROP = zenoh.CongestionControl.DROP

DEPLOY_DIR = Path(__file__).resolve().parent.parent / "deploy"
CLIENT_CONFIG = DEPLOY_DIR / "client.json5"
ROUTER_CONFIG = DEPLOY_DIR / "router.json5"
ROUTER_HUB_CONFIG = DEPLOY_DIR / "router-hub.json5"  # a run with robots on other hosts
ROUTER_JOINED_CONFIG = DEPLOY_DIR / "router-joined.json5"  # a joined host's router
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


def load_config(path: str | Path, overrides: dict[str, Any] | None = None) -> zenoh.Config:
    """Read a json5 zenoh config and apply ``{"a/b/c": value}`` overrides. Fatal if wrong."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"zenoh config {path} not found")
    if not os.access(path, os.R_OK):
        raise ValueError(f"zenoh config {path} is not readable")
    try:
        cfg = zenoh.Config.from_file(str(path))
        for k, v in (overrides or {}).items():
            cfg.insert_json5(k, json.dumps(v))
    except zenoh.ZError as e:
        raise ValueError(f"bad zenoh config {path}: {e}") from None
    return cfg


# an authenticated client that is refused fails instead of retrying forever; not sooner: 200 robots
# starting on a loaded 2-core machine (load 36 before they came) waited more than 10 s for the
# router to open their sessions, and 19 of them gave up (shoal bench scale --robots 200)
CONNECT_TIMEOUT_SECURE_MS = 30_000


def write_config(path: str | Path, base: str | Path, overrides: dict[str, Any]) -> Path:
    """Write a complete zenoh config: ``base`` (a json5 file of ``deploy/``) with
    ``{"a/b/c": value}`` overrides, as JSON (a json5 subset) readable by ``load_config``. The file
    is created 0600: it may hold a password or key paths."""
    cfg = load_config(base, overrides)
    path = Path(path)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(str(cfg))
    return path


def client_overrides(endpoint: str, user: str | None = None, password: str | None = None,
                     tls: dict[str, str] | None = None) -> dict[str, Any]:
    """Overrides of ``deploy/client.json5`` for one identity: usrpwd credentials and, with TLS,
    ``tls`` = {"root_ca_certificate", "connect_certificate", "connect_private_key"} paths."""
    out: dict[str, Any] = {"connect/endpoints": _endpoints(endpoint)}
    if user is not None:
        out["transport/auth/usrpwd"] = {"user": user, "password": password}
        out["connect/timeout_ms"] = CONNECT_TIMEOUT_SECURE_MS
    if tls is not None:
        out["transport/link/tls"] = {**tls, "enable_mtls": True}
    return out


def router_overrides(endpoint: str, dictionary_file: str | None = None, password: str | None = None,
                     acl: dict[str, Any] | None = None, tls: dict[str, str] | None = None) -> dict[str, Any]:
    """Overrides of ``deploy/router.json5``: usrpwd with a dictionary file, an ACL section
    (``wire.acl.run_acl``) and, with TLS, ``tls`` = {"root_ca_certificate",
    "listen_certificate", "listen_private_key"} paths (mutual authentication required)."""
    out: dict[str, Any] = {"listen/endpoints": _endpoints(endpoint)}
    if dictionary_file is not None:
        out["transport/auth/usrpwd"] = {"user": "router", "password": password, "dictionary_file": dictionary_file}
    if acl is not None:
        out["access_control"] = acl
    if tls is not None:
        out["transport/link/tls"] = {**tls, "enable_mtls": True}
    return out


def add_client_arguments(parser: Any) -> None:
    """``--connect`` and ``--zenoh-config`` for a process's argparse parser."""
    parser.add_argument("--connect", default=DEFAULT_ENDPOINT, help="router endpoint (default %(default)s)")
    parser.add_argument("--zenoh-config", default=None,
                        help="this identity's zenoh client config (credentials; default: deploy/client.json5)")


def open_client_or_exit(args: Any, name: str, lease_ms: int | None = None) -> "ZenohBus":
    """A ``ZenohBus`` from ``add_client_arguments``' options; a missing, unreadable or
    malformed config, or a refused session, ends the process (exit 2) naming the cause."""
    try:
        return ZenohBus(args.connect, config_path=args.zenoh_config, lease_ms=lease_ms, name=name)
    except (FileNotFoundError, ValueError, BusError) as exc:
        print(f"{name}: error: {exc}", file=sys.stderr, flush=True)
        raise SystemExit(2) from None


def _endpoints(ep: str | Sequence[str]) -> list[str]:
    eps = [ep] if isinstance(ep, str) else list(ep)
    if not eps or not all(isinstance(e, str) and "/" in e for e in eps):
        raise ValueError(f"endpoints must look like 'tcp/127.0.0.1:7447', got {ep!r}")
    return eps


_OPEN: "weakref.WeakSet[ZenohBus]" = weakref.WeakSet()


def _close_all() -> None:
    for bus in list(_OPEN):
        try:
            bus.close()
        except Exception:
            pass


# Interpreter exit joins non-daemon threads *before* running atexit handlers, and zenoh-python's
# indirect-callback threads are non-daemon, so a plain atexit hook runs too late (measured: the
# process hangs). threading._register_atexit runs before that join (concurrent.futures uses it).
try:
    threading._register_atexit(_close_all)  # type: ignore[attr-defined]
except (AttributeError, RuntimeError):  # pragma: no cover - other interpreters
    pass
atexit.register(_close_all)


class _ZDecl:
    """A zenoh declaration (subscriber or token) undeclared once, even after the session closed."""

    name: str

    def __init__(self, bus: "ZenohBus", name: str, handle: Any) -> None:
        self.bus, self.name, self._h = bus, name, handle

    def undeclare(self) -> None:
        h, self._h = self._h, None
        if h is None:
            return
        self.bus._forget(self)
        try:
            h.undeclare()
        except zenoh.ZError as e:  # session already closed
            log.debug("undeclare %s: %s", self.name, e)


class _ZSub(_ZDecl, Subscription):
    @property
    def key_expr(self) -> str:
        return self.name


class _ZToken(_ZDecl, Token):
    @property
    def key(self) -> str:
        return self.name


class ZenohBus(Bus):
    # when the router dies, zenoh calls the token-loss callbacks before ``routers_zid`` is empty:
    # a loss is news only once it has lasted this long with the link still up
    liveliness_settle_s = LOSS_SETTLE_S
    """A zenoh client session behind the bus port.

    connect: router endpoint(s), e.g. ``"tcp/127.0.0.1:7447"``.
    config_path: json5 client config (default ``deploy/client.json5``).
    lease_ms: override ``transport/link/tx/lease``.
    open() blocks until a router answers (connect/timeout_ms -1), as the config says.
    """

    def __init__(
        self,
        connect: str | Sequence[str] = DEFAULT_ENDPOINT,
        *,
        config_path: str | Path | None = None,
        lease_ms: int | None = None,
        name: str = "",
    ) -> None:
        self.name = name
        overrides: dict[str, Any] = {"connect/endpoints": _endpoints(connect)}
        if lease_ms is not None:
            overrides["transport/link/tx/lease"] = int(lease_ms)
        cfg = load_config(config_path or CLIENT_CONFIG, overrides)
        try:
            self._session = zenoh.open(cfg)
        except zenoh.ZError as e:
            raise BusError(f"cannot open zenoh session to {connect}: {e}") from None
        self._lock = threading.RLock()
        self._decls: set[Any] = set()
        self.closed = False
        _OPEN.add(self)

    def connected(self) -> bool:
        if self.closed:
            return False
        try:
            return bool(self._session.info.routers_zid())
        except zenoh.ZError:
            return False

    # -- helpers -------------------------------------------------------------------------
    def _check_open(self) -> None:
        if self.closed:
            raise BusClosed(f"zenoh bus {self.name!r} is closed")

    def _forget(self, decl: Any) -> None:
        with self._lock:
            self._decls.discard(decl)

    # -- the port ------------------------------------------------------------------------
    def publish(self, key: str, payload: bytes) -> None:
        """``session.put`` with CongestionControl.DROP: no declared Publisher, so no per-key
        state outlives the call, in this session or the router (module docstring)."""
        check_key(key)
        if not isinstance(payload, (bytes, bytearray, memoryview)):
            raise TypeError(f"payload must be bytes, got {type(payload).__name__}")
        with self._lock:
            self._check_open()
            try:
                self._session.put(key, bytes(payload), congestion_control=_DROP)
            except zenoh.ZError as e:
                raise BusError(f"publish on {key}: {e}") from None

    def subscribe(self, key_expr: str, target: Target, *, remote_only: bool = False) -> Subscription:
        check_key_expr(key_expr)
        if isinstance(target, Inbox):
            put = target.put

            def on_sample(sample: Any) -> None:  # runs on zenoh's rx thread: keep it trivial
                put(str(sample.key_expr), sample.payload.to_bytes())

            handler = zenoh.handlers.Callback(on_sample, indirect=False)
        elif callable(target):
            fn = target

            def on_sample(sample: Any) -> None:  # own Python thread (indirect callback)
                fn(str(sample.key_expr), sample.payload.to_bytes())

            handler = zenoh.handlers.Callback(on_sample)
        else:
            raise TypeError("target must be an Inbox or a callable(key, payload)")
        origin = zenoh.Locality.REMOTE if remote_only else zenoh.Locality.ANY
        with self._lock:
            self._check_open()
            try:
                h = self._session.declare_subscriber(key_expr, handler, allowed_origin=origin)
            except zenoh.ZError as e:
                raise BadKeyExpr(f"subscribe {key_expr!r}: {e}") from None
            sub = _ZSub(self, key_expr, h)
            self._decls.add(sub)
        return sub

    def declare_queryable(self, key_expr: str, handler: QueryHandler) -> Subscription:
        check_key_expr(key_expr)

        def on_query(q: Any) -> None:  # zenoh's thread (indirect): the handler is the caller's
            try:
                payload = q.payload.to_bytes() if q.payload is not None else b""
                reply = handler(str(q.key_expr), payload)
                if reply is not None:
                    q.reply(q.key_expr, reply)
            except Exception:
                log.exception("queryable handler failed on %s", q.key_expr)

        with self._lock:
            self._check_open()
            try:
                h = self._session.declare_queryable(key_expr, on_query)
            except zenoh.ZError as e:
                raise BadKeyExpr(f"queryable {key_expr!r}: {e}") from None
            decl = _ZSub(self, key_expr, h)
            self._decls.add(decl)
        return decl

    def query(self, key: str, payload: bytes = b"", timeout_s: float = 1.0) -> list[tuple[str, bytes]]:
        check_key(key)
        self._check_open()
        try:
            replies = self._session.get(key, payload=payload, timeout=timeout_s)
            return [(str(r.ok.key_expr), r.ok.payload.to_bytes()) for r in replies if r.ok is not None]
        except zenoh.ZError as e:
            raise BusError(f"query {key!r}: {e}") from None

    def declare_token(self, key: str) -> Token:
        check_key(key)
        with self._lock:
            self._check_open()
            try:
                h = self._session.liveliness().declare_token(key)
            except zenoh.ZError as e:
                raise BusError(f"declare token {key}: {e}") from None
            tok = _ZToken(self, key, h)
            self._decls.add(tok)
        return tok

    def watch_liveliness(self, key_expr: str, on_change: LivelinessCallback, *, history: bool = True) -> Subscription:
        check_key_expr(key_expr)
        put_kind = zenoh.SampleKind.PUT

        def on_sample(sample: Any) -> None:
            on_change(str(sample.key_expr), sample.kind == put_kind)

        with self._lock:
            self._check_open()
            try:
                h = self._session.liveliness().declare_subscriber(
                    key_expr, zenoh.handlers.Callback(on_sample), history=history)
            except zenoh.ZError as e:
                raise BadKeyExpr(f"watch liveliness {key_expr!r}: {e}") from None
            sub = _ZSub(self, key_expr, h)
            self._decls.add(sub)
        return sub

    def close(self) -> None:
        with self._lock:
            if self.closed:
                return
            self.closed = True
            decls, self._decls = list(self._decls), set()
        for d in decls:
            d.undeclare()
        try:
            self._session.close()
        except zenoh.ZError as e:
            log.debug("session close: %s", e)
        _OPEN.discard(self)

    def __repr__(self) -> str:
        return f"ZenohBus({self.name!r}{', closed' if self.closed else ''})"


# ---------------------------------------------------------------------------------------
# router


def run_router(listen_endpoint: str | Sequence[str] = DEFAULT_ENDPOINT, config_path: str | Path | None = None) -> int:
    """Run a zenoh router until SIGTERM/SIGINT. Prints ``READY <endpoint>`` once listening
    (``listen_endpoint``: one endpoint or several, the first printed).

    Returns the process exit code (0 on a clean stop, 2 if the router could not start).
    zenoh's own log (RUST_LOG, default level error) also goes to stdout: look for the line
    that starts with ``READY``.
    """
    try:
        cfg = load_config(config_path or ROUTER_CONFIG, {"listen/endpoints": _endpoints(listen_endpoint)})
    except (ValueError, FileNotFoundError) as e:
        print(f"ERROR {e}", file=sys.stderr, flush=True)
        return 2
    stop = threading.Event()

    def on_signal(signum: int, frame: Any) -> None:
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    zenoh.init_log_from_env_or("error")
    try:
        session = zenoh.open(cfg)
    except zenoh.ZError as e:
        print(f"ERROR cannot start router on {listen_endpoint}: {e}", file=sys.stderr, flush=True)
        return 2
    try:
        print(f"READY {_endpoints(listen_endpoint)[0]}", flush=True)
        while not stop.wait(0.2):
            pass
    finally:
        try:
            session.close()
        except zenoh.ZError:
            pass
        for s, h in old.items():
            signal.signal(s, h)
    return 0
