"""Canonical order: the same inputs in any order give the same float64 outputs, bit for bit.

A runtime delivers neighbours' beacons in arrival order, which differs between zenoh and the
in-memory bus and from run to run. Every reduction behind the core's boundary runs in a defined
order (by robot id, by target id), so shuffling what a tick hears changes nothing. The gossip
state machine has its own shuffled-order property test in ``tests/test_gossip.py``.
"""

from __future__ import annotations

import math
import random

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.core import forces as fz
from agent.core.brain import ShoalBrain
from agent.core.params import BrainParams, SomParams
from agent.core.percept import NeighbourPose, Observation, Role
from agent.core.robot import Assignment, RobotAgent
from agent.core.som import som_partition, som_rng
from conftest import beacon, sense, targets_of
from wire.messages import wrap_heading_rad
from wire.physics import Physics

points = st.lists(st.tuples(st.floats(0, 60), st.floats(0, 60)), min_size=1, max_size=12)


def _bits(x: float) -> bytes:
    return np.float64(x).tobytes()


@settings(max_examples=50, deadline=None)
@given(points, st.randoms(use_true_random=False))
def test_brain_commands_do_not_depend_on_neighbour_order(nbrs, rnd):
    """Two brains, the same neighbours in different orders, 12 ticks: identical commands."""
    others = [NeighbourPose(i + 1, x, y, rnd.uniform(-math.pi, math.pi)) for i, (x, y) in enumerate(nbrs)]
    role = Role(epoch=0, group=0, pilot_id=1, target_id=0, target_xy_m=(60.0, 60.0), pilot_xy_m=nbrs[0],
                mates=tuple(n.robot_id for n in others[::2]))
    a, b = (ShoalBrain(0, BrainParams(), (70, 70), 0.1) for _ in range(2))
    x, y, th = 30.0, 30.0, 0.0
    for t in range(12):
        shuffled = others[:]
        rnd.shuffle(shuffled)
        cells = np.zeros((0, 2), np.int64)
        ca = a.step(Observation(t, x, y, th, cells, (), tuple(others), role))
        cb = b.step(Observation(t, x, y, th, cells, (), tuple(shuffled), role))
        assert _bits(ca.heading_rad) == _bits(cb.heading_rad) and _bits(ca.speed_mps) == _bits(cb.speed_mps)
        th = ca.heading_rad
        x += ca.speed_mps * 0.1 * math.cos(th)
        y += ca.speed_mps * 0.1 * math.sin(th)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(-1e4, 1e4), st.floats(-1e4, 1e4)), min_size=1, max_size=40),
       st.randoms(use_true_random=False))
def test_mean_distance_does_not_depend_on_row_order(rows, rnd):
    shuffled = rows[:]
    rnd.shuffle(shuffled)
    assert _bits(fz.mean_distance_m((1.5, -2.0), np.array(rows))) == \
        _bits(fz.mean_distance_m((1.5, -2.0), np.array(shuffled)))


@settings(max_examples=50, deadline=None)
@given(points, st.lists(st.tuples(st.floats(0, 60), st.floats(0, 60)), min_size=1, max_size=4),
       st.randoms(use_true_random=False))
def test_som_does_not_depend_on_insertion_order(robots, targets, rnd):
    ids = list(range(len(robots)))
    shuffled_ids = ids[:]
    rnd.shuffle(shuffled_ids)
    tids = list(range(len(targets)))[::-1]
    a = som_partition({i: robots[i] for i in ids}, {t: targets[t] for t in range(len(targets))},
                      SomParams(), 1.5, som_rng(7, 0))
    b = som_partition({i: robots[i] for i in shuffled_ids}, {t: targets[t] for t in tids},
                      SomParams(), 1.5, som_rng(7, 0))
    assert a.group_of == b.group_of and a.pilot_of == b.pilot_of
    assert {k: tuple(map(_bits, v)) for k, v in a.weights_m.items()} == \
        {k: tuple(map(_bits, v)) for k, v in b.weights_m.items()}


def test_robot_decisions_do_not_depend_on_beacon_or_target_order():
    """A whole robot (gossip, sightings, brain) over 40 ticks: beacons and targets shuffled."""
    rnd = random.Random(3)
    targets = targets_of([(50.0, 50.0), (10.0, 55.0)])
    pts = {i: (20.0 + 3 * i, 20.0 + (i % 3)) for i in range(1, 8)}
    a, b = (RobotAgent(0, BrainParams(), (70, 70), 0.1, run_seed=1) for _ in range(2))
    for agent in (a, b):
        agent.assign(Assignment(0, {r: r % 2 for r in range(8)}, {0: 2, 1: 1}))
    for t in range(40):
        s = sense(tick=t, xy=(20.0, 20.0), targets=targets, in_range=tuple(pts))
        heard = [beacon(sender=r, tick=t, xy=xy, epoch=0, group=r % 2, is_pilot=r in (1, 2)) for r, xy in pts.items()]
        shuffled = heard[:]
        rnd.shuffle(shuffled)
        s_shuffled = sense(tick=t, xy=(20.0, 20.0), targets=targets[::-1], in_range=tuple(pts)[::-1])
        assert a.beacon(s) == b.beacon(s_shuffled)
        da, db = a.decide(s, heard), b.decide(s_shuffled, shuffled)
        assert da == db and _bits(da.command.heading_rad) == _bits(db.command.heading_rad)


def test_a_holding_robots_heading_survives_the_wire_bit_for_bit():
    """The cause of the runtimes' old disagreement: simworld wrapped every sensed heading with
    atan2(sin h, cos h), which moves some in-range headings by one ulp (this one to ...935), and a
    robot that holds still commands its sensed heading. A heading in [-pi, pi] is now never
    touched; one outside is wrapped once, by the robot, into its ``Cmd``."""
    h = 0.7853981679980934
    assert math.atan2(math.sin(h), math.cos(h)) != h  # what the old wrap did to it
    assert wrap_heading_rad(h) == h and wrap_heading_rad(-math.pi) == -math.pi
    assert -math.pi <= wrap_heading_rad(7.0) <= math.pi
    agent = RobotAgent(0, BrainParams(), (70, 70), 0.1, run_seed=1, physics=Physics())
    d = agent.decide(sense(tick=0, xy=(5.0, 5.0), heading_rad=h, targets=targets_of([(60.0, 60.0)])), [])
    assert d.command.speed_mps == 0.0 and d.command.heading_rad == h  # no role yet: it holds


def test_canonical_beacons_sorts_and_keeps_one_per_sender_and_tick_in_any_order():
    """One beacon per (sender, tick), by (sender, tick), the smaller field tuple of two that
    differ; input already in order (as the node hands it over) comes out as it went in."""
    from agent.core.robot import canonical_beacons

    b1, b2, b3 = (beacon(sender=s, tick=4, xy=(1.0, 1.0)) for s in (1, 2, 3))
    forged = beacon(sender=2, tick=4, xy=(0.5, 1.0))  # smaller x_m: its field tuple is smaller
    late = beacon(sender=2, tick=3, xy=(1.0, 1.0))
    assert canonical_beacons([b1, b2, b3]) == (b1, b2, b3)
    for order in ([b1, b2, forged, b3], [b1, forged, b2, b3], [b3, b2, b1, forged], [b1, b2, b2, b3]):
        want = (b1, b2 if forged not in order else forged, b3)
        assert canonical_beacons(order) == want
    assert canonical_beacons(iter([b2, late, b1])) == (b1, late, b2)


def test_a_forager_keeps_the_freshest_sighting_of_its_pilot_in_its_epoch():
    """Its pilot's own beacon or a relay, whichever is freshest; relays of another pilot or an
    older epoch are ignored; of two of the same tick the lower sender's (canonical order)."""
    a = RobotAgent(0, BrainParams(), (70, 70), 0.1, run_seed=1)
    a.assign(Assignment(5, {r: 0 for r in range(6)}, {0: 1}))
    s = sense(tick=10, xy=(20.0, 20.0), targets=targets_of([(50.0, 50.0)]), in_range=(1, 2, 3, 4, 5))

    def relay(sender, **kw):
        return beacon(sender=sender, tick=10, xy=(21.0, 20.0), epoch=5, group=0, **kw)

    a.decide(s, [beacon(sender=1, tick=10, xy=(30.0, 30.0), epoch=5, group=0, is_pilot=True)])
    assert (a.sighting.tick, a.sighting.x_m) == (10, 30.0)
    fresher = dict(pilot_id=1, pilot_epoch=5, pilot_tick=12, pilot_x_m=31.0, pilot_y_m=30.0)
    a.decide(s, [relay(3, **{**fresher, "pilot_x_m": 32.0}), relay(2, **fresher),
                 relay(4, **{**fresher, "pilot_id": 2, "pilot_tick": 20}),
                 relay(5, **{**fresher, "pilot_epoch": 4, "pilot_tick": 30})][::-1])
    assert (a.sighting.pilot_id, a.sighting.epoch, a.sighting.tick, a.sighting.x_m) == (1, 5, 12, 31.0)
    a.decide(s, [relay(2, **{**fresher, "pilot_tick": 11})])  # older than what it holds: kept
    assert (a.sighting.tick, a.sighting.x_m) == (12, 31.0)
