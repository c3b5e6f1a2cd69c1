"""Local patch geometry and the robot's obstacle memory.

Grid convention (``agent/core/percept.py``): cell (i, j) is the 1 m square centred on (i, j); the
cell of a position is ``(round(x), round(y))``; all arrays are indexed ``[x, y]``. The world is
``W x H`` cells, cells ``0..W-1`` x ``0..H-1``.

A robot runs its BINN fields (``agent/core/binn.py``) on a (2r+1) x (2r+1) patch of cells centred
on its own cell, not on the whole world, so the per-tick cost grows with the patch only. The patch
is never clipped: cells of the window that lie outside the world are not part of the world grid
and are fed to the fields as obstacles (``Patch.obstacle_mask``), so no command neuron ever points
out of the world.
"""

from __future__ import annotations

import math
from typing import Tuple

import numpy as np

__all__ = ["ObstacleMemory", "Patch", "cell_of"]


def cell_of(x_m: float, y_m: float) -> Tuple[int, int]:
    """The cell (round(x), round(y)) of a position in metres (the percept.py convention)."""
    return int(round(float(x_m))), int(round(float(y_m)))


class ObstacleMemory:
    """What the robot has sensed so far: ``grid[x, y]`` is True for a cell last sensed as an
    obstacle, False for a cell sensed free or never sensed (unknown is optimistic: free)."""

    def __init__(self, world_size_cells: Tuple[int, int]):
        W, H = int(world_size_cells[0]), int(world_size_cells[1])
        if W < 1 or H < 1:
            raise ValueError("world_size_cells must be positive")
        self.size = (W, H)
        self.grid = np.zeros((W, H), dtype=bool)

    def update(self, robot_xy_m: Tuple[float, float], sensing_radius_m: float,
               obstacle_cells: np.ndarray) -> None:
        """Fold in one tick's sensing: every world cell whose centre is within
        ``sensing_radius_m`` of ``robot_xy_m`` becomes an obstacle if it is listed in
        ``obstacle_cells`` (int array (k, 2) of (x, y) cells) and free otherwise. Listed cells
        outside the disc are still marked obstacles (they were sensed); cells outside the world
        are ignored. Cost O(radius² + k), independent of the world size."""
        W, H = self.size
        x, y = float(robot_xy_m[0]), float(robot_xy_m[1])
        R = float(sensing_radius_m)
        if R >= 0:
            x_lo = max(int(math.floor(x - R)), 0)
            x_hi = min(int(math.ceil(x + R)), W - 1)
            y_lo = max(int(math.floor(y - R)), 0)
            y_hi = min(int(math.ceil(y + R)), H - 1)
            view = self.grid[x_lo:x_hi + 1, y_lo:y_hi + 1]  # a view: writes go to the grid
            if x_lo <= x_hi and y_lo <= y_hi and view.any():  # (all free: nothing to clear)
                xs = np.arange(x_lo, x_hi + 1, dtype=np.float64) - x
                ys = np.arange(y_lo, y_hi + 1, dtype=np.float64) - y
                disc = (xs[:, None] ** 2 + ys[None, :] ** 2) <= R * R + 1e-9
                view[disc] = False
        cells = np.asarray(obstacle_cells, dtype=np.int64).reshape(-1, 2)
        if cells.size:
            ok = (cells[:, 0] >= 0) & (cells[:, 0] < W) & (cells[:, 1] >= 0) & (cells[:, 1] < H)
            cells = cells[ok]
            self.grid[cells[:, 0], cells[:, 1]] = True

    def is_blocked(self, cx: int, cy: int) -> bool:
        """True if cell (cx, cy) is outside the world or a remembered obstacle."""
        W, H = self.size
        if cx < 0 or cy < 0 or cx >= W or cy >= H:
            return True
        return bool(self.grid[cx, cy])


class Patch:
    """The (2r+1) x (2r+1) window of cells centred on ``center_cell``.

    Patch array index ``(i, j)`` is world cell ``(x0 + i, y0 + j)`` with origin
    ``(x0, y0) = center - r``; the centre is index ``(r, r)``. The window is never clipped to the
    world: its outside-world cells are obstacles in ``obstacle_mask``.
    """

    def __init__(self, center_cell: Tuple[int, int], radius_cells: int,
                 world_size_cells: Tuple[int, int]):
        self.r = int(radius_cells)
        self.n = 2 * self.r + 1
        self.center = (int(center_cell[0]), int(center_cell[1]))
        self.origin = (self.center[0] - self.r, self.center[1] - self.r)
        self.world_size = (int(world_size_cells[0]), int(world_size_cells[1]))

    @property
    def shape(self) -> Tuple[int, int]:
        return (self.n, self.n)

    def to_index(self, cell: Tuple[int, int]) -> Tuple[int, int]:
        """Patch index of a world cell (may lie outside 0..n-1)."""
        return int(cell[0]) - self.origin[0], int(cell[1]) - self.origin[1]

    def to_cell(self, index: Tuple[int, int]) -> Tuple[int, int]:
        """World cell of a patch index."""
        return int(index[0]) + self.origin[0], int(index[1]) + self.origin[1]

    def contains_cell(self, cell: Tuple[int, int]) -> bool:
        i, j = self.to_index(cell)
        return 0 <= i < self.n and 0 <= j < self.n

    def obstacle_mask(self, memory: ObstacleMemory) -> np.ndarray:
        """Bool (n, n): remembered obstacles in the window, and every outside-world cell.
        Slices the memory (O(patch) work), never copies the world."""
        W, H = self.world_size
        x0, y0 = self.origin
        mask = np.ones((self.n, self.n), dtype=bool)
        xa, xb = max(x0, 0), min(x0 + self.n, W)
        ya, yb = max(y0, 0), min(y0 + self.n, H)
        if xa < xb and ya < yb:
            mask[xa - x0:xb - x0, ya - y0:yb - y0] = memory.grid[xa:xb, ya:yb]
        return mask

    def project_source(self, source_xy_m: Tuple[float, float]) -> Tuple[int, int]:
        """Patch index of the cell standing for a source at ``source_xy_m``.

        A source whose cell is inside the window maps to that cell. A source beyond the window is
        projected onto the window's border ring along the line from the patch centre (the robot's
        cell) to the source: the offset is scaled so its Chebyshev norm is r (Chebyshev clamp),
        then rounded. Both ends of that line are in the (convex) world, so the projection is a
        world cell too."""
        cx, cy = self.center
        dx = float(source_xy_m[0]) - cx
        dy = float(source_xy_m[1]) - cy
        sx, sy = cell_of(source_xy_m[0], source_xy_m[1])
        if abs(sx - cx) <= self.r and abs(sy - cy) <= self.r:
            return sx - self.origin[0], sy - self.origin[1]
        scale = self.r / max(abs(dx), abs(dy))
        i = int(round(dx * scale)) + self.r
        j = int(round(dy * scale)) + self.r
        return min(max(i, 0), self.n - 1), min(max(j, 0), self.n - 1)
