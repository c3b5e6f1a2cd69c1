"""The tick log: an append-only, framed record of a run that survives a crash of its writer.

File ``ticks.log`` in the run directory: a sequence of frames, each ``u32 little-endian length``
followed by that many bytes of a msgpack map. The writer flushes after every frame, so a crash
loses at most the frame being written; the reader stops at a truncated last frame.

Records (key ``k``):

- ``header``: ``scenario, seed, method, runtime, clock, robots (ids), dt_s, world (w, h),
  targets [[id, x, y, phase, delay_s]], obstacles [[phase, kind, values...]]``
- ``tick``: ``t`` (tick), ``s`` (time_s), ``poses`` [[id, x, y, heading]] of every live robot at
  tick ``t`` before it moves, ``cmds`` [[id, heading, speed, epoch, group, is_pilot, pilot_id,
  followed_epoch]] decided at tick ``t``, ``ev`` the events that happened on arriving at tick ``t``
  (captures, phases, collisions, deaths, faults, epochs), ``late`` commands missed at tick ``t``;
  ``bodies`` [[id, x, y, heading]] (only when there is one) the dropped robots whose bodies stand
  on the field at tick ``t`` (``simworld.world``: not in ``poses`` nor in the trajectory hash)
- ``end``: ``reason`` (foraged | max_time | interrupted | coordinator_lost | no_robots | error),
  ``t``, ``s``, ``trajectory_sha256`` and free extras.

Integrity (``log_format`` 2, written by ``TickLogWriter``): the header carries ``log_format``;
every later record carries ``pc``, the CRC-32 of the previous frame's body (a chain: an altered
frame is found by its successor), and the end record ``crc32``, the CRC-32 of its own body
without that field. ``wire.logcheck.scan_ticklog`` checks a log against all of this (framing,
record shapes, order, contiguous ticks, CRCs) and names the first damage; ``read_ticklog`` is
the lenient reader for logs being written.

Every runtime writes poses the same way, so ``trajectory_sha256`` (sha256 over every robot's pose
at every tick, packed ``<iiddd`` as tick, id, x, y, heading) is comparable across runtimes.
"""

from __future__ import annotations

import hashlib
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, NamedTuple, Optional

import msgpack

_LEN = struct.Struct("<I")
_POSE = struct.Struct("<iiddd")
LOG_FORMAT = 2  # the header's ``log_format``: 2 = the CRC chain (module doc)
_INTEGRITY_FIELDS = ("pc", "crc32")


_REQUIRED = {"header": ("scenario", "robots", "dt_s", "world", "targets", "obstacles"),
             "tick": ("t", "s", "poses", "cmds", "ev"), "end": ("reason", "t", "s")}  # what readers index


class TickLogError(ValueError):
    """A tick log that cannot be read: names the file, the frame and its byte offset."""


def encode_record(record: dict[str, Any]) -> bytes:
    """A record's msgpack body: a frame of ``ticks.log`` without its length, a sample on the
    ``log`` key."""
    return msgpack.packb(record, use_bin_type=True)


class TickLogWriter:
    """Appends records to a new ``ticks.log`` (never to an existing one: two runs never mix in
    one log) and writes the integrity fields of the module doc. ``append=True``: go on with the
    log of this same run (a restarted simworld, ``simworld.recovery``, after it cut a partial
    frame): the CRC chain continues from its last frame."""

    def __init__(self, path: Path, append: bool = False):
        self.path = Path(path)
        self._prev_crc: int | None = None  # CRC-32 of the last frame's body (None: no frame yet)
        if append:
            self._prev_crc = last_frame_crc(self.path)
        self._f = open(self.path, "ab" if append else "xb", buffering=0)
        self.on_frame = None  # optional callable(body: bytes), e.g. publish on ``Keys.log()``

    def write(self, record: dict[str, Any]) -> bytes:
        """Append one record; returns its msgpack body (what the ``log`` key streams)."""
        record = {k: v for k, v in record.items() if k not in _INTEGRITY_FIELDS}
        if self._prev_crc is None:
            if record.get("k") == "header":
                record["log_format"] = LOG_FORMAT
        else:
            record["pc"] = self._prev_crc
        if record.get("k") == "end":
            record["crc32"] = zlib.crc32(encode_record(record))
        body = encode_record(record)
        self._prev_crc = zlib.crc32(body)
        self._f.write(_LEN.pack(len(body)) + body)  # one write per frame, unbuffered
        if self.on_frame is not None:
            self.on_frame(body)
        return body

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()

    def __enter__(self) -> "TickLogWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _frames(data: bytes) -> Iterator[tuple[int, int]]:
    """(start, end) of each complete frame's body, in order; stops at a truncated final frame."""
    pos = 0
    while pos + 4 <= len(data):
        (n,) = _LEN.unpack_from(data, pos)
        if pos + 4 + n > len(data):
            return
        yield pos + 4, pos + 4 + n
        pos += 4 + n


def last_frame_crc(path: Path) -> int | None:
    """The CRC-32 of the body of the last whole frame of the log at ``path`` (None: no frame)."""
    data = Path(path).read_bytes() if Path(path).exists() else b""
    frames = list(_frames(data))
    return zlib.crc32(data[frames[-1][0] : frames[-1][1]]) if frames else None


def truncate_partial_frame(path: Path) -> int:
    """Cut a final frame that a crash left incomplete, so appending goes on at a frame boundary;
    returns the bytes removed."""
    data = Path(path).read_bytes()
    end = max((e for _s, e in _frames(data)), default=0)
    if end < len(data):
        with open(path, "r+b") as f:
            f.truncate(end)
    return len(data) - end


def read_ticklog(path: Path) -> Iterator[dict[str, Any]]:
    """Every complete record in order; a truncated final frame is ignored (a log being written,
    or whose writer crashed). A frame that is not a msgpack map with a ``k`` and its kind's fields
    raises ``TickLogError`` naming the file, the frame and its offset."""
    data = Path(path).read_bytes()
    for frame, (start, end) in enumerate(_frames(data)):
        pos = start - 4
        try:
            rec = msgpack.unpackb(data[start:end], raw=False, strict_map_key=False)
        except Exception as exc:
            raise TickLogError(f"{path}: frame {frame} (byte {pos}) is not msgpack "
                               f"({type(exc).__name__}); `shoal check` names the damage") from None
        if not isinstance(rec, dict) or not isinstance(rec.get("k"), str):
            raise TickLogError(f"{path}: frame {frame} (byte {pos}) is not a tick-log record; "
                               "`shoal check` names the damage")
        if frame == 0 and rec["k"] != "header":
            raise TickLogError(f"{path}: frame 0 is a '{rec['k']}' record, not the header")
        missing = [key for key in _REQUIRED.get(rec["k"], ()) if key not in rec]
        if missing:
            raise TickLogError(f"{path}: frame {frame} (byte {pos}) is not a tick-log record (a '{rec['k']}' "
                               f"without '{missing[0]}'); `shoal check` names the damage")
        yield rec


def load_run(run_dir: Path) -> tuple[dict[str, Any], list[dict[str, Any]], Optional[dict[str, Any]]]:
    """The ``ticks.log`` of a run directory as (header, tick records in order, end record or None
    when the writer died before it); ValueError if the log has no header."""
    header, ticks, end = None, [], None
    for rec in read_ticklog(Path(run_dir) / "ticks.log"):
        if rec["k"] == "header":
            header = rec
        elif rec["k"] == "tick":
            ticks.append(rec)
        elif rec["k"] == "end":
            end = rec
    if header is None:
        raise ValueError(f"{run_dir}: tick log has no header")
    return header, ticks, end


class PoseRecord(NamedTuple):
    """One robot's pose in a tick record (``poses`` entries)."""

    robot: int
    x_m: float
    y_m: float
    heading_rad: float


class CmdRecord(NamedTuple):
    """One robot's decision in a tick record (``cmds`` entries): its command and its beliefs."""

    robot: int
    heading_rad: float
    speed_mps: float
    epoch: int
    group: int  # -1: none
    is_pilot: bool
    pilot_id: int  # -1: none
    followed_epoch: int  # epoch of the pilot sighting obeyed (-1: none)


@dataclass(frozen=True)
class TickRecord:
    """A ``tick`` record, typed: read with ``TickRecord.of(record)``."""

    tick: int
    time_s: float
    poses: tuple[PoseRecord, ...]
    cmds: tuple[CmdRecord, ...]
    events: tuple[dict, ...]
    late: tuple[int, ...]
    wall_s: float | None = None
    bodies: tuple[PoseRecord, ...] = ()  # dropped robots' bodies on the field (module doc)

    @classmethod
    def of(cls, rec: dict[str, Any]) -> "TickRecord":
        return cls(rec["t"], rec["s"], tuple(PoseRecord(*p) for p in rec["poses"]),
                   tuple(CmdRecord(*c) for c in rec["cmds"]), tuple(rec.get("ev", ())),
                   tuple(rec.get("late", ())), rec.get("wall_s"),
                   tuple(PoseRecord(*p) for p in rec.get("bodies", ())))


class TrajectoryHash:
    """Incremental sha256 over poses, the one definition of ``trajectory_sha256``."""

    def __init__(self) -> None:
        self._h = hashlib.sha256()

    def add_tick(self, tick: int, poses) -> None:
        for rid, x, y, heading in sorted(poses, key=lambda p: p[0]):
            self._h.update(_POSE.pack(int(tick), int(rid), float(x), float(y), float(heading)))

    def hexdigest(self) -> str:
        return self._h.hexdigest()
