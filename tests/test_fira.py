"""FIRA baseline (agent/core/fira.py, algorithms.md §1.3): the two-target case finishes with the unit-bearing
reading of eq. 20; the literal relative-position reading does not; the safe step never enters an obstacle."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent.core.fira import FiraBrain, prioritized_sum, safe_command
from agent.core.params import BrainParams
from agent.core.percept import NeighbourPose, Observation
from wire.messages import Target as TargetInfo
from wire.physics import Physics

DT_S = 0.1
WORLD = (70, 70)


def run_fira(robots, targets, *, obstacles=None, seed=0, max_ticks=2000, reading="unit"):
    """Drive one FiraBrain per robot: x += v dt cos(theta), y += v dt sin(theta); neighbours = all others;
    a target is captured when a robot is within d_f. Returns (completion tick or None, travel per robot,
    number of moves into an obstacle cell)."""
    params = BrainParams()
    d_f = Physics().capture_radius_m
    R = Physics().sensing_radius_m
    grid = np.zeros(WORLD, dtype=bool) if obstacles is None else obstacles
    ss = np.random.SeedSequence(seed)
    brains = [FiraBrain(i, params, WORLD, DT_S, np.random.default_rng(s), foraging_reading=reading)
              for i, s in enumerate(ss.spawn(len(robots)))]
    pos = np.array(robots, dtype=np.float64)
    head = np.full(len(robots), math.pi / 2)
    open_ = [True] * len(targets)
    travel = np.zeros(len(robots))
    bad = 0
    ox, oy = np.nonzero(grid)
    for tick in range(1, max_ticks + 1):
        tinfo = tuple(TargetInfo(h, float(x), float(y), open_[h]) for h, (x, y) in enumerate(targets))
        cmds = []
        for i, b in enumerate(brains):
            near = (ox - pos[i, 0]) ** 2 + (oy - pos[i, 1]) ** 2 <= R * R
            cells = np.stack([ox[near], oy[near]], axis=1).astype(np.int64)
            nbrs = tuple(NeighbourPose(k, float(pos[k, 0]), float(pos[k, 1]), float(head[k]))
                         for k in range(len(robots)) if k != i)
            obs = Observation(tick, float(pos[i, 0]), float(pos[i, 1]), float(head[i]), cells, tinfo, nbrs)
            cmds.append(b.step(obs))
        for i, c in enumerate(cmds):
            assert 0.0 <= c.speed_mps <= 1.4 + 1e-12
            step = c.speed_mps * DT_S * np.array([math.cos(c.heading_rad), math.sin(c.heading_rad)])
            pos[i] += step
            travel[i] += float(np.hypot(*step))
            head[i] = c.heading_rad
            cx, cy = int(round(pos[i, 0])), int(round(pos[i, 1]))
            if not (0 <= pos[i, 0] <= WORLD[0] - 1 and 0 <= pos[i, 1] <= WORLD[1] - 1) or grid[cx, cy]:
                bad += 1
        for h, (x, y) in enumerate(targets):
            if open_[h] and np.min(np.hypot(pos[:, 0] - x, pos[:, 1] - y)) <= d_f:
                open_[h] = False
        if not any(open_):
            return tick, travel, bad
    return None, travel, bad


def start_cluster():
    return [(30.0 + 3 * (k % 3), 10.0 + 3 * (k // 3)) for k in range(9)]


def test_two_targets_finish_unit_reading():
    tick, travel, bad = run_fira(start_cluster(), [(11.0, 41.0), (62.0, 41.0)], seed=1)
    assert tick is not None, "FIRA never foraged both targets"
    assert bad == 0
    # the whole school visits one target then the other: far longer than the straight line to the nearest
    assert travel.mean() > 50.0
    assert tick * DT_S < 120.0


def test_two_targets_with_bar_obstacle_finish_without_collision():
    grid = np.zeros(WORLD, dtype=bool)
    grid[30:60, 25:27] = True  # a 30 x 2 bar across the right half of the way up
    tick, travel, bad = run_fira(start_cluster(), [(11.0, 41.0), (62.0, 41.0)], obstacles=grid, seed=2)
    assert tick is not None
    assert bad == 0


def test_literal_reading_stalls():
    tick, _, _ = run_fira(start_cluster(), [(11.0, 41.0), (62.0, 41.0)], seed=1, max_ticks=1500,
                          reading="literal")
    assert tick is None


def test_prioritized_sum_budget():
    a, b, c = np.array([1.5, 0.0]), np.array([0.0, 1.0]), np.array([5.0, 5.0])
    out = prioritized_sum([a, b, c], 2.0)
    np.testing.assert_allclose(out, [1.5, 0.5])
    np.testing.assert_allclose(prioritized_sum([a, np.zeros(2), b], 3.0), [1.5, 1.0])


def test_safe_command_slides_and_stops():
    grid = np.zeros((10, 10), dtype=bool)
    grid[5, :] = True  # a wall at x = 5
    c = safe_command(4.45, 2.0, math.pi / 4, 1.4, 0.1, grid)  # end x = 4.549 -> cell 5: slide along y
    assert c.speed_mps > 0 and abs(c.heading_rad - math.pi / 2) < 1e-12
    c = safe_command(4.45, 2.0, 0.0, 1.4, 0.1, grid)  # straight into the wall: stop
    assert c.speed_mps == 0.0
    c = safe_command(0.05, 0.05, -3 * math.pi / 4, 1.4, 0.1, grid)  # out of the world corner: stop
    assert c.speed_mps == 0.0
    c = safe_command(2.0, 2.0, 0.3, 1.4, 0.1, grid)  # free: unchanged
    assert c.speed_mps == 1.4 and c.heading_rad == 0.3


def test_obstacle_memory_objects_and_forgetting():
    params = BrainParams()
    b = FiraBrain(0, params, (30, 30), DT_S, np.random.default_rng(0))
    cells = np.array([[10, 10], [10, 11], [14, 10]], dtype=np.int64)
    t = (TargetInfo(0, 25.0, 25.0, True),)
    b.step(Observation(0, 10.0, 5.0, 0.0, cells, t, ()))
    assert b.obstacle_memory.sum() == 3
    b._refresh_objects()
    assert len(b._obj_starts) == 2  # two obstacle objects
    # remembered out of range; then sensed free when in range again
    b.step(Observation(1, 25.0, 5.0, 0.0, np.zeros((0, 2), np.int64), t, ()))
    assert b.obstacle_memory.sum() == 3
    b.step(Observation(2, 10.0, 8.0, 0.0, np.zeros((0, 2), np.int64), t, ()))
    assert b.obstacle_memory.sum() == 0


def test_foraged_target_dropped_and_deterministic():
    params = BrainParams()
    obs = Observation(0, 5.0, 5.0, 0.0, np.zeros((0, 2), np.int64),
                      (TargetInfo(0, 20.0, 5.0, True), TargetInfo(1, 5.0, 20.0, False)), ())
    c1 = FiraBrain(0, params, WORLD, DT_S, np.random.default_rng(7)).step(obs)
    c2 = FiraBrain(0, params, WORLD, DT_S, np.random.default_rng(7)).step(obs)
    assert c1 == c2
    assert abs(c1.heading_rad) < 0.1 and c1.speed_mps == pytest.approx(1.4)
    b = FiraBrain(0, params, WORLD, DT_S, np.random.default_rng(7))
    b.step(obs)
    closed = Observation(1, 5.0, 5.0, 0.0, np.zeros((0, 2), np.int64), (TargetInfo(0, 20.0, 5.0, False),), ())
    assert b.step(closed).speed_mps == 0.0
