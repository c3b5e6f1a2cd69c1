"""Is a tick log whole? The log's own integrity, checked before anyone trusts its contents.

``scan_ticklog(path)`` reads ``ticks.log`` (``wire.ticklog``) frame by frame and returns a
``LogScan``: the header, the tick records and the end record of the longest intact prefix, and
the first ``Damage`` found (None: the log is whole). A whole log is:

- a sequence of complete frames (``u32`` length + a msgpack body) with no byte after the last;
- every body a record: a map with ``k`` = ``header`` | ``tick`` | ``end`` and that kind's fields
  of the right types (``TickRecord`` for ticks: ``t``, ``s``, ``poses`` [[id, x, y, heading]],
  ``cmds`` of ``CmdRecord``'s eight fields, ``ev`` maps with a ``kind``, ``late`` ids, ``bodies``
  when present [[id, x, y, heading]] of robots without a pose);
- the header first and only there; ticks contiguous from 0 (``t`` = previous + 1), each at
  ``s = t * dt_s``, every robot id one of the header's; one end record, last, at the last tick's
  ``t``, whose ``trajectory_sha256`` is the poses' (``TrajectoryHash``);
- when the header says ``log_format >= 2`` (``TickLogWriter`` writes it) or a record carries a
  ``pc``: every record after the header carries the CRC-32 of the previous frame's body in
  ``pc``, and the end record its own in ``crc32`` (over its body without that field). So a flipped
  byte anywhere is found, and where: the first frame whose successor's ``pc`` disagrees (the
  header's ``log_format`` is covered by tick 0's ``pc``).

A damaged log is still useful up to its damage: ``LogScan.ticks`` are the ticks before it (the
first damaged frame and everything after it are left out, and so is a last frame that no
successor's CRC vouches for), which ``shoal check`` checks and says so, and ``shoal report``
turns into metrics.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

import msgpack

from wire.ticklog import LOG_FORMAT, TrajectoryHash, encode_record

_LEN = 4
_NUM = (int, float)


@dataclass(frozen=True)
class Damage:
    """The first damage of a log: frame index and byte offset where it starts, and what it is."""

    frame: int
    offset: int
    what: str
    last_good_tick: Optional[int] = None  # the last tick before the damage (None: no tick)

    def __str__(self) -> str:
        return f"damaged tick log: frame {self.frame} (byte {self.offset}): {self.what}"


@dataclass
class LogScan:
    path: Path
    header: Optional[dict] = None
    ticks: list[dict] = field(default_factory=list)
    end: Optional[dict] = None
    damage: Optional[Damage] = None
    frames: int = 0  # frames read whole (framing and msgpack), damaged or not
    integrity: bool = False  # the log carries CRCs (log_format >= 2) and they were checked

    @property
    def whole(self) -> bool:
        return self.damage is None


class _Bad(Exception):
    pass


def _need(cond: bool, what: str) -> None:
    if not cond:
        raise _Bad(what)


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_num(v: Any) -> bool:
    return isinstance(v, _NUM) and not isinstance(v, bool)


def _check_header(rec: dict) -> None:
    for key, ok, kind in (("scenario", lambda v: isinstance(v, str), "a string"),
                          ("seed", _is_int, "an integer"),
                          ("robots", lambda v: isinstance(v, list) and all(_is_int(r) for r in v), "a list of ids"),
                          ("dt_s", lambda v: _is_num(v) and v > 0 and math.isfinite(v), "a number > 0"),
                          ("world", lambda v: isinstance(v, list) and len(v) == 2 and all(_is_int(x) for x in v),
                           "[width, height]"),
                          ("targets", lambda v: isinstance(v, list) and all(isinstance(t, list) and len(t) == 5
                                                                            for t in v), "a list of targets"),
                          ("obstacles", lambda v: isinstance(v, list) and all(isinstance(o, list) for o in v),
                           "a list of obstacles")):
        _need(key in rec, f"the header has no '{key}'")
        _need(ok(rec[key]), f"the header's '{key}' is not {kind}: {rec[key]!r:.80}")
    for key in ("physics", "brain"):
        _need(key not in rec or isinstance(rec[key], dict), f"the header's '{key}' is not a map")


def _check_tick(rec: dict, robots: set) -> None:
    for key in ("t", "s", "poses", "cmds", "ev"):
        _need(key in rec, f"a tick record without '{key}'")
    t = rec["t"]
    _need(_is_int(t) and t >= 0, f"a tick record whose 't' is not a tick: {t!r:.40}")
    _need(_is_num(rec["s"]), f"tick {t}: 's' is not a number")
    poses, cmds, ev, late = rec["poses"], rec["cmds"], rec["ev"], rec.get("late", [])
    _need(isinstance(poses, list), f"tick {t}: 'poses' is not a list")
    seen = set()
    for p in poses:
        _need(isinstance(p, list) and len(p) == 4 and _is_int(p[0]) and all(_is_num(v) for v in p[1:]),
              f"tick {t}: a pose that is not [id, x, y, heading]: {p!r:.80}")
        _need(p[0] in robots, f"tick {t}: a pose of robot {p[0]}, not a robot of the header")
        _need(p[0] not in seen, f"tick {t}: two poses of robot {p[0]}")
        seen.add(p[0])
    _need(isinstance(cmds, list), f"tick {t}: 'cmds' is not a list")
    for c in cmds:
        _need(isinstance(c, list) and len(c) == 8 and _is_int(c[0]) and _is_num(c[1]) and _is_num(c[2])
              and _is_int(c[3]) and _is_int(c[4]) and isinstance(c[5], bool) and _is_int(c[6]) and _is_int(c[7]),
              f"tick {t}: a command that is not [id, heading, speed, epoch, group, is_pilot, pilot, followed]: "
              f"{c!r:.80}")
        _need(c[0] in robots, f"tick {t}: a command of robot {c[0]}, not a robot of the header")
    _need(isinstance(ev, list) and all(isinstance(e, dict) and isinstance(e.get("kind"), str) for e in ev),
          f"tick {t}: 'ev' is not a list of events with a 'kind'")
    _need(isinstance(late, list) and all(_is_int(r) for r in late), f"tick {t}: 'late' is not a list of ids")
    bodies = rec.get("bodies", [])
    _need(isinstance(bodies, list), f"tick {t}: 'bodies' is not a list")
    for b in bodies:
        _need(isinstance(b, list) and len(b) == 4 and _is_int(b[0]) and all(_is_num(v) for v in b[1:]),
              f"tick {t}: a body that is not [id, x, y, heading]: {b!r:.80}")
        _need(b[0] in robots and b[0] not in seen, f"tick {t}: a body of robot {b[0]}, not a dropped robot of the header")
        seen.add(b[0])
    _need("wall_s" not in rec or _is_num(rec["wall_s"]), f"tick {t}: 'wall_s' is not a number")


def _check_end(rec: dict) -> None:
    _need(isinstance(rec.get("reason"), str), "the end record has no 'reason'")
    _need(_is_int(rec.get("t")), "the end record has no tick 't'")
    _need(_is_num(rec.get("s")), "the end record has no time 's'")


def _decode(body: bytes) -> dict:
    try:
        rec = msgpack.unpackb(body, raw=False, strict_map_key=False)
    except Exception as exc:  # ExtraData, FormatError, StackError, UnicodeDecodeError, ...
        raise _Bad(f"not msgpack ({type(exc).__name__}{': ' + str(exc)[:80] if str(exc) else ''})") from None
    _need(isinstance(rec, dict), f"not a record: a msgpack {type(rec).__name__}, not a map")
    _need(rec.get("k") in ("header", "tick", "end"), f"not a record: kind 'k' = {rec.get('k')!r:.40}")
    return rec


def end_crc32(end: dict) -> int:
    """The CRC-32 an end record carries in ``crc32``: over its msgpack body without that field."""
    return zlib.crc32(encode_record({k: v for k, v in end.items() if k != "crc32"}))


def scan_ticklog(path: Path) -> LogScan:
    """The intact prefix of the log at ``path`` and its first damage (module doc). Raises
    ``OSError`` (FileNotFoundError, IsADirectoryError, ...) only when the file cannot be read."""
    path = Path(path)
    data = path.read_bytes()
    scan = LogScan(path)

    # 1. framing and msgpack, up to the first frame that is not a record
    offsets: list[int] = []
    bodies: list[bytes] = []
    records: list[dict] = []
    framing: Optional[tuple[int, str]] = None  # (offset, what) of the first broken frame
    pos = 0
    while pos < len(data):
        left = len(data) - pos
        n = int.from_bytes(data[pos : pos + _LEN], "little") if left >= _LEN else 0
        try:
            _need(left >= _LEN, f"{left} trailing byte(s), not a whole frame")
            _need(n <= left - _LEN, f"a frame of {n} bytes with only {left - _LEN} left (truncated)")
            body = data[pos + _LEN : pos + _LEN + n]
            rec = _decode(body)
        except _Bad as bad:
            framing = (pos, str(bad))
            break
        offsets.append(pos)
        bodies.append(body)
        records.append(rec)
        pos += _LEN + n
    scan.frames = len(records)

    # 2. frame by frame: the CRC chain, the record, its place in the order
    header: Optional[dict] = None
    ticks: list[dict] = []
    end: Optional[dict] = None
    chained = False  # the log carries the CRC chain (log_format >= 2, or a 'pc' seen)
    damage: Optional[Damage] = None
    verified = -1  # the last frame a successor's 'pc' vouches for (chained logs)
    for i, rec in enumerate(records):
        last_t = ticks[-1]["t"] if ticks else None
        k = rec["k"]
        try:
            if i == 0:
                _need(k == "header", f"the first frame is a '{k}' record, not the header")
                _check_header(rec)
                header = rec
                fmt = rec.get("log_format", 1)
                chained = _is_int(fmt) and fmt >= LOG_FORMAT
                continue
        except _Bad as bad:
            damage = Damage(0, 0, str(bad))
            break
        try:
            _need(not chained or "pc" in rec, f"a '{k}' record without 'pc' in a log with the CRC chain")
        except _Bad as bad:
            damage = Damage(i, offsets[i], str(bad), last_t)
            break
        if "pc" in rec:
            chained = True
            if rec["pc"] != zlib.crc32(bodies[i - 1]):
                before = ticks[-2]["t"] if len(ticks) >= 2 else None
                damage = Damage(i - 1, offsets[i - 1], "the frame was altered: its CRC-32 is not the one the next "
                                "frame carries (or that frame's 'pc' was)", before)
                break
            verified = i - 1
        try:
            _need(end is None, f"a '{k}' record after the end record")
            _need(k != "header", "a second header")
            if k == "tick":
                _check_tick(rec, set(header["robots"]))  # type: ignore[index]
                want = 0 if last_t is None else last_t + 1
                t = rec["t"]
                _need(t == want, (f"tick {t} again (a duplicate frame)" if last_t is not None and t <= last_t
                                  else f"tick {t} where tick {want} was due (ticks {want}..{t - 1} missing)"))
                dt = float(header["dt_s"])  # type: ignore[index]
                _need(math.isclose(rec["s"], t * dt, rel_tol=1e-9, abs_tol=1e-9),
                      f"tick {t} at s = {rec['s']!r}, not t * dt_s = {t * dt!r}")
                ticks.append(rec)
            else:
                _check_end(rec)
                _need(last_t is not None, "an end record before any tick")
                _need(rec["t"] == last_t, f"the end record is at tick {rec['t']}, the last tick is {last_t}")
                if chained or "crc32" in rec:
                    _need(rec.get("crc32") == end_crc32(rec),
                          "the end record was altered: its CRC-32 does not match it")
                    verified = i
                end = rec
        except _Bad as bad:
            damage = Damage(i, offsets[i], str(bad), last_t)
            break

    # 3. what the frames do not say themselves
    last_t = ticks[-1]["t"] if ticks else None
    if damage is None and framing is not None:
        what = f"{len(data) - framing[0]} trailing byte(s) after the end record" if end is not None else framing[1]
        damage = Damage(len(records), framing[0], what, last_t)
    if damage is None and end is None:
        if header is None:
            damage = Damage(0, 0, "an empty file: no header")
        else:
            damage = Damage(len(records), len(data), "no end record: the log stops "
                            + (f"after tick {last_t}" if last_t is not None else "after the header")
                            + " (its writer died, or the file was cut)", last_t)
    if damage is None and isinstance(end.get("trajectory_sha256"), str):  # type: ignore[union-attr]
        traj = TrajectoryHash()
        for rec in ticks:
            traj.add_tick(rec["t"], rec["poses"])
        if traj.hexdigest() != end["trajectory_sha256"]:  # type: ignore[index]
            damage = Damage(len(records) - 1, offsets[-1], "the poses do not hash to the end record's "
                            "trajectory_sha256 (a tick was altered)", last_t)

    # 4. the intact prefix: the frames before the first damaged one (frame 0 the header, frame j + 1
    # tick j, the end record last); with the CRC chain, only frames a CRC vouches for
    if damage is not None:
        keep = min(damage.frame, verified + 1) if chained else damage.frame
        header = header if keep > 0 else None
        ticks = ticks[: max(keep - 1, 0)]
        end = end if end is not None and len(records) - 1 < keep else None
    scan.header, scan.ticks, scan.end, scan.damage = header, ticks, end, damage
    scan.integrity = chained and damage is None
    return scan
