"""The shoal brain (agent/core/brain.py), its patch geometry and obstacle memory (patch.py),
driven in closed loop by a tiny kinematic integrator (eqs. 1-2) written here."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from agent.core.brain import ShoalBrain
from agent.core.params import BrainParams
from wire.physics import Physics
from agent.core.patch import ObstacleMemory, Patch
from agent.core.percept import NeighbourPose, Observation, Role

DT = 0.1
PARAMS = BrainParams()
PHYSICS = Physics()


def sensed(world_obst: np.ndarray, x: float, y: float, R: float) -> np.ndarray:
    xs, ys = np.nonzero(world_obst)
    near = np.hypot(xs - x, ys - y) <= R
    return np.stack([xs[near], ys[near]], axis=1).astype(np.int64)


def pilot_role(target_xy, target_id=7, holding=False):
    return Role(epoch=0, group=target_id, pilot_id=0, target_id=target_id, target_xy_m=target_xy,
                holding=holding)


def run_pilot(world_obst, start, target, ticks, params=PARAMS):
    W, H = world_obst.shape
    brain = ShoalBrain(0, params, (W, H), DT)
    x, y = start
    th = 0.0
    traj = []
    for t in range(ticks):
        obs = Observation(t, x, y, th, sensed(world_obst, x, y, PHYSICS.sensing_radius_m),
                          (), (), pilot_role(target))
        cmd = brain.step(obs)
        assert 0.0 <= cmd.speed_mps <= PHYSICS.V_max_mps
        th = cmd.heading_rad
        x += cmd.speed_mps * DT * math.cos(th)
        y += cmd.speed_mps * DT * math.sin(th)
        traj.append((x, y))
        assert 0.0 <= x <= W - 1 and 0.0 <= y <= H - 1
        assert not world_obst[round(x), round(y)], f"entered an obstacle cell at tick {t}"
        if math.hypot(x - target[0], y - target[1]) < 1.0:
            return t, traj
    return None, traj


def test_pilot_reaches_target_around_wall():
    world = np.zeros((30, 30), bool)
    world[15, 5:25] = True
    t, traj = run_pilot(world, (5.0, 15.0), (25.0, 15.0), 600)
    assert t is not None
    # it went around the wall: some point beyond the wall's end
    assert max(abs(p[1] - 15.0) for p in traj) >= 9.5


def test_pilot_reaches_target_beyond_patch_around_wall():
    world = np.zeros((70, 70), bool)
    world[35, 20:50] = True
    t, _ = run_pilot(world, (5.0, 35.0), (65.0, 35.0), 1500)
    assert t is not None


def run_forager(start, pilot, ticks, params=PARAMS, extra=()):
    brain = ShoalBrain(1, params, (70, 70), DT)
    x, y = start
    th = 0.0
    dists, alphas = [], []
    nbs = (NeighbourPose(0, *pilot),) + tuple(extra)
    for t in range(ticks):
        role = Role(epoch=0, group=3, pilot_id=0, target_id=3, target_xy_m=(60.0, 60.0),
                    pilot_xy_m=pilot)
        cmd = brain.step(Observation(t, x, y, th, np.zeros((0, 2), np.int64), (), nbs, role))
        th = cmd.heading_rad
        x += cmd.speed_mps * DT * math.cos(th)
        y += cmd.speed_mps * DT * math.sin(th)
        dists.append(math.hypot(x - pilot[0], y - pilot[1]))
        alphas.append(brain.alpha_A)
    return np.array(dists), np.array(alphas), brain


@pytest.mark.parametrize("start", [(25.0, 35.0), (12.0, 30.0), (5.0, 5.0)])
def test_forager_approaches_pilot_and_settles(start):
    pilot = (35.0, 35.0)
    d, alpha, _ = run_forager(start, pilot, 1500)
    assert d.min() >= 0.5
    assert d[0] > d[-1]
    tail = d[-300:]
    assert tail.min() >= 0.5 * PARAMS.force.R_d_m and tail.max() <= 1.5 * PARAMS.force.R_d_m
    assert np.all((alpha >= 0.0) & (alpha <= 1.0))


def test_forager_alpha_grows_when_alone_and_far():
    d, alpha, brain = run_forager((5.0, 5.0), (60.0, 60.0), 20)
    U = PARAMS.force.U_per_s * DT
    assert alpha[0] == pytest.approx(PARAMS.force.alpha_A0 + U)
    assert np.all(np.diff(alpha) > 0)
    assert set(brain.fields()) == {"attraction", "repulsion"}


def test_hold_cases():
    brain = ShoalBrain(1, PARAMS, (20, 20), DT)
    base = dict(tick=0, x_m=5.0, y_m=5.0, heading_rad=0.7, obstacle_cells=np.zeros((0, 2), np.int64),
                targets=(), neighbours=())
    for role in (None, pilot_role((15.0, 15.0), holding=True),
                 Role(0, 0, pilot_id=4, target_id=0, target_xy_m=(15.0, 15.0), pilot_xy_m=None)):
        cmd = brain.step(Observation(role=role, **base))
        assert cmd.speed_mps == 0.0 and cmd.heading_rad == 0.7


def test_determinism_bit_identical():
    world = np.zeros((40, 40), bool)
    world[20, 10:30] = True

    def commands():
        brains = [ShoalBrain(i, PARAMS, (40, 40), DT) for i in (0, 1)]
        poses = [[5.0, 20.0, 0.0], [3.0, 24.0, 0.0]]
        out = []
        for t in range(80):
            roles = [pilot_role((35.0, 20.0)),
                     Role(0, 7, pilot_id=0, target_id=7, target_xy_m=(35.0, 20.0),
                          pilot_xy_m=(poses[0][0], poses[0][1]))]
            cmds = []
            for k, b in enumerate(brains):
                x, y, th = poses[k]
                other = poses[1 - k]
                obs = Observation(t, x, y, th, sensed(world, x, y, 8.0), (),
                                  (NeighbourPose(1 - k, other[0], other[1]),), roles[k])
                cmds.append(b.step(obs))
            for k, c in enumerate(cmds):
                poses[k][2] = c.heading_rad
                poses[k][0] += c.speed_mps * DT * math.cos(c.heading_rad)
                poses[k][1] += c.speed_mps * DT * math.sin(c.heading_rad)
                out.append((c.heading_rad, c.speed_mps))
        return out, brains[1].fields()

    a, fa = commands()
    b, fb = commands()
    assert a == b
    for k in fa:
        assert fa[k][1] == fb[k][1]
        assert np.array_equal(fa[k][0], fb[k][0])


def test_patch_projects_source_beyond_border():
    patch = Patch((30, 30), 20, (70, 70))
    assert patch.origin == (10, 10) and patch.shape == (41, 41)
    # inside the patch: its own cell
    assert patch.project_source((42.3, 25.6)) == (32, 16)
    # beyond: on the border, along the line (Chebyshev clamp)
    i, j = patch.project_source((70.0, 40.0))  # offset (40, 10) -> (20, 5)
    assert (i, j) == (40, 25)
    i, j = patch.project_source((0.0, 60.0))  # offset (-30, 30) -> corner
    assert (i, j) == (0, 40)
    i, j = patch.project_source((33.0, -0.0))  # offset (3, -30) -> (2, -20)
    assert (i, j) == (22, 0)


def test_brain_target_field_peaks_on_border_for_far_target():
    brain = ShoalBrain(0, PARAMS, (70, 70), DT)
    obs = Observation(0, 10.0, 10.0, 0.0, np.zeros((0, 2), np.int64), (), (), pilot_role((65.0, 10.0)))
    cmd = brain.step(obs)
    act, origin = brain.fields()["target"]
    peak = np.unravel_index(np.argmax(act), act.shape)
    assert (peak[0] + origin[0], peak[1] + origin[1]) == (30, 10)
    assert act.max() == pytest.approx(0.729, rel=1e-2)  # warmed up on the first tick
    assert cmd.heading_rad == pytest.approx(0.0, abs=1e-9) and cmd.speed_mps > 1.0
    # outside-world cells are obstacles of the field
    assert act[0, 0] == pytest.approx(-40 / 55, rel=1e-6)


def test_rewarm_on_new_target():
    brain = ShoalBrain(0, PARAMS, (70, 70), DT)
    empty = np.zeros((0, 2), np.int64)
    brain.step(Observation(0, 30.0, 30.0, 0.0, empty, (), (), pilot_role((40.0, 30.0), 1)))
    brain.step(Observation(1, 30.0, 30.0, 0.0, empty, (), (), pilot_role((20.0, 30.0), 2)))
    act, origin = brain.fields()["target"]
    assert act[20 - origin[0], 30 - origin[1]] == pytest.approx(0.729, rel=1e-2)
    assert abs(act[40 - origin[0], 30 - origin[1]]) < 1e-6  # old source gone (reset + warm-up)


def test_obstacle_memory_update():
    mem = ObstacleMemory((20, 10))
    mem.update((5.0, 5.0), 3.0, np.array([[6, 5], [5, 8], [30, 2]]))
    assert mem.grid[6, 5] and mem.grid[5, 8] and mem.grid.sum() == 2
    mem.update((5.0, 5.0), 3.0, np.zeros((0, 2), np.int64))  # sensed again, now free
    assert mem.grid.sum() == 0
    mem.grid[15, 5] = True
    mem.update((5.0, 5.0), 3.0, np.zeros((0, 2), np.int64))  # far cell untouched
    assert mem.grid[15, 5]
    assert mem.is_blocked(-1, 0) and mem.is_blocked(20, 0) and not mem.is_blocked(0, 0)


def test_patch_obstacle_mask_slices_memory():
    mem = ObstacleMemory((10, 10))
    mem.grid[1, 2] = True
    patch = Patch((0, 0), 3, (10, 10))
    m = patch.obstacle_mask(mem)
    assert m.shape == (7, 7)
    assert m[:3, :].all() and m[:, :3].all()  # outside the world
    assert m[4, 5] and m[3:, 3:].sum() == 1


@settings(max_examples=12, deadline=None)
@given(st.floats(0.0, 24.0), st.floats(0.0, 24.0), st.floats(0.0, 24.0), st.floats(0.0, 24.0),
       st.integers(2, 20))
def test_pilot_never_leaves_world_nor_enters_obstacles(x0, y0, tx, ty, wall_y):
    world = np.zeros((25, 25), bool)
    world[3:20, wall_y] = True
    if world[round(x0), round(y0)] or world[round(tx), round(ty)]:
        return
    params = dataclasses.replace(PARAMS, field=dataclasses.replace(PARAMS.field, patch_radius_cells=8))
    run_pilot(world, (x0, y0), (tx, ty), 150, params)  # asserts inside


# -- a body the robot does not hear (a robot dropped from the run, or cut off by a partition) -----


@pytest.mark.parametrize("sensed_body", [True, False])
def test_a_pilot_keeps_off_a_body_its_proximity_sensing_reports(sensed_body):
    """A pilot drives at its target through where a robot it does not hear stands (not in its
    ``in_range``, no beacon). With the body in ``Sense.bodies`` the robot guard keeps it at least
    ``robot_collision_m`` off; without it (as before bodies were sensed) it drives into it."""
    from agent.core.robot import Assignment, RobotAgent
    from conftest import sense, targets_of
    from wire.messages import Body

    agent = RobotAgent(0, PARAMS, (40, 20), DT, run_seed=1, physics=PHYSICS)
    agent.assign(Assignment(0, {0: 0}, {0: 0}))
    body = Body(id=6, x_m=14.0, y_m=10.0, heading_rad=0.0)
    x, y, th = 10.0, 10.0, 0.0
    closest = math.inf
    for t in range(60):
        s = sense(tick=t, xy=(x, y), heading_rad=th, targets=targets_of([(30.0, 10.0)]),
                  bodies=[body] if sensed_body else [])
        cmd = agent.decide(s, []).command
        th = cmd.heading_rad
        x += cmd.speed_mps * DT * math.cos(th)
        y += cmd.speed_mps * DT * math.sin(th)
        closest = min(closest, math.hypot(x - body.x_m, y - body.y_m))
    assert (closest >= PHYSICS.robot_collision_m) == sensed_body
    assert x > body.x_m  # past it either way: it went round, or through


def test_a_robot_back_in_range_before_its_first_beacon_is_where_it_was_sensed():
    """Robot 6 was heard at (12, 10), then dropped: it coasted to (13, 10) and stood, sensed as a
    body. Live again (in range) before its first beacon is in, it is that body, of its age, not
    its last beacon's pose; once its beacon comes, the beacon."""
    from agent.core.robot import RobotAgent
    from conftest import beacon, sense
    from wire.messages import Body

    agent = RobotAgent(0, PARAMS, (40, 20), DT, run_seed=1, physics=PHYSICS)
    agent._neighbours(sense(tick=0, xy=(5.0, 10.0), in_range=[6]), [beacon(sender=6, tick=0, xy=(12.0, 10.0))])
    body = Body(id=6, x_m=13.0, y_m=10.0, heading_rad=0.0)
    for t in range(1, 30):
        (n,) = agent._neighbours(sense(tick=t, xy=(5.0, 10.0), bodies=[body]), [])
        assert (n.robot_id, n.x_m, n.age_ticks, n.speed_mps) == (6, 13.0, 0, 0.0)
    (n,) = agent._neighbours(sense(tick=31, xy=(5.0, 10.0), in_range=[6]), [])
    assert (n.x_m, n.age_ticks) == (13.0, 2)  # revived, silent: its body, two ticks old
    (n,) = agent._neighbours(sense(tick=32, xy=(5.0, 10.0), in_range=[6]), [beacon(sender=6, tick=32, xy=(13.0, 10.5))])
    assert (n.y_m, n.age_ticks) == (10.5, 0)


def test_a_foragers_mates_follow_each_new_assignment():
    """Eq. 18's mates are the group's other members in the assignment in force: kept while it
    stands, taken anew from the next one (same group id, other members) and on a group change."""
    from agent.core.robot import Assignment, RobotAgent
    from conftest import beacon, sense, targets_of

    agent = RobotAgent(0, PARAMS, (60, 60), DT, run_seed=1, physics=PHYSICS)
    seen = []
    step = agent.brain.step
    agent.brain.step = lambda obs: (seen.append(obs.role.mates if obs.role else None), step(obs))[1]
    targets = targets_of([(50.0, 50.0), (10.0, 50.0)])
    plans = [Assignment(0, {0: 0, 1: 0, 2: 1, 3: 0}, {0: 1, 1: 2}),
             Assignment(0, {0: 0, 1: 0, 2: 1, 3: 0}, {0: 1, 1: 2}),  # the same again: (1, 3)
             Assignment(1, {0: 0, 1: 1, 2: 0, 3: 1}, {0: 2, 1: 1}),  # same group, other mates
             Assignment(2, {0: 1, 1: 1, 2: 0, 3: 0}, {0: 2, 1: 1})]  # another group
    for t, plan in enumerate(plans):
        agent.assign(plan)
        s = sense(tick=t, xy=(20.0, 20.0), targets=targets, in_range=(1, 2, 3))
        agent.decide(s, [beacon(sender=r, tick=t, xy=(22.0 + r, 20.0), epoch=plan.epoch,
                                group=plan.group_of[r], is_pilot=plan.pilot_of[plan.group_of[r]] == r)
                         for r in (1, 2, 3)])
    assert seen == [(1, 3), (1, 3), (2,), (1,)]
