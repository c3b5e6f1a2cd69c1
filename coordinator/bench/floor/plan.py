"""Who stands where in a floor run, what each robot subscribes to and waits for, and what it sends.

A floor run of N robots (``shoal bench floor``) places them where ``shoal bench scale`` starts N
robots (``coordinator.bench.scale.scenario.scale_scenario``, seed 11) and keeps them there. For
robot i at (x, y), exactly as a Shoal robot standing there (``agent.node.RobotNode``):

- its beacon key ``Keys.pose(cx, cy, i)``, (cx, cy) its cell of the grid
  ``CellGrid.for_comm_radius(R, divisions)`` (cells of side R / divisions; Shoal's is 5);
- its cell subscriptions, ``Keys.cell_subscription`` of every cell that intersects its hearing
  disc of radius R + 4 V_max dt (``CellGrid.cells_covering``), ``remote_only`` as Shoal's;
- whom it waits for each tick: the robots within R (``simworld.radio.neighbour_table``, the
  ground truth that fills a real ``Sense.in_range``);
- ``deliveries``: the other robots whose beacon key lies in one of its cells, i.e. the beacons
  the router delivers to it every tick (those beyond R are delivered and dropped, as in Shoal).

Payload sizes (bytes) are those of a real run, measured on the in-memory bus (a tap on its
publish) over the steady 70 % of a 5 s in-process run of ``scale_scenario(N)`` with the
processes' monotonic beacon stamp switched on, means: Sense 131 / 134 / 138 / 151, beacon
107 / 110 / 102 / 104, Cmd 32 / 30 / 28 / 30 at N = 25 / 50 / 100 / 200 (16 Dec 2026). The
constants below round them up.
"""

from __future__ import annotations

import json
import struct
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from wire.keys import CellGrid, Keys

SENSE_BYTES = 140
BEACON_BYTES = 110
CMD_BYTES = 30
SEED = 11  # scale_scenario's default: the same placements as shoal bench scale
SHOAL_DIVISIONS = 5  # CellGrid.for_comm_radius's default (wire/keys.py)

# every floor payload starts with its tick (uint32) and a flag byte, then zeros up to its size
MARK, STOP = 1, 2  # on a Sense: the measured window starts at this tick / the run ends (no tick)
_HEAD = struct.Struct("<IB")


def payload(tick: int, size_bytes: int, flag: int = 0) -> bytes:
    """A payload of ``size_bytes`` (at least the 5-byte head) carrying ``tick`` and ``flag``."""
    head = _HEAD.pack(tick, flag)
    return head + bytes(max(size_bytes - len(head), 0))


def tick_of(data: bytes) -> tuple[int, int]:
    """(tick, flag) of a floor payload."""
    return _HEAD.unpack_from(data)


@dataclass(frozen=True)
class RobotPlan:
    """One floor robot: where it stands and what it publishes, subscribes to and waits for."""

    robot: int
    x_m: float
    y_m: float
    pose_key: str
    sense_key: str
    cmd_key: str
    ctl_key: str
    alive_key: str
    cell_exprs: tuple[str, ...]
    hears: tuple[int, ...]  # robots within R: the beacons this robot waits for each tick
    deliveries: int  # beacons the router delivers to it per tick (robots in its cells, itself excluded)
    sense_bytes: int
    beacon_bytes: int
    cmd_bytes: int

    def write(self, path: Path) -> Path:
        path.write_text(json.dumps(asdict(self)))
        return path

    @classmethod
    def read(cls, path: Path) -> "RobotPlan":
        d = json.loads(Path(path).read_text())
        return cls(**{**d, "cell_exprs": tuple(d["cell_exprs"]), "hears": tuple(d["hears"])})


@dataclass(frozen=True)
class FloorPlan:
    run_id: str
    divisions: int
    comm_radius_m: float
    hear_radius_m: float
    robots: tuple[RobotPlan, ...]

    @property
    def keys(self) -> Keys:
        return Keys(self.run_id)

    def per_robot(self, field: str) -> float:
        """The mean over robots of ``len(field)`` (a tuple) or of ``field`` (a number)."""
        vals = [getattr(r, field) for r in self.robots]
        return sum(len(v) if isinstance(v, tuple) else v for v in vals) / len(vals)


def floor_plan(n: int, divisions: int = SHOAL_DIVISIONS, beacon_bytes: int = BEACON_BYTES) -> FloorPlan:
    """The plan of the N robots of ``scale_scenario(N)`` on the grid of R / ``divisions`` (module doc)."""
    from coordinator.bench.scale.scenario import scale_scenario

    scenario = scale_scenario(n, 1.0, SEED)
    physics = scenario.physics()
    radius = physics.comm_radius_m
    hear_radius = radius + 4 * physics.V_max_mps * scenario.dt_s  # agent.node.RobotNode.hear_radius_m
    return plan_at([(float(x), float(y)) for x, y in scenario.robots], radius, hear_radius, divisions,
                   f"floor-n{n}-d{divisions}", beacon_bytes)


def plan_at(xy_m: Sequence[tuple[float, float]], comm_radius_m: float, hear_radius_m: float, divisions: int,
            run_id: str, beacon_bytes: int = BEACON_BYTES) -> FloorPlan:
    """The plan of robots standing at ``xy_m`` (robot i at ``xy_m[i]``), hearing within
    ``comm_radius_m``, subscribed to the cells covering ``hear_radius_m`` (module doc)."""
    from simworld.radio import neighbour_table

    grid = CellGrid.for_comm_radius(comm_radius_m, divisions)
    keys = Keys(run_id)
    ids = list(range(len(xy_m)))
    table = neighbour_table(ids, np.asarray(xy_m, dtype=float).reshape(-1, 2), comm_radius_m)
    cell_of = [grid.cell_of(x, y) for x, y in xy_m]
    robots = []
    for i, (x, y) in enumerate(xy_m):
        cells = grid.cells_covering(x, y, hear_radius_m)
        cellset = set(cells)
        robots.append(RobotPlan(
            robot=i, x_m=x, y_m=y, pose_key=keys.pose(*cell_of[i], i), sense_key=keys.sense(i),
            cmd_key=keys.cmd(i), ctl_key=keys.ctl(), alive_key=keys.alive(i),
            cell_exprs=tuple(keys.cell_subscription(*c) for c in cells), hears=tuple(table.get(i, [])),
            deliveries=sum(1 for j in ids if j != i and cell_of[j] in cellset),
            sense_bytes=SENSE_BYTES, beacon_bytes=int(beacon_bytes), cmd_bytes=CMD_BYTES))
    return FloorPlan(run_id, divisions, comm_radius_m, hear_radius_m, tuple(robots))
