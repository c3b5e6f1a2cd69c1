"""Obstacle-aware geodesic distances in the continuum: the shortest path of a point robot among
the cell rectangles of a bench case, for the mission-time breakdown (``coordinator.bench.breakdown``).

An obstacle ``[x0, y0, x1, y1]`` (inclusive int cell bounds) is the closed square union
``[x0 - 0.5, x1 + 0.5] x [y0 - 0.5, y1 + 0.5]`` (cell (i, j) is the 1 m square centred on (i, j),
``docs/algorithms.md`` §8); the free space is the world ``[0, W-1] x [0, H-1]`` minus the
rectangles' interiors, so a path may graze an edge or a corner. The shortest path between two
points in the plane among convex polygons bends only at polygon corners, so it is the shortest
path on the visibility graph of the points and the corners that lie in the free space
(Lozano-Perez & Wesley 1979); Dijkstra on that graph (``scipy.sparse.csgraph``).

Unlike the octile distances of ``coordinator.bench.bounds`` (exact on the 8-connected grid, up
to 8.2 % longer than a straight line), these are what a robot moving in the continuum can
achieve at best: the breakdown measures a pilot's path against them and names the octile
bound's excess as a term of its own.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

__all__ = ["rectangles", "segment_free", "geodesic_distances"]

_EPS = 1e-9


def rectangles(obstacles: Sequence[Sequence[int]]) -> list[tuple[float, float, float, float]]:
    """The closed squares' unions ``(xmin, ymin, xmax, ymax)`` of cell-bound rectangles."""
    return [(x0 - 0.5, y0 - 0.5, x1 + 0.5, y1 + 0.5) for x0, y0, x1, y1 in
            ((float(o[0]), float(o[1]), float(o[2]), float(o[3])) for o in obstacles)]


def _crosses_interior(a: tuple[float, float], b: tuple[float, float], rect: tuple[float, float, float, float]) -> bool:
    """Does segment a-b pass through the open interior of ``rect``? (Liang-Barsky clip to the closed
    rectangle; a chord of a convex set whose midpoint lies on its boundary lies on one side.)"""
    xmin, ymin, xmax, ymax = rect
    t0, t1 = 0.0, 1.0
    dx, dy = b[0] - a[0], b[1] - a[1]
    for p, q in ((-dx, a[0] - xmin), (dx, xmax - a[0]), (-dy, a[1] - ymin), (dy, ymax - a[1])):
        if abs(p) < 1e-15:
            if q < 0:
                return False
            continue
        t = q / p
        if p < 0:
            t0 = max(t0, t)
        else:
            t1 = min(t1, t)
        if t0 > t1:
            return False
    if t1 - t0 <= 1e-12:
        return False
    tm = 0.5 * (t0 + t1)
    mx, my = a[0] + tm * dx, a[1] + tm * dy
    return xmin + _EPS < mx < xmax - _EPS and ymin + _EPS < my < ymax - _EPS


def segment_free(a: Sequence[float], b: Sequence[float], rects: Sequence[tuple[float, float, float, float]]) -> bool:
    """True when the straight segment a-b crosses no rectangle's interior."""
    pa, pb = (float(a[0]), float(a[1])), (float(b[0]), float(b[1]))
    return not any(_crosses_interior(pa, pb, r) for r in rects)


def _inside(p: tuple[float, float], rect: tuple[float, float, float, float]) -> bool:
    return rect[0] + _EPS < p[0] < rect[2] - _EPS and rect[1] + _EPS < p[1] < rect[3] - _EPS


def geodesic_distances(sources: Sequence[Sequence[float]], points: Sequence[Sequence[float]],
                       obstacles: Sequence[Sequence[int]], world_size: tuple[int, int]) -> np.ndarray:
    """(len(sources), len(points)) shortest free-space path lengths (m) between every source and
    every point (module doc); ``inf`` when none exists (a point inside an obstacle, or walled off)."""
    rects = rectangles(obstacles)
    W, H = float(world_size[0]) - 1.0, float(world_size[1]) - 1.0
    corners = []
    for xmin, ymin, xmax, ymax in rects:
        for c in ((xmin, ymin), (xmin, ymax), (xmax, ymin), (xmax, ymax)):
            if -_EPS <= c[0] <= W + _EPS and -_EPS <= c[1] <= H + _EPS and not any(_inside(c, r) for r in rects):
                corners.append(c)
    src = [(float(p[0]), float(p[1])) for p in sources]
    dst = [(float(p[0]), float(p[1])) for p in points]
    nodes = src + dst + corners
    n = len(nodes)
    blocked = [any(_inside(p, r) for r in rects) for p in nodes]
    rows, cols, wts = [], [], []
    for i in range(n):
        for j in range(i + 1, n):
            if blocked[i] or blocked[j]:
                continue
            if segment_free(nodes[i], nodes[j], rects):
                w = math.dist(nodes[i], nodes[j])
                rows += [i, j]
                cols += [j, i]
                wts += [max(w, 1e-12), max(w, 1e-12)]  # an explicit zero would be no edge
    graph = csr_matrix((wts, (rows, cols)), shape=(n, n))
    if not src:
        return np.zeros((0, len(dst)))
    d = dijkstra(graph, directed=True, indices=list(range(len(src))))
    out = np.asarray(d[:, len(src):len(src) + len(dst)], dtype=np.float64).reshape(len(src), len(dst))
    for i, p in enumerate(src):  # a point onto itself, or an edge of (almost) zero length
        for j, q in enumerate(dst):
            if math.dist(p, q) < 1e-9 and not blocked[i]:
                out[i, j] = 0.0
    return out
