"""What a robot brain is given each tick and what it answers: the pure core's boundary.

A brain never knows where these came from (a robot process, the in-process runner, a test).
Targets are ``wire.messages.Target`` (id, position, open), the one target type robots know; the
sensing of a tick is ``wire.messages.Sense``, which ``agent.core.robot`` turns into an
``Observation`` (that sensing plus what neighbours said and the robot's role).
Positions are metres in the world frame; cell (i, j) is the 1 m square centred on (i, j), so the
cell of a position is ``round(x), round(y)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from wire.messages import Target


@dataclass(frozen=True)
class NeighbourPose:
    """Another robot's pose as heard on the pose keys: its beacon, ``age_ticks`` ticks older than
    the observation (0 in lockstep; in real time a beacon may be late, or newer than my own
    sensing: negative), and the speed it was driving at then (``Beacon.speed_mps``). Or a body
    my proximity sensing reports (``wire.messages.Body``): age 0, speed 0."""

    robot_id: int
    x_m: float
    y_m: float
    heading_rad: float = 0.0
    age_ticks: int = 0
    speed_mps: float = 0.0


@dataclass(frozen=True)
class Role:
    """The robot's place in the current grouping (from the SOM, eqs. 4-6).

    ``pilot_xy_m`` is the freshest pose of the group's pilot the robot has (None when unknown);
    ``holding`` is True when the group's target is already foraged: the group holds still.
    ``mates``: the group's other members; empty means unknown (then every neighbour counts).
    """

    epoch: int
    group: int  # index of the group = the target id it forages
    pilot_id: int
    target_id: int
    target_xy_m: tuple[float, float]
    holding: bool = False
    pilot_xy_m: Optional[tuple[float, float]] = None
    mates: tuple[int, ...] = ()  # the other members of the group (sorted ids), for eq. 18's Avr(i)


@dataclass(frozen=True)
class Observation:
    """Everything a brain may use at tick ``tick``.

    ``obstacle_cells``: int array (k, 2) of the obstacle cells within the sensing radius now;
    every other cell within that radius is sensed free. ``neighbours``: the beacons of this tick
    from robots in communication range, sorted by robot id (in real time: each robot's latest,
    with its age).

    Real time only (lockstep: 0 and 1): ``lag_ticks``, how far the world is ahead of this
    sensing (the newest beacon heard is that much newer); ``hold_ticks``, how many ticks the
    command is expected to stay in force (simworld applies each robot's latest command, and a
    robot whose loop falls behind skips ticks: the largest recent gap between its decisions).
    """

    tick: int
    x_m: float
    y_m: float
    heading_rad: float
    obstacle_cells: np.ndarray
    targets: tuple[Target, ...]  # sorted by id
    neighbours: tuple[NeighbourPose, ...]
    role: Optional[Role] = None  # None for brains without sub-groups (FIRA)
    lag_ticks: int = 0
    hold_ticks: int = 1

    def __post_init__(self) -> None:
        # canonical order by construction: whatever order a caller built them in, a brain sees
        # neighbours by robot id and targets by id, so no sum over them depends on arrival order
        object.__setattr__(self, "neighbours", tuple(sorted(self.neighbours, key=lambda n: n.robot_id)))
        object.__setattr__(self, "targets", tuple(sorted(self.targets, key=lambda t: t.id)))


@dataclass(frozen=True)
class Command:
    """Eqs. 1-2: move at ``speed_mps`` (0 <= speed <= V_max) along ``heading_rad`` for one tick."""

    heading_rad: float
    speed_mps: float
