"""The live feed: a zenoh subscriber on a run's tick-log stream that fills a ``RunStore``.

Contract:

- It only subscribes (``Keys(run_id).log()``; with ``run_id="*"``, ``shoal/v1/*/log`` and the first
  run heard is the one shown, samples of any other run are ignored). It never publishes.
- Each sample's payload is one msgpack-encoded tick-log record (the body of a ``ticks.log``
  frame); an undecodable payload is counted in ``store.rejected`` and dropped.
- Samples are handed to the store's loop with ``call_soon_threadsafe``, in arrival order.
- With ``run_dir`` (the run's directory on this machine), what the stream cannot give is read
  from ``RUN_DIR/ticks.log``: at start (a viewer that joins after the header was published) and
  at a gap in the tick numbers (a sample dropped under congestion). The store drops duplicates.
- The session opens in a thread of its own (``ZenohBus`` blocks until a router answers), so the
  page is served, saying so, while it connects. ``config_path`` is a zenoh client config (json5)
  for the session, e.g. a read-only observer's credentials; default ``deploy/client.json5``.
- ``stop()`` undeclares the subscription and closes the session (idempotent). The feed also
  stops by itself once the run's end record is stored.
"""

from __future__ import annotations

import asyncio
import logging
import threading
from pathlib import Path
from typing import Optional

import msgpack

from coordinator.view.store import RunStore
from wire.keys import LOG, PROTOCOL_VERSION, ROOT, Keys, MalformedKey, parse_key, run_of

log = logging.getLogger("shoal.view.live")


def log_key_expr(run_id: str) -> str:
    """``Keys(run_id).log()``, or ``shoal/v1/*/log`` for ``run_id == "*"`` (any run)."""
    return f"{ROOT}/{PROTOCOL_VERSION}/*/{LOG}" if run_id == "*" else Keys(run_id).log()


class LiveFeed:
    def __init__(self, store: RunStore, loop: asyncio.AbstractEventLoop, endpoint: str, run_id: str,
                 run_dir: Optional[Path] = None, config_path: Optional[Path] = None):
        if run_id != "*":
            Keys(run_id)  # ValueError for a malformed run id, before anything starts
        self.store, self.loop = store, loop
        self.endpoint, self.run_id = endpoint, run_id
        self.run_dir = Path(run_dir) if run_dir is not None else None
        self.config_path = config_path
        self._bus = None
        self._sub = None
        self._lock = threading.Lock()
        self._stopped = False
        self._closer: Optional[threading.Thread] = None
        self._thread = threading.Thread(target=self._connect, name="shoal-view-live", daemon=True)

    def start(self) -> None:
        self.store.run_id = None if self.run_id == "*" else self.run_id
        if self.run_dir is not None:
            self.store.gap_filler = self._backfill
        self.store.set_status(f"connecting to {self.endpoint}")
        self._thread.start()

    # -- zenoh side (its own threads) ----------------------------------------------------
    def _connect(self) -> None:
        from wire.zenoh_bus import ZenohBus

        try:
            bus = ZenohBus(self.endpoint, config_path=self.config_path, name="viewer")
        except Exception as e:  # BusError, a bad config path
            self._to_loop(self.store.set_status, f"cannot connect to {self.endpoint}: {e}")
            return
        with self._lock:
            if self._stopped:
                bus.close()
                return
            self._bus = bus
            self._sub = bus.subscribe(log_key_expr(self.run_id), self._on_sample)
        self._to_loop(self._connected)

    def _on_sample(self, key: str, payload: bytes) -> None:  # zenoh's callback thread
        self._to_loop(self._take, key, payload)

    def _to_loop(self, fn, *args) -> None:
        try:
            self.loop.call_soon_threadsafe(fn, *args)
        except RuntimeError:  # the loop is closed: the viewer stopped
            pass

    # -- loop side -----------------------------------------------------------------------
    def _connected(self) -> None:
        if self.store.info is None:
            which = "the first run" if self.run_id == "*" else f"run {self.run_id}"
            self.store.set_status(f"live on {self.endpoint}: waiting for {which}")
        if self.run_dir is not None:
            self._backfill()
        if self.store.end is not None:  # the file already held the whole run
            self.stop()

    def _take(self, key: str, payload: bytes) -> None:
        store = self.store
        try:
            if parse_key(key)[0] != LOG:
                raise MalformedKey(key)
            run = run_of(key)
        except MalformedKey:
            store.rejected += 1
            return
        if store.run_id is None:
            store.run_id = run  # "*": the first run heard
        elif run != store.run_id:
            return
        try:
            rec = msgpack.unpackb(payload, raw=False, strict_map_key=False)
        except Exception:
            store.rejected += 1
            return
        store.add(rec)
        if store.end is not None:
            self.stop()

    def _backfill(self) -> None:
        """Add the records already in ``RUN_DIR/ticks.log`` (the store drops what it has)."""
        from wire.ticklog import read_ticklog

        path = self.run_dir / "ticks.log"  # type: ignore[operator]
        if not path.is_file():
            return
        store, filler = self.store, self.store.gap_filler
        store.gap_filler = None  # the file is what it is: no recursion on its own gaps
        try:
            for rec in read_ticklog(path):
                store.add(rec)
        except Exception as e:  # a file being written is read up to its last whole frame
            log.debug("backfill from %s: %s", path, e)
        finally:
            store.gap_filler = filler

    def stop(self, wait_s: float = 0.0) -> None:
        """Undeclare and close (on a thread of its own: never blocks the loop); ``wait_s``: how
        long to wait for that to finish."""
        with self._lock:
            self._stopped = True
            sub, bus, self._sub, self._bus = self._sub, self._bus, None, None
            if sub is not None or bus is not None:
                self._closer = threading.Thread(target=_close, args=(sub, bus), name="shoal-view-close",
                                                daemon=True)
                self._closer.start()
        if wait_s > 0 and self._closer is not None:
            self._closer.join(wait_s)


def _close(sub, bus) -> None:
    """Undeclare and close off the loop's thread (a zenoh close can take a moment)."""
    try:
        if sub is not None:
            sub.undeclare()
        if bus is not None:
            bus.close()
    except Exception as e:
        log.debug("closing the viewer's session: %s", e)
