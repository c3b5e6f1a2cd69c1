"""The gossip-replicated SOM as a pure state machine: agreement, fencing, re-election, partitions."""

from __future__ import annotations

import math
import os

import msgpack
import pytest
import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st

from agent.core.epoch import epoch_counter
from agent.core.gossip import (DeltaBlock, DeltaEntry, GossipFormatError, GossipGrouping, GossipPayload, View,
                               central_assignment, encode_payload, parse_payload, quantise_m)
from agent.core.params import BrainParams
from conftest import beacon, sense, target
from wire.physics import Physics

EMPTY = np.zeros((0, 2), np.int64)


class Net:
    """Static robots; ``hears(i, j)`` decides who hears whom; a round is one tick."""

    def __init__(self, points, radius_m, targets, seed=3, liveliness=False):
        """``liveliness``: robots learn of deaths as robot processes do from zenoh liveliness."""
        self.liveliness = liveliness
        self.points = points
        self.radius = radius_m
        self.targets = tuple(target(k, x, y) for k, (x, y) in enumerate(targets))
        self.params = BrainParams()
        self.physics = Physics(comm_radius_m=radius_m)  # the robots' radio model
        self.nodes = {i: GossipGrouping(i, self.params, seed, 0.1, self.physics) for i in range(len(points))}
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
        sensed = {i: sense(robot=i, tick=self.tick, xy=self.points[i], targets=self.targets,
                           in_range=self.in_range(i)) for i in active}
        beacons = {i: beacon(sender=i, tick=self.tick, xy=self.points[i], gossip=self.nodes[i].outgoing(sensed[i]))
                   for i in active}
        gone = frozenset(self.dead) if self.liveliness else frozenset()
        for i in active:
            self.nodes[i].incoming(sensed[i], [beacons[j] for j in sensed[i].in_range if j in beacons], gone=gone)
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
    assert net.nodes[0].members() == tuple(range(n))
    oracle = central_assignment(e, {i: net.points[i] for i in net.nodes[0].members()}, net.params, 3, net.physics)
    assert (a.group_of, a.pilot_of) == (oracle.group_of, oracle.pilot_of)
    assert set(a.group_of.values()) == {0, 1}  # two targets: two groups, none empty


def grid(n, gap=3.0, cols=5):
    return [(10.0 + gap * (i % cols), 10.0 + gap * (i // cols)) for i in range(n)]


def steady_sizes(net, n):
    return [len(net.nodes[i].outgoing(sense(robot=i, tick=net.tick, xy=net.points[i], targets=net.targets)))
            for i in range(n)]


def test_steady_state_beacon_size_does_not_depend_on_n():
    """After agreement a beacon carries the digest and one (source, age) heartbeat per pilot and
    the root: the same bytes for 6 robots as for 40."""
    sizes = {}
    for n in (6, 40):
        net = Net(grid(n), 40.0, [(5.0, 10.0), (60.0, 60.0)])
        net.run_until_agreed(range(n))
        for _ in range(10):
            net.round()
        sizes[n] = steady_sizes(net, n)
        assert all(not parse_payload(net.nodes[i].outgoing(
            sense(robot=i, tick=net.tick, xy=net.points[i], targets=net.targets))).records for i in range(n))
    assert max(sizes[40]) == max(sizes[6]) <= 24


def test_split_by_motion_is_caught_by_the_heartbeat():
    """The chain breaks at the edge of range (no robot fell silent while well within range): the
    side cut off from the root and the pilot stops hearing their beats and regroups alone, within
    the checker's bound 2D + beat_silence_ticks + 1."""
    n = 6
    net = Net(chain(n), 5.5, [(5.0, 10.0)])
    net.run_until_agreed(range(n))
    first = net.nodes[0].assignment()
    assert first.pilot_of[0] in (0, 1, 2) and min(first.group_of) == 0  # root and pilot on the left
    net.points = [(x + (0.7 if i >= 3 else 0.0), y) for i, (x, y) in enumerate(net.points)]  # gap 5.7
    right = [3, 4, 5]
    bound = 2 * 2 + BrainParams().gossip.beat_silence_ticks + 1
    for _ in range(bound):
        net.round()
    assert net.agreed(right)
    a = net.nodes[3].assignment()
    assert a.epoch != first.epoch and set(a.group_of) == set(right) and a.pilot_of[0] in right
    assert net.nodes[3].events["beat"] + net.nodes[4].events["beat"] + net.nodes[5].events["beat"] >= 1
    assert net.agreed([0, 1, 2])  # the root's side keeps a consistent grouping of its own
    assert net.nodes[0].assignment().epoch != a.epoch


def test_split_while_a_census_runs_recovers_on_both_sides():
    n = 8
    net = Net(chain(n), 5.5, [(5.0, 10.0)])
    net.run_until_agreed(range(n))
    e0 = net.nodes[0].assignment().epoch
    net.targets = net.targets + (target(1, 80.0, 10.0),)  # every robot starts a census now
    net.round()
    net.points = [(x + (0.7 if i >= 4 else 0.0), y) for i, (x, y) in enumerate(net.points)]
    left, right = [0, 1, 2, 3], [4, 5, 6, 7]
    for _ in range(30):
        net.round()
    assert net.agreed(left) and net.agreed(right)
    a_l, a_r = net.nodes[0].assignment(), net.nodes[7].assignment()
    assert a_l.epoch != a_r.epoch and a_l.epoch > e0 and a_r.epoch > e0
    assert set(a_l.group_of) == set(left) and set(a_r.group_of) == set(right)
    assert set(a_l.pilot_of) == set(a_r.pilot_of) == {0, 1}  # each side forages both targets


def test_dead_pilot_is_replaced_in_a_newer_epoch():
    pts = [(10.0 + 3 * (i % 3), 10.0 + 3 * (i // 3)) for i in range(9)]
    net = Net(pts, 20.0, [(40.0, 40.0)])
    net.run_until_agreed(range(9))
    first = net.nodes[0].assignment()
    pilot = first.pilot_of[0]
    net.dead.add(pilot)
    survivors = [i for i in range(9) if i != pilot]
    for _ in range(BrainParams().gossip.silence_ticks + 6):
        net.round()
    assert net.agreed(survivors)
    now = net.nodes[survivors[0]].assignment()
    assert epoch_counter(now.epoch) > epoch_counter(first.epoch)
    assert now.pilot_of[0] != pilot and pilot not in now.group_of


def test_a_forager_dying_at_the_edge_of_range_is_noticed_through_liveliness_only():
    """No neighbour has it well within range (no *silent*), it is neither pilot nor root (no
    *beat*): only the runtime's liveliness tells the others it died."""
    pts = [(10.0, 10.0), (14.0, 10.0), (18.0, 10.0), (22.5, 10.0)]  # r3 is 4.5 m from r2 only
    for liveliness in (False, True):
        net = Net(pts, 5.0, [(0.0, 10.0)], liveliness=liveliness)
        net.run_until_agreed(range(4))
        first = net.nodes[0].assignment()
        assert first.pilot_of[0] != 3 and min(first.group_of) == 0 and 3 in first.group_of
        net.dead.add(3)
        for _ in range(3 + 2):  # D = 2 for the survivors, plus the event's tick and slack
            net.round()
        now = net.nodes[0].assignment()
        assert net.agreed([0, 1, 2])
        assert (3 in now.group_of) is (not liveliness)
        assert (net.nodes[2].events["gone"] >= 1) is liveliness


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
    assert rounds <= 9 + 2 + BrainParams().gossip.silence_ticks  # diameter of the merged chain is 9


def test_new_target_starts_an_epoch_everyone_agrees_on():
    net = Net(chain(5), 5.5, [(5.0, 10.0)])
    net.run_until_agreed(range(5))
    e0 = net.nodes[0].assignment().epoch
    net.targets = net.targets + (target(1, 40.0, 30.0),)
    assert net.run_until_agreed(range(5), newer_than=e0) <= 4 + 2
    a = net.nodes[0].assignment()
    assert a.epoch > e0 and set(a.pilot_of) == {0, 1}


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=200))
def test_malformed_gossip_is_counted_and_dropped(blob):
    node = GossipGrouping(0, BrainParams(), 1, 0.1)
    s = sense(tick=0, xy=(1.0, 1.0), targets=(target(0, 5.0, 5.0),), in_range=(1,))
    node.outgoing(s)
    try:
        parse_payload(blob)
        valid = True
    except GossipFormatError:
        valid = False
    node.incoming(s, [beacon(sender=1, tick=0, xy=(2.0, 2.0), gossip=blob)])
    assert node.rejected == (0 if valid or not blob else 1)


def test_backlog_beacons_give_their_gossip_but_not_their_hearing():
    """Real time: a beacon superseded before the robot decided still delivers its census records
    and epoch, but does not make its sender heard (adjacency comes from this tick's beacons)."""
    net = Net(chain(3), 5.5, [(5.0, 10.0)])
    net.run_until_agreed(range(3))
    far = GossipGrouping(9, net.params, 3, 0.1, net.physics)
    s = sense(tick=net.tick, xy=(40.0, 10.0), targets=net.targets)
    far.outgoing(s)
    full = net.nodes[0]
    full._push_full = True
    blob = full.outgoing(sense(tick=net.tick, xy=net.points[0], targets=net.targets))
    old = beacon(sender=0, tick=net.tick, xy=net.points[0], gossip=blob)
    far.incoming(s, [], backlog=[old])
    assert {0, 1, 2} <= set(far.records) and far.epoch is not None and far.epoch.key() >= full.epoch.key()
    assert 0 not in far._neighbours.last_heard  # heard nobody this tick


def test_a_pilot_that_hears_a_newer_epoch_steps_down_until_it_catches_up():
    """A pilot paused or cut off while the others regrouped must not lead on its superseded
    grouping: hearing a neighbour claim an epoch with a higher counter, it claims no pilot (in
    its decision and its next beacon); on the newer epoch it may be elected again."""
    from agent.core.epoch import epoch_id
    from agent.core.robot import Assignment, RobotAgent

    old, new = epoch_id(1, 3), epoch_id(2, 5)
    me = RobotAgent(3, BrainParams(), (70, 70), 0.1, run_seed=1)
    me.assign(Assignment(old, {3: 0, 4: 0}, {0: 3}))
    targets = (target(0, 60.0, 60.0),)

    def tick(t, claims):
        s = sense(robot=3, tick=t, xy=(10.0, 10.0), targets=targets, in_range=(4,))
        heard = [beacon(sender=4, tick=t, xy=(12.0, 10.0), epoch=e, group=0) for e in claims]
        return me.beacon(s), me.decide(s, heard)

    mine, d = tick(0, [old])
    assert mine.is_pilot and d.is_pilot and d.epoch == old
    mine, d = tick(1, [new])  # a neighbour already runs on a newer epoch
    assert mine.is_pilot and not d.is_pilot and d.epoch == old
    mine, d = tick(2, [new])
    assert not mine.is_pilot and not d.is_pilot
    me.assign(Assignment(new, {3: 0, 4: 0}, {0: 3}))  # caught up, elected again in the new epoch
    mine, d = tick(3, [new])
    assert mine.is_pilot and d.is_pilot and d.epoch == new


def _components(net):
    """Connected components (of mutual hearing) among the live, unpaused robots, with hop diameters."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components, shortest_path

    live = sorted(i for i in net.nodes if i not in net.dead and i not in net.paused)
    index = {r: k for k, r in enumerate(live)}
    edges = [(index[i], index[j]) for i in live for j in net.in_range(i) if j in index and i in net.in_range(j)]
    rows, cols = zip(*edges) if edges else ((), ())
    adj = coo_matrix(([1] * len(rows), (rows, cols)), shape=(len(live), len(live))).tocsr()
    _, labels = connected_components(adj, directed=False)
    hops = shortest_path(adj, unweighted=True, directed=False)
    out = []
    for lab in sorted(set(labels)):
        ks = [k for k in range(len(live)) if labels[k] == lab]
        out.append(([live[k] for k in ks], int(max(hops[a][b] for a in ks for b in ks))))
    return out


EVENTS = st.lists(st.tuples(st.integers(0, 8),  # rounds before the event
                            st.sampled_from(["kill", "pause", "resume", "cut", "heal", "target"]),
                            st.floats(0.0, 1.0)), max_size=8)


@settings(max_examples=int(os.environ.get("SHOAL_GOSSIP_EXAMPLES", "100")), deadline=None)
# cases the search found against earlier versions of the delta census (each failed once; kept as
# regressions): sibling censuses of two sides merging after a heal, a robot paused at its
# snapshot, a robot that resumed with no epoch, entries lost in a pause or a cut, a newcomer
# that could not read the entries of the census it was offered, a base view no neighbour kept
@example(n=10, spread=26.0, radius=12.0, n_targets=1, seed=3266, events=[(3, "cut", 0.25), (4, "pause", 0.0)])
@example(n=14, spread=16.0, radius=6.0, n_targets=1, seed=203,
         events=[(0, "kill", 0.875), (0, "pause", 0.75), (3, "kill", 0.0)])
@example(n=4, spread=8.0, radius=6.0, n_targets=1, seed=3, events=[(0, "pause", 0.5), (2, "kill", 0.0), (1, "kill", 0.0)])
@example(n=4, spread=16.0, radius=8.0, n_targets=1, seed=2910, events=[(2, "kill", 0.0), (2, "pause", 0.5), (2, "kill", 0.0)])
@example(n=4, spread=16.0, radius=8.0, n_targets=1, seed=2910, events=[(2, "kill", 0.0), (2, "cut", 0.5), (3, "kill", 0.0)])
@example(n=4, spread=22.0, radius=11.0, n_targets=1, seed=2908, events=[(2, "kill", 0.0), (3, "cut", 0.5), (1, "kill", 0.0)])
@example(n=4, spread=15.0, radius=8.0, n_targets=1, seed=17222,
         events=[(0, "pause", 0.5), (3, "pause", 0.25), (1, "resume", 0.0), (8, "pause", 0.0)])
@example(n=6, spread=18.0, radius=7.0, n_targets=1, seed=78,
         events=[(0, "kill", 0.0), (3, "pause", 0.75), (5, "cut", 0.375), (4, "cut", 0.0), (5, "kill", 0.0)])
@given(n=st.integers(4, 16), spread=st.floats(8.0, 30.0), radius=st.floats(6.0, 14.0),
       n_targets=st.integers(1, 3), seed=st.integers(0, 2**16), events=EVENTS)
def test_after_any_fault_sequence_every_component_agrees_with_the_central_som(
        n, spread, radius, n_targets, seed, events):
    """Property: whatever kills, pauses, resumes, partitions, heals and new targets happen, once
    the network is still again every connected component converges to one grouping, equal to
    the central SOM over its members' snapshot positions, within shoal check's bound
    2D + max(silence, beat silence) + 1 rounds."""
    rng = np.random.default_rng(seed)
    pts = [tuple(p) for p in rng.uniform(10.0, 10.0 + spread, (n, 2))]
    targets = [tuple(t) for t in rng.uniform(0.0, 20.0 + spread, (n_targets, 2))]
    net = Net(pts, radius, targets, seed=seed, liveliness=True)
    for wait, kind, u in events:
        for _ in range(wait):
            net.round()
        robot = int(u * n) % n
        if kind == "kill" and len(net.dead) < n - 1:
            net.dead.add(robot)
        elif kind == "pause":
            net.paused.add(robot)
        elif kind == "resume":
            net.paused.discard(robot)
        elif kind == "cut":
            x_cut = 10.0 + u * spread
            net.cut = lambda i, j, x=x_cut: (pts[i][0] < x) != (pts[j][0] < x)
        elif kind == "heal":
            net.cut = None
        elif kind == "target":
            net.targets = net.targets + (target(len(net.targets), 5.0 + u * spread, 40.0),)
    net.paused.clear()  # everything but the kills ends; the network is still from here on
    net.cut = None
    comps = _components(net)
    g = net.params.gossip
    bound = 2 * max(d for _, d in comps) + max(g.silence_ticks, g.beat_silence_ticks) + 1  # shoal check's
    for _ in range(bound):
        net.round()
    for members, _diameter in comps:
        assert net.agreed(members), f"component {members} did not agree within {bound} rounds"
        node = net.nodes[members[0]]
        assert set(node.members()) == set(members)
        e = node.epoch
        # robots do not move here, so a delta census's base-view positions are the snapshot's
        snap = {r: (quantise_m(net.points[r][0]), quantise_m(net.points[r][1])) for r in node.members()}
        assert node.view().position_of() == snap
        oracle = central_assignment(e, snap, net.params, seed, net.physics)
        a = node.assignment()
        assert (a.group_of, a.pilot_of) == (oracle.group_of, oracle.pilot_of)


def test_a_clamped_heartbeat_age_is_no_beat():
    """Ages are clamped below 0xFFFF on the wire; a clamped age must not count as a fresh beat
    (two robots passing it back and forth would otherwise keep a dead source alive)."""
    node = GossipGrouping(0, BrainParams(), 3, 0.1)
    s = sense(tick=100_000, xy=(10.0, 10.0), targets=(target(0, 40.0, 40.0),), in_range=(1,))
    node.outgoing(s)
    blob = encode_payload(GossipPayload(0, (), None, ((7, 0xFFFE), (8, 5)), -1, ()))
    node.incoming(s, [beacon(sender=1, tick=s.tick, xy=(12.0, 10.0), gossip=blob)])
    assert 7 not in node._heartbeats.latest and node._heartbeats.latest[8] == s.tick - 5


def test_history_stays_bounded_when_ticks_are_skipped(monkeypatch):
    from agent.core.gossip import history

    monkeypatch.setattr(history, "HISTORY_TICKS", 50)
    node = GossipGrouping(0, BrainParams(), 3, 0.1)
    for tick in range(0, 2000, 3):  # a robot that misses two ticks in three (paused, lagging)
        s = sense(tick=tick, xy=(10.0, 10.0), targets=(target(0, 40.0, 40.0),))
        node.outgoing(s)
        node.incoming(s, [])
    assert len(node._history) <= 50 and min(node._history) > 1999 - 50


class _Wire:
    """Counts what each robot's beacons carry (wraps ``outgoing``)."""

    def __init__(self, net):
        self.records = {i: 0 for i in net.nodes}
        self.record_bytes = {i: 0 for i in net.nodes}  # what census records add to the beacons
        self.delta_bytes = {i: 0 for i in net.nodes}  # what delta census entries add
        for i, node in net.nodes.items():
            node.outgoing = self._wrap(i, node.outgoing)

    def _wrap(self, i, outgoing):
        def counted(sensed):
            blob = outgoing(sensed)
            p = parse_payload(blob)
            self.records[i] += len(p.records)
            quiet = len(encode_payload(GossipPayload(p.digest, (), None, p.beats)))
            self.record_bytes[i] += len(encode_payload(GossipPayload(p.digest, p.records, None, p.beats))) - quiet
            if p.delta is not None:
                self.delta_bytes[i] += len(encode_payload(GossipPayload(p.digest, (), None, p.beats,
                                                                        delta=p.delta))) - quiet
            return blob
        return counted

    def reset(self):
        for d in (self.records, self.record_bytes, self.delta_bytes):
            for i in d:
                d[i] = 0


def test_a_death_is_settled_by_a_delta_census_that_ships_no_records():
    """A forager dies (liveliness): the survivors regroup over the base view. Each robot floods
    adjacency diffs instead of census records: under half the bytes the start's census records
    cost each robot, and the grouping is the central SOM over the survivors."""
    n = 20
    net = Net(grid(n, gap=3.0), 4.0, [(5.0, 10.0), (40.0, 30.0)], liveliness=True)
    wire = _Wire(net)
    net.run_until_agreed(range(n))
    for _ in range(5):
        net.round()
    start_bytes = dict(wire.record_bytes)
    first = net.nodes[0].assignment()
    base_view = net.nodes[0].view().view_id
    victim = max(i for i in range(n) if i not in first.pilot_of.values())
    net.dead.add(victim)
    survivors = [i for i in range(n) if i != victim]
    wire.reset()
    rounds = net.run_until_agreed(survivors, newer_than=first.epoch)
    for _ in range(5):
        net.round()
    node = net.nodes[survivors[0]]
    assert node.epoch.base == base_view and node.events["gone"] + sum(
        net.nodes[i].events["gone"] for i in survivors[1:]) >= 1
    assert rounds <= 2 * 8 + 2  # hop diameter of the survivors' grid is at most 8
    assert sum(wire.records.values()) == 0
    assert max(wire.delta_bytes[i] for i in survivors) < 0.5 * min(start_bytes[i] for i in survivors)
    snap = {r: (quantise_m(net.points[r][0]), quantise_m(net.points[r][1])) for r in survivors}
    oracle = central_assignment(node.epoch, snap, net.params, 3, net.physics)
    a = node.assignment()
    assert set(node.members()) == set(survivors) and (a.group_of, a.pilot_of) == (oracle.group_of, oracle.pilot_of)


def test_an_arrival_gets_the_base_view_pushed_and_joins_the_delta_census():
    """A robot that was alone drives into range: the swarm settles the arrival over its view,
    pushes that view to the newcomer (which lacks it) and everyone, newcomer included, agrees on
    the central SOM over the swarm's base positions plus the newcomer's own."""
    n = 12
    pts = grid(n, gap=3.0) + [(80.0, 80.0)]
    net = Net(pts, 4.0, [(5.0, 10.0), (40.0, 30.0)])
    net.run_until_agreed(range(n))
    net.run_until_agreed([n])
    base = net.nodes[0].assignment().epoch
    base_view = net.nodes[0].view().view_id
    net.points[n] = (10.0 + 3.0 * 4 + 3.0, 10.0)  # 3 m right of robot 4
    net.run_until_agreed(range(n + 1), newer_than=base)
    newcomer = net.nodes[n]
    assert newcomer.epoch.base == base_view and base_view in newcomer._views
    assert set(newcomer.members()) == set(range(n + 1))
    snap = {r: (quantise_m(net.points[r][0]), quantise_m(net.points[r][1])) for r in range(n + 1)}
    assert newcomer.view().position_of() == snap
    oracle = central_assignment(newcomer.epoch, snap, net.params, 3, net.physics)
    a = newcomer.assignment()
    assert (a.group_of, a.pilot_of) == (oracle.group_of, oracle.pilot_of)


def test_a_stale_base_view_takes_a_full_census():
    """Base positions are reused only while younger than view_refresh_ticks."""
    n = 9
    net = Net(grid(n, gap=3.0, cols=3), 4.0, [(40.0, 40.0)], liveliness=True)
    net.params = net.params.with_overrides({"view_refresh_ticks": 5})
    for node in net.nodes.values():
        node.params = net.params
    net.run_until_agreed(range(n))
    for _ in range(10):
        net.round()
    first = net.nodes[0].assignment()
    victim = max(i for i in range(n) if i not in first.pilot_of.values())
    net.dead.add(victim)
    net.run_until_agreed([i for i in range(n) if i != victim], newer_than=first.epoch)
    assert net.nodes[0].epoch.base == -1  # a full census: fresh positions


def test_a_record_forwarded_again_is_parsed_once_and_stays_strict():
    """A census record repeated in another payload (a neighbour forwards it, or I resend it) is
    the record parsed before, the very object; a wrong type in its place (True for a robot id,
    equal to 1 as a key would be) is still rejected after the valid one was kept."""
    record = [7, 0, [1, 2], 3, 500, -250]  # robot 7, version 0, heard 1 and 2, at (5 m, -2.5 m)
    one = parse_payload(msgpack.packb([1, [record], None, [], None]))
    two = parse_payload(msgpack.packb([2, [record], None, [0, 1], None]))
    assert one.records[0] is two.records[0] and one.records[0].nbrs == (1, 2) and two.records[0].x_m == 5.0
    for bad in ([True, 0, [1, 2], 3, 500, -250], [7, 0, [1, 2], 3, 500.0, -250], [7, 0, [True, 2], 3, 500, -250]):
        with pytest.raises(GossipFormatError):
            parse_payload(msgpack.packb([3, [bad], None, [], None]))


def test_delta_and_view_blocks_round_trip_and_reject_bad_shapes():
    block = DeltaBlock(40, 5 << 16 | 3, (DeltaEntry(1, (2,), (7,)), DeltaEntry(9, (1, 2), (), (12.34, -5.0))))
    view = View(4 << 16 | 3, (1, 2, 7), ((1.0, 2.0), (3.5, 4.25), (0.0, -1.0)), ((2, 7), (1,), (1,)), 17)
    p = parse_payload(encode_payload(GossipPayload(1, (), None, (), delta=block, view=view, want_view=9)))
    assert p.delta == block and p.view == view and p.want_view == 9
    quiet = parse_payload(encode_payload(GossipPayload(1, (), None, ())))
    assert quiet.delta is None and quiet.view is None and quiet.want_view == -1
    for ext in ([None, None], [[1, 2, [[2, [3]]]], None, -1], [None, [1, 0, [[3, 0, 0, []], [2, 0, 0, []]]], -1],
                [None, [1, 0, []], -1], [[1, 2, ["x"]], None, -1], [None, None, "e"], [[1, [], []], None, -1],
                [[1, 2, [[2, [3], [1], 5, 5]]], None, -1], [[1, 2, [[2, [3, 1], []]]], None, -1],
                [None, [1, 0, [[3, 0, 0]]], -1]):
        blob = msgpack.packb([1, [], None, [], None, ext])
        try:
            parse_payload(blob)
        except GossipFormatError:
            continue
        raise AssertionError(f"accepted {ext}")


def _reference_encode(p: GossipPayload) -> bytes:
    """The hand-written encoder the declared schema replaced (kept as the reference of the bytes)."""
    def cm(v):
        return round(v / 0.01)

    def coordinate(v):
        k = round(v * 100)
        return k if abs(k) < 10**9 and k / 100 == v else v

    def epoch(e):
        out = [e.epoch, e.snapshot_tick, e.initiator, [[k, coordinate(x), coordinate(y)] for k, x, y in e.targets]]
        return out + [e.base, e.base_size] if e.base >= 0 else out

    want = [p.want_snap, list(p.want)] if p.want else None
    out = [p.digest, [[r.robot, r.version, list(r.nbrs), r.snap_tick, cm(r.x_m), cm(r.y_m)] for r in p.records],
           epoch(p.epoch) if p.epoch else None, [v for b in p.beats for v in b], want]
    if p.delta is not None or p.view is not None or p.want_view >= 0:
        delta = None
        if p.delta is not None:
            delta = [p.delta.snap, p.delta.base,
                     [[e.robot, *e.added, *(-1 - r for r in e.removed)] if e.position is None
                      else [[e.robot, cm(e.position[0]), cm(e.position[1])], *e.added]
                      for e in p.delta.entries]]
        view = None
        if p.view is not None:
            view = [p.view.view_id, p.view.born_tick,
                    [[r, cm(x), cm(y), list(n)] for r, (x, y), n in zip(p.view.members, p.view.positions,
                                                                        p.view.nbrs)]]
        out.append([delta, view, p.want_view])
    return msgpack.packb(out, use_bin_type=True)


def _faulty_run_blobs(seed, rounds=60):
    """Every gossip payload a random run emits: 6-13 robots, two targets, random kills, pauses,
    resumes, partitions, heals and new targets."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(6, 14))
    pts = [tuple(p) for p in rng.uniform(10.0, 30.0, (n, 2))]
    net = Net(pts, 8.0, [tuple(t) for t in rng.uniform(0.0, 40.0, (2, 2))], seed=seed, liveliness=True)
    blobs = []

    def recorded(outgoing):
        def record(sensed):
            blobs.append(outgoing(sensed))
            return blobs[-1]
        return record

    for node in net.nodes.values():
        node.outgoing = recorded(node.outgoing)
    for _ in range(rounds):
        u, robot = rng.random(), int(rng.integers(n))
        if u < 0.04 and len(net.dead) < n - 2:
            net.dead.add(robot)
        elif u < 0.10:
            net.paused.add(robot)
        elif u < 0.16:
            net.paused.discard(robot)
        elif u < 0.19:
            x_cut = float(rng.uniform(10.0, 30.0))
            net.cut = lambda i, j, x=x_cut: (pts[i][0] < x) != (pts[j][0] < x)
        elif u < 0.23:
            net.cut = None
        elif u < 0.25:
            net.targets = net.targets + (target(len(net.targets), *rng.uniform(0.0, 40.0, 2)),)
        net.round()
    return blobs


def test_the_declared_codec_writes_the_bytes_of_the_hand_written_one():
    """Every payload of three faulty runs (seeds chosen so that they carry every part of the
    layout) re-encodes to its own bytes, and those are the hand-written encoder's bytes."""
    kinds = set()
    for seed in (0, 5, 29):
        for blob in set(_faulty_run_blobs(seed)):
            p = parse_payload(blob)
            assert encode_payload(p) == blob == _reference_encode(p)
            kinds |= {k for k, v in {
                "record": p.records, "epoch": p.epoch, "delta epoch": p.epoch and p.epoch.base >= 0,
                "float target": p.epoch and any(round(x * 100) / 100 != x for _, x, _ in p.epoch.targets),
                "beats": p.beats, "want": p.want, "delta": p.delta,
                "full-form entry": p.delta and any(e.position for e in p.delta.entries),
                "removed ids": p.delta and any(e.removed for e in p.delta.entries),
                "view": p.view, "want view": p.want_view >= 0}.items() if v}
    assert len(kinds) == 11, kinds


@settings(max_examples=40, deadline=None)
@given(n=st.integers(3, 8), radius=st.floats(6.0, 14.0), n_targets=st.integers(1, 3), seed=st.integers(0, 2**16),
       kills=st.lists(st.tuples(st.integers(1, 20), st.integers(0, 7)), max_size=2), shuffle=st.randoms())
def test_outputs_do_not_depend_on_the_order_of_the_inputs(n, radius, n_targets, seed, kills, shuffle):
    """Two copies of every robot get the same tick inputs, the second in shuffled orders (this
    tick's beacons, the backlog of last tick's, the gone robots, the targets on the Sense): their
    beacons' gossip is the same byte for byte and so are their assignments, tick after tick."""
    rng = np.random.default_rng(seed)
    pts = [tuple(p) for p in rng.uniform(10.0, 30.0, (n, 2))]
    targets = tuple(target(k, *rng.uniform(0.0, 40.0, 2)) for k in range(n_targets))
    copies = [Net(pts, radius, [], seed=seed).nodes for _ in range(2)]
    dead: set[int] = set()
    previous: dict[int, object] = {}

    def shuffled(items):
        items = list(items)
        shuffle.shuffle(items)
        return items

    for tick in range(25):
        dead |= {robot % n for at, robot in kills if at == tick and len(dead) < n - 1}
        live = [i for i in range(n) if i not in dead]
        heard = {i: [j for j in live if j != i and math.dist(pts[i], pts[j]) <= radius] for i in live}
        blobs = [{i: nodes[i].outgoing(sense(robot=i, tick=tick, xy=pts[i], targets=ts, in_range=heard[i]))
                  for i in live} for nodes, ts in ((copies[0], targets), (copies[1], tuple(shuffled(targets))))]
        assert blobs[0] == blobs[1], f"tick {tick}: gossip differs"
        beacons = {i: beacon(sender=i, tick=tick, xy=pts[i], gossip=blobs[0][i]) for i in live}
        for i in live:
            backlog = [previous[j] for j in heard[i] if j in previous and (i + j + tick) % 3 == 0]
            now = [beacons[j] for j in heard[i]]
            copies[0][i].incoming(sense(robot=i, tick=tick, xy=pts[i], targets=targets), now, backlog,
                                  frozenset(dead))
            copies[1][i].incoming(sense(robot=i, tick=tick, xy=pts[i], targets=tuple(shuffled(targets))),
                                  shuffled(now), shuffled(backlog), shuffled(dead))
            a, b = copies[0][i].assignment(), copies[1][i].assignment()
            assert (a is None) == (b is None), f"tick {tick}: robot {i} assigned in one copy only"
            assert a is None or (a.epoch, a.group_of, a.pilot_of) == (b.epoch, b.group_of, b.pilot_of)
        previous = beacons


def _history_bytes(ticks: int) -> int:
    """Bytes a History holds after ``ticks`` ticks of a robot hearing 10-12 neighbours whose set
    changes every 20 ticks, at positions that change every tick (as decoded floats do)."""
    import tracemalloc

    from agent.core.gossip.history import History

    # only what this loop and the History allocate: tracemalloc sees every thread, and a thread
    # an earlier test left behind may allocate meanwhile
    mine = [tracemalloc.Filter(True, __file__), tracemalloc.Filter(True, "*/agent/core/gossip/history.py")]
    tracemalloc.start()
    try:
        h = History()
        for t in range(ticks):
            heard = tuple(range(t // 20 % 3, 10 + t // 20 % 3))  # a fresh tuple each tick, as the node makes
            h.note(t, 0.01 * t, 100.0 - 0.01 * t, heard)
        held = sum(s.size for s in tracemalloc.take_snapshot().filter_traces(mine).statistics("filename"))
        assert len(h) == min(ticks, h.ticks_kept)
        return held
    finally:
        tracemalloc.stop()


def test_history_memory_is_bounded_and_small():
    """A full History (HISTORY_TICKS ticks) is a robot's largest bounded store, and it fills for
    10 simulated minutes, well into a soak: equal heard sets share one tuple, so it holds ~200 B a
    tick (a tuple of its own per tick: ~310 B, 1.85 MB full), and no more once full."""
    from agent.core.gossip.history import HISTORY_TICKS

    full = _history_bytes(HISTORY_TICKS)
    assert full < 250 * HISTORY_TICKS, f"{full / HISTORY_TICKS:.0f} B a tick"
    # no more once full (against the bound, not the measure above: tracemalloc does not see an
    # object reused from a free list an earlier test filled, so either measure may come out low;
    # unbounded, it would hold twice the full bound)
    assert _history_bytes(2 * HISTORY_TICKS) < 1.25 * 250 * HISTORY_TICKS
