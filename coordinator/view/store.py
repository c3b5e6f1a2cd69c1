"""The frames of one run as the page receives them: filled once from a replay, or record by record
from the live stream, with change notification for the page's event stream.

Contract:

- A ``RunStore`` belongs to one asyncio loop: every method but ``from_replay`` runs on that loop's
  thread (the live feed hands records over with ``loop.call_soon_threadsafe``).
- ``add(record)`` takes tick-log records (``wire/ticklog.py``) in any order a stream delivers
  them: the first header fixes the run (later headers are ignored); a tick record at or below the
  last stored tick is a duplicate and dropped; tick records that arrive before the header wait
  (at most ``pending_limit``, oldest dropped) and are added, in tick order, once it comes; a tick
  record past a gap (``t > last + 1``) first calls ``gap_filler`` (once per gap), which may add the
  missing records from the run's file; the ``end`` record ends the run.
- Each frame is serialised to JSON once, when it is stored; ``snapshot(i)`` joins stored strings (no per-request or per-drawn-frame work beyond that).
- ``wait_change()`` returns after the next change (or at once once closed).
"""

from __future__ import annotations

import asyncio
import json
from typing import Any, Callable, Mapping, Optional

from coordinator.view.replay import Replay, ReplayState, RunDirError, RunInfo, end_summary


def _dumps(obj: Any) -> str:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False)


class RunStore:
    def __init__(self, live: bool, status: str = "", pending_limit: int = 20000):
        self.live = live
        self.status = status
        self.info: Optional[RunInfo] = None
        self.info_json: Optional[str] = None
        self.frames: list[str] = []
        self.ticks: list[int] = []
        self.end: Optional[dict] = None
        self.run_id: Optional[str] = None
        self.rejected = 0  # records that were not usable (undecodable, wrong shape)
        self.gap_filler: Optional[Callable[[], None]] = None
        self._state: Optional[ReplayState] = None
        self._pending: list[Mapping[str, Any]] = []
        self._pending_limit = pending_limit
        self._filling = False
        self._closed = False
        self._changed = asyncio.Event()
        self._snapshot0: Optional[bytes] = None

    # -- filling -------------------------------------------------------------------------
    @classmethod
    def from_replay(cls, replay: Replay) -> "RunStore":
        """A complete (non-live) store; its full snapshot is serialised once, here."""
        store = cls(live=False, status="replay")
        store.info = replay.info
        store.info_json = _dumps(replay.info.to_json())
        store.frames = [_dumps(f.to_json()) for f in replay.frames]
        store.ticks = [f.t for f in replay.frames]
        store.end = replay.end if replay.end is not None else {"reason": "unfinished (no end record)"}
        store._snapshot0 = store.snapshot(0)
        return store

    def add(self, rec: Any) -> bool:
        """Store one record (see the module doc); True if the store changed."""
        if not isinstance(rec, Mapping) or self.end is not None:
            return False
        try:
            k = rec.get("k")
            if k == "header":
                return self._header(rec)
            if k == "tick":
                return self._tick(rec)
            if k == "end":
                if self.info is None:
                    self._pending.append(rec)
                    return False
                self.end = end_summary(rec)
                self.status = f"ended: {self.end.get('reason', '?')}"
                self._notify()
                return True
        except (KeyError, TypeError, ValueError, IndexError, RunDirError):
            self.rejected += 1
        return False

    def _header(self, rec: Mapping[str, Any]) -> bool:
        if self.info is not None:
            return False
        self.info = RunInfo.from_header(rec)
        self.info_json = _dumps(self.info.to_json())
        self._state = ReplayState(self.info)
        if self.live:
            self.status = "live"
        pending, self._pending = self._pending, []
        ticks = sorted((r for r in pending if r.get("k") == "tick"), key=lambda r: int(r["t"]))
        for r in ticks + [r for r in pending if r.get("k") == "end"]:
            self.add(r)
        self._notify()
        return True

    def _tick(self, rec: Mapping[str, Any]) -> bool:
        t = int(rec["t"])
        if self._state is None:
            self._pending.append(rec)
            if len(self._pending) > self._pending_limit:
                del self._pending[0]
            if self.gap_filler is not None and not self._filling:
                self._fill()  # joined late: the file has the header
            return False
        last = self._state.last_tick
        if last is not None and t <= last:
            return False
        if last is not None and t > last + 1 and self.gap_filler is not None and not self._filling:
            self._fill()
            if self._state.last_tick is not None and t <= self._state.last_tick:
                return True  # the file had it
        frame = self._state.feed(rec)
        self.frames.append(_dumps(frame.to_json()))
        self.ticks.append(frame.t)
        self._notify()
        return True

    def _fill(self) -> None:
        self._filling = True
        try:
            self.gap_filler()  # type: ignore[misc]
        finally:
            self._filling = False

    # -- reading -------------------------------------------------------------------------
    def snapshot(self, start: int = 0, with_info: bool = True) -> bytes:
        """``run.json`` and each event-stream message: ``{info, start, count, end, live, status,
        run_id, frames}`` with the frames from index ``start`` on; ``info`` is null until the header
        is known, or when ``with_info`` is false (a stream sends it once)."""
        if start == 0 and with_info and self._snapshot0 is not None:
            return self._snapshot0
        start = max(0, min(start, len(self.frames)))
        rest = _dumps({"start": start, "count": len(self.frames), "end": self.end, "live": self.live,
                       "status": self.status, "run_id": self.run_id})
        info = self.info_json if self.info_json is not None and with_info else "null"
        return ('{"info":' + info + "," + rest[1:-1] + ',"frames":[' + ",".join(self.frames[start:])
                + "]}").encode()

    @property
    def count(self) -> int:
        return len(self.frames)

    @property
    def closed(self) -> bool:
        return self._closed

    async def wait_change(self) -> None:
        if self._closed:
            return
        await self._changed.wait()

    def _notify(self) -> None:
        ev, self._changed = self._changed, asyncio.Event()
        ev.set()

    def set_status(self, status: str) -> None:
        self.status = status
        self._notify()

    def close(self) -> None:
        self._closed = True
        self._notify()
