"""Liveliness that a router outage cannot fake: token news held back while the link is down.

When a process loses its router, every liveliness token it watched vanishes at once, and when
the link is back they reappear one by one as the other processes reconnect. Taken at face value
that is every robot dying and coming back: simworld would drop them from the world and robots
would stop waiting for each other's beacons, and a lockstep run would change. ``StableLiveliness``
sits between a bus's liveliness callbacks and a node: it keeps the set of tokens it sees, and
hands the node the *changes* only while the link is up and has been up for ``grace_s`` (long
enough for the other processes to reconnect and re-declare: ``docs/zenoh.md`` section 4). A
token that vanished and came back within the hold is no news at all.

A loss is news only once it has lasted ``settle_s`` with the link up (``Bus.liveliness_settle_s``:
zenoh calls the loss callbacks of a dying router's tokens before the session shows the link
down, so a loss taken at once, by a driver the callback itself woke, would read an outage as
deaths). Appearances are news at once. ``next_news_in_s`` tells a waiting driver when a held
loss comes due.

Thread-safe: ``on_change`` may run on a bus thread; ``take`` runs on the driving thread.
"""

from __future__ import annotations

import threading
import time
from typing import Callable, Optional

RECONNECT_GRACE_S = 3.0
# a process's zenoh lease (deploy/*.json5 ``transport.link.tx.lease``: 2000 ms): a paused or
# cut-off robot's token is lost this long after its last keep-alive (simworld's own is 3 s). Not
# shorter: TCP's recovery of a lossy link stalls it for 0.6 s (a segment lost twice) or 1.4 s
# (three times) at 10 % loss, and a 1 s lease read those stalls as deaths (docs/zenoh.md section 3)
ROBOT_LEASE_S = 2.0
# how long a loss must last, link up, before it is news on zenoh (``Bus.liveliness_settle_s``)
LOSS_SETTLE_S = 0.25
# lockstep's waits end on news, never on time (a run is a function of its scenario and seed only
# while no wait runs out): a robot waits for a stopped neighbour's beacon until that neighbour's
# loss is news (lease + settle), with as much again to spare; simworld waits for the commands a
# second longer than a robot may wait for a beacon
LOCKSTEP_BEACON_WAIT_S = 2 * (ROBOT_LEASE_S + LOSS_SETTLE_S)
LOCKSTEP_COMMAND_WAIT_S = LOCKSTEP_BEACON_WAIT_S + 1.0


class StableLiveliness:
    def __init__(self, connected: Callable[[], bool], grace_s: float = RECONNECT_GRACE_S,
                 clock: Callable[[], float] = time.monotonic, settle_s: float = 0.0):
        self._connected, self.grace_s, self._clock = connected, grace_s, clock
        self.settle_s = settle_s
        self._lock = threading.Lock()
        self._seen: set[str] = set()  # tokens up now, as the bus says
        self._lost_at: dict[str, float] = {}  # tokens gone now: since when
        self._told: set[str] = set()  # tokens up as the node was told
        self._changes = 0  # on_change calls so far
        self._taken = -1  # ... as of the last take that told the node (steady), nothing held back
        self._up_since: Optional[float] = clock() if connected() else None
        self.outages = 0  # link losses seen

    def on_change(self, key: str, alive: bool) -> None:  # bus thread: keep it trivial
        with self._lock:
            self._changes += 1
            if alive:
                self._seen.add(key)
                self._lost_at.pop(key, None)
            else:
                self._seen.discard(key)
                self._lost_at.setdefault(key, self._clock())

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
        """The changes since the last call, sorted by key (appearances, and losses that have
        lasted ``settle_s``), or nothing while the link is not steady."""
        if not self.steady():
            return []
        if self._changes == self._taken:  # no callback since a take that held nothing back: no news
            return []  # (a driver takes twice a tick; the sets below are a swarm's tokens each)
        with self._lock:
            seen, lost_at = set(self._seen), dict(self._lost_at)
            changes = self._changes
        now = self._clock()
        held = {k for k in self._told - seen if now - lost_at.get(k, now) < self.settle_s}
        gone, new = sorted(self._told - seen - held), sorted(seen - self._told)
        self._told = seen | held
        self._taken = -1 if held else changes  # a held loss comes due with no callback: look again
        return [(k, False) for k in gone] + [(k, True) for k in new]

    def next_news_in_s(self) -> Optional[float]:
        """Seconds until the oldest held loss is due (0 if one is), None if none is held."""
        if not self._lost_at:  # the common case, read without the lock (a dict's size is atomic)
            return None
        with self._lock:
            pending = [t for k, t in self._lost_at.items() if k in self._told]
        if not pending:
            return None
        return max(0.0, min(pending) + self.settle_s - self._clock())
