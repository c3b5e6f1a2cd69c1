"""The world's physics: what simworld enforces and every robot is told.

These are facts of the world, not choices of a brain: how fast a robot can go, how far it
senses obstacles and hears other robots, when a target counts as foraged and two robots as
collided. simworld applies them to ground truth; a robot receives them in its ``RobotConfig``
(``agent.config``) and plans with them. Brain parameters live in ``agent.core.params``.

Sources: [P] the paper (Li & Yang 2024), [R §n] ``docs/algorithms.md``, [A] our assumption.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Mapping

from wire import strict_config
from wire.strict_config import param


@dataclass(frozen=True)
class Physics:
    """Each field: its default, then its meaningful range (``wire.strict_config.param``)."""

    V_max_mps: float = param(1.4, gt=0, le=100)  # maximum speed, the clamp of eqs. 1-2 [P §4]
    sensing_radius_m: float = param(8.0, gt=0, le=70)  # obstacle cells within this range are
    # sensed each tick [A: the paper assumes full knowledge; we make it local]; at most 70 m: a
    # full disc of obstacle cells must fit in one Sense (16384 cells, wire.messages)
    comm_radius_m: float = param(100.0, gt=0, le=1e4)  # robots within this range hear each other's
    # beacons: the paper's star topology with no range limit covers its 70x70 arena [R §5 item 4];
    # scaling runs set less
    capture_radius_m: float = param(1.5, gt=0, le=100)  # d_f: a target is foraged by a robot within
    # it; SOM snap [R §7]
    robot_collision_m: float = param(0.5, gt=0, le=10)  # two robots closer than this collide [issue core]

    def __post_init__(self) -> None:
        strict_config.check_fields(self)

    @staticmethod
    def names() -> frozenset[str]:
        return frozenset(f.name for f in dataclasses.fields(Physics))

    def with_overrides(self, overrides: Mapping[str, Any]) -> "Physics":
        """A copy with ``{name: value}`` applied; KeyError / TypeError / ValueError as
        ``wire.strict_config.with_overrides``."""
        return strict_config.with_overrides(self, overrides)

    def as_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "Physics":
        return strict_config.from_dict(cls, data)
