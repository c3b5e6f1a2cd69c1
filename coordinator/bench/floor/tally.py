"""A floor robot's counters over the measured window, and the file it leaves them in.

The robot counts as it goes; ``mark(t0)`` (on the Sense flagged ``plan.MARK``) and ``end(t1)``
(on the one flagged ``plan.STOP``) take the counters at the window's two ends, so ``window()``
holds exactly the window's ticks t0 .. t1 - 1 whatever came before (start-up, warm-up). Beacons
are counted by the tick they carry (``beacon``): one from beyond R is waited for by nobody, so
it may be drained a tick later than it was sent (or, for the last tick, after STOP: the robot
drains once more then). Counted by the robot's main thread, on what it drained:

- ``ticks``, ``senses`` (Senses taken), ``beacons_in`` (beacons of the window's ticks: every
  delivery), ``beacons_heard`` (from robots within R: what a tick waits for),
  ``beacons_beyond_range`` (from robots in my cells but beyond R), ``beacons_other_tick`` (from
  a robot within R, of a tick other than the one in progress: never, in lockstep);
- ``beacon_timeouts`` (ticks whose wait ran out) and ``beacons_missing`` (beacons still missing then);
- ``wakeups`` and ``wait_timeouts`` of the main thread's waits (``agent.wakeup.Wakeup``'s counts);
- ``cpu_us_<phase>``: main-thread CPU (``time.thread_time_ns``) of taking the Sense, sending the
  beacon, the intake of beacons, sending the Cmd.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

FIELDS = ("ticks", "senses", "beacons_in", "beacons_heard", "beacons_beyond_range", "beacons_other_tick",
          "beacon_timeouts", "beacons_missing", "wakeups", "wait_timeouts",
          "cpu_us_sense", "cpu_us_beacon", "cpu_us_intake", "cpu_us_cmd")
PHASES = ("sense", "beacon", "intake", "cmd")
BY_TICK = ("beacons_in", "beacons_heard", "beacons_beyond_range")  # counted by the tick a beacon carries


class Tally:
    def __init__(self) -> None:
        self.counts = dict.fromkeys(FIELDS, 0)
        self.at_mark: Optional[dict] = None
        self.at_end: Optional[dict] = None
        self.t0 = self.t1 = None
        self._by_tick: dict[str, dict[int, int]] = {k: {} for k in BY_TICK}

    def add(self, field: str, n: int = 1) -> None:
        self.counts[field] += n

    def beacon(self, tick: int, field: str) -> None:
        """A beacon of ``tick`` drained: ``beacons_in`` and ``field`` (one of ``BY_TICK``'s others)."""
        for k in ("beacons_in", field):
            per = self._by_tick[k]
            per[tick] = per.get(tick, 0) + 1
            self.counts[k] += 1

    def mark(self, tick: int) -> None:
        self.t0, self.at_mark = tick, dict(self.counts)

    def end(self, tick: int) -> None:
        self.t1, self.at_end = tick, dict(self.counts)

    def window(self) -> Optional[dict]:
        """The counters between ``mark`` and ``end`` (beacons: those of ticks t0 .. t1 - 1);
        None unless both happened."""
        if self.at_mark is None or self.at_end is None:
            return None
        out = {k: self.at_end[k] - self.at_mark[k] for k in FIELDS}
        for k, per in self._by_tick.items():
            out[k] = sum(v for t, v in per.items() if self.t0 <= t < self.t1)
        return out

    def write(self, path: Path, robot: int, error: Optional[str] = None) -> None:
        Path(path).write_text(json.dumps({"robot": robot, "window": self.window(), "total": self.counts,
                                          "error": error}))
