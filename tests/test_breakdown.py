"""Where a mission's time goes (coordinator/bench/breakdown.py), its continuum geodesics
(coordinator/bench/geodesic.py) and the bottleneck-optimal assignment (coordinator/bench/bounds.py)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coordinator.bench.bounds import bottleneck_assignment, bottleneck_time_s, grid_distances, obstacle_grid
from coordinator.bench.breakdown import TERMS, case_breakdown, mean_breakdown
from coordinator.bench.geodesic import geodesic_distances, segment_free
from wire.ticklog import TickLogWriter

WORLD = (40, 40)
PHYSICS = {"V_max_mps": 1.4, "sensing_radius_m": 8.0, "comm_radius_m": 100.0, "capture_radius_m": 1.5,
           "robot_collision_m": 0.5}


def test_geodesic_is_the_straight_line_in_open_space():
    d = geodesic_distances([(1.0, 2.0), (30.0, 5.0)], [(10.0, 14.0)], [], WORLD)
    assert d[0, 0] == pytest.approx(15.0) and d[1, 0] == pytest.approx(math.hypot(20, 9))


def test_geodesic_bends_round_a_wall_at_its_corners():
    wall = [[10, 0, 11, 20]]  # cells x 10..11, y 0..20: the squares span x 9.5..11.5, y -0.5..20.5
    d = geodesic_distances([(5.0, 5.0)], [(16.0, 5.0)], wall, WORLD)[0, 0]
    corner_a, corner_b = (9.5, 20.5), (11.5, 20.5)
    expect = math.dist((5, 5), corner_a) + 2.0 + math.dist(corner_b, (16, 5))
    assert d == pytest.approx(expect)
    assert not segment_free((5, 5), (16, 5), [(9.5, -0.5, 11.5, 20.5)])
    assert segment_free((9.5, 0.0), (9.5, 30.0), [(9.5, -0.5, 11.5, 20.5)])  # grazing an edge is free


def test_geodesic_of_a_point_in_an_obstacle_or_walled_off_is_inf():
    d = geodesic_distances([(10.0, 10.0), (2.0, 2.0)], [(30.0, 30.0)], [[9, 9, 11, 11], [0, 5, 39, 5]], WORLD)
    assert math.isinf(d[0, 0]) and math.isinf(d[1, 0])  # inside a block; below a wall across the world


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000))
def test_geodesic_never_beats_the_straight_line_nor_loses_to_the_octile_grid(seed):
    rng = np.random.default_rng(seed)
    x0, y0 = (int(v) for v in rng.integers(5, 25, 2))
    wall = [[x0, y0, x0 + int(rng.integers(0, 10)), y0 + 1]] if rng.random() < 0.5 else \
        [[x0, y0, x0 + 1, y0 + int(rng.integers(0, 10))]]
    grid = obstacle_grid(wall, WORLD)
    pts = []
    while len(pts) < 2:
        p = rng.integers(0, 40, 2)
        if not grid[p[0], p[1]] and not grid[max(p[0] - 1, 0):p[0] + 2, max(p[1] - 1, 0):p[1] + 2].any():
            pts.append((float(p[0]), float(p[1])))
    g = geodesic_distances([pts[0]], [pts[1]], wall, WORLD)[0, 0]
    octile = grid_distances(grid, [pts[1]])[0][int(pts[0][0]), int(pts[0][1])]
    assert math.dist(*pts) - 1e-9 <= g <= octile + 1e-9


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 3), st.integers(0, 3), st.integers(0, 10_000))
def test_bottleneck_assignment_is_the_brute_force_bottleneck(q, extra, seed):
    m = q + extra
    cost = np.random.default_rng(seed).integers(0, 20, (q, m)).astype(float)
    value, assign = bottleneck_assignment(cost)
    best = min(max(cost[h, perm[h]] for h in range(q)) for perm in itertools.permutations(range(m), q))
    assert value == best
    assert sorted(assign) == list(range(q)) and len(set(assign.values())) == q
    assert max(cost[h, r] for h, r in assign.items()) == best
    robots = [(float(i), 0.0) for i in range(m)]
    assert bottleneck_time_s(robots, [(0.0, 0.0)] * q, None, 0.0, 1.0) == bottleneck_assignment(
        np.abs(np.arange(m, dtype=float))[None, :].repeat(q, axis=0))[0]


def _synthetic_run(path, pilot_steps, dt=0.1, forager_x=2.0):
    """A tick log of two robots heading for one target at (30, 10): robot 0 (the pilot, from
    (5, 10)) moves ``pilot_steps[k]`` metres along +x at tick k; robot 1 (a forager, from
    (``forager_x``, 10)) stays. The capture is logged on the tick the pilot comes within d_f."""
    path.mkdir()
    log = TickLogWriter(path / "ticks.log")
    log.write({"k": "header", "scenario": "synthetic", "seed": 0, "robots": [0, 1], "dt_s": dt, "world": list(WORLD),
               "targets": [[0, 30.0, 10.0, 0, 0.0]], "obstacles": [], "physics": PHYSICS, "method": "shoal"})
    x = 5.0
    for k in range(len(pilot_steps) + 1):
        captured = 30.0 - x <= 1.5 + 1e-9
        step = pilot_steps[k] if k < len(pilot_steps) else 0.0
        cmds = [] if captured else [[0, 0.0, step / dt, 1, 0, True, 0, 1],
                                    [1, 0.0, 0.0, 1, 0, False, 0, 1]]
        ev = [{"kind": "capture", "t": k, "s": k * dt, "target": 0, "robot": 0}] if captured else []
        log.write({"k": "tick", "t": k, "s": k * dt, "poses": [[0, x, 10.0, 0.0], [1, forager_x, 10.0, 0.0]],
                   "cmds": cmds, "ev": ev})
        if captured:
            break
        x += step
    log.write({"k": "end", "reason": "foraged", "t": k, "s": k * dt})
    return {"robots": [[5.0, 10.0], [forager_x, 10.0]], "targets": [[30.0, 10.0]], "obstacles": []}


def test_breakdown_of_a_straight_run_names_each_loss(tmp_path):
    """Pilot (the group's nearest member) waits 1 s, stops 1 s on the way, otherwise drives at
    1.0 m/s: start-up 1 s, waiting 1 s, speed (1 - 1/1.4) s per metre, no path or pilot loss."""
    dt, v = 0.1, 1.0
    way = 25.0 - 1.5
    steps = [0.0] * 10 + [v * dt] * 100 + [0.0] * 10 + [v * dt] * int(round((way - 10.0) / (v * dt)))
    case = _synthetic_run(tmp_path / "run", steps)
    bound_s = 20.0
    b = case_breakdown(tmp_path / "run", case, bound_s)
    t = b["terms_s"]
    assert b["pilot"] == 0 and b["last_target"] == 0 and b["group"] == [0, 1]
    assert b["mission_time_s"] == pytest.approx(len(steps) * dt)
    assert t["pilot_choice"] == pytest.approx(0.0) and t["assignment"] == pytest.approx(0.0)
    assert t["last_group"] == pytest.approx(0.0)
    assert t["bound_metric"] == pytest.approx(way / 1.4 - bound_s)
    assert t["start_up"] == pytest.approx(1.0)
    assert t["path"] == pytest.approx(0.0, abs=1e-9)
    assert t["waiting"] == pytest.approx(1.0)
    assert t["speed"] == pytest.approx(way / v - way / 1.4)
    assert sum(t.values()) == pytest.approx(b["gap_s"]) and abs(b["residual_s"]) < 1e-9
    assert b["pilot_mean_speed_over_vmax"] == pytest.approx((way / (way / v + 1.0)) / 1.4)
    m = mean_breakdown([b, None, b])
    assert m["cases"] == 2 and m["accounted"] == pytest.approx(1.0) and set(m["terms_s"]) == set(TERMS)


def test_breakdown_charges_a_far_pilot_to_pilot_choice(tmp_path):
    """The forager starts 3 m nearer the target than the pilot: 3 m / V_max is the pilot-choice
    term, and the nearest member is what the SOM's bottleneck and the optimum both use."""
    steps = [0.1] * 235
    case = _synthetic_run(tmp_path / "run", steps, forager_x=8.0)
    b = case_breakdown(tmp_path / "run", case, 10.0)
    t = b["terms_s"]
    assert t["pilot_choice"] == pytest.approx(3.0 / 1.4)
    assert t["assignment"] == pytest.approx(0.0) and t["last_group"] == pytest.approx(0.0)
    assert t["speed"] == pytest.approx(23.5 / 1.0 - 23.5 / 1.4) and t["waiting"] == pytest.approx(0.0)
    assert sum(t.values()) == pytest.approx(b["gap_s"])


def test_no_breakdown_for_a_run_that_did_not_forage(tmp_path):
    case = _synthetic_run(tmp_path / "run", [0.1] * 30)  # ends before the capture
    assert case_breakdown(tmp_path / "run", case, 10.0) is None
