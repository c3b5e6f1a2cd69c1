"""The pure world model: ground truth, kinematics (eqs. 1-2), sensing, capture, collisions,
phases and scheduled obstacles/targets. No clock, no I/O: ``step`` is called once per tick.

Conventions: 1 m cells, cell (i, j) is the square centred on (i, j), grids indexed [x, y];
positions live in [0, W-1] x [0, H-1].

A robot is *live* (it is sensed, heard, commanded and may capture) or *dropped* (its liveliness
was lost: its process is paused, hung or cut off from the router, or dead): a dropped robot is
no longer part of the run, but its body still stands where it stopped. The world holds it still
(no command moves it), keeps it in the collision and separation counts (a robot that drives into
it collides then, not when it comes back) and reports it to the live robots within the sensing
radius (``Sense.bodies``, the robots' proximity sensing: they cannot hear it). It is live again
where it stands on ``revive``. A robot hit by a kill fault is taken off the field (``remove``):
its body no longer exists, so a dead robot cannot block the others, or a capture, for good.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Collection, Mapping, Optional

import numpy as np
from scipy.spatial import cKDTree

from simworld import radio
from simworld.scenario import Scenario
from wire.messages import Body, Sense, Target
from wire.physics import Physics


def sensed_cells(obstacles: np.ndarray, x_m: float, y_m: float, radius_m: float) -> np.ndarray:
    """The cells of the obstacle grid ``obstacles`` (W, H) within ``radius_m`` of (x_m, y_m)
    (inclusive, cell centres), as int64 (k, 2) rows (x, y) in the grid's row order."""
    W, H = obstacles.shape
    cx, cy = int(round(x_m)), int(round(y_m))
    k = int(math.ceil(radius_m))
    x0, x1 = max(cx - k, 0), min(cx + k, W - 1)
    y0, y1 = max(cy - k, 0), min(cy + k, H - 1)
    xs, ys = np.nonzero(obstacles[x0 : x1 + 1, y0 : y1 + 1])
    xs = xs + x0
    ys = ys + y0
    near = (xs - x_m) ** 2 + (ys - y_m) ** 2 <= radius_m * radius_m
    return np.stack([xs[near], ys[near]], axis=1).astype(np.int64) if near.any() else np.zeros((0, 2), np.int64)


@dataclass
class RobotState:
    robot_id: int
    x_m: float
    y_m: float
    heading_rad: float = math.pi / 2
    alive: bool = True  # live: sensed, heard, commanded (``World`` module doc)
    present: bool = True  # its body is on the field (False only once removed)
    travel_m: float = 0.0  # path length so far (metrics recompute it from the tick log)


@dataclass
class TargetState:
    target_id: int
    x_m: float
    y_m: float
    phase: int
    delay_s: float
    appear_s: Optional[float] = None  # when it became visible to robots
    foraged_s: Optional[float] = None
    foraged_tick: Optional[int] = None
    foraged_by: Optional[int] = None

    @property
    def open(self) -> bool:
        return self.appear_s is not None and self.foraged_s is None


@dataclass
class Event:
    tick: int
    time_s: float
    kind: str  # capture | phase | obstacle_collision | robot_collision | death
    data: dict = field(default_factory=dict)


class World:
    """Ground truth of one run. ``tick`` counts applied steps; ``time_s = tick * dt_s``."""

    def __init__(self, scenario: Scenario, physics: Optional[Physics] = None):
        self.scenario = scenario
        self.physics = physics or scenario.physics()
        self.width = scenario.width_m
        self.height = scenario.height_m
        self.dt_s = scenario.dt_s
        self.tick = 0
        self.phase = 0
        self.robots = {i: RobotState(i, float(x), float(y)) for i, (x, y) in enumerate(scenario.robots)}
        self.targets = [TargetState(t.target_id, t.x_m, t.y_m, t.phase, t.delay_s) for t in scenario.targets]
        self.obstacles = scenario.obstacle_mask(0)
        self._phase_start_s = {0: 0.0}
        self.obstacle_collisions = 0
        self.robot_collisions = 0
        self.min_separation_m = math.inf
        self._touching: set[tuple[int, int]] = set()
        self.partition: radio.Partitions = None  # rules on top of the range (``set_partition``)
        self._nbr_tick: Optional[int] = None
        self._nbr_cache: dict[int, list[int]] = {}
        self._near_tick: Optional[int] = None  # the bodies near each live robot, of this tick
        self._near_cache: dict[int, list[int]] = {}
        self._reveal_targets()
        self._update_separation(count=False)

    # -- time ---------------------------------------------------------------------------------
    @property
    def time_s(self) -> float:
        return self.tick * self.dt_s

    @property
    def all_foraged(self) -> bool:
        return all(t.foraged_s is not None for t in self.targets)

    @property
    def live_ids(self) -> list[int]:
        return sorted(i for i, r in self.robots.items() if r.alive)

    @property
    def body_ids(self) -> list[int]:
        """The robots whose bodies are on the field: the live ones and the dropped ones not
        removed (module doc), sorted."""
        return sorted(i for i, r in self.robots.items() if r.present)

    # -- sensing ------------------------------------------------------------------------------
    def sense(self, robot_id: int) -> Sense:
        """What robot ``robot_id``'s sensors report now: its pose, the obstacle cells within the
        sensing radius (flat x, y pairs in row order of the grid), the visible targets (by id),
        the live robots whose beacons it hears (sorted ids) and the bodies it does not hear
        (``sensed_bodies``)."""
        r = self.robots[robot_id]
        radius = self.physics.sensing_radius_m
        cells = sensed_cells(self.obstacles, r.x_m, r.y_m, radius).reshape(-1).tolist()
        targets = tuple(Target(id=t.target_id, x_m=t.x_m, y_m=t.y_m, open=t.open)
                        for t in sorted(self.targets, key=lambda t: t.target_id) if t.appear_s is not None)
        in_range = self.in_range(robot_id)
        return Sense(robot=robot_id, tick=self.tick, time_s=self.time_s, x_m=r.x_m, y_m=r.y_m,
                     heading_rad=r.heading_rad, obstacle_cells=tuple(cells), targets=targets,
                     in_range=tuple(in_range), alive=True, bodies=self.sensed_bodies(robot_id, in_range))

    def sensed_bodies(self, robot_id: int, heard: Collection[int]) -> tuple[Body, ...]:
        """The bodies on the field within the sensing radius of ``robot_id`` (inclusive), other
        than its own and those of the robots it hears (``heard``: their beacons say where they
        are), sorted by id: its proximity sensing. Empty whenever every robot is live and heard
        (no fault, the radio reaching past the sensing radius), so such a run senses what it did
        before bodies were sensed."""
        out = []
        for i in self._bodies_near().get(robot_id, ()):
            if i != robot_id and i not in heard:
                o = self.robots[i]
                out.append(Body(id=i, x_m=o.x_m, y_m=o.y_m, heading_rad=o.heading_rad))
        return tuple(out)

    def _bodies_near(self) -> dict[int, list[int]]:
        """{live robot: sorted ids of the bodies within the sensing radius of it, itself
        included}, computed once per tick."""
        if self._near_tick == self.tick:
            return self._near_cache
        live, bodies = self.live_ids, self.body_ids
        table: dict[int, list[int]] = {}
        if live and bodies:
            hits = cKDTree(self._xy_m(bodies)).query_ball_point(self._xy_m(live), self.physics.sensing_radius_m)
            table = {rid: sorted(bodies[k] for k in near) for rid, near in zip(live, hits)}
        self._near_tick, self._near_cache = self.tick, table
        return table

    def _xy_m(self, ids: list[int]) -> np.ndarray:
        """The positions of robots ``ids`` as a float (k, 2) array, in that order."""
        return np.array([[self.robots[i].x_m, self.robots[i].y_m] for i in ids]).reshape(-1, 2)

    def in_range(self, robot_id: int) -> list[int]:
        """Live robots whose beacons ``robot_id`` hears (``simworld.radio``: within the
        communication radius, inclusive, and not cut off by the partition)."""
        return self.neighbour_table().get(robot_id, [])

    def neighbour_table(self) -> dict[int, list[int]]:
        """{robot: sorted ids it hears} for every live robot (``simworld.radio``), computed once
        per tick."""
        if self._nbr_tick == self.tick:
            return self._nbr_cache
        ids = self.live_ids
        xy_m = np.array([[self.robots[i].x_m, self.robots[i].y_m] for i in ids]).reshape(-1, 2)
        table = radio.neighbour_table(ids, xy_m, self.physics.comm_radius_m, self.partition)
        self._nbr_tick, self._nbr_cache = self.tick, table
        return table

    # -- dynamics -----------------------------------------------------------------------------
    def step(self, commands: Mapping[int, tuple[float, float]]) -> list[Event]:
        """Apply one tick: eqs. 1-2 for every live robot with a command (heading_rad, speed_mps),
        speed clamped to [0, V_max]; a robot without a command stands still. A move whose end
        point lies in an obstacle cell or outside the world is blocked (the robot stays) and
        counted as an obstacle collision. Then captures, phases, separations."""
        events: list[Event] = []
        v_max = self.physics.V_max_mps
        self.tick += 1
        for rid in self.live_ids:
            if rid not in commands:
                continue
            heading, speed = commands[rid]
            if not (math.isfinite(heading) and math.isfinite(speed)):
                continue
            speed = min(max(speed, 0.0), v_max)
            r = self.robots[rid]
            r.heading_rad = heading
            nx = r.x_m + speed * self.dt_s * math.cos(heading)  # eq. 1
            ny = r.y_m + speed * self.dt_s * math.sin(heading)  # eq. 2
            inside = 0 <= nx <= self.width - 1 and 0 <= ny <= self.height - 1
            if not inside or self.obstacles[int(round(nx)), int(round(ny))]:
                self.obstacle_collisions += 1
                events.append(Event(self.tick, self.time_s, "obstacle_collision",
                                    {"robot": rid, "x": nx, "y": ny}))
                continue
            r.travel_m += math.hypot(nx - r.x_m, ny - r.y_m)
            r.x_m, r.y_m = nx, ny
        events += self._captures()
        events += self._advance_phases()
        events += self._update_separation(count=True)
        return events

    def drop(self, robot_id: int) -> None:
        """The robot is no longer live (its liveliness was lost); its body stays where it stands
        (module doc)."""
        r = self.robots[robot_id]
        if r.alive:
            r.alive = False
            self._nbr_tick = self._near_tick = None

    def remove(self, robot_id: int) -> None:
        """A dropped robot's body is taken off the field (a kill fault hit it): it no longer
        collides and is no longer sensed. A live robot is dropped first."""
        self.drop(robot_id)
        r = self.robots[robot_id]
        if r.present:
            r.present = False
            self._near_tick = None
            self._touching = {p for p in self._touching if robot_id not in p}

    def set_partition(self, partition: radio.Partitions) -> None:
        """Install a partition rule, or several that compose, on top of the range (None or ():
        heal)."""
        self.partition = partition
        self._nbr_tick = None

    def revive(self, robot_id: int) -> None:
        """A dropped robot is back (its process resumed): it is live again where its body stands
        (a removed one is put back where it was taken off)."""
        r = self.robots[robot_id]
        if not r.alive:
            r.alive = True
            r.present = True
            self._nbr_tick = self._near_tick = None

    def _captures(self) -> list[Event]:
        out = []
        d_f = self.physics.capture_radius_m
        live = self.live_ids
        for t in self.targets:
            if not t.open:
                continue
            best = None
            for rid in live:
                r = self.robots[rid]
                d = math.hypot(r.x_m - t.x_m, r.y_m - t.y_m)
                if d <= d_f and (best is None or d < best[0]):
                    best = (d, rid)
            if best is not None:
                t.foraged_s, t.foraged_tick, t.foraged_by = self.time_s, self.tick, best[1]
                out.append(Event(self.tick, self.time_s, "capture",
                                 {"target": t.target_id, "robot": best[1]}))
        return out

    def _advance_phases(self) -> list[Event]:
        out = []
        while self.phase + 1 < self.scenario.phases and all(
                t.foraged_s is not None for t in self.targets if t.phase <= self.phase):
            self.phase += 1
            self._phase_start_s[self.phase] = self.time_s
            self.obstacles = self.scenario.obstacle_mask(self.phase)
            out.append(Event(self.tick, self.time_s, "phase", {"phase": self.phase}))
        self._reveal_targets()
        return out

    def _reveal_targets(self) -> None:
        for t in self.targets:
            start = self._phase_start_s.get(t.phase)
            if t.appear_s is None and start is not None and self.time_s >= start + t.delay_s - 1e-9:
                t.appear_s = self.time_s

    def _update_separation(self, count: bool) -> list[Event]:
        """The smallest separation and the new touching pairs (robot collisions) among the bodies
        on the field, live or dropped (module doc)."""
        out = []
        ids = self.body_ids
        if len(ids) < 2:
            return out
        pts = np.array([[self.robots[i].x_m, self.robots[i].y_m] for i in ids])
        tree = cKDTree(pts)
        dist, _ = tree.query(pts, k=2)
        self.min_separation_m = min(self.min_separation_m, float(dist[:, 1].min()))
        touching = {(ids[a], ids[b]) for a, b in tree.query_pairs(self.physics.robot_collision_m)}
        if count:
            for pair in sorted(touching - self._touching):
                self.robot_collisions += 1
                out.append(Event(self.tick, self.time_s, "robot_collision", {"robots": list(pair)}))
        self._touching = touching
        return out

    def poses(self) -> list[tuple[int, float, float, float]]:
        """(id, x, y, heading) of every live robot, sorted by id."""
        return [(i, self.robots[i].x_m, self.robots[i].y_m, self.robots[i].heading_rad) for i in self.live_ids]

    def dropped_bodies(self) -> list[tuple[int, float, float, float]]:
        """(id, x, y, heading) of every dropped robot whose body is on the field, sorted by id."""
        return [(i, r.x_m, r.y_m, r.heading_rad) for i, r in sorted(self.robots.items()) if r.present and not r.alive]

