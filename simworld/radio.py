"""The radio model: who hears whom. Pure: positions in, neighbour table out (no world, no clock).

The one definition of hearing, used by simworld's ground truth (``World.neighbour_table``, which
fills every ``Sense.in_range``) and by ``shoal check``'s replay of a run from its tick log
(``coordinator.check.comm_graph``), so the two cannot drift apart:

- two robots hear each other when they are at most ``radius_m`` apart (inclusive: a pair exactly
  ``radius_m`` apart is linked) and no active partition separates them; hearing is symmetric;
- a partition rule ``"x<35"`` (or ``"y<20"``) is a line: a robot with x < 35 m and one with
  x >= 35 m cannot hear each other at any distance (``--fault partition:x<35@3+6``); several
  active rules compose: a pair is cut when any of them separates it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence, Union

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["Partition", "Partitions", "parse_partition", "partitions_of", "linked_pairs", "table_of", "neighbour_table"]


@dataclass(frozen=True)
class Partition:
    """A half-plane partition: the points with coordinate ``axis`` (0: x, 1: y) below
    ``threshold_m`` and the others cannot hear each other. ``rule`` is the text it was parsed from."""

    axis: int
    threshold_m: float
    rule: str

    def below(self, xy_m: np.ndarray) -> np.ndarray:
        """Bool per row of ``xy_m`` (k, 2): True on the ``< threshold_m`` side."""
        return xy_m[:, self.axis] < self.threshold_m


def parse_partition(rule: str) -> Partition:
    """``"x<35"`` -> ``Partition(0, 35.0, "x<35")``, ``"y<20"`` -> axis 1; ValueError for anything
    but ``x<N`` or ``y<N`` with N a finite number."""
    axis, sep, threshold = rule.partition("<")
    try:
        threshold_m = float(threshold)
    except ValueError:
        threshold_m = math.nan
    if not sep or axis not in ("x", "y") or not math.isfinite(threshold_m):
        raise ValueError(f"partition rule {rule!r}: expected x<N or y<N")
    return Partition(0 if axis == "x" else 1, threshold_m, rule)


Partitions = Optional[Union[Partition, Sequence[Partition]]]  # none, one rule, or several that compose


def partitions_of(partition: Partitions) -> tuple[Partition, ...]:
    """The active rules as a tuple (None: none)."""
    if partition is None:
        return ()
    return (partition,) if isinstance(partition, Partition) else tuple(partition)


def linked_pairs(xy_m: np.ndarray, radius_m: float, partition: Partitions = None) -> np.ndarray:
    """The pairs of rows of ``xy_m`` (k, 2) that hear each other: int64 (m, 2) index pairs (i, j)
    with i < j, each pair once, sorted by (i, j). ``partition``: a rule or several (each cuts the
    pairs it separates)."""
    xy = np.asarray(xy_m, dtype=np.float64).reshape(-1, 2)
    if len(xy) < 2:
        return np.zeros((0, 2), np.int64)
    pairs = cKDTree(xy).query_pairs(radius_m, output_type="ndarray").astype(np.int64).reshape(-1, 2)
    for rule in partitions_of(partition):
        if len(pairs):
            below = rule.below(xy)
            pairs = pairs[below[pairs[:, 0]] == below[pairs[:, 1]]]
    return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]


def table_of(ids: Sequence[int], pairs: np.ndarray) -> dict[int, list[int]]:
    """{id: the sorted ids it hears} for every id of ``ids``, from ``linked_pairs`` indices into
    ``ids``."""
    table: dict[int, list[int]] = {i: [] for i in ids}
    for a, b in pairs.tolist():
        table[ids[a]].append(ids[b])
        table[ids[b]].append(ids[a])
    for heard in table.values():
        heard.sort()
    return table


def neighbour_table(ids: Sequence[int], xy_m: np.ndarray, radius_m: float,
                    partition: Partitions = None) -> dict[int, list[int]]:
    """{id: the sorted ids it hears} for robots ``ids`` at positions ``xy_m`` (row k is ``ids[k]``)."""
    return table_of(ids, linked_pairs(xy_m, radius_m, partition))
