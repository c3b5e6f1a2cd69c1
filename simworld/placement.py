"""Where a run starts: robots placed in a region, and whether a start is one the world can run from.

Pure (numpy in, points or a problem out); ``simworld.scenario`` turns a problem into a
``ScenarioError`` naming the file and the key.

- ``place_robots``: ``count`` points in a region on free cells, pairwise at least a gap apart and
  clear of the capture discs of the targets visible at start, drawn from a seeded generator;
  a region that cannot hold them (``packing_bound``, no free cell) fails at once (``NoRoom``);
- ``start_problem``: the first thing wrong with a start, as (key, expectation, value): two robots
  closer than the collision distance, a target inside an obstacle of its phases, or a target
  visible at start (phase 0, no delay) already within capture distance of a robot.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Optional, Sequence

import numpy as np
from scipy.spatial import cKDTree

from wire.physics import Physics


class NoRoom(ValueError):
    """The region cannot hold the robots: says how many it holds or how many were placed."""


def start_problem(robots: Sequence[Sequence[float]], robots_key: str, targets: Sequence[Any],
                  obstacle_mask: Callable[[int], np.ndarray], physics: Physics) -> Optional[tuple[str, str, Any]]:
    """The first problem of a start (module doc) as (key, expectation, value), or None.
    ``targets``: ``TargetSpec``-like (target_id, x_m, y_m, phase, delay_s); ``obstacle_mask(p)``:
    the cells that are obstacles once phase p has begun."""
    pts = np.asarray(robots, dtype=float).reshape(-1, 2)
    if len(pts) > 1:
        close = sorted(cKDTree(pts).query_pairs(physics.robot_collision_m, eps=0.0))
        close = [(a, b) for a, b in close if math.dist(pts[a], pts[b]) < physics.robot_collision_m]
        if close:
            a, b = close[0]
            where = f"{robots_key}[{a}] and [{b}]" if robots_key == "robots.positions" else robots_key
            return (where, f"robots at least robot_collision_m = {physics.robot_collision_m:g} m apart at start "
                           f"({len(close)} pair(s) closer)", [list(robots[a]), list(robots[b])])
    masks: dict[int, np.ndarray] = {}
    for t in targets:
        key = f"targets[{t.target_id}].position"
        mask = masks.setdefault(t.phase, obstacle_mask(t.phase))
        if mask[int(round(t.x_m)), int(round(t.y_m))]:
            return key, f"a point outside every obstacle of phases 0..{t.phase}", [t.x_m, t.y_m]
        if t.phase == 0 and t.delay_s == 0 and len(pts):
            d = np.hypot(pts[:, 0] - t.x_m, pts[:, 1] - t.y_m)
            i = int(np.argmin(d))
            if d[i] <= physics.capture_radius_m:
                return (key, f"a target farther than capture_radius_m = {physics.capture_radius_m:g} m from every "
                             f"robot at start (robot {i} is {d[i]:.2f} m away)", [t.x_m, t.y_m])
    return None


def packing_bound(width_m: float, height_m: float, gap_m: float) -> int:
    """An upper bound on how many points pairwise >= ``gap_m`` apart fit in a ``width_m`` x
    ``height_m`` rectangle (Groemer's inequality for a convex region of area A and perimeter P:
    ``N <= 2 A / (sqrt(3) d^2) + P / (2 d) + 1``)."""
    area, perimeter = width_m * height_m, 2 * (width_m + height_m)
    return int(2 * area / (math.sqrt(3) * gap_m**2) + perimeter / (2 * gap_m) + 1)


def place_robots(rng: np.random.Generator, count: int, region: tuple[float, float, float, float],
                 obstacle_mask: np.ndarray, min_gap_m: float = 1.0,
                 keep_out: Sequence[tuple[float, float, float]] = ()) -> list[tuple[float, float]]:
    """``count`` points in ``region`` on free cells, pairwise >= ``min_gap_m`` apart and outside
    the ``keep_out`` discs (x, y, radius: the capture discs of the targets visible at start), from
    ``rng``: candidates drawn uniformly (x then y, rounded to mm), each kept when it is on a free
    cell and far enough from those kept, up to ``count * 2000`` candidates. ``NoRoom`` at once
    for a region that cannot hold ``count`` such points (``packing_bound``, free cells), or
    once the candidates are spent."""
    x0, y0, x1, y1 = region
    bound = packing_bound(x1 - x0, y1 - y0, min_gap_m)
    cells = obstacle_mask[int(round(x0)) : int(round(x1)) + 1, int(round(y0)) : int(round(y1)) + 1]
    free = int(cells.size - cells.sum())
    if count > bound or free == 0:
        raise NoRoom(f"a {x1 - x0:g} x {y1 - y0:g} m region holds at most {bound}"
                     + (" and has no free cell" if free == 0 else ""))
    placed: list[tuple[float, float]] = []
    grid: dict[tuple[int, int], list[tuple[float, float]]] = {}  # cells of side min_gap_m
    gap2 = min_gap_m**2
    budget = count * 2000
    while budget > 0 and len(placed) < count:
        n = min(4096, budget)
        budget -= n
        xy = rng.uniform((x0, y0), (x1, y1), size=(n, 2))  # the same stream as x, y draws in turn
        for fx, fy in xy.tolist():
            x, y = float(round(fx, 3)), float(round(fy, 3))
            if obstacle_mask[int(round(x)), int(round(y))]:
                continue
            if any((x - kx) ** 2 + (y - ky) ** 2 <= kr * kr for kx, ky, kr in keep_out):
                continue
            gx, gy = int(x // min_gap_m), int(y // min_gap_m)
            if any((x - px) ** 2 + (y - py) ** 2 < gap2
                   for i in (gx - 1, gx, gx + 1) for j in (gy - 1, gy, gy + 1) for px, py in grid.get((i, j), ())):
                continue
            placed.append((x, y))
            grid.setdefault((gx, gy), []).append((x, y))
            if len(placed) == count:
                break
    if len(placed) < count:
        raise NoRoom(f"placed only {len(placed)}")
    return placed
