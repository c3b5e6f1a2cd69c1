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
"""

from __future__ import annotations

RESEND_FIRST_S = 0.5  # the first resend of a wait, this long into it
RESEND_MAX_S = 2.0  # the longest gap between two resends of one wait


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
