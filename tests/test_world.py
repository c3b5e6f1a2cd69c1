"""The pure world model (simworld/world.py): eqs. 1-2 with the speed clamp, blocked moves,
captures, robot collisions, phases, sensing, eq. 3 discs, the range model and partitions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from simworld.radio import parse_partition
from simworld.scenario import ObstacleSpec, load_scenario_text
from simworld.world import World
from wire.physics import Physics

V_MAX = Physics().V_max_mps
D_F = Physics().capture_radius_m


def scenario(robots, targets=((25, 15),), obstacles="", params="", size=(30, 20), dt=0.1):
    text = [f'name = "w"\nseed = 1\n[world]\nsize_m = [{size[0]}, {size[1]}]\ndt_s = {dt}\nmax_time_s = 100',
            "[robots]", "positions = [" + ", ".join(f"[{x}, {y}]" for x, y in robots) + "]"]
    for t in targets:
        if isinstance(t, dict):
            text.append("[[targets]]\n" + "\n".join(f"{k} = {v}" for k, v in t.items()))
        else:
            text.append(f"[[targets]]\nposition = [{t[0]}, {t[1]}]")
    text.append(obstacles)
    if params:
        text.append("[params]\n" + params)
    return load_scenario_text("\n".join(text) + "\n", "test")


# -- kinematics --------------------------------------------------------------------------------


@pytest.mark.parametrize("heading, speed", [(0.0, 1.0), (math.pi / 3, 0.7), (-2.5, 1.4), (math.pi, 0.01)])
def test_kinematics_eqs_1_2(heading, speed):
    w = World(scenario([(10.0, 10.0)]))
    w.step({0: (heading, speed)})
    r = w.robots[0]
    assert r.x_m == pytest.approx(10.0 + speed * 0.1 * math.cos(heading), abs=1e-12)
    assert r.y_m == pytest.approx(10.0 + speed * 0.1 * math.sin(heading), abs=1e-12)
    assert r.heading_rad == heading
    assert r.travel_m == pytest.approx(speed * 0.1)
    assert w.tick == 1 and w.time_s == pytest.approx(0.1)


def test_speed_is_clamped_to_v_max_and_zero():
    w = World(scenario([(10.0, 10.0), (10.0, 5.0)]))
    w.step({0: (0.0, 50.0), 1: (0.0, -3.0)})
    assert w.robots[0].x_m == pytest.approx(10.0 + V_MAX * 0.1)
    assert (w.robots[1].x_m, w.robots[1].y_m) == (10.0, 5.0)


def test_robot_without_command_or_with_nan_stands_still():
    w = World(scenario([(10.0, 10.0), (10.0, 5.0)]))
    w.step({1: (float("nan"), 1.0)})
    assert (w.robots[0].x_m, w.robots[0].y_m) == (10.0, 10.0)
    assert (w.robots[1].x_m, w.robots[1].y_m) == (10.0, 5.0)
    assert w.obstacle_collisions == 0


def test_move_into_obstacle_is_blocked_and_counted():
    w = World(scenario([(9.0, 8.0)], obstacles="[[obstacles]]\nrect = [10, 5, 12, 14]"))
    events = w.step({0: (0.0, 1.4)})  # ends at x = 9.14: cell 9, free
    assert w.obstacle_collisions == 0 and w.robots[0].x_m == pytest.approx(9.14)
    for _ in range(3):
        events = w.step({0: (0.0, 1.4)})
    # 9.14 -> 9.28 -> 9.42 -> 9.56 would round into cell 10: that third move is blocked
    assert w.robots[0].x_m == pytest.approx(9.42)
    assert w.obstacle_collisions == 1
    assert [e.kind for e in events] == ["obstacle_collision"] and events[0].data["robot"] == 0
    w.step({0: (math.pi / 2, 1.4)})  # sliding along the wall is fine
    assert w.obstacle_collisions == 1 and w.robots[0].y_m == pytest.approx(8.14)


def test_move_out_of_the_world_is_blocked_and_counted():
    w = World(scenario([(0.05, 10.0)]))
    w.step({0: (math.pi, 1.0)})
    assert w.robots[0].x_m == 0.05 and w.obstacle_collisions == 1


# -- captures and collisions -------------------------------------------------------------------


def test_capture_within_d_f():
    w = World(scenario([(25.0 - D_F - 0.05, 15.0), (5.0, 5.0)]))
    assert w.step({}) == [] and not w.all_foraged  # 1.55 m away: not yet
    events = w.step({0: (0.0, 1.0)})  # now 1.45 m < d_f
    caps = [e for e in events if e.kind == "capture"]
    assert len(caps) == 1 and caps[0].data == {"target": 0, "robot": 0}
    t = w.targets[0]
    assert t.foraged_tick == 2 and t.foraged_by == 0 and not t.open and w.all_foraged
    assert not [e for e in w.step({0: (0.0, 1.0)}) if e.kind == "capture"]  # once only


def test_robot_collision_counted_once_per_contact():
    w = World(scenario([(10.0, 10.0), (11.0, 10.0)]))
    w.step({0: (0.0, 1.4), 1: (math.pi, 1.0)})  # gap 1.0 -> 0.76
    assert w.robot_collisions == 0
    events = w.step({0: (0.0, 1.4), 1: (math.pi, 1.0)})  # gap 0.52
    assert w.robot_collisions == 0 and not events
    events = w.step({0: (0.0, 1.4)})  # gap 0.38 < 0.5: a collision
    assert w.robot_collisions == 1 and events[0].kind == "robot_collision"
    assert events[0].data["robots"] == [0, 1]
    w.step({})  # still touching: not counted again
    assert w.robot_collisions == 1
    w.step({1: (0.0, 1.4)})  # apart again (0.52) ...
    w.step({0: (0.0, 1.4)})  # ... and together again: a second collision
    assert w.robot_collisions == 2
    assert w.min_separation_m == pytest.approx(0.38)


# -- phases ------------------------------------------------------------------------------------

PHASED = dict(
    targets=({"position": "[12, 10]"}, {"position": "[25, 15]", "phase": 1, "delay_s": 0.5},
             {"position": "[2, 18]", "phase": 1}),
    obstacles="[[obstacles]]\nrect = [20, 2, 20, 4]\n[[obstacles]]\nrect = [5, 2, 6, 4]\nphase = 1")


def test_phase_1_appears_only_after_phase_0_is_foraged_with_its_delay():
    w = World(scenario([(10.0, 10.0), (1.0, 1.0)], **PHASED))
    assert [t.target_id for t in w.targets if t.open] == [0]
    assert [t.id for t in w.sense(0).targets] == [0]
    assert w.obstacles[20, 3] and not w.obstacles[5, 3]
    for _ in range(5):
        w.step({})
    assert w.phase == 0 and not w.obstacles[5, 3] and not w.targets[1].appear_s and not w.targets[2].appear_s
    events = []
    while not w.targets[0].foraged_s:
        events += w.step({0: (0.0, 1.0)})
    begun = w.tick
    assert [e.kind for e in events][-2:] == ["capture", "phase"]
    assert w.phase == 1 and w.obstacles[5, 3] and w.obstacles[20, 3]
    assert w.targets[2].open and w.targets[2].appear_s == pytest.approx(begun * 0.1)
    assert not w.targets[1].open  # delay_s = 0.5: five more ticks
    assert {t.id for t in w.sense(1).targets} == {0, 2}
    for k in range(1, 6):
        w.step({})
        assert w.targets[1].open == (k >= 5), k
    assert w.targets[1].appear_s == pytest.approx((begun + 5) * 0.1)
    assert [(t.id, t.open) for t in w.sense(1).targets] == [(0, False), (1, True), (2, True)]


def test_phase_zero_delay_is_respected():
    w = World(scenario([(1.0, 1.0)], targets=({"position": "[12, 10]", "delay_s": 0.3},)))
    assert not w.targets[0].open
    w.step({}), w.step({})
    assert not w.targets[0].open
    w.step({})
    assert w.targets[0].open


# -- sensing and obstacles ---------------------------------------------------------------------


@pytest.mark.parametrize("x, y", [(10.0, 10.0), (14.3, 7.7), (0.0, 0.0), (29.0, 19.0), (3.5, 12.49), (6.51, 6.5)])
def test_sensing_reports_exactly_the_obstacle_cells_within_the_radius(x, y):
    rng = np.random.default_rng(5)
    rects = "\n".join(f"[[obstacles]]\nrect = [{a}, {b}, {a + 1}, {b}]"
                      for a, b in rng.integers(0, 27, size=(60, 2)) if b < 19)
    w = World(scenario([(29.0, 19.0)], targets=((29, 10),), obstacles=rects))
    w.robots[0].x_m, w.robots[0].y_m = x, y  # sensing reads the pose only
    got = np.array(w.sense(0).obstacle_cells, dtype=np.int64).reshape(-1, 2)
    R = Physics().sensing_radius_m
    xs, ys = np.nonzero(w.obstacles)
    want = {(int(a), int(b)) for a, b in zip(xs, ys) if (a - x) ** 2 + (b - y) ** 2 <= R * R}
    assert {tuple(c) for c in got.tolist()} == want and want
    assert got.shape == (len(want), 2)


def test_sensing_radius_is_a_parameter():
    s = scenario([(10.0, 10.0)], obstacles="[[obstacles]]\nrect = [13, 10, 13, 10]", params="sensing_radius_m = 2.5")
    assert len(World(s).sense(0).obstacle_cells) == 0
    s = scenario([(10.0, 10.0)], obstacles="[[obstacles]]\nrect = [13, 10, 13, 10]", params="sensing_radius_m = 3.0")
    assert World(s).sense(0).obstacle_cells == (13, 10)


@pytest.mark.parametrize("xo, yo, lam", [(10.0, 8.0, 9.0), (4.5, 4.5, 2.0), (15.2, 11.7, 20.0), (0.0, 0.0, 6.0)])
def test_disc_obstacle_cells_follow_eq_3(xo, yo, lam):
    mask = ObstacleSpec(disc=(xo, yo, lam)).cells(30, 20)
    for i in range(30):
        for j in range(20):
            gamma = ((i - xo) ** 2 + (j - yo) ** 2) / lam  # eq. 3: Gamma <= 1 is the obstacle
            assert mask[i, j] == (gamma <= 1.0), (i, j, gamma)
    s = scenario([(29.0, 19.0)], targets=((28, 0),), obstacles=f"[[obstacles]]\ndisc = [{xo}, {yo}, {lam}]")
    assert (World(s).obstacles == mask).all()


def test_rect_obstacle_is_inclusive_and_clipped():
    mask = ObstacleSpec(rect=(27, 18, 40, 40)).cells(30, 20)
    assert mask.sum() == 3 * 2 and mask[27, 18] and mask[29, 19]


# -- range model -------------------------------------------------------------------------------


def test_in_range_respects_the_comm_radius():
    s = scenario([(1.0, 1.0), (6.0, 1.0), (12.0, 1.0), (1.0, 7.01)], params="comm_radius_m = 6.0")
    w = World(s)
    assert w.in_range(0) == [1]  # 5 m; 6.01 m to robot 3 is out
    assert w.in_range(1) == [0, 2]  # exactly 6 m to robot 2 is in
    assert w.in_range(3) == []
    assert w.sense(1).in_range == (0, 2)
    w.kill(0)
    assert w.in_range(1) == [2] and w.live_ids == [1, 2, 3]
    assert 0 not in [p[0] for p in w.poses()]


def test_in_range_respects_a_half_plane_partition():
    w = World(scenario([(1.0, 1.0), (4.0, 1.0), (6.0, 1.0), (8.0, 3.0)]))
    assert w.in_range(0) == [1, 2, 3]
    w.set_partition(parse_partition("x<5"))
    assert w.in_range(0) == [1] and w.in_range(1) == [0]
    assert w.in_range(2) == [3] and w.in_range(3) == [2]
    w.step({1: (0.0, 1.4)})  # 4.14: still left
    assert w.in_range(1) == [0]
    w.set_partition(parse_partition("y<2"))
    assert w.in_range(3) == [] and w.in_range(0) == [1, 2]
    w.set_partition(None)
    assert w.in_range(3) == [0, 1, 2]
