"""Every zenoh key Shoal uses is built here, and only here.

Key space (one run = one subtree; the protocol version is in the root)::

    shoal/v1/<run>/pose/<cx>/<cy>/<robot>   Beacon    robot -> neighbours, simworld, recorder
    shoal/v1/<run>/sense/<robot>            Sense     simworld -> robot
    shoal/v1/<run>/cmd/<robot>              Cmd       robot -> simworld
    shoal/v1/<run>/alive/<robot>            liveliness token of a robot process
    shoal/v1/<run>/alive/simworld           liveliness token of the simworld process
    shoal/v1/<run>/alive/coordinator        liveliness token of the coordinator (simworld ends the
                                            run when it is lost)
    shoal/v1/<run>/ctl                      Control   coordinator -> everyone
    shoal/v1/<run>/report/<robot>           Report    robot -> coordinator
    shoal/v1/<run>/tick                     TickEvent simworld -> coordinator / recorder
    shoal/v1/<run>/config/<robot>           RobotConfig, the coordinator's queryable -> robot
    shoal/v1/<run>/signal/<robot>           Signal    coordinator -> the agents launcher on the
                                            robot's host (a kill or pause fault on a remote robot)

``<run>`` matches ``[A-Za-z0-9_-]+``; ``<robot>`` is a non-negative decimal integer written
canonically (no sign, no leading zeros), so one robot has exactly one spelling; ``<cx>``,
``<cy>`` are (possibly negative) canonical decimal integers.

Spatial cells
-------------
A robot publishes its beacon on the key of the cell it is in and subscribes to every cell that
intersects the disc of radius ``R + margin`` around itself (``CellGrid.cells_covering``), so
the router, not the robot, drops the far swarm. The cell size is a fraction of the comm radius
R rather than R itself, because a 3x3 block of R-sized cells covers 9 R^2 against the pi R^2
the robot can hear (about 2.9x the useful traffic).

For a disc of radius r = R + m and cells of side c, the expected area of the cells that
intersect the disc (uniformly random disc centre) is the area of the Minkowski sum of the disc
and a c-square::

    A(r, c) = pi r^2 + 4 r c + c^2

so with uniformly spread robots, poses received / robots truly within R is::

    ratio = (pi (R+m)^2 + 4 (R+m) c + c^2) / (pi R^2)          (``expected_fanout_ratio``)

==========  =======  ==============  =====================================
c           m        expected ratio  cell subscriptions per robot (A/c^2)
==========  =======  ==============  =====================================
R (3x3)     0        2.86            9   (the design sketch's layout)
R/4         0        1.34            67
R/4         0.05 R   1.46            73
R/5         0        1.27            100
R/5         0.05 R   1.38            109
R/5         0.1 R    1.50            118
R/8         0.1 R    1.39            280
==========  =======  ==============  =====================================

Our choice: ``CellGrid.for_comm_radius(R)`` gives c = R/5, so the ratio stays <= 1.38 for a
margin up to 0.05 R and reaches 1.5 only at 0.1 R, at ~100-110 subscriptions per robot
(declare 74 us each; one cell crossing changes ~10 of them). R/4 (~70 subscriptions) leaves
only ~0.03 R of margin budget. Monte Carlo (50 robots uniform on 200 m x 200 m, R in 5..30 m,
40 layouts each, world edges included) agreed with the formula to within its noise: R/4, m=0:
1.31-1.42; R/5, m=0.05 R: 1.35-1.44; R/8, m=0.1 R: 1.35-1.49 (``tests/test_keys.py`` checks
R/5 with m = 0.05 R).

Margin budget: a robot subscribes to the disc of R + 4 V_max dt (``agent.node``: both robots
may move V_max dt per tick, with two ticks of slack), 0.56 m at the paper's V_max = 1.4 m/s and
dt = 0.1 s: 0.056 R at R = 10 m, 0.022 R at the scale bench's R = 25 m.
"""

from __future__ import annotations

import bisect
import functools
import math
import re
from dataclasses import dataclass
from typing import Iterable

PROTOCOL_VERSION = "v1"
ROOT = "shoal"

_RUN_RE = re.compile(r"[A-Za-z0-9_-]+\Z")
_UINT_RE = re.compile(r"(0|[1-9][0-9]*)\Z")
_INT_RE = re.compile(r"(0|-?[1-9][0-9]*)\Z")

#: channel names (the chunk after ``shoal/v1/<run>/``)
POSE, SENSE, CMD, ALIVE, CTL, REPORT, TICK, LOG, CONFIG, SIGNAL = (
    "pose", "sense", "cmd", "alive", "ctl", "report", "tick", "log", "config", "signal")
SIMWORLD = "simworld"
COORDINATOR = "coordinator"


class MalformedKey(ValueError):
    """A key that is not a well-formed Shoal key (raised by the parsers in this module)."""


def check_run_id(run_id: str) -> str:
    if not isinstance(run_id, str) or not _RUN_RE.match(run_id):
        raise ValueError(f"run id must match [A-Za-z0-9_-]+, got {run_id!r}")
    return run_id


def _check_robot(robot_id: int) -> int:
    if type(robot_id) is not int or robot_id < 0:
        raise ValueError(f"robot id must be a non-negative int, got {robot_id!r}")
    return robot_id


def _check_cell(c: int) -> int:
    if type(c) is not int:
        raise ValueError(f"cell index must be an int, got {c!r}")
    return c


@dataclass(frozen=True)
class Keys:
    """Key builder for one run: ``Keys("run42").cmd(3) == "shoal/v1/run42/cmd/3"``."""

    run_id: str

    def __post_init__(self) -> None:
        check_run_id(self.run_id)

    @property
    def root(self) -> str:
        return f"{ROOT}/{PROTOCOL_VERSION}/{self.run_id}"

    # -- concrete keys -------------------------------------------------------------------
    def pose(self, cx: int, cy: int, robot_id: int) -> str:
        return f"{self.root}/{POSE}/{_check_cell(cx)}/{_check_cell(cy)}/{_check_robot(robot_id)}"

    def sense(self, robot_id: int) -> str:
        return f"{self.root}/{SENSE}/{_check_robot(robot_id)}"

    def cmd(self, robot_id: int) -> str:
        return f"{self.root}/{CMD}/{_check_robot(robot_id)}"

    def alive(self, robot_id: int) -> str:
        return f"{self.root}/{ALIVE}/{_check_robot(robot_id)}"

    def alive_simworld(self) -> str:
        return f"{self.root}/{ALIVE}/{SIMWORLD}"

    def alive_coordinator(self) -> str:
        """The coordinator's liveliness token: simworld watches it and ends the run (end reason
        ``coordinator_lost``) when the coordinator is gone."""
        return f"{self.root}/{ALIVE}/{COORDINATOR}"

    def ctl(self) -> str:
        return f"{self.root}/{CTL}"

    def report(self, robot_id: int) -> str:
        return f"{self.root}/{REPORT}/{_check_robot(robot_id)}"

    def tick(self) -> str:
        return f"{self.root}/{TICK}"

    def config(self, robot_id: int) -> str:
        """A robot's ``RobotConfig``, served by the coordinator on a queryable (``agent.config``)."""
        return f"{self.root}/{CONFIG}/{_check_robot(robot_id)}"

    def config_all(self) -> str:
        return f"{self.root}/{CONFIG}/*"

    def signal(self, robot_id: int) -> str:
        """A process fault (``wire.messages.Signal``) for a robot on another host: the agents
        launcher there (``coordinator.runtime.agents``) carries it out."""
        return f"{self.root}/{SIGNAL}/{_check_robot(robot_id)}"

    def signal_all(self) -> str:
        return f"{self.root}/{SIGNAL}/*"

    def log(self) -> str:
        """The tick-log stream: simworld publishes every tick-log record (the msgpack body of a
        ``ticks.log`` frame) here as it writes it, for live viewers and recorders."""
        return f"{self.root}/{LOG}"

    # -- wildcard expressions ------------------------------------------------------------
    def pose_all(self) -> str:
        """Every pose of the run. For simworld and the recorder only, never for a robot."""
        return f"{self.root}/{POSE}/**"

    def pose_of(self, robot_id: int) -> str:
        """Every pose key of one robot, in any cell (what only that robot may publish)."""
        return f"{self.root}/{POSE}/*/*/{_check_robot(robot_id)}"

    def pose_cells(self) -> str:
        """Every cell subscription (``cell_subscription``) a robot may declare."""
        return f"{self.root}/{POSE}/*/*/*"

    def cell_subscription(self, cx: int, cy: int) -> str:
        """Every robot's pose in cell (cx, cy)."""
        return f"{self.root}/{POSE}/{_check_cell(cx)}/{_check_cell(cy)}/*"

    def cmd_all(self) -> str:
        return f"{self.root}/{CMD}/*"

    def sense_all(self) -> str:
        return f"{self.root}/{SENSE}/*"

    def report_all(self) -> str:
        return f"{self.root}/{REPORT}/*"

    def alive_all(self) -> str:
        """All liveliness tokens of the run (robots, simworld and the coordinator)."""
        return f"{self.root}/{ALIVE}/*"

    def run_all(self) -> str:
        return f"{self.root}/**"

    # -- parsing -------------------------------------------------------------------------
    def channel_of(self, key: str) -> str:
        """The channel name (``"pose"``, ``"cmd"``, ...) of a well-formed key of this run."""
        return parse_key(key, self.run_id)[0]

    def parse_pose_key(self, key: str) -> tuple[int, int, int]:
        ch = parse_key(key, self.run_id)
        if ch[0] != POSE:
            raise MalformedKey(f"not a pose key: {key!r}")
        return ch[1], ch[2], ch[3]

    def robot_of(self, key: str) -> int:
        """The robot id a key is about (pose, sense, cmd, alive, report keys)."""
        ch = parse_key(key, self.run_id)
        rid = ch[-1] if ch[0] in (POSE, SENSE, CMD, REPORT, ALIVE) else None
        if not isinstance(rid, int):
            raise MalformedKey(f"key {key!r} names no robot")
        return rid


def parse_key(key: str, run_id: str | None = None) -> tuple:
    """Parse any Shoal key into ``(channel, *fields)``.

    Returns ``("pose", cx, cy, robot)``, ``("sense", robot)``, ``("cmd", robot)``,
    ``("alive", robot)``, ``("alive", "simworld")`` or ``("alive", "coordinator")``,
    ``("report", robot)``, ``("config", robot)``, ``("signal", robot)``, ``("ctl",)``,
    ``("tick",)``. Raises :class:`MalformedKey` with a readable message otherwise. When
    ``run_id`` is given, the key must belong to that run.
    """
    if not isinstance(key, str) or (run_id is not None and not isinstance(run_id, str)):
        raise MalformedKey(f"key must be a str, got {type(key).__name__}")
    return _parse_key(key, run_id)


# Distinct keys whose parse is kept: the keys in use now (a sender's pose key changes only with its
# cell; sense, cmd and report keys are fixed), ~3 N in one in-process run. A robot process sees a
# new pose key for every cell a neighbour enters: 8192 entries (~300 B each, 2.4 MB) filled over
# a whole soak; 1024 hold 0.3 MB.
PARSE_CACHE_ENTRIES = 1024


@functools.lru_cache(maxsize=PARSE_CACHE_ENTRIES)
def _parse_key(key: str, run_id: str | None) -> tuple:
    parts = key.split("/")
    if len(parts) < 4 or parts[0] != ROOT or parts[1] != PROTOCOL_VERSION:
        raise MalformedKey(f"key {key!r} is not under {ROOT}/{PROTOCOL_VERSION}/<run>/")
    if not _RUN_RE.match(parts[2]):
        raise MalformedKey(f"key {key!r} has a malformed run id {parts[2]!r}")
    if run_id is not None and parts[2] != run_id:
        raise MalformedKey(f"key {key!r} belongs to run {parts[2]!r}, not {run_id!r}")
    ch, rest = parts[3], parts[4:]

    def robot(s: str) -> int:
        if not _UINT_RE.match(s):
            raise MalformedKey(f"key {key!r}: robot id {s!r} is not a canonical non-negative integer")
        return int(s)

    def cell(s: str) -> int:
        if not _INT_RE.match(s):
            raise MalformedKey(f"key {key!r}: cell index {s!r} is not a canonical integer")
        return int(s)

    if ch == POSE and len(rest) == 3:
        return (POSE, cell(rest[0]), cell(rest[1]), robot(rest[2]))
    if ch in (SENSE, CMD, REPORT, CONFIG, SIGNAL) and len(rest) == 1:
        return (ch, robot(rest[0]))
    if ch == ALIVE and len(rest) == 1:
        return (ALIVE, rest[0]) if rest[0] in (SIMWORLD, COORDINATOR) else (ALIVE, robot(rest[0]))
    if ch in (CTL, TICK, LOG) and not rest:
        return (ch,)
    raise MalformedKey(f"key {key!r} is not a known Shoal key")


def parse_pose_key(key: str) -> tuple[int, int, int]:
    """``shoal/v1/<run>/pose/<cx>/<cy>/<robot>`` -> ``(cx, cy, robot)``; MalformedKey otherwise."""
    ch = parse_key(key)
    if ch[0] != POSE:
        raise MalformedKey(f"not a pose key: {key!r}")
    return ch[1], ch[2], ch[3]


def robot_of(key: str) -> int:
    """The robot id in a pose/sense/cmd/alive/report key; MalformedKey otherwise."""
    ch = parse_key(key)
    if ch[0] in (POSE, SENSE, CMD, REPORT, ALIVE) and isinstance(ch[-1], int):
        return ch[-1]
    raise MalformedKey(f"key {key!r} names no robot")


def channel_of(key: str) -> str:
    return parse_key(key)[0]


def run_of(key: str) -> str:
    parse_key(key)
    return key.split("/")[2]


# ---------------------------------------------------------------------------------------
# spatial cells


def expected_fanout_ratio(radius_m: float, margin_m: float, cell_size_m: float) -> float:
    """Expected (poses received) / (robots truly within ``radius_m``) for uniform robots.

    ``(pi r^2 + 4 r c + c^2) / (pi R^2)`` with r = R + margin, c = cell size (see module doc).
    """
    r, c = radius_m + margin_m, cell_size_m
    return (math.pi * r * r + 4.0 * r * c + c * c) / (math.pi * radius_m * radius_m)


@dataclass(frozen=True)
class CellGrid:
    """Square cells of side ``cell_size_m``; cell (cx, cy) is [cx c, (cx+1) c) x [cy c, (cy+1) c)."""

    cell_size_m: float

    def __post_init__(self) -> None:
        c = self.cell_size_m
        if isinstance(c, bool) or not isinstance(c, (int, float)) or not math.isfinite(c) or c <= 0:
            raise ValueError(f"cell_size_m must be a finite positive number, got {c!r}")

    @classmethod
    def for_comm_radius(cls, radius_m: float, divisions: int = 5) -> "CellGrid":
        """Cells of side R/divisions (default R/5: fan-out ratio 1.27 with no margin, see module doc)."""
        if not (radius_m > 0 and math.isfinite(radius_m)) or divisions < 1:
            raise ValueError(f"need radius_m > 0 and divisions >= 1, got {radius_m!r}, {divisions!r}")
        return cls(radius_m / divisions)

    def cell_of(self, x_m: float, y_m: float) -> tuple[int, int]:
        if not (math.isfinite(x_m) and math.isfinite(y_m)):
            raise ValueError(f"position must be finite, got ({x_m!r}, {y_m!r})")
        c = self.cell_size_m
        return math.floor(x_m / c), math.floor(y_m / c)

    def cells_covering(self, x_m: float, y_m: float, radius_m: float) -> list[tuple[int, int]]:
        """Every cell that intersects the closed disc of ``radius_m`` around (x_m, y_m).

        Sorted by (cx, cy). Conservative at the boundary: a cell at distance within a few ulps
        of ``radius_m`` may be included, never a cell that holds a point of the disc left out.
        """
        return self.cells_of(self.columns_covering(x_m, y_m, radius_m))

    @staticmethod
    def cells_of(columns: Iterable[tuple[int, int, int]]) -> list[tuple[int, int]]:
        """The cells of ``columns_covering``'s runs, by (cx, cy)."""
        return [(i, j) for i, lo, hi in columns for j in range(lo, hi + 1)]

    def columns_covering(self, x_m: float, y_m: float, radius_m: float) -> tuple[tuple[int, int, int], ...]:
        """``cells_covering`` as runs: ``(cx, cy_lo, cy_hi)`` per column that holds a covered cell
        (rows ``cy_lo..cy_hi``), by cx; the very cells ``cells_covering`` lists, by the same float
        test, made once per row and once per column rather than once per cell (two bisections a
        column): cheap enough to look every tick, and the runs compare in a few steps."""
        if not (math.isfinite(x_m) and math.isfinite(y_m) and math.isfinite(radius_m)) or radius_m < 0:
            raise ValueError(f"need a finite position and radius >= 0, got ({x_m!r}, {y_m!r}, {radius_m!r})")
        c = self.cell_size_m
        # Slightly inflated radius so rounding in cell_of never puts a covered point in an
        # omitted cell.
        r = radius_m * (1 + 1e-12) + 1e-9 * c
        r2 = r * r
        cx0, cx1 = math.floor((x_m - r) / c), math.floor((x_m + r) / c)
        cy0, cy1 = math.floor((y_m - r) / c), math.floor((y_m + r) / c)

        # dy^2 of every row: it falls to 0 at the rows level with y_m and rises after, so the rows
        # a column covers (dy^2 <= r^2 - dx^2) are one run, its ends found by bisection
        dy2 = []
        for j in range(cy0, cy1 + 1):
            lo_y, hi_y = j * c, (j + 1) * c
            dy = lo_y - y_m if y_m < lo_y else (y_m - hi_y if y_m > hi_y else 0.0)
            dy2.append(dy * dy)
        v = dy2.index(min(dy2))  # the valley's first row
        falling = [-d for d in dy2[:v + 1]]  # ascending
        rising = dy2[v:]
        out: list[tuple[int, int, int]] = []
        for i in range(cx0, cx1 + 1):
            lo, hi = i * c, (i + 1) * c
            dx = lo - x_m if x_m < lo else (x_m - hi if x_m > hi else 0.0)
            rem = r2 - dx * dx
            if rem < 0 or dy2[v] > rem:
                continue
            out.append((i, cy0 + bisect.bisect_left(falling, -rem), cy0 + v + bisect.bisect_right(rising, rem) - 1))
        return tuple(out)
