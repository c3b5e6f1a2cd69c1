"""A restarted simworld picks up its run from its own tick log.

``resume_session`` rebuilds the world by replaying the log (``WorldSession.replay``: the
scenario, then every logged tick's deaths, revivals, partitions and commands through the same
kinematics), so poses, captures, phases, schedules, collision counters and the robots it had
dropped are exactly what they were after the last tick it logged completely. A frame the crash
cut short is removed first, so the log stays one append-only file with no gap and no duplicated
tick; the restart itself is an event in it (``simworld_restart``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Optional

from simworld.scenario import Scenario
from simworld.session import RecordSink, WorldSession
from wire.ticklog import TickRecord, read_ticklog, truncate_partial_frame


class RecoveryError(RuntimeError):
    """The tick log cannot be resumed (no header, already ended, a tick out of order)."""


def resume_session(scenario: Scenario, log_path: Path, sink: RecordSink,
                   wall_clock: Optional[Callable[[], float]] = None) -> WorldSession:
    dropped = truncate_partial_frame(log_path)
    records = list(read_ticklog(log_path))
    if not records or records[0].get("k") != "header":
        raise RecoveryError(f"{log_path}: no header to resume from")
    header: dict[str, Any] = {k: v for k, v in records[0].items() if k not in _WORLD_HEADER_KEYS}
    session = WorldSession(scenario, sink, header, wall_clock=wall_clock, write_header=False)
    for rec in records[1:]:
        if rec.get("k") == "end":
            raise RecoveryError(f"{log_path}: the run already ended ({rec.get('reason')})")
        if rec.get("k") == "tick":
            try:
                session.replay(TickRecord.of(rec))
            except ValueError as exc:
                raise RecoveryError(f"{log_path}: {exc}") from None
    session.note("simworld_restart", resumed_tick=session.tick, dropped_bytes=dropped)
    return session


_WORLD_HEADER_KEYS = {"k", "scenario", "seed", "robots", "dt_s", "world", "targets", "obstacles",
                      "max_time_s", "physics"}
