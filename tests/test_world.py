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


# -- dropped robots' bodies (a robot cut off, paused or hung is still there) --------------------


def test_a_dropped_robot_is_a_body_held_still_and_a_collision_counts_when_it_happens():
    """Robot 1 is dropped (its liveliness lost): no command moves it, it is heard by nobody, and
    robot 0 driving into where it stands collides at that tick; its revival adds no collision."""
    w = World(scenario([(10.0, 10.0), (11.0, 10.0)]))
    w.drop(1)
    w.step({0: (0.0, 0.0), 1: (0.0, 1.4)})  # a dropped robot's command (a stale one) is not applied
    assert (w.robots[1].x_m, w.robots[1].y_m) == (11.0, 10.0)
    assert w.live_ids == [0] and w.body_ids == [0, 1] and w.in_range(0) == []
    assert [p[0] for p in w.poses()] == [0]  # the trajectory is of live robots, as before
    w.step({0: (0.0, 1.4)})  # gap 0.86
    events = w.step({0: (0.0, 1.4)})  # gap 0.72
    assert w.robot_collisions == 0 and not events
    w.step({0: (0.0, 1.4)})
    events = w.step({0: (0.0, 1.4)})  # gap 0.44 < 0.5: it drove into the body
    assert w.robot_collisions == 1 and [e.data["robots"] for e in events] == [[0, 1]]
    assert w.min_separation_m == pytest.approx(0.44)
    w.revive(1)
    assert w.step({}) == [] and w.robot_collisions == 1  # counted once, when it happened
    assert w.live_ids == [0, 1] and (w.robots[1].x_m, w.robots[1].y_m) == (11.0, 10.0)


def test_a_live_robot_senses_the_bodies_it_does_not_hear_within_the_sensing_radius():
    w = World(scenario([(10.0, 10.0), (11.0, 10.0), (18.0, 10.0), (18.0, 10.6), (4.0, 10.0)]))
    assert all(w.sense(i).bodies == () for i in w.live_ids)  # everyone live and heard: nothing
    w.drop(1)
    w.drop(2)
    w.drop(3)
    sense = w.sense(0)
    assert 1 not in sense.in_range
    assert [(b.id, b.x_m, b.y_m) for b in sense.bodies] == [(1, 11.0, 10.0), (2, 18.0, 10.0)]  # 8 m: in; 8.02 m: out
    assert [b.id for b in w.sense(4).bodies] == [1]  # 7 m; 14 m to 2 and 3 is out of sensing
    w.revive(2)
    assert [b.id for b in w.sense(0).bodies] == [1]  # heard again: its beacon says where it is


def test_a_robot_cut_off_by_a_partition_is_sensed_as_a_body():
    w = World(scenario([(9.0, 10.0), (11.0, 10.0), (2.0, 10.0)]))
    w.set_partition(parse_partition("x<10"))
    assert [(b.id, b.x_m) for b in w.sense(0).bodies] == [(1, 11.0)]
    assert [b.id for b in w.sense(1).bodies] == [0]  # 9 m to robot 2: beyond sensing
    assert w.sense(2).bodies == ()  # it hears robot 0; robot 1 is 9 m away


def test_a_removed_robot_is_off_the_field():
    """A kill fault's robot: once removed its body neither collides nor is sensed."""
    w = World(scenario([(10.0, 10.0), (11.0, 10.0)]))
    w.remove(1)
    assert w.live_ids == [0] and w.body_ids == [0] and w.sense(0).bodies == ()
    for _ in range(8):
        w.step({0: (0.0, 1.4)})
    assert w.robots[0].x_m > 11.0 and w.robot_collisions == 0


@pytest.mark.parametrize("note_first", [True, False])
def test_a_killed_robot_leaves_the_field_once_dropped_and_a_replay_agrees(note_first):
    """A kill fault's note and the robot's liveliness loss reach simworld in either order (the
    processes runtime); the body leaves the field once both are in, and a resumed simworld's
    replay of the tick log (``WorldSession.replay``) ends with the same bodies."""
    from simworld.session import WorldSession
    from wire.ticklog import TickRecord

    records: list[dict] = []
    sc = scenario([(10.0, 10.0), (11.0, 10.0), (14.0, 10.0)])
    session = WorldSession(sc, records.append, {})
    session.advance({})
    session.kill(2, "liveliness_lost")  # dropped, never killed: its body stays
    if note_first:
        session.note("fault", fault_kind="kill", robots=[1])
        session.leave(1)
        assert session.world.body_ids == [0, 1, 2]  # still live: the world has not dropped it yet
        session.advance({})
        session.kill(1, "liveliness_lost")
    else:
        session.kill(1, "liveliness_lost")
        assert session.world.body_ids == [0, 1, 2]  # dropped: a body until the kill's note comes
        session.advance({})
        session.note("fault", fault_kind="kill", robots=[1])
        session.leave(1)
    assert session.world.body_ids == [0, 2] and session.world.live_ids == [0]
    session.advance({})
    session.advance({})
    assert records[-1]["bodies"] == [[2, 14.0, 10.0, math.pi / 2]]  # logged: not a pose, not hashed
    again = WorldSession(sc, lambda rec: None, {}, write_header=False)
    for rec in records[1:]:
        again.replay(TickRecord.of(rec))
    assert again.world.body_ids == [0, 2] and again.world.live_ids == [0]
    assert again.trajectory.hexdigest() == session.trajectory.hexdigest()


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
    w.drop(0)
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
