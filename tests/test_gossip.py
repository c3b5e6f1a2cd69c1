"""The gossip-replicated SOM as a pure state machine: agreement, fencing, re-election, partitions."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.core.gossip import (EPOCH_SHIFT, GossipFormatError, GossipGrouping, central_assignment,
                               parse_payload)
from agent.core.params import Params
from agent.core.robot import BeaconOut, SensedInput

EMPTY = np.zeros((0, 2), np.int64)


class Net:
    """Static robots; ``hears(i, j)`` decides who hears whom; a round is one tick."""

    def __init__(self, points, radius_m, targets, seed=3):
        self.points = points
        self.radius = radius_m
        self.targets = tuple((k, x, y, True) for k, (x, y) in enumerate(targets))
        self.nodes = {i: GossipGrouping(i, Params(), seed, 0.1) for i in range(len(points))}
        self.dead: set[int] = set()
        self.paused: set[int] = set()
        self.cut = None  # callable(i, j) -> bool: True when i and j cannot hear each other
        self.tick = 0

    def in_range(self, i):
        xi, yi = self.points[i]
        return tuple(j for j, (x, y) in enumerate(self.points)
                     if j != i and j not in self.dead and (x - xi) ** 2 + (y - yi) ** 2 <= self.radius ** 2
                     and not (self.cut and self.cut(i, j)))

    def round(self):
        active = [i for i in self.nodes if i not in self.dead and i not in self.paused]
        sensed = {i: SensedInput(self.tick, *self.points[i], 0.0, EMPTY, self.targets, self.in_range(i))
                  for i in active}
        beacons = {i: BeaconOut(i, self.tick, *self.points[i], 0.0, -1, -1, False, None,
                                self.nodes[i].outgoing(sensed[i])) for i in active}
        for i in active:
            self.nodes[i].incoming(sensed[i], [beacons[j] for j in sensed[i].in_range if j in beacons])
        self.tick += 1

    def assignments(self, ids):
        return {i: self.nodes[i].assignment() for i in ids}

    def agreed(self, ids):
        a = [self.nodes[i].assignment() for i in ids]
        return all(x is not None for x in a) and all(
            (x.epoch, x.group_of, x.pilot_of) == (a[0].epoch, a[0].group_of, a[0].pilot_of) for x in a)

    def run_until_agreed(self, ids, limit=40, newer_than=-1):
        for k in range(limit):
            self.round()
            if self.agreed(ids) and self.nodes[list(ids)[0]].assignment().epoch > newer_than:
                return k + 1
        raise AssertionError("no agreement")


def chain(n, gap=5.0):
    return [(10.0 + gap * i, 10.0) for i in range(n)]


def test_chain_agrees_within_diameter_plus_two_and_matches_central():
    n = 7  # hop diameter 6
    net = Net(chain(n), 5.5, [(5.0, 10.0), (50.0, 12.0)])
    rounds = net.run_until_agreed(range(n))
    assert rounds <= (n - 1) + 2
    a = net.nodes[0].assignment()
    e = net.nodes[0].epoch
    oracle = central_assignment(e, {i: net.points[i] for i in e.members}, Params(), 3)
    assert (a.group_of, a.pilot_of) == (oracle.group_of, oracle.pilot_of)
    assert set(a.group_of.values()) == {0, 1}  # two targets: two groups, none empty


def test_steady_state_beacons_carry_only_the_digest():
    net = Net(chain(6), 5.5, [(5.0, 10.0)])
    net.run_until_agreed(range(6))
    for _ in range(10):
        net.round()
    sizes = [len(net.nodes[i].outgoing(SensedInput(net.tick, *net.points[i], 0.0, EMPTY, net.targets, ())))
             for i in range(6)]
    assert max(sizes) < 16


def test_dead_pilot_is_replaced_in_a_newer_epoch():
    pts = [(10.0 + 3 * (i % 3), 10.0 + 3 * (i // 3)) for i in range(9)]
    net = Net(pts, 20.0, [(40.0, 40.0)])
    net.run_until_agreed(range(9))
    first = net.nodes[0].assignment()
    pilot = first.pilot_of[0]
    net.dead.add(pilot)
    survivors = [i for i in range(9) if i != pilot]
    for _ in range(Params().gossip.silence_ticks + 6):
        net.round()
    assert net.agreed(survivors)
    now = net.nodes[survivors[0]].assignment()
    assert now.epoch >> EPOCH_SHIFT > first.epoch >> EPOCH_SHIFT
    assert now.pilot_of[0] != pilot and pilot not in now.group_of


def test_paused_pilot_resumes_sees_newer_epoch_and_steps_down():
    pts = [(10.0 + 3 * (i % 3), 10.0 + 3 * (i // 3)) for i in range(9)]
    net = Net(pts, 20.0, [(40.0, 40.0)])
    net.run_until_agreed(range(9))
    old = net.nodes[0].assignment()
    pilot = old.pilot_of[0]
    net.paused.add(pilot)
    for _ in range(10):
        net.round()
    during = net.nodes[[i for i in range(9) if i != pilot][0]].assignment()
    assert during.pilot_of[0] != pilot
    net.paused.clear()
    net.run_until_agreed(range(9), newer_than=during.epoch)
    final = net.nodes[pilot].assignment()
    assert final.epoch > during.epoch  # its return is an arrival: a newer epoch again
    assert final.epoch == net.nodes[0].assignment().epoch
    # exactly one pilot for the group in the final epoch, agreed by everyone
    assert len({net.nodes[i].assignment().pilot_of[0] for i in range(9)}) == 1


def test_partition_sides_regroup_alone_with_distinct_epochs_then_merge():
    pts = [(10.0 + 4 * i, 10.0) for i in range(10)]  # x from 10 to 46
    net = Net(pts, 9.0, [(5.0, 10.0), (60.0, 10.0)])
    net.run_until_agreed(range(10))
    left = [i for i in range(10) if pts[i][0] < 28]
    right = [i for i in range(10) if pts[i][0] >= 28]
    net.cut = lambda i, j: (pts[i][0] < 28) != (pts[j][0] < 28)
    for _ in range(15):
        net.round()
    assert net.agreed(left) and net.agreed(right)
    a_left, a_right = net.nodes[left[0]].assignment(), net.nodes[right[0]].assignment()
    assert a_left.epoch != a_right.epoch  # the two sides never share an epoch id
    assert set(a_left.group_of) == set(left) and set(a_right.group_of) == set(right)
    net.cut = None
    rounds = net.run_until_agreed(range(10), newer_than=max(a_left.epoch, a_right.epoch))
    merged = net.nodes[0].assignment()
    assert set(merged.group_of) == set(range(10))
    assert rounds <= 9 + 2 + Params().gossip.silence_ticks  # diameter of the merged chain is 9


def test_new_target_starts_an_epoch_everyone_agrees_on():
    net = Net(chain(5), 5.5, [(5.0, 10.0)])
    net.run_until_agreed(range(5))
    e0 = net.nodes[0].assignment().epoch
    net.targets = net.targets + ((1, 40.0, 30.0, True),)
    assert net.run_until_agreed(range(5), newer_than=e0) <= 4 + 2
    a = net.nodes[0].assignment()
    assert a.epoch > e0 and set(a.pilot_of) == {0, 1}


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=200))
def test_malformed_gossip_is_counted_and_dropped(blob):
    node = GossipGrouping(0, Params(), 1, 0.1)
    s = SensedInput(0, 1.0, 1.0, 0.0, EMPTY, ((0, 5.0, 5.0, True),), (1,))
    node.outgoing(s)
    try:
        parse_payload(blob)
        valid = True
    except GossipFormatError:
        valid = False
    node.incoming(s, [BeaconOut(1, 0, 2.0, 2.0, 0.0, -1, -1, False, None, blob)])
    assert node.rejected == (0 if valid or not blob else 1)
