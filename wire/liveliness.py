"""Liveliness that a router outage cannot fake: token news held back while the link is down.

When a process loses its router, every liveliness token it watched vanishes at once, and when
the link is back they reappear one by one as the other processes reconnect. Taken at face value
that is every robot dying and coming back: simworld would drop them from the world and robots
would stop waiting for each other's beacons, and a lockstep run would change. ``StableLiveliness``
sits between a bus's liveliness callbacks and a node: it keeps the set of tokens it sees, and
hands the node the *changes* only while the link is up and has been up for ``grace_s`` (long
enough for the other processes to reconnect and re-declare: ``docs/zenoh.md`` section 4). A
token that vanished and came back within the hold is no news at all.

Thread-safe: ``on_change`` may run on a bus thread; ``take`` runs on the driving thread.
"""

from __future__ import annotations

import threading
import time
from typing import Callable, Optional

RECONNECT_GRACE_S = 3.0
# a process's zenoh lease (deploy/*.json5 ``transport.link.tx.lease``: 1000 ms): a paused or
# cut-off robot's token is lost this long after its last keep-alive (simworld's own is 3 s)
ROBOT_LEASE_S = 1.0


class StableLiveliness:
    def __init__(self, connected: Callable[[], bool], grace_s: float = RECONNECT_GRACE_S,
                 clock: Callable[[], float] = time.monotonic):
        self._connected, self.grace_s, self._clock = connected, grace_s, clock
        self._lock = threading.Lock()
        self._seen: set[str] = set()  # tokens up now, as the bus says
        self._told: set[str] = set()  # tokens up as the node was told
        self._up_since: Optional[float] = clock() if connected() else None
        self.outages = 0  # link losses seen

    def on_change(self, key: str, alive: bool) -> None:  # bus thread: keep it trivial
        with self._lock:
            (self._seen.add if alive else self._seen.discard)(key)

    def steady(self) -> bool:
        """The link is up and has been for the grace period: liveliness news can be trusted."""
        now = self._clock()
        if not self._connected():
            if self._up_since is not None:
                self.outages += 1
            self._up_since = None
            return False
        if self._up_since is None:
            self._up_since = now
        return now - self._up_since >= self.grace_s or self.outages == 0

    def take(self) -> list[tuple[str, bool]]:
        """The changes since the last call, sorted by key (appearances and losses), or nothing
        while the link is not steady."""
        if not self.steady():
            return []
        with self._lock:
            seen = set(self._seen)
        gone, new = sorted(self._told - seen), sorted(seen - self._told)
        self._told = seen
        return [(k, False) for k in gone] + [(k, True) for k in new]
