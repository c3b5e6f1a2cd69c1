"""Start-up stamps: the moments a process passes its start-up phases, for ``shoal bench scale``.

A robot process marks ``main`` (forked or spawned, arguments parsed), ``session`` (its zenoh
session open), ``config`` (its ``RobotConfig`` in hand) and ``declared`` (subscriptions and
liveliness token declared); simworld marks ``robots_up`` (every robot's token seen: tick 0 may
start) and, per robot, when that robot's token was first seen (``tokens``). Each process writes
its stamps once, as one line of its log: ``STARTUP_PREFIX`` then a JSON object of seconds on
``CLOCK_MONOTONIC`` (system-wide, so the stamps of all processes of a host compare), and
``read_stamps`` finds that line again. The stamps are for measuring only: nothing of a run
depends on them.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Optional, TextIO

STARTUP_PREFIX = "startup-stamps "


class StartupStamps:
    """The start-up moments of one process (module doc)."""

    def __init__(self) -> None:
        self.marks: dict[str, float] = {}
        self.tokens: dict[int, float] = {}  # simworld: robot id -> its token first seen

    def mark(self, phase: str) -> None:
        """``phase`` passed now (the first mark of a phase stays)."""
        self.marks.setdefault(phase, time.monotonic())

    def token_seen(self, robot_id: int) -> None:
        self.tokens.setdefault(robot_id, time.monotonic())

    def line(self) -> str:
        body = dict(self.marks)
        if self.tokens:
            body["tokens"] = {str(r): t for r, t in sorted(self.tokens.items())}
        return STARTUP_PREFIX + json.dumps(body, separators=(",", ":"))

    def write(self, out: TextIO = sys.stderr) -> None:
        """The stamps as one line of ``out`` (the process's log)."""
        print(self.line(), file=out, flush=True)


def read_stamps(log_path: Path) -> Optional[dict]:
    """The stamps a process wrote to its log (the first such line), None if it wrote none."""
    try:
        with open(log_path, "r", encoding="utf-8", errors="replace") as f:
            for line in f:
                if line.startswith(STARTUP_PREFIX):
                    try:
                        return json.loads(line[len(STARTUP_PREFIX):])
                    except ValueError:
                        return None
    except OSError:
        return None
    return None
