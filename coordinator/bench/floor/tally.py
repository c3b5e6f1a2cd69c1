"""A floor robot's counters over the measured window, and the file it leaves them in.

The robot counts as it goes; ``mark()`` (on the Sense flagged ``plan.MARK``) and ``end()`` (on
the one flagged ``plan.STOP``) take the counters at the window's two ends, so ``window()`` holds
exactly the window's ticks whatever came before (start-up, warm-up). Counted by the robot's main
thread, on what it drained from its inboxes:

- ``ticks``, ``senses`` (Senses taken), ``beacons_in`` (beacons drained: every delivery),
  ``beacons_heard`` (from robots within R, of the tick in progress: what the tick waits for),
  ``beacons_beyond_range`` (from robots in my cells but beyond R), ``beacons_other_tick``;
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


class Tally:
    def __init__(self) -> None:
        self.counts = dict.fromkeys(FIELDS, 0)
        self.at_mark: Optional[dict] = None
        self.at_end: Optional[dict] = None

    def add(self, field: str, n: int = 1) -> None:
        self.counts[field] += n

    def mark(self) -> None:
        self.at_mark = dict(self.counts)

    def end(self) -> None:
        self.at_end = dict(self.counts)

    def window(self) -> Optional[dict]:
        """The counters between ``mark`` and ``end``; None unless both happened."""
        if self.at_mark is None or self.at_end is None:
            return None
        return {k: self.at_end[k] - self.at_mark[k] for k in FIELDS}

    def write(self, path: Path, robot: int, error: Optional[str] = None) -> None:
        Path(path).write_text(json.dumps({"robot": robot, "window": self.window(), "total": self.counts,
                                          "error": error}))
