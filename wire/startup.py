"""Start-up stamps: the moments a process passes its start-up phases, for ``shoal bench scale``.

A robot process marks ``main`` (forked or spawned, arguments parsed), ``session`` (its zenoh
session open), ``config`` (its ``RobotConfig`` in hand), ``declared`` (subscriptions and liveliness
token declared) and ``tick0`` (its first command published); simworld marks ``robots_up`` (every
robot's token seen: tick 0 may start), ``tick0`` (tick 0 advanced: every command of it in) and,
per robot, when that robot's token was first seen (``tokens``). Each process writes its stamps as
one line of its log (a robot at ``declared`` and again at ``tick0``): ``STARTUP_PREFIX`` then a
JSON object of seconds on ``CLOCK_MONOTONIC`` (system-wide, so the stamps of all processes of a
host compare) with, under ``cpu_s``, the process's CPU seconds (all its threads) at each mark and,
under ``counts``, how often it did something (a robot's ``config_queries``: one unless it asked
before the coordinator served the configs). ``read_stamps`` finds that line again. The stamps are
for measuring only: nothing of a run depends on them.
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
        self.cpu_s: dict[str, float] = {}  # phase -> this process's CPU (every thread) by then
        self.tokens: dict[int, float] = {}  # simworld: robot id -> its token first seen
        self.counts: dict[str, int] = {}  # e.g. a robot's ``config_queries``

    def mark(self, phase: str) -> None:
        """``phase`` passed now (the first mark of a phase stays)."""
        if phase not in self.marks:
            self.marks[phase] = time.monotonic()
            self.cpu_s[phase] = time.process_time()

    def count(self, name: str) -> None:
        self.counts[name] = self.counts.get(name, 0) + 1

    def token_seen(self, robot_id: int) -> None:
        self.tokens.setdefault(robot_id, time.monotonic())

    def line(self) -> str:
        body: dict = dict(self.marks)
        body["cpu_s"] = self.cpu_s
        if self.counts:
            body["counts"] = self.counts
        if self.tokens:
            body["tokens"] = {str(r): t for r, t in sorted(self.tokens.items())}
        return STARTUP_PREFIX + json.dumps(body, separators=(",", ":"))

    def write(self, out: TextIO = sys.stderr) -> None:
        """The stamps as one line of ``out`` (the process's log)."""
        print(self.line(), file=out, flush=True)


def read_stamps(log_path: Path) -> Optional[dict]:
    """The stamps a process wrote to its log (the last such line: a process may write them
    again with more phases), None if it wrote none."""
    found = None
    try:
        with open(log_path, "r", encoding="utf-8", errors="replace") as f:
            for line in f:
                if line.startswith(STARTUP_PREFIX):
                    found = line
    except OSError:
        return None
    try:
        return None if found is None else json.loads(found[len(STARTUP_PREFIX):])
    except ValueError:
        return None
