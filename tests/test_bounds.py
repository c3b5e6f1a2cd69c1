"""Lower bounds of the comparison bench (coordinator/bench/bounds.py, algorithms.md §4.3)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coordinator.bench.bounds import (
    bottleneck_time_s,
    coverage_min_sum_travel_m,
    grid_distances,
    obstacle_grid,
    random_case,
    robot_target_distances,
)


def octile(dx, dy):
    dx, dy = abs(dx), abs(dy)
    return max(dx, dy) + (math.sqrt(2) - 1) * min(dx, dy)


def test_octile_on_open_grid():
    grid = np.zeros((15, 12), dtype=bool)
    d = grid_distances(grid, [(3.0, 4.0), (14.2, 0.4)])
    assert d.shape == (2, 15, 12)
    for x in range(15):
        for y in range(12):
            assert d[0, x, y] == pytest.approx(octile(x - 3, y - 4))
            assert d[1, x, y] == pytest.approx(octile(x - 14, y - 0))


def test_longer_around_a_wall_and_no_corner_cutting():
    grid = obstacle_grid([[5, 0, 5, 8]], (11, 11))  # wall x = 5, y = 0..8; gap at y = 9, 10
    d = grid_distances(grid, [(2.0, 2.0)])[0]
    assert np.isinf(d[5, 3])
    assert d[8, 2] > octile(6, 0) + 5
    # the shortest way goes (4, 9) -> (5, 9) -> (6, 9): the wall end (5, 8) may not be cut diagonally
    assert d[8, 2] == pytest.approx(d[6, 9] + octile(2, 7))
    assert d[6, 9] == pytest.approx(d[5, 9] + 1.0)
    assert d[5, 9] == pytest.approx(d[4, 9] + 1.0)
    assert d[5, 9] == pytest.approx(octile(1, 6) + math.sqrt(2) + 1.0)  # (2,2) -> (3,8) -> (4,9) -> (5,9)
    # two diagonal obstacle cells block the diagonal between them
    g2 = obstacle_grid([[1, 0, 1, 0], [0, 1, 0, 1]], (3, 3))
    d2 = grid_distances(g2, [(0.0, 0.0)])[0]
    assert np.isinf(d2[1, 1]) and np.isinf(d2[2, 2])


def test_unreachable_and_target_in_obstacle():
    grid = obstacle_grid([[5, 0, 5, 10]], (11, 11))
    d = grid_distances(grid, [(2.0, 2.0), (5.0, 5.0)])
    assert np.isinf(d[0, 8, 2]) and np.isinf(d[1]).all()
    assert coverage_min_sum_travel_m([[1, 1], [8, 2]], [[2, 2], [3, 3]], d[:1].repeat(2, 0), 0.0) == math.inf


def brute_coverage(C):
    m, q = C.shape
    best = math.inf
    for assign in itertools.product(range(q), repeat=m):
        if len(set(assign)) == q:
            best = min(best, sum(C[i, h] for i, h in enumerate(assign)))
    return best / m


def brute_bottleneck(C):
    m, q = C.shape
    return min(max(C[p[h], h] for h in range(q)) for p in itertools.permutations(range(m), q))


pts = st.tuples(st.floats(0, 30, allow_nan=False), st.floats(0, 30, allow_nan=False))


@settings(max_examples=60, deadline=None)
@given(st.lists(pts, min_size=1, max_size=6), st.lists(pts, min_size=1, max_size=3), st.floats(0, 3))
def test_coverage_and_bottleneck_match_brute_force_euclidean(robots, targets, d_f):
    if len(robots) < len(targets):
        with pytest.raises(ValueError):
            coverage_min_sum_travel_m(robots, targets, None, d_f)
        return
    C = np.maximum(robot_target_distances(robots, targets, None) - d_f, 0.0)
    cov = coverage_min_sum_travel_m(robots, targets, None, d_f)
    assert cov == pytest.approx(brute_coverage(C), abs=1e-9)
    # <= every feasible assignment, >= the unconstrained (Voronoi) mean
    assert cov >= C.min(axis=1).mean() - 1e-9
    t = bottleneck_time_s(robots, targets, None, d_f, 1.4)
    assert t == pytest.approx(brute_bottleneck(C) / 1.4, abs=1e-9)


def test_bounds_on_grid_case():
    case = random_case(np.random.default_rng(3), robots=5, targets=2)
    grid = obstacle_grid(case["obstacles"], (70, 70))
    dist = grid_distances(grid, case["targets"])
    C = np.maximum(robot_target_distances(case["robots"], case["targets"], dist) - 1.5, 0.0)
    assert coverage_min_sum_travel_m(case["robots"], case["targets"], dist, 1.5) == pytest.approx(brute_coverage(C))
    assert bottleneck_time_s(case["robots"], case["targets"], dist, 1.5, 1.4) == pytest.approx(
        brute_bottleneck(C) / 1.4)
    # grid distances are never shorter than the straight line
    E = robot_target_distances(case["robots"], case["targets"], None)
    assert np.all(C + 1.5 >= E - 1e-9)


@pytest.mark.parametrize("seed", range(8))
def test_random_case_constraints(seed):
    rng = np.random.default_rng(seed)
    case = random_case(rng)
    R, T, obs = np.array(case["robots"]), np.array(case["targets"]), case["obstacles"]
    assert R.shape == (9, 2) and T.shape == (2, 2) and 1 <= len(obs) <= 2
    grid = obstacle_grid(obs, (70, 70))
    for x0, y0, x1, y1 in obs:
        assert all(isinstance(v, int) for v in (x0, y0, x1, y1))
        assert 0 <= x0 <= x1 < 70 and 0 <= y0 <= y1 < 70
        assert sorted((x1 - x0 + 1, y1 - y0 + 1)) == [2, 30]
    cells = np.argwhere(grid).astype(float)

    def clearance(p):
        near = np.clip(p, cells - 0.5, cells + 0.5)
        return np.min(np.hypot(*(near - p).T))

    assert all(clearance(p) >= 1.0 for p in R)
    assert all(clearance(p) >= 2.0 for p in T)
    assert min(np.hypot(*(a - b)) for a, b in itertools.combinations(R, 2)) >= 1.0
    assert np.ptp(R[:, 0]) < 20 and np.ptp(R[:, 1]) < 20
    dist = grid_distances(grid, T)
    assert np.all(np.isfinite(robot_target_distances(R, T, dist)))
    # targets >= 10 m from the robots' bounding box (inside the region)
    for t in T:
        dx = max(R[:, 0].min() - t[0], t[0] - R[:, 0].max(), 0)
        dy = max(R[:, 1].min() - t[1], t[1] - R[:, 1].max(), 0)
        assert math.hypot(dx, dy) >= 10.0
    assert random_case(np.random.default_rng(seed)) == case  # pure function of the rng
