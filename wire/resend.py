"""When a lockstep wait sends again what it sent last.

zenoh keeps nothing for a peer that is away, so a robot waiting for its beacons or its next
``Sense``, and simworld waiting for commands, send their last message again while they wait
(receivers keep one per sender and tick: a duplicate changes nothing). The first resend comes
``RESEND_FIRST_S`` into the wait, which covers a message lost to a router restart or to a
subscription declared a moment after its publication; each further resend in the same wait comes
twice as long after the one before, up to ``RESEND_MAX_S``. A fixed period was a storm where
ticks are slow: at 200 robots, with lockstep ticks of several seconds, every robot resent its
beacon every 0.5 s, and each robot received 82 beacons a tick against 11 in range, which slowed
the ticks further.

A wait that is only as long as the swarm's ticks are is no gap, so the first resend also waits
for ``PACE_FACTOR`` times the longest of the last ``PACE_WINDOW`` tick periods this process saw
(``WaitPace``), up to ``RESEND_MAX_S``. Without it, at 200 robots (ticks of 0.5-1 s) every robot
waiting for its ``Sense`` resent its beacon and command each tick, and simworld its ``Sense``s:
6.4 duplicate beacons per robot tick, each a delivery and a decode, and 1.0 ticks/s. Where ticks
are fast (under a third of a second: up to ~100 robots on 2 cores) nothing changes.
"""

from __future__ import annotations

from collections import deque

RESEND_FIRST_S = 0.5  # the first resend of a wait, this long into it
RESEND_MAX_S = 2.0  # the longest gap between two resends of one wait
PACE_FACTOR = 1.5  # a first resend waits this many of the recent longest tick periods
PACE_WINDOW = 8  # ticks of history a WaitPace keeps


class ResendSchedule:
    """The resend times of one wait that started at ``start_s`` (``time.monotonic`` seconds):
    ``due_s`` is the next; ``take(now_s)`` says whether one is due and, if so, schedules the
    next one twice as far off (at most ``RESEND_MAX_S``)."""

    def __init__(self, start_s: float, first_s: float = RESEND_FIRST_S, max_s: float = RESEND_MAX_S) -> None:
        if not 0.0 < first_s <= max_s:
            raise ValueError(f"resend schedule needs 0 < first_s <= max_s, got {first_s}, {max_s}")
        self.max_s = max_s
        self.interval_s = first_s
        self.due_s = start_s + first_s

    def take(self, now_s: float) -> bool:
        if now_s < self.due_s:
            return False
        self.interval_s = min(2.0 * self.interval_s, self.max_s)
        self.due_s = now_s + self.interval_s
        return True


class WaitPace:
    """The pace of a process's lockstep ticks, for the first resend of its waits.

    ``tick_started(now_s)`` is called once a tick, at the same point of each (a robot: its
    ``Sense`` is in; simworld: it sends the ``Sense``s); ``first_resend_s()`` is then
    ``PACE_FACTOR`` x the longest of the last ``window`` periods between those calls, at least
    ``RESEND_FIRST_S`` and at most ``RESEND_MAX_S`` (module doc). Before two ticks it is
    ``RESEND_FIRST_S``."""

    def __init__(self, window: int = PACE_WINDOW) -> None:
        if window < 1:
            raise ValueError(f"a wait pace needs a window of at least one tick, got {window}")
        self._periods_s: deque[float] = deque(maxlen=window)
        self._last_s: float | None = None

    def tick_started(self, now_s: float) -> None:
        if self._last_s is not None:
            self._periods_s.append(max(now_s - self._last_s, 0.0))
        self._last_s = now_s

    def first_resend_s(self) -> float:
        longest = max(self._periods_s, default=0.0)
        return min(max(RESEND_FIRST_S, PACE_FACTOR * longest), RESEND_MAX_S)

    def schedule(self, start_s: float) -> ResendSchedule:
        """The resend schedule of a wait starting at ``start_s``, first resend as above."""
        return ResendSchedule(start_s, self.first_resend_s())
