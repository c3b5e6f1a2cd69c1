"""SOM sub-grouping (agent/core/som.py; eqs. 4-6 as algorithms.md §3.2) and its §3.5 invariants."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from agent.core.params import SomParams
from agent.core.som import Grouping, som_partition, som_rng

D_F = 1.5
PINNED_DIGEST = 8653309507105839949  # Grouping({1: 10, 2: 10, 3: 11}, {10: 2, 11: 3}, 4).digest()
coord = st.floats(0.0, 70.0, allow_nan=False, allow_infinity=False)
point = st.tuples(coord, coord)


def nearest(p, targets):
    return min(sorted(targets), key=lambda h: math.hypot(p[0] - targets[h][0], p[1] - targets[h][1]))


@st.composite
def cases(draw, min_q=1, max_q=4, max_m=12):
    q = draw(st.integers(min_q, max_q))
    m = draw(st.integers(q, max_m))
    rids = draw(st.lists(st.integers(0, 1000), min_size=m, max_size=m, unique=True))
    tids = draw(st.lists(st.integers(0, 50), min_size=q, max_size=q, unique=True))
    robots = {r: draw(point) for r in rids}
    targets = {t: draw(point) for t in tids}
    return robots, targets, draw(st.integers(0, 2**32 - 1))


@settings(max_examples=300, deadline=None)
@given(cases(), st.sampled_from(["random", "first_locked"]))
def test_no_empty_group_and_locked_weights_equal_targets(case, pilot_choice):
    robots, targets, seed = case
    p = SomParams(pilot_choice=pilot_choice)
    g = som_partition(robots, targets, p, D_F, som_rng(seed, 0))
    assert set(g.group_of) == set(robots)
    assert set(g.pilot_of) == set(targets)
    for t in targets:
        members = g.members(t)
        assert members, f"empty group for target {t}"
        assert g.pilot_of[t] in members
    if len(targets) > 1:
        for t in targets:
            locked = [r for r, h in g.locked_to.items() if h == t]
            assert locked, "every target has a locked neuron"
            for r in locked:
                assert g.group_of[r] == t
                assert g.weights_m[r] == pytest.approx(targets[t], abs=0.0)
        if pilot_choice == "first_locked":
            for t, r in g.pilot_of.items():
                assert g.locked_to[r] == t and g.weights_m[r] == tuple(map(float, targets[t]))


@settings(max_examples=200, deadline=None)
@given(cases(min_q=2))
def test_tiny_radius_is_winners_plus_nearest_target(case):
    robots, targets, seed = case
    pos = list(robots.values())
    assume(all(math.dist(a, b) > 1e-6 for i, a in enumerate(pos) for b in pos[i + 1:]))
    p = SomParams(som_r_m=1e-9)
    g = som_partition(robots, targets, p, D_F, som_rng(seed, 0))
    assert sorted(g.locked_to.values()) == sorted(targets)  # exactly one locked winner per target
    for r, xy in robots.items():
        if r in g.locked_to:
            assert g.group_of[r] == g.locked_to[r]
        elif g.weights_m[r] == tuple(map(float, xy)):  # never a winner: its weight never moved
            assert g.group_of[r] == nearest(xy, targets)
        else:  # a winner that did not lock: nearest target of its final weight
            assert g.group_of[r] == nearest(g.weights_m[r], targets)


@settings(max_examples=100, deadline=None)
@given(cases(max_q=1), st.sampled_from(["random", "first_locked"]))
def test_one_target_one_group(case, pilot_choice):
    robots, targets, seed = case
    g = som_partition(robots, targets, SomParams(pilot_choice=pilot_choice), D_F, som_rng(seed, 3))
    (t,) = targets
    assert g.members(t) == tuple(sorted(robots))
    assert g.epochs_run == 0 and g.pilot_of[t] in robots
    if pilot_choice == "first_locked":
        d = {r: math.dist(xy, targets[t]) for r, xy in robots.items()}
        assert d[g.pilot_of[t]] <= min(d.values()) + 1e-9  # the nearest robot (ties: lowest id)


@settings(max_examples=100, deadline=None)
@given(cases())
def test_deterministic_and_order_independent(case):
    robots, targets, seed = case
    p = SomParams()
    g1 = som_partition(robots, targets, p, D_F, som_rng(seed, 5))
    rev_r = dict(reversed(list(robots.items())))
    rev_t = dict(reversed(list(targets.items())))
    g2 = som_partition(rev_r, rev_t, p, D_F, som_rng(seed, 5))
    assert g1 == g2 and g1.digest() == g2.digest()
    assert g1.weights_m == g2.weights_m and g1.epochs_run == g2.epochs_run
    assert 0 <= g1.digest() < 2**64


def test_all_robots_start_on_one_target_still_covers_the_other():
    robots = {i: (10.0 + 0.1 * i, 10.0) for i in range(6)}  # all within d_f of target 0
    targets = {0: (10.2, 10.0), 1: (60.0, 60.0)}
    g = som_partition(robots, targets, SomParams(), D_F, som_rng(1, 0))
    assert g.members(0) and g.members(1)


def test_coincident_robots():
    robots = {i: (20.0, 20.0) for i in range(5)}
    targets = {0: (0.0, 0.0), 1: (40.0, 40.0), 2: (0.0, 40.0)}
    g = som_partition(robots, targets, SomParams(), D_F, som_rng(2, 0))
    assert all(g.members(t) for t in targets)


def test_fewer_robots_than_targets_greedy():
    robots = {7: (0.0, 0.0), 3: (10.0, 0.0)}
    targets = {0: (1.0, 0.0), 1: (2.0, 0.0), 2: (50.0, 50.0)}
    g = som_partition(robots, targets, SomParams(), D_F, som_rng(0, 0))
    # closest pair first: robot 7 -> target 0 (1 m), then robot 3 -> target 1 (8 m); target 2 unassigned
    assert g.group_of == {7: 0, 3: 1}
    assert g.pilot_of == {0: 7, 1: 3}
    assert g.members(2) == ()
    assert som_partition({}, targets, SomParams(), D_F, som_rng(0, 0)).group_of == {}
    assert som_partition(robots, {}, SomParams(), D_F, som_rng(0, 0)).group_of == {}


def test_epochs_typical_and_partition_stats():
    epochs = []
    for s in range(300):
        rng = np.random.default_rng(s)
        robots = {i: tuple(rng.uniform(0, 70, 2)) for i in range(9)}
        targets = {h: tuple(rng.uniform(0, 70, 2)) for h in range(2)}
        g = som_partition(robots, targets, SomParams(), D_F, som_rng(s, 0))
        epochs.append(g.epochs_run)
    assert max(epochs) <= 7  # algorithms.md §3.5: mean ~4, max 7
    assert 3.0 <= np.mean(epochs) <= 5.0


def test_som_rng_streams():
    a = som_rng(42, 3).random(4)
    np.testing.assert_array_equal(a, som_rng(42, 3).random(4))
    assert not np.array_equal(a, som_rng(42, 4).random(4))
    assert not np.array_equal(a, som_rng(43, 3).random(4))
    ref = np.random.default_rng(np.random.SeedSequence(42, spawn_key=(0x50, 3))).random(4)
    np.testing.assert_array_equal(a, ref)


def test_digest_is_pinned_and_ignores_diagnostics():
    g = Grouping({1: 10, 2: 10, 3: 11}, {10: 2, 11: 3}, 4)
    h = Grouping({3: 11, 2: 10, 1: 10}, {11: 3, 10: 2}, 9, {1: (0.0, 0.0)}, {2: 10})
    assert g.digest() == h.digest() == PINNED_DIGEST  # same in every process (blake2b, not hash())
    assert dataclasses.replace(g, pilot_of={10: 1, 11: 3}).digest() != g.digest()
    assert g.members(10) == (1, 2) and g.members(99) == ()



@settings(max_examples=300, deadline=None)
@given(centre=point, radius=st.sampled_from([10.0, 5.0, 0.1, 30.0]), data=st.data())
def test_the_neighbourhood_prefilter_keeps_every_neuron_within_the_radius(centre, radius, data):
    """``_within`` may keep extra rows but never one ``_distance`` (eq. 5's d_j, as the SOM's loop
    computes it) puts inside the radius: rows at the radius give or take a few ulps, in every
    direction, are where the two roundings disagree."""
    from agent.core.som import _distance, _within

    angles = data.draw(st.lists(st.floats(0.0, 2 * math.pi), min_size=1, max_size=40))
    ulps = data.draw(st.lists(st.integers(-4, 4), min_size=len(angles), max_size=len(angles)))
    c = np.array(centre)
    pts = np.array([[c[0] + r * math.cos(a), c[1] + r * math.sin(a)]
                    for a, k in zip(angles, ulps) for r in [radius + k * math.ulp(radius)]])
    ids = np.arange(len(pts)) * 3 + 1
    kept = set(_within(pts, c, radius, ids).tolist())
    inside = {int(i) for i, p in zip(ids, pts) if _distance(p, c) < radius}
    assert inside <= kept
    assert list(_within(pts, c, radius, ids)) == sorted(kept)  # in the given order
