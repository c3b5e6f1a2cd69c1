"""Lower bounds for the comparison bench (``docs/algorithms.md`` §4.3) and its random cases.

Distances are obstacle-aware octile distances on the 8-connected free grid (1 m cells, cell (i, j) centred on
(i, j), arrays indexed [x, y]); a diagonal move is allowed only when both cells it cuts past are free (no corner
cutting). A robot's or target's distance is that of its cell (rounded coordinates). Octile distance is exact on
the grid graph and over-estimates the straight line by at most 1/cos(22.5 deg) - 1 = 8.2 % in open space, so
the "bounds" are bounds for grid-constrained travel; pass ``dist=None`` to use Euclidean distances instead
(a true bound in open space).

Travel to a target ends at the capture distance d_f: per-robot travel is max(d - d_f, 0), and the assignments
below are optimised for that cost directly (so they bound the d_f-discounted travel, not d - d_f of the
undiscounted optimum).
"""

from __future__ import annotations

import math
from typing import Optional, Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import dijkstra, maximum_bipartite_matching

__all__ = [
    "obstacle_grid",
    "grid_distances",
    "robot_target_distances",
    "coverage_min_sum_travel_m",
    "bottleneck_time_s",
    "bottleneck_assignment",
    "random_case",
]

_SQRT2 = math.sqrt(2.0)


def obstacle_grid(obstacles: Sequence[Sequence[int]], world_size: tuple[int, int]) -> np.ndarray:
    """Bool grid (W, H) indexed [x, y] with the rectangles ``[x0, y0, x1, y1]`` (inclusive cell bounds) set."""
    grid = np.zeros((int(world_size[0]), int(world_size[1])), dtype=bool)
    for x0, y0, x1, y1 in obstacles:
        grid[int(x0): int(x1) + 1, int(y0): int(y1) + 1] = True
    return grid


def _cell(xy: Sequence[float]) -> tuple[int, int]:
    return int(round(float(xy[0]))), int(round(float(xy[1])))


def grid_distances(obstacle_grid: np.ndarray, targets: Sequence[Sequence[float]]) -> np.ndarray:
    """Octile distances (m) from each target's cell to every cell of the 8-connected free grid.

    Returns float64 (q, W, H); ``inf`` for obstacle cells and cells not connected to the target (all ``inf``
    if the target's own cell is an obstacle or outside the grid). Orthogonal edges cost 1, diagonal edges
    sqrt(2) and exist only when both orthogonally adjacent cells are free (no corner cutting).
    """
    grid = np.asarray(obstacle_grid, dtype=bool)
    W, H = grid.shape
    free = ~grid
    idx = np.arange(W * H).reshape(W, H)
    rows, cols, wts = [], [], []

    def add(a_sl, b_sl, ok, w):
        rows.append(idx[a_sl][ok])
        cols.append(idx[b_sl][ok])
        wts.append(np.full(int(ok.sum()), w))

    s = slice
    # (+1, 0) and (0, +1)
    add((s(0, W - 1), s(None)), (s(1, W), s(None)), free[:-1, :] & free[1:, :], 1.0)
    add((s(None), s(0, H - 1)), (s(None), s(1, H)), free[:, :-1] & free[:, 1:], 1.0)
    # (+1, +1): needs (x+1, y) and (x, y+1) free
    ok = free[:-1, :-1] & free[1:, 1:] & free[1:, :-1] & free[:-1, 1:]
    add((s(0, W - 1), s(0, H - 1)), (s(1, W), s(1, H)), ok, _SQRT2)
    # (+1, -1): needs (x+1, y) and (x, y-1) free
    ok = free[:-1, 1:] & free[1:, :-1] & free[1:, 1:] & free[:-1, :-1]
    add((s(0, W - 1), s(1, H)), (s(1, W), s(0, H - 1)), ok, _SQRT2)
    r = np.concatenate(rows) if rows else np.zeros(0, np.int64)
    c = np.concatenate(cols) if cols else np.zeros(0, np.int64)
    w = np.concatenate(wts) if wts else np.zeros(0)
    graph = csr_matrix(coo_matrix((w, (r, c)), shape=(W * H, W * H)))
    out = np.full((len(targets), W, H), np.inf)
    for k, t in enumerate(targets):
        cx, cy = _cell(t)
        if not (0 <= cx < W and 0 <= cy < H) or grid[cx, cy]:
            continue
        d = dijkstra(graph, directed=False, indices=int(idx[cx, cy]))
        out[k] = d.reshape(W, H)
    return out


def robot_target_distances(robot_xy: Sequence[Sequence[float]], targets: Sequence[Sequence[float]],
                           dist: Optional[np.ndarray]) -> np.ndarray:
    """(m, q) distances (m): ``dist[h, cell(robot i)]`` from ``grid_distances``, or Euclidean when ``dist`` is
    None. A robot outside the grid gets ``inf``."""
    R = np.asarray(robot_xy, dtype=np.float64).reshape(-1, 2)
    T = np.asarray(targets, dtype=np.float64).reshape(-1, 2)
    if dist is None:
        return np.linalg.norm(R[:, None, :] - T[None, :, :], axis=2)
    q, W, H = dist.shape
    out = np.full((R.shape[0], q), np.inf)
    for i, p in enumerate(R):
        cx, cy = _cell(p)
        if 0 <= cx < W and 0 <= cy < H:
            out[i] = dist[:, cx, cy]
    return out


def coverage_min_sum_travel_m(robot_xy, targets, dist: Optional[np.ndarray], capture_radius_m: float) -> float:
    """Mean per-robot travel (m) of the coverage-constrained min-sum assignment (algorithms.md §4.3 item 1):
    every robot goes to some target, every target gets at least one robot, cost c_ih = max(d_ih - d_f, 0).

    Solved with ``linear_sum_assignment`` on the replicated-column matrix: q mandatory columns c_ih - BIG plus
    m free columns min_h c_ih (BIG > any feasible total, so the optimum uses every mandatory column).
    Raises ValueError if m < q or q = 0; returns ``inf`` if no feasible assignment has finite cost.
    """
    C = np.maximum(robot_target_distances(robot_xy, targets, dist) - float(capture_radius_m), 0.0)
    m, q = C.shape
    if q == 0 or m < q:
        raise ValueError(f"need m >= q >= 1 (m={m}, q={q})")
    finite = np.isfinite(C)
    if not finite.any(axis=1).all():
        return math.inf
    big = 10.0 * float(C[finite].sum()) + 1.0
    huge = 1e3 * big  # stands in for inf
    Cf = np.where(finite, C, huge)
    cost = np.concatenate([Cf - big, np.repeat(Cf.min(axis=1, keepdims=True), m, axis=1)], axis=1)
    rows, cols = linear_sum_assignment(cost)
    total = 0.0
    covered = set()
    for i, j in zip(rows, cols):
        if j < q:
            covered.add(int(j))
            total += C[i, j]
        else:
            total += float(C[i].min())
    if len(covered) < q or not math.isfinite(total):
        return math.inf
    return total / m


def bottleneck_time_s(robot_xy, targets, dist: Optional[np.ndarray], capture_radius_m: float,
                      v_max_mps: float) -> float:
    """Mission-time lower bound (s), algorithms.md §4.3 item 3: min over injective maps targets -> robots of
    max_h max(d_{pi(h),h} - d_f, 0), divided by V_max (``bottleneck_assignment``'s cost). Raises
    ValueError if m < q or q = 0; ``inf`` if infeasible."""
    C = np.maximum(robot_target_distances(robot_xy, targets, dist) - float(capture_radius_m), 0.0).T  # (q, m)
    return bottleneck_assignment(C)[0] / float(v_max_mps)


def bottleneck_assignment(cost: np.ndarray) -> tuple[float, dict[int, int]]:
    """The bottleneck-optimal assignment of a (q targets, m robots) cost matrix (q <= m): the
    injective map target -> robot whose largest cost is least, as (that cost, {target index: robot
    index}); (inf, {}) when no map has a finite cost. A binary search over the sorted distinct
    costs: a threshold is feasible when ``maximum_bipartite_matching`` of "cost at most it" matches
    every target; of the maps at the least threshold, the one of least total cost
    (``linear_sum_assignment``). Raises ValueError if q > m or q = 0."""
    C = np.asarray(cost, dtype=np.float64)
    q, m = C.shape
    if q == 0 or m < q:
        raise ValueError(f"need m >= q >= 1 (m={m}, q={q})")
    vals = np.unique(C[np.isfinite(C)])

    def feasible(thr: float) -> bool:
        match = maximum_bipartite_matching(csr_matrix((C <= thr).astype(np.int8)), perm_type="column")
        return bool(np.all(match >= 0))

    if vals.size == 0 or not feasible(float(vals[-1])):
        return math.inf, {}
    lo, hi = 0, vals.size - 1
    while lo < hi:
        mid = (lo + hi) // 2
        if feasible(float(vals[mid])):
            hi = mid
        else:
            lo = mid + 1
    thr = float(vals[lo])
    big = 10.0 * float(np.abs(vals).sum()) + 1.0
    r, c = linear_sum_assignment(np.where(C <= thr, C, big))
    return thr, {int(i): int(j) for i, j in zip(r, c)}


def _surface_distance(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Distance (m) from each point to the nearest obstacle cell *square* (inf if there are no cells)."""
    if cells.shape[0] == 0:
        return np.full(points.shape[0], np.inf)
    out = np.empty(points.shape[0])
    for k, p in enumerate(points):
        near = np.clip(p, cells - 0.5, cells + 0.5)
        out[k] = float(np.min(np.hypot(near[:, 0] - p[0], near[:, 1] - p[1])))
    return out


def random_case(rng: np.random.Generator, world_size: tuple[int, int] = (70, 70), robots: int = 9,
                targets: int = 2, bars: tuple[int, int] = (1, 2), *, bar_length: int = 30, bar_width: int = 2,
                region_size: int = 20, robot_clearance_m: float = 1.0, target_clearance_m: float = 2.0,
                min_target_offset_m: float = 10.0, min_target_separation_m: float = 3.0,
                max_attempts: int = 1000) -> dict:
    """A random bench case (algorithms.md §7 row "Robots, targets, obstacles per random case").

    ``bars[0]..bars[1]`` (inclusive) axis-aligned ``bar_length`` x ``bar_width`` bars of random orientation fully
    inside the world; robots on distinct free cells of a random ``region_size`` x ``region_size`` region (the
    start cluster), >= ``robot_clearance_m`` from every obstacle square (cells are >= 1 m apart); targets on free
    cells >= ``target_clearance_m`` from obstacles, >= ``min_target_offset_m`` from the robot region (rectangle)
    and >= ``min_target_separation_m`` from each other; every target reachable from every robot on the
    8-connected grid (resampled otherwise). Positions are cell centres (integer-valued floats).
    Returns ``{"robots": [[x, y], ...], "targets": [[x, y], ...], "obstacles": [[x0, y0, x1, y1], ...]}``
    (inclusive int cell bounds). Uses only ``rng``; raises RuntimeError after ``max_attempts`` failed draws.
    """
    W, H = int(world_size[0]), int(world_size[1])
    gx, gy = np.meshgrid(np.arange(W), np.arange(H), indexing="ij")
    all_cells = np.stack([gx.ravel(), gy.ravel()], axis=1).astype(np.float64)
    for _ in range(max_attempts):
        n_bars = int(rng.integers(bars[0], bars[1] + 1))
        obstacles = []
        for _b in range(n_bars):
            if rng.random() < 0.5:
                w, h = bar_length, bar_width
            else:
                w, h = bar_width, bar_length
            x0 = int(rng.integers(0, W - w + 1))
            y0 = int(rng.integers(0, H - h + 1))
            obstacles.append([x0, y0, x0 + w - 1, y0 + h - 1])
        grid = obstacle_grid(obstacles, (W, H))
        ocells = np.argwhere(grid).astype(np.float64)
        rx0 = int(rng.integers(0, W - region_size + 1))
        ry0 = int(rng.integers(0, H - region_size + 1))
        in_region = ((all_cells[:, 0] >= rx0) & (all_cells[:, 0] < rx0 + region_size)
                     & (all_cells[:, 1] >= ry0) & (all_cells[:, 1] < ry0 + region_size))
        cand = all_cells[in_region]
        cand = cand[~grid[cand[:, 0].astype(int), cand[:, 1].astype(int)]]
        cand = cand[_surface_distance(cand, ocells) >= robot_clearance_m]
        if cand.shape[0] < robots:
            continue
        R = cand[rng.choice(cand.shape[0], size=robots, replace=False)]
        # distance from each cell to the robot region rectangle [rx0, rx0+rs-1] x [ry0, ry0+rs-1]
        dx = np.maximum(np.maximum(rx0 - all_cells[:, 0], all_cells[:, 0] - (rx0 + region_size - 1)), 0.0)
        dy = np.maximum(np.maximum(ry0 - all_cells[:, 1], all_cells[:, 1] - (ry0 + region_size - 1)), 0.0)
        tc = all_cells[np.hypot(dx, dy) >= min_target_offset_m]
        tc = tc[~grid[tc[:, 0].astype(int), tc[:, 1].astype(int)]]
        tc = tc[_surface_distance(tc, ocells) >= target_clearance_m]
        if tc.shape[0] < targets:
            continue
        T: list[np.ndarray] = []
        for _t in range(20 * targets):
            if len(T) == targets:
                break
            c = tc[int(rng.integers(tc.shape[0]))]
            if all(float(np.hypot(*(c - u))) >= min_target_separation_m for u in T):
                T.append(c)
        if len(T) < targets:
            continue
        dist = grid_distances(grid, T)
        if not np.all(np.isfinite(robot_target_distances(R, T, dist))):
            continue
        return {
            "robots": [[float(x), float(y)] for x, y in R],
            "targets": [[float(x), float(y)] for x, y in T],
            "obstacles": obstacles,
        }
    raise RuntimeError("random_case: no valid case found")
