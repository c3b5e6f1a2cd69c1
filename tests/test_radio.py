"""The radio model (simworld/radio.py): inclusive range, half-plane partitions and the rule parser."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from simworld.radio import Partition, linked_pairs, neighbour_table, parse_partition


def test_parse_partition():
    assert parse_partition("x<35") == Partition(0, 35.0, "x<35")
    assert parse_partition("y<-2.5") == Partition(1, -2.5, "y<-2.5")
    for bad in ("z<3", "x>3", "x<", "x<3.5.5", "x<nan", "x<inf", "35"):
        with pytest.raises(ValueError, match="expected x<N or y<N"):
            parse_partition(bad)


def test_range_is_inclusive_and_symmetric():
    xy = np.array([[0.0, 0.0], [6.0, 0.0], [6.0, 6.01], [12.0, 0.0]])
    assert linked_pairs(xy, 6.0).tolist() == [[0, 1], [1, 3]]
    assert neighbour_table([7, 3, 9, 1], xy, 6.0) == {7: [3], 3: [1, 7], 9: [], 1: [3]}
    assert neighbour_table([], np.zeros((0, 2)), 6.0) == {}
    assert neighbour_table([4], np.array([[1.0, 1.0]]), 6.0) == {4: []}


def test_partition_cuts_across_the_line_only():
    xy = np.array([[1.0, 1.0], [4.0, 1.0], [5.0, 1.0], [8.0, 3.0]])
    assert neighbour_table([0, 1, 2, 3], xy, 10.0, parse_partition("x<5")) == {0: [1], 1: [0], 2: [3], 3: [2]}
    assert neighbour_table([0, 1, 2, 3], xy, 10.0, parse_partition("y<2")) == {0: [1, 2], 1: [0, 2], 2: [0, 1], 3: []}


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(0, 30), st.floats(0, 30)), max_size=25), st.floats(0.5, 15),
       st.one_of(st.none(), st.sampled_from(["x<10", "y<15", "x<0"])))
def test_pairs_are_the_brute_force_ones(points, radius_m, rule):
    xy = np.array(points, dtype=float).reshape(-1, 2)
    partition = None if rule is None else parse_partition(rule)
    want = [[i, j] for i in range(len(xy)) for j in range(i + 1, len(xy))
            if (xy[i, 0] - xy[j, 0]) ** 2 + (xy[i, 1] - xy[j, 1]) ** 2 <= radius_m * radius_m
            and (partition is None or partition.below(xy[[i]])[0] == partition.below(xy[[j]])[0])]
    assert linked_pairs(xy, radius_m, partition).tolist() == want
