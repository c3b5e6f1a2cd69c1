"""The replay model: tick-log records -> what a viewer shows at each tick.

This is the one place that derives display state from ``ticks.log`` (``wire/ticklog.py``), so the
page, ``shoal plot anim`` and ``shoal export`` agree on it:

- ``RunInfo.from_header(header)``: the static world (size, obstacles as rectangles in metres per
  phase, targets with their phase and delay, robot ids, dt) and the radii a viewer draws
  (communication, sensing, capture), read defensively from the header whatever its layout
  (``physics`` today, ``params.sensing`` in older logs, anywhere else: ``find_param``), ``None``
  when absent.
- ``ReplayState.feed(tick_record) -> Frame``: the state at tick ``t``: the poses exactly as logged,
  each live robot's group and whether it is a pilot (its latest command; -1 / False before any),
  the current epoch and phase, every target's state (hidden: its phase has not begun or its delay
  has not passed; pending; captured, by whom, at which tick), the tick's events (plus one derived
  ``epoch`` event the first tick an epoch number appears in the commands), and the last pose of
  every robot that is not alive ("ghosts").
- ``load_run(run_dir) -> Replay``: a whole run; a bad run directory raises ``RunDirError`` (a
  ``ValueError``: the CLI prints ``shoal: error: ...`` and exits 2).

Positions are metres, x right, y up; obstacle cell (i, j) covers [i-0.5, i+0.5] x [j-0.5, j+0.5]
(simworld tests ``obstacles[round(x), round(y)]``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, Optional, Sequence

#: group colours (group g uses ``GROUP_COLOURS[g % len]``; no group: ``NO_GROUP_COLOUR``); target
#: ``i`` uses colour ``i`` too, since a group is named by the target it forages
GROUP_COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf", "#8c564b",
                 "#e377c2", "#bcbd22", "#7f7f7f")
NO_GROUP_COLOUR = "#9aa0a6"
PILOT_COLOUR = "#f5c400"

HIDDEN, PENDING, CAPTURED = 0, 1, 2
TARGET_STATES = ("hidden", "pending", "captured")

#: event kinds a viewer marks on its timeline (others are kept, not marked)
TIMELINE_KINDS = ("capture", "phase", "epoch", "fault", "fault_end", "death", "revive",
                  "obstacle_collision", "robot_collision")


class RunDirError(ValueError):
    """A run directory (or its tick log) that cannot be replayed; the message says why."""


def group_colour(group: int) -> str:
    return NO_GROUP_COLOUR if group is None or group < 0 else GROUP_COLOURS[group % len(GROUP_COLOURS)]


def find_param(params: Any, name: str, prefer: Sequence[str] = ()) -> Optional[float]:
    """The number stored under key ``name`` anywhere in a nested mapping, or None.

    ``prefer`` lists section names tried first (``("physics",)``), then the mapping itself, then
    every nested mapping depth-first, so a layout that moves ``comm_radius_m`` (from
    ``params.sensing`` to ``physics``, or anywhere else) keeps working; a non-numeric or
    non-finite value counts as absent.
    """
    if not isinstance(params, Mapping):
        return None
    for sec in prefer:
        v = params.get(sec)
        if isinstance(v, Mapping) and _number(v.get(name)) is not None:
            return _number(v.get(name))
    if _number(params.get(name)) is not None:
        return _number(params.get(name))
    for v in params.values():
        found = find_param(v, name)
        if found is not None:
            return found
    return None


def _number(v: Any) -> Optional[float]:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        return None
    return float(v)


@dataclass(frozen=True)
class Target:
    id: int
    x: float
    y: float
    phase: int
    delay_s: float


@dataclass(frozen=True)
class Obstacle:
    """One scenario obstacle: its phase, kind (``rect``/``disc``) and the cells it covers as
    rectangles ``(x0, y0, x1, y1)`` in metres (cell edges, clipped to the world)."""

    phase: int
    kind: str
    rects: tuple[tuple[float, float, float, float], ...]


@dataclass(frozen=True)
class RunInfo:
    scenario: str
    seed: Any
    method: Optional[str]
    runtime: Optional[str]
    clock: Optional[str]
    robots: tuple[int, ...]
    dt_s: float
    width_m: float
    height_m: float
    max_time_s: Optional[float]
    targets: tuple[Target, ...]
    obstacles: tuple[Obstacle, ...]
    comm_radius_m: Optional[float]
    sensing_radius_m: Optional[float]
    capture_radius_m: Optional[float]

    @property
    def phases(self) -> int:
        return 1 + max([t.phase for t in self.targets] + [o.phase for o in self.obstacles] + [0])

    @classmethod
    def from_header(cls, header: Any) -> "RunInfo":
        """Raises ``RunDirError`` naming the field when the header is not a usable one."""
        if not isinstance(header, Mapping) or header.get("k") != "header":
            raise RunDirError("the tick log does not start with a header record")
        try:
            w, h = (float(v) for v in header["world"])
            robots = tuple(sorted(int(r) for r in header.get("robots", ())))
            dt = float(header.get("dt_s", 0.1))
            targets = tuple(Target(int(t[0]), float(t[1]), float(t[2]), int(t[3]) if len(t) > 3 else 0,
                                   float(t[4]) if len(t) > 4 else 0.0) for t in header.get("targets", ()))
            obstacles = tuple(_obstacle(o, int(w), int(h)) for o in header.get("obstacles", ()))
        except (KeyError, TypeError, ValueError, IndexError) as e:
            raise RunDirError(f"malformed tick-log header ({type(e).__name__}: {e})") from None
        if not (w > 0 and h > 0 and dt > 0):
            raise RunDirError(f"malformed tick-log header: world {w} x {h} m, dt {dt} s")
        # the radii, wherever the header keeps them: ``physics`` (today), ``params.sensing`` (older logs)
        def radius(name: str) -> Optional[float]:
            return find_param(header, name, ("physics",))

        return cls(
            scenario=str(header.get("scenario", "?")), seed=header.get("seed"),
            method=header.get("method"), runtime=header.get("runtime"), clock=header.get("clock"),
            robots=robots, dt_s=dt, width_m=w, height_m=h, max_time_s=_number(header.get("max_time_s")),
            targets=targets, obstacles=obstacles,
            comm_radius_m=radius("comm_radius_m"), sensing_radius_m=radius("sensing_radius_m"),
            capture_radius_m=radius("capture_radius_m"))

    def to_json(self) -> dict:
        """The page's ``info`` object (plain JSON types)."""
        return {
            "scenario": self.scenario, "seed": self.seed, "method": self.method, "runtime": self.runtime,
            "clock": self.clock, "robots": list(self.robots), "dt_s": self.dt_s,
            "world": [self.width_m, self.height_m], "max_time_s": self.max_time_s,
            "targets": [[t.id, t.x, t.y, t.phase, t.delay_s] for t in self.targets],
            "obstacles": [{"phase": o.phase, "kind": o.kind, "rects": [list(r) for r in o.rects]}
                          for o in self.obstacles],
            "comm_radius_m": self.comm_radius_m, "sensing_radius_m": self.sensing_radius_m,
            "capture_radius_m": self.capture_radius_m, "phases": self.phases,
            "colours": {"groups": list(GROUP_COLOURS), "none": NO_GROUP_COLOUR, "pilot": PILOT_COLOUR},
            "timeline_kinds": list(TIMELINE_KINDS),
        }


def _obstacle(o: Sequence, w: int, h: int) -> Obstacle:
    phase, kind, *vals = o
    if kind == "rect":
        x0, y0, x1, y1 = (int(v) for v in vals)
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w - 1), min(y1, h - 1)
        rects = ((x0 - 0.5, y0 - 0.5, x1 + 0.5, y1 + 0.5),) if x0 <= x1 and y0 <= y1 else ()
    elif kind == "disc":  # eq. 3: the cells whose centre has ((x-xo)^2 + (y-yo)^2) / lambda <= 1
        xo, yo, lam = (float(v) for v in vals)
        reach = math.sqrt(max(lam, 0.0))
        out = []
        for i in range(max(0, math.floor(xo - reach)), min(w - 1, math.ceil(xo + reach)) + 1):
            ys = [j for j in range(max(0, math.floor(yo - reach)), min(h - 1, math.ceil(yo + reach)) + 1)
                  if ((i - xo) ** 2 + (j - yo) ** 2) / lam <= 1.0] if lam > 0 else []
            if ys:  # a disc's cells in one column are contiguous
                out.append((i - 0.5, ys[0] - 0.5, i + 0.5, ys[-1] + 0.5))
        rects = tuple(out)
    else:
        raise ValueError(f"unknown obstacle kind {kind!r}")
    return Obstacle(int(phase), str(kind), rects)


@dataclass
class Frame:
    """The display state at one tick (see the module doc); ``poses`` are the logged ones."""

    t: int
    s: float
    poses: list[list]  # [[id, x, y, heading]] as logged, sorted by id
    groups: list[int]  # parallel to poses
    pilots: list[int]  # ids of the live robots whose latest command says pilot
    epoch: int
    phase: int
    targets: list[list]  # [[id, state, by_robot, at_tick]], state HIDDEN | PENDING | CAPTURED
    events: list[dict]
    ghosts: list[list]  # [[id, x, y, heading]] last pose of each robot not alive
    late: int = 0

    def to_json(self) -> dict:
        """Compact page form: ``t s p g pl ep ph tg ev gh late``."""
        return {"t": self.t, "s": self.s, "p": self.poses, "g": self.groups, "pl": self.pilots,
                "ep": self.epoch, "ph": self.phase, "tg": self.targets, "ev": self.events,
                "gh": self.ghosts, "late": self.late}


class ReplayState:
    """Steps through a run's tick records in order; ``feed`` returns each tick's ``Frame``."""

    def __init__(self, info: RunInfo):
        self.info = info
        self.phase = 0
        self.phase_start_s: dict[int, float] = {0: 0.0}
        self.captured: dict[int, tuple[int, int]] = {}  # target -> (robot, tick)
        self.claims: dict[int, tuple[int, int, bool]] = {}  # robot -> (epoch, group, is_pilot)
        self.last_pose: dict[int, list] = {}
        self.epochs_seen: set[int] = set()
        self.last_tick: Optional[int] = None

    def feed(self, rec: Mapping[str, Any]) -> Frame:
        t, s = int(rec["t"]), float(rec["s"])
        events = [dict(e) for e in rec.get("ev") or () if isinstance(e, Mapping)]
        for e in events:
            e.pop("wall_s", None)
            e.pop("injected_monotonic", None)
            kind = e.get("kind")
            if kind == "capture" and "target" in e:
                self.captured.setdefault(int(e["target"]), (int(e.get("robot", -1)), int(e.get("t", t))))
            elif kind == "phase" and "phase" in e:
                self.phase = int(e["phase"])
                self.phase_start_s.setdefault(self.phase, float(e.get("s", s)))
            elif kind == "epoch" and isinstance(e.get("epoch"), int):
                self.epochs_seen.add(e["epoch"])
        for c in rec.get("cmds") or ():
            rid, epoch, group, is_pilot = int(c[0]), int(c[3]), int(c[4]), bool(c[5])
            self.claims[rid] = (epoch, group, is_pilot)
            if epoch >= 0 and epoch not in self.epochs_seen:
                self.epochs_seen.add(epoch)
                events.append({"kind": "epoch", "t": t, "s": s, "epoch": epoch, "robot": rid})
        poses = [[int(p[0]), _finite(p[1]), _finite(p[2]), _finite(p[3])] for p in rec.get("poses") or ()]
        live = set()
        groups, pilots, epoch = [], [], -1
        for p in poses:
            rid = p[0]
            live.add(rid)
            self.last_pose[rid] = p
            e, g, pilot = self.claims.get(rid, (-1, -1, False))
            groups.append(g)
            epoch = max(epoch, e)
            if pilot:
                pilots.append(rid)
        targets = []
        for tg in self.info.targets:
            if tg.id in self.captured:
                by, at = self.captured[tg.id]
                targets.append([tg.id, CAPTURED, by, at])
                continue
            start = self.phase_start_s.get(tg.phase)
            shown = tg.phase <= self.phase and start is not None and s >= start + tg.delay_s - 1e-9
            targets.append([tg.id, PENDING if shown else HIDDEN, -1, -1])
        ghosts = [self.last_pose[r] for r in sorted(self.last_pose) if r not in live]
        self.last_tick = t
        return Frame(t, s, poses, groups, pilots, epoch, self.phase, targets, events, ghosts,
                     len(rec.get("late") or ()))


def _finite(v: Any) -> Optional[float]:
    """A logged coordinate as is when finite (exact), else None (JSON has no NaN)."""
    if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
        return v
    return None


@dataclass
class Replay:
    """A whole run: its info, one frame per tick record (in log order) and its end record."""

    info: RunInfo
    frames: list[Frame] = field(default_factory=list)
    end: Optional[dict] = None

    @property
    def ticks(self) -> list[int]:
        return [f.t for f in self.frames]


def end_summary(rec: Mapping[str, Any]) -> dict:
    """The part of an ``end`` record a viewer shows."""
    return {k: rec[k] for k in ("reason", "t", "s", "trajectory_sha256") if k in rec}


def replay_records(records: Iterable[Mapping[str, Any]]) -> Replay:
    """Build a ``Replay`` from records in log order (header first). Duplicate or out-of-order tick
    records (a tick number at or below the last one) are dropped."""
    it: Iterator = iter(records)
    first = next(it, None)
    if first is None:
        raise RunDirError("the tick log is empty")
    info = RunInfo.from_header(first)
    state = ReplayState(info)
    replay = Replay(info)
    for rec in it:
        if not isinstance(rec, Mapping):
            continue
        k = rec.get("k")
        if k == "tick" and (state.last_tick is None or int(rec["t"]) > state.last_tick):
            replay.frames.append(state.feed(rec))
        elif k == "end":
            replay.end = end_summary(rec)
    return replay


def ticklog_path(run_dir: Path | str) -> Path:
    """``RUN_DIR/ticks.log``; ``RunDirError`` if the directory or the file is missing."""
    run_dir = Path(run_dir)
    if not run_dir.exists():
        raise RunDirError(f"no run directory {run_dir}")
    if not run_dir.is_dir():
        raise RunDirError(f"{run_dir} is not a run directory")
    path = run_dir / "ticks.log"
    if not path.is_file():
        raise RunDirError(f"{run_dir} has no ticks.log (not a run directory?)")
    return path


def load_run(run_dir: Path | str) -> Replay:
    """The replay of ``RUN_DIR/ticks.log``; ``RunDirError`` for a missing, empty or malformed
    log or one with no tick."""
    from wire.ticklog import read_ticklog

    path = ticklog_path(run_dir)
    try:
        replay = replay_records(read_ticklog(path))
    except RunDirError as e:
        raise RunDirError(f"{path}: {e}") from None
    except Exception as e:  # undecodable msgpack, a record of the wrong shape
        raise RunDirError(f"{path}: unreadable tick log ({type(e).__name__}: {e})") from None
    if not replay.frames:
        raise RunDirError(f"{path} has no tick record yet")
    return replay
