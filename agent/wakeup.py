"""One wake-up of a robot's main thread per input it is waiting for, none per message.

A robot process waits twice a tick: for its ``Sense`` and (lockstep) for the beacons of the
neighbours simworld has in its range. Waking on every message (a queue ``get`` per beacon) or
polling (50 ms sleeps to look at control and liveliness) schedules the main thread in ~15 times
a tick, and on a loaded 2-core machine every wake-up costs a context switch, a GIL hand-over and
run-queue wait. Here zenoh's callbacks (any thread; each call a few microseconds) only *note*
what came, and set the one event the driver waits on when the driver has something to do:

- a ``Sense`` or a control message arrived (``SignalInbox(wakeup, Wakeup.SENSE)``);
- a liveliness token appeared or vanished (``notify(Wakeup.LIVELINESS)``);
- the last of the beacons the driver said it ``expect``s arrived, told by the sender id at the
  end of the pose key (``SignalInbox(wakeup, Wakeup.BEACON)``): no decoding on the bus thread.

A reason in ``quiet`` is noted but wakes nobody: the driver finds it in what ``wait`` returns
when something else ends the wait or the wait runs out (a robot waiting for its first ``Sense``
keeps liveliness quiet: N robots starting one after another would otherwise wake each other
N^2 / 2 times, ~0.3 ms of CPU each, before tick 0).

The key says who sent a sample, not which tick it is of, so a stale duplicate can end a wait
early; the driver then finds its node not ready and expects again (one wake-up more, never one
lost). The driver's loop is: ``begin_round()``, ``expect(missing)``, drain its inboxes (telling
``beacon_from`` of each beacon drained: it may have come before ``expect``), check,
``wait(timeout)``: anything that arrives after ``begin_round`` sets the event or is drained.
"""

from __future__ import annotations

import threading
import time
from typing import Iterable, Optional

from wire.bus import Inbox


class Wakeup:
    SENSE, LIVELINESS, BEACON = 1, 2, 4  # why the event was set (``wait``'s return, a bit set)

    def __init__(self) -> None:
        self._event = threading.Event()
        self._lock = threading.Lock()
        self._reasons = 0
        self._awaited: Optional[set[str]] = None  # sender ids (as in keys) still expected
        self.quiet = 0  # reasons noted (``wait`` returns them) that do not end a wait themselves
        self.wakeups = 0  # waits that ended on a notification
        self.timeouts = 0  # waits that ran out

    def begin_round(self) -> None:
        """Forget an old notification before looking at the inboxes (see the module doc)."""
        self._event.clear()

    def expect(self, senders: Iterable[int]) -> None:
        """Set the event once a sample has come from each of ``senders`` (empty: at once)."""
        awaited = {str(s) for s in senders}
        with self._lock:
            self._awaited = awaited or None
            if not awaited:
                self._reasons |= self.BEACON
                self._event.set()

    def stop_expecting(self) -> None:
        with self._lock:
            self._awaited = None

    def notify(self, reason: int) -> None:
        with self._lock:
            self._reasons |= reason
        if reason & ~self.quiet:
            self._event.set()

    def beacon_from(self, key: str) -> None:
        """A sample on a pose key (``.../<sender>``) arrived."""
        sender = key[key.rfind("/") + 1:]
        with self._lock:
            awaited = self._awaited
            if awaited is None or sender not in awaited:
                return
            awaited.discard(sender)
            if awaited:
                return
            self._awaited = None
            self._reasons |= self.BEACON
        self._event.set()

    def wait(self, timeout_s: float) -> int:
        """Wait for a notification at most ``timeout_s``; returns and clears the reasons noted
        since the last call (0: the wait ran out and nothing came)."""
        if self._event.wait(max(timeout_s, 0.0)):
            self.wakeups += 1
        else:
            self.timeouts += 1
        with self._lock:
            reasons, self._reasons = self._reasons, 0
        return reasons

    def take_reasons(self) -> int:
        with self._lock:
            reasons, self._reasons = self._reasons, 0
        return reasons


class SignalInbox(Inbox):
    """An ``Inbox`` that tells a ``Wakeup`` about every item put (on the bus's thread):
    ``Wakeup.BEACON`` inboxes by the sender in the key, any other reason at once. A
    ``Wakeup.BEACON`` inbox holds ``(key, payload, arrival CLOCK_MONOTONIC ns)``: a beacon's
    delivery latency is read at its arrival, not when the driver takes it."""

    def __init__(self, wakeup: Wakeup, reason: int) -> None:
        super().__init__()
        self._wakeup, self._reason = wakeup, reason

    def put(self, key: str, payload) -> None:
        if self._reason != Wakeup.BEACON:
            super().put(key, payload)
            self._wakeup.notify(self._reason)
            return
        if self._q.qsize() >= self.max_items:
            self.overflowed += 1
            return
        self._q.put((key, payload, time.monotonic_ns()))
        self._wakeup.beacon_from(key)
