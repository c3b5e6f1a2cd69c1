"""The real-time clock (issue #15): decisions that know the age of what they use, a census that
jitter cannot split, graceful degradation. Pure core first (brains and gossip fed observations
and beacons with ages), then the node, then a seeded jitter model of the processes runtime
(``realtime_sim``) and, slow, real robot processes on a dense 25-robot swarm."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from agent.core.brain import (BERTH_MAX_TICKS, EXTRAPOLATE_MAX_TICKS, FREE_STALENESS_TICKS, MIN_SPEED_FRACTION,
                              ShoalBrain, berth_m, extrapolated_xy, staleness_speed_cap)
from agent.core.gossip import GossipGrouping
from agent.core.gossip.epochs import Patience
from agent.core.gossip.history import History, Neighbourhood
from agent.core.params import BrainParams
from agent.core.percept import NeighbourPose, Observation, Role
from conftest import beacon, sense, target
from wire.physics import Physics

DT = 0.1
PARAMS = BrainParams()
PHYSICS = Physics()
V = PHYSICS.V_max_mps
EMPTY = np.zeros((0, 2), np.int64)


def pilot_obs(neighbours=(), hold=1, lag=0, xy=(20.0, 20.0), target_xy=(45.0, 20.0), tick=0):
    role = Role(epoch=0, group=0, pilot_id=0, target_id=0, target_xy_m=target_xy)
    return Observation(tick, xy[0], xy[1], 0.0, EMPTY, (), tuple(neighbours), role, lag_ticks=lag, hold_ticks=hold)


def steady_brain(realtime=True):
    """A pilot brain whose target field is warm (the first step warms it up)."""
    b = ShoalBrain(0, PARAMS, (70, 70), DT, realtime=realtime)
    b.step(pilot_obs())
    return b


# -- extrapolation and berth (pure) ------------------------------------------------------------

def test_a_beacon_is_extrapolated_along_its_heading_at_its_speed_bounded_by_physics():
    n = NeighbourPose(1, 10.0, 10.0, math.pi / 2, age_ticks=3, speed_mps=1.0)
    x, y = extrapolated_xy(n, DT, V)
    assert x == pytest.approx(10.0) and y == pytest.approx(10.3)
    fast = dataclasses.replace(n, speed_mps=9.0)  # no faster than V_max
    assert extrapolated_xy(fast, DT, V)[1] == pytest.approx(10.0 + 3 * V * DT)
    old = dataclasses.replace(n, age_ticks=50)  # a command drives at most the stall horizon
    assert extrapolated_xy(old, DT, V)[1] == pytest.approx(10.0 + EXTRAPOLATE_MAX_TICKS * 1.0 * DT)
    # age 0 (every lockstep beacon) and a beacon newer than my sensing stay exactly where they are
    for age in (0, -2):
        assert extrapolated_xy(dataclasses.replace(n, age_ticks=age), DT, V) == (10.0, 10.0)


def test_the_berth_grows_with_age_and_lag_and_never_vanishes():
    berths = [berth_m(a, 0, DT, V) for a in range(0, 15)]
    assert berths[0] == 0.0
    assert all(b2 > b1 for b1, b2 in zip(berths[:BERTH_MAX_TICKS], berths[1:BERTH_MAX_TICKS + 1]))
    assert berths[-1] == berths[BERTH_MAX_TICKS] > 0  # capped, not dropped: old information stays a body
    assert berth_m(2, 3, DT, V) == berth_m(5, 0, DT, V) == berth_m(2, 0, DT, V, hold_ticks=4)


def test_the_guard_gives_an_older_beacon_a_wider_berth():
    """A stationary neighbour dead ahead: the fastest safe speed toward it falls as its beacon
    ages, and at some distance a move that is safe against a fresh beacon is refused against an
    old one."""
    limits = []
    for age in (0, 2, 4, 8):
        b = steady_brain()
        nb = NeighbourPose(1, 22.0, 20.0, math.pi, age_ticks=age, speed_mps=0.0)
        b._aged_neighbours(pilot_obs([nb]), [nb])
        limits.append(b._approach_limit((20.0, 20.0), 0.0))
    assert limits == sorted(limits, reverse=True) and limits[0] > limits[-1]
    b = steady_brain()
    fresh = NeighbourPose(1, 20.9, 20.0, math.pi / 2, age_ticks=0)
    b._aged_neighbours(pilot_obs([fresh]), [fresh])
    assert b._move_ok_held((20.0, 20.0), 0.0, 0.3)
    old = dataclasses.replace(fresh, age_ticks=6)
    b._aged_neighbours(pilot_obs([old]), [old])
    assert not b._move_ok_held((20.0, 20.0), 0.0, 0.3)
    assert b._move_ok_held((20.0, 20.0), math.pi, 0.3)  # opening the gap is always allowed


def test_the_guard_reads_the_extrapolated_pose_not_the_stale_one():
    """A neighbour heard 5 ticks ago 1.6 m ahead, driving toward me at 1 m/s: it is 0.5 m closer
    by now; the guard keeps clear of where it is, not of where it was."""
    b = steady_brain()
    coming = NeighbourPose(1, 21.6, 20.0, math.pi, age_ticks=5, speed_mps=1.0)
    b._aged_neighbours(pilot_obs([coming]), [coming])
    assert b._nb_xy[0] == pytest.approx((21.1, 20.0))
    stale = dataclasses.replace(coming, speed_mps=0.0)  # the same beacon read as if it were current
    b2 = steady_brain()
    b2._aged_neighbours(pilot_obs([stale]), [stale])
    assert b._approach_limit((20.0, 20.0), 0.0) < b2._approach_limit((20.0, 20.0), 0.0)


def test_two_guarded_robots_closing_head_on_keep_apart_even_if_both_stall():
    """Each move closes at most half the free gap if it stays in force for the whole stall
    horizon (simworld keeps applying a command while a robot's loop stalls): two robots that
    both drive at their limit toward each other for that long stop short of a collision."""
    b = steady_brain()
    for gap in (0.8, 1.2, 2.0, 3.0):
        other = NeighbourPose(1, 20.0 + gap, 20.0, math.pi, age_ticks=1, speed_mps=V)
        b._aged_neighbours(pilot_obs([other]), [other])
        v = min(V, b._approach_limit((20.0, 20.0), 0.0))
        closing = 2 * v * DT * 7  # both, for the 7-tick stall horizon
        assert gap - closing >= PHYSICS.robot_collision_m - 1e-9


# -- graceful degradation ------------------------------------------------------------------------

def test_speed_cap_falls_with_staleness():
    caps = [staleness_speed_cap(s, V) for s in range(0, 30)]
    assert caps[:FREE_STALENESS_TICKS + 1] == [V] * (FREE_STALENESS_TICKS + 1)  # healthy jitter: no slowdown
    assert all(c2 <= c1 for c1, c2 in zip(caps, caps[1:]))
    assert caps[FREE_STALENESS_TICKS + 1] < V and caps[-1] == pytest.approx(MIN_SPEED_FRACTION * V)


def test_a_robot_whose_loop_falls_behind_slows_down():
    """The same pilot step, with a neighbour 4 m away: fresh information drives at eq. 19's
    speed; the older the newest neighbour information and the longer the command may stay in
    force (a loop that skips ticks), the slower it drives."""
    speeds = []
    for age, hold, lag in ((0, 1, 0), (1, 1, 1), (3, 1, 0), (3, 3, 0), (6, 4, 2), (9, 6, 3)):
        b = steady_brain()
        nb = NeighbourPose(1, 20.0, 24.0, 0.0, age_ticks=age)
        cmd = b.step(pilot_obs([nb], hold=hold, lag=lag, tick=1))
        speeds.append(cmd.speed_mps)
    assert speeds[0] == speeds[1] > 1.0  # a tick of jitter costs nothing
    assert speeds == sorted(speeds, reverse=True) and speeds[-1] < 0.5 * speeds[0]
    assert speeds[-1] > 0.0  # slower, not stopped


def test_lockstep_brain_reads_no_age():
    """Lockstep's arithmetic is untouched: a lockstep brain given aged beacons (a silent body in
    range) decides bit for bit as if they were of its tick."""
    nbs = [NeighbourPose(1, 22.0, 21.0, 1.0, age_ticks=7, speed_mps=1.3), NeighbourPose(2, 18.0, 19.0, -2.0)]
    fresh = [dataclasses.replace(n, age_ticks=0, speed_mps=0.0) for n in nbs]
    a, b = ShoalBrain(0, PARAMS, (70, 70), DT), ShoalBrain(0, PARAMS, (70, 70), DT)
    for t in range(5):
        ca = a.step(pilot_obs(nbs, hold=3, lag=2, tick=t))
        cb = b.step(pilot_obs(fresh, tick=t))
        assert (ca.heading_rad, ca.speed_mps) == (cb.heading_rad, cb.speed_mps)


# -- the census under jitter (pure gossip) ------------------------------------------------------

def test_silence_is_measured_on_the_beacons_own_ticks_and_liveliness_keeps_a_stalled_robot():
    g = PARAMS.gossip
    p = Patience.for_realtime(g)
    assert p.late_ticks == max(g.silence_ticks, g.beat_silence_ticks)
    n = Neighbourhood()
    for t in range(30):
        n.heard(1, min(t, 5), 0.0, 0.0)  # robot 1's newest beacon stays that of tick 5 (its loop stalls)
        n.heard(2, t - 3, 0.0, 0.0)  # robot 2's beacons come 3 ticks late, always
        lost = n.update_realtime(t, (1, 2), g.silence_ticks, p.late_ticks, p.patient_ticks, gone={})
        assert 2 in n.nbrs  # late is not silent
        assert 1 in n.nbrs and not lost  # stalled but alive (its liveliness token is up)
    lost = n.update_realtime(30, (1, 2), g.silence_ticks, p.late_ticks, p.patient_ticks, gone={1: 30})
    assert lost == [1]  # its token went: silent now
    for t in range(31, 31 + g.silence_ticks):  # out of the radio's range: gone after s ticks, as in lockstep
        n.heard(2, t - 3, 0.0, 0.0)
        n.update_realtime(t, (), g.silence_ticks, p.late_ticks, p.patient_ticks, gone={})
    assert n.nbrs == ()


def test_a_skipped_tick_is_no_silence_in_real_time():
    h, lock = History(realtime=True), History()
    for hist in (h, lock):
        hist.note(10, 0.0, 0.0, (1, 2))
        hist.note(13, 0.0, 0.0, (1, 2, 3))
    assert h.heard_at(11) == (1, 2) and h.heard_at(13) == (1, 2, 3)
    assert lock.heard_at(11) == ()  # lockstep: a skipped tick is one the robot did not run (paused)


class JitterNet:
    """Static robots, all in range of each other, with real-time delivery: each robot decides on
    each neighbour's latest beacon that has arrived (every beacon is late by 0..``max_delay``
    ticks, drawn per beacon), skips ticks with probability ``skip_p`` (its loop fell behind), and
    gets a beacon's gossip once, superseded ones' as backlog, as ``agent.node`` does.
    ``realtime=False`` is the node and gossip before issue #15: the lockstep rules, a decision
    hearing only beacons at most 2 ticks old, and no boot barrier at tick 0."""

    def __init__(self, n, realtime, seed=0, max_delay=3, skip_p=0.2):
        self.realtime = realtime
        self.window = Patience.for_realtime(PARAMS.gossip).late_ticks if realtime else 3
        self.rng = np.random.default_rng(seed)
        self.points = [(10.0 + 2.0 * (i % 5), 10.0 + 2.0 * (i // 5)) for i in range(n)]
        self.nodes = {i: GossipGrouping(i, PARAMS, 3, DT, PHYSICS, realtime) for i in range(n)}
        self.targets = (target(0, 60.0, 60.0),)
        self.max_delay, self.skip_p = max_delay, skip_p
        self.sent: dict[int, list] = {i: [] for i in range(n)}  # sender -> [(arrival tick, beacon)]
        self.used: dict[tuple[int, int], int] = {}  # (receiver, sender) -> tick of the beacon last used
        self.tick = 0
        self.dead: dict[int, int] = {}  # robot -> the tick its process died
        self.news: dict[int, int] = {}  # robot -> ticks after a death its liveliness news reaches it

    def _alive(self, j, t):
        return j not in self.dead or t < self.dead[j]

    def _in_range(self, i, t):  # simworld drops a dead robot a tick after its token vanished
        return tuple(j for j in self.nodes if j != i and (j not in self.dead or t <= self.dead[j]))

    def _gone(self, i, t):
        return frozenset(j for j, d in self.dead.items() if t >= d + self.news.get(i, 0))

    def round(self):
        t = self.tick
        for i, node in self.nodes.items():
            if not self._alive(i, t) or (t > 0 and self.rng.random() < self.skip_p):
                continue
            s = sense(robot=i, tick=t, xy=self.points[i], targets=self.targets, in_range=self._in_range(i, t))
            b = beacon(sender=i, tick=t, xy=self.points[i], gossip=node.outgoing(s))
            barrier = t == 0 and self.realtime
            self.sent[i].append((t + (0 if barrier else int(self.rng.integers(0, self.max_delay + 1))), b))
        for i, node in self.nodes.items():
            if not any(b.sender == i and b.tick == t for _a, b in self.sent[i]):
                continue  # skipped this tick (or dead)
            others = self._in_range(i, t)
            heard, backlog = [], []
            for j in others:
                arrived = sorted((b for a, b in self.sent[j] if a <= t), key=lambda b: b.tick)
                last = self.used.get((i, j), -1)
                fresh = [b for b in arrived if b.tick > last]
                if not arrived or t - arrived[-1].tick >= self.window:
                    continue
                latest = arrived[-1]
                backlog += fresh[:-1]
                heard.append(latest if latest.tick > last else dataclasses.replace(latest, gossip=b""))
                self.used[(i, j)] = latest.tick
            node.incoming(sense(robot=i, tick=t, xy=self.points[i], targets=self.targets, in_range=others),
                          heard, backlog, self._gone(i, t))
        self.tick += 1

    def epochs(self):
        return {i: (n.assignment().epoch if n.assignment() else None) for i, n in self.nodes.items()
                if self._alive(i, self.tick)}

    def started(self, cause):
        return sum(n.events[cause] for n in self.nodes.values())


def test_jitter_cannot_split_a_stable_census():
    """The root cause of the start-up split: under lockstep's rules a late beacon is a silence
    (counted in the listener's ticks) and a census answer lists only the beacons that happened
    to be in, so late beacons start epochs in a swarm that never changed. Under the real-time
    rules the same jitter starts none: every robot agrees on one epoch within the bound and
    stays on it."""
    lock = JitterNet(12, realtime=False)
    for _ in range(120):
        lock.round()
    assert lock.started("silent") + lock.started("arrival") + lock.started("census_stall") > 0
    rt = JitterNet(12, realtime=True)
    agreed_at = None
    for k in range(200):
        rt.round()
        e = set(rt.epochs().values())
        if agreed_at is None and len(e) == 1 and None not in e:
            agreed_at, epoch = k, e.pop()
        if agreed_at is not None:
            assert set(rt.epochs().values()) == {epoch}, f"round {k}: {rt.epochs()}"
    assert agreed_at is not None and agreed_at <= 13  # 2D + max(s, h) + 1 with D = 1
    assert rt.started("silent") == rt.started("arrival") == rt.started("census_stall") == rt.started("beat") == 0


def test_a_death_that_some_robots_learn_of_late_does_not_stall_the_census():
    """Robot 5 dies; its liveliness news reaches robots 0-2 at once and robots 3-4 three ticks
    later, so 3 and 4 answer the census of the death while still counting 5 a neighbour (its last
    beacon is younger than late_ticks). Listed, 5 never answers: the census waited for it until
    its stall. It does not now: a robot dead since before the snapshot, gone long enough that any
    answer of its would have arrived, is not waited for. Everyone agrees on the new epoch, without
    5, within the bound."""
    for seed in range(4):
        net = JitterNet(6, realtime=True, seed=seed, max_delay=1, skip_p=0.1)
        for _ in range(15):
            net.round()
        before = set(net.epochs().values())
        assert len(before) == 1
        net.dead[5] = net.tick
        net.news = {3: 3, 4: 3}
        death = net.tick
        for _ in range(40):
            net.round()
            e = set(net.epochs().values())
            if len(e) == 1 and e != before:
                break
        assert len(e) == 1 and e != before, net.epochs()
        assert net.tick - death <= 13, f"seed {seed}: agreed {net.tick - death} ticks after the death"
        assert all(5 not in n.members() for i, n in net.nodes.items() if i != 5)
        assert sum(n.events["census_stall"] for n in net.nodes.values()) == 0


def test_a_late_beacon_of_a_stranger_is_no_arrival():
    """Real time: a beacon older than my epoch's snapshot, from a robot my census left out, is
    late news of a robot I had already counted gone, not one that arrived."""
    net = JitterNet(4, realtime=True, max_delay=0, skip_p=0.0)
    for _ in range(8):
        net.round()
    node = net.nodes[0]
    epoch = node.epoch
    stranger = beacon(sender=9, tick=epoch.snapshot_tick - 1, xy=(12.0, 10.0))
    s = sense(robot=0, tick=net.tick, xy=net.points[0], targets=net.targets, in_range=(1, 2, 3, 9))
    node.incoming(s, [stranger], ())
    assert node.events["arrival"] == 0
    fresh = beacon(sender=9, tick=net.tick, xy=(12.0, 10.0))
    node.incoming(dataclasses.replace(s, tick=net.tick + 1), [fresh], ())
    assert node.events["arrival"] == 1


# -- the node ------------------------------------------------------------------------------------

def _node(rid=0, clock="realtime"):
    from agent.node import RobotNode
    from conftest import make_scenario
    from coordinator.runtime.configs import robot_configs
    from wire.keys import Keys

    sc = make_scenario(robots=[(10, 10), (12, 10), (10, 12)], targets=[(60, 60)])
    return RobotNode(robot_configs(sc, "shoal", clock)[rid], Keys("t"))


def _beacon_payload(node, sender, tick, xy, gossip=b""):
    from wire import codec

    cx, cy = node.grid.cell_of(*xy)
    return node.keys.pose(cx, cy, sender), codec.encode(beacon(sender=sender, tick=tick, xy=xy, gossip=gossip))


def test_real_time_tick_0_waits_for_every_first_beacon_then_never_waits():
    """Simworld's tick 0 is a boot barrier: the robot's first decision waits (as lockstep does)
    for the first beacon of every robot in range, so the first census runs over everyone; a
    decision over the few beacons that happened to be in left robots out of it, and each of
    them then started an arrival census (the start-up split of issue #15)."""
    node = _node()
    node.begin_tick(sense(robot=0, tick=0, xy=(10, 10), in_range=(1, 2)))
    assert not node.ready()
    node.on_beacon(*_beacon_payload(node, 1, 0, (12.0, 10.0)))
    assert not node.ready()
    node.on_beacon(*_beacon_payload(node, 2, 0, (10.0, 12.0)))
    assert node.ready()
    node.decide()
    node.begin_tick(sense(robot=0, tick=1, xy=(10, 10), in_range=(1, 2)))
    assert node.ready()  # after tick 0: never waits


def test_real_time_decision_hears_late_beacons_with_their_age_and_takes_gossip_once():
    node = _node()
    seen = []
    decide = node.agent.decide

    def spy(sense_, heard, backlog=(), gone=()):
        seen.append([(b.sender, b.tick, bool(b.gossip)) for b in heard])
        return decide(sense_, heard, backlog, gone)

    node.agent.decide = spy
    other = GossipGrouping(1, PARAMS, 1, DT, PHYSICS, True)
    gossip = other.outgoing(sense(robot=1, tick=0, xy=(12, 10)))
    node.begin_tick(sense(robot=0, tick=0, xy=(10, 10), in_range=(1,)))
    node.on_beacon(*_beacon_payload(node, 1, 0, (12.0, 10.0), gossip))
    node.decide()
    late = node.hear_ticks
    for t in range(1, late + 2):  # robot 1 says nothing more
        node.begin_tick(sense(robot=0, tick=t, xy=(10, 10), in_range=(1,)))
        node.decide()
    assert seen[0] == [(1, 0, True)]
    assert seen[1] == [(1, 0, False)]  # heard again, 1 tick old, its gossip already taken
    assert seen[late - 1] == [(1, 0, False)] and seen[late] == []  # too old: a silent body, no beacon
    assert node.counts["age_used_0"] == 1 and node.counts["age_used_1"] == 1


# -- a jittered real-time run in one process (realtime_sim), and real processes (slow) -----------

def _dense(n, seed, distance, max_time_s):
    from coordinator.bench.realtime import dense_scenario

    return dense_scenario(n, seed, target_distance_m=distance, max_time_s=max_time_s)


def test_dense_swarm_under_a_loaded_jitter_model_is_safe_and_agrees(tmp_path):
    """16 robots close together, the seeded model of a loaded machine (compute and delivery
    jitter, robots starved for a few hundred milliseconds, machine-wide stalls while simworld
    keeps time): no collision, ``shoal check`` clean, one epoch from the start, foraged."""
    from coordinator.check.invariants import check_run
    from realtime_sim import LOADED, run_rt_sim

    m = run_rt_sim(_dense(16, 4, 12.0, 30.0), tmp_path / "rt", LOADED, seed=1)
    assert m["late_commands"] > 0  # the model does load it
    assert m["robot_collisions"] == 0 and m["obstacle_collisions"] == 0
    assert check_run(tmp_path / "rt") == []
    assert m["all_foraged"] and len(m["groups"]) == 1
    c = m["counts"]
    assert c["ev_silent"] == c["ev_arrival"] == c["ev_census_stall"] == c["ev_beat"] == 0


@pytest.mark.slow
def test_dense_25_robot_processes_in_real_time_collide_never_and_check_clean(tmp_path):
    """25 robot processes starting 1-2 m apart, real-time clock, on this machine (the CI's dense
    real-time run: about 60-80 s wall). Asserted: no collision, ``shoal check`` clean, one epoch
    from the start and no silent/arrival/stall epoch, the mission ran to its end. Not asserted:
    foraging within the limit. Lockstep forages in 26.3 s; on 2 shared cores a real-time robot
    misses most ticks (25 decisions of 20-40 ms CPU per 100 ms tick), its speed is capped by its
    staleness, and 2 of 5 runs at a load of 30-45 had not foraged by 50 s (0 collisions, 1 epoch)."""
    from coordinator.check.invariants import check_run
    from coordinator.runtime.run import run_scenario

    out = tmp_path / "dense"
    m = run_scenario(_dense(25, 2, 16.0, 60.0), "processes", "shoal", out, [], "realtime", quiet=True)[1]
    assert m["end_reason"] in ("foraged", "max_time"), m["end_reason"]
    assert m["robot_collisions"] == 0 and m["obstacle_collisions"] == 0
    assert check_run(out) == []
    causes = m["messages"]["gossip_epochs_started_by_cause"]
    assert causes.get("silent", 0) == causes.get("arrival", 0) == causes.get("census_stall", 0) == 0
    assert len(m["groups"]) == 1


# -- shoal check in real time ----------------------------------------------------------------------

def _paused_log(clock):
    """Three robots in one component on epoch 8; r2 is paused at tick 30 and the two left move to
    a new epoch at ticks 41 (r0) and 44 (r1): 14 ticks after the change."""
    header = {"k": "header", "dt_s": 0.1, "targets": [[0, 60.0, 60.0, 0, 0.0]], "clock": clock,
              "robots": [0, 1, 2]}
    xy = {0: (10.0, 10.0), 1: (12.0, 10.0), 2: (10.0, 12.0)}
    ticks = []
    for t in range(50):
        ev = [{"kind": "fault", "fault_kind": "pause", "robots": [2], "spec": "pause:r2@3+9"}] if t == 30 else []
        epoch = {0: 65544 if t >= 41 else 8, 1: 65544 if t >= 44 else 8, 2: 8}
        live = (0, 1) if t >= 30 else (0, 1, 2)
        ticks.append({"k": "tick", "t": t, "s": t * 0.1, "ev": ev, "late": [],
                      "poses": [[r, *xy[r], 0.0] for r in (0, 1, 2)],
                      "cmds": [[r, 0.0, 0.0, epoch[r], 0, r == 0, 0, -1] for r in live]})
    return header, ticks


def test_check_gives_a_real_time_departure_its_liveliness_lease():
    """In real time a robot that stops being heard while its token is up is a stalled loop, not a
    departure (docs/gossip.md §10): its neighbours learn it left when its lease runs out (2 s) and
    the loss has settled (0.25 s, ``wire.liveliness.LOSS_SETTLE_S``), 23 ticks, and the liveliness
    news arrives: 15 ticks after the lockstep bound's max(s, h) - 1; and a gossip hop takes up to 2
    ticks (a decision reads the beacons that have arrived)."""
    from coordinator.check.invariants import check_log, realtime_departure_grace

    assert realtime_departure_grace(0.1, 3, 10) == 15
    assert realtime_departure_grace(0.1, 3, 10, lease_s=1.25) == 5  # the 1 s lease of before
    assert realtime_departure_grace(0.1, 3, 30) == 0  # a longer silence already covers the lease
    lockstep = check_log(*_paused_log("lockstep"))
    assert len(lockstep) == 1 and "bound 13 ticks" in lockstep[0]
    assert check_log(*_paused_log("realtime")) == []
