"""The communication graph of a logged run, tick by tick, rebuilt from its tick log only.

``comm_timeline(header, ticks)`` replays the faults of the log's events and links the robots of
each tick with simworld's own radio model (``simworld.radio``: ``physics.comm_radius_m`` from the
header, inclusive, cut by the active partition), so the graph is the one simworld's ``in_range``
gave the robots:

- a partition is active from the tick whose events hold its ``fault`` (fault_kind "partition",
  target ``x<35`` or ``y<35``) up to, excluding, the tick whose events hold its ``fault_end``; as
  in simworld overlapping partitions compose (a pair is cut when any active rule separates it)
  and an end removes its own rule only;
- participants are the robots with a pose at the tick, minus robots hit by a ``kill`` fault (from
  its tick on: a killed process may linger in the world until simworld drops it), robots hit
  by a ``pause`` fault (from its tick up to, excluding, its ``fault_end``), and robots simworld
  drops for lost liveliness (a ``death`` event, why ``liveliness_lost``) from the first tick of the
  unbroken run of late commands that led up to it: they were cut off already (a host or a robot
  whose link went without a fault record: an iptables rule, a real network), simworld learnt it
  only when the lease ran out.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Iterator, Optional, Sequence

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, shortest_path

from coordinator.runtime.configs import params_from_header
from simworld import radio
from wire.ticklog import TickRecord

__all__ = ["TickGraph", "comm_timeline"]


@dataclass
class TickGraph:
    """The communication graph of one tick: ``ids`` participants (sorted), ``pairs`` int (k, 2)
    indices into ``ids`` of the linked pairs (each once), ``excluded`` robots with a pose but hit
    by a kill/pause, ``partition`` the specs of the active partitions joined by `` + `` (None:
    none)."""

    tick: int
    ids: list[int]
    pairs: np.ndarray
    excluded: set[int] = field(default_factory=set)
    partition: Optional[str] = None

    @property
    def nbrs(self) -> dict[int, list[int]]:
        """{participant: the sorted participants it hears} (symmetric)."""
        return radio.table_of(self.ids, self.pairs)

    def components(self) -> list[tuple[frozenset[int], int]]:
        """(members, hop diameter) of every connected component, sorted by lowest member."""
        n = len(self.ids)
        if n == 0:
            return []
        a, b = self.pairs[:, 0], self.pairs[:, 1]
        adj = coo_matrix((np.ones(len(a)), (a, b)), shape=(n, n)).tocsr()
        ncomp, labels = connected_components(adj, directed=False)
        size = np.bincount(labels, minlength=ncomp)
        edges = np.bincount(labels[a], minlength=ncomp) if len(a) else np.zeros(ncomp, np.int64)
        diameter = np.where(size == 1, 0, 1)
        loose = (size > 1) & (edges < size * (size - 1) // 2)  # not a clique: BFS
        if loose.any():
            dist = shortest_path(adj, directed=False, unweighted=True)
            for c in np.flatnonzero(loose):
                idx = np.flatnonzero(labels == c)
                diameter[c] = int(dist[np.ix_(idx, idx)].max())
        ids = np.asarray(self.ids)
        out = [(frozenset(ids[labels == c].tolist()), int(diameter[c])) for c in range(ncomp)]
        out.sort(key=lambda cd: min(cd[0]))
        return out


class _FaultState:
    """The faults in force at a tick, from the ``fault`` / ``fault_end`` events seen so far."""

    def __init__(self) -> None:
        self.partitions: list[tuple[str, radio.Partition]] = []  # (fault spec, rule) of each active one
        self.paused: dict[str, set[int]] = {}  # pause spec -> robots
        self.killed: set[int] = set()

    def apply(self, ev: dict) -> None:
        kind, fk = ev.get("kind"), ev.get("fault_kind")
        if kind == "fault":
            if fk == "partition":
                self.partitions.append((ev.get("spec", ev["target"]), radio.parse_partition(ev["target"])))
            elif fk == "kill":
                self.killed |= set(ev.get("robots", []))
            elif fk in ("pause", "cut"):  # a cut-off robot hears no one, like a paused one
                self.paused[ev.get("spec", fk)] = set(ev.get("robots", []))
        elif kind == "fault_end":
            if fk == "partition":  # ends its own rule only (simworld.session.set_partition)
                spec = ev.get("spec", ev["target"])
                mine = next((i for i, p in enumerate(self.partitions) if p[0] == spec), None)
                if mine is not None:
                    del self.partitions[mine]
            elif fk in ("pause", "cut"):
                self.paused.pop(ev.get("spec", fk), None)

    @property
    def out(self) -> set[int]:
        """Robots that take no part: killed, or paused now."""
        return self.killed.union(*self.paused.values())


def unheard_before_death(ticks: Sequence[TickRecord]) -> dict[int, set[int]]:
    """tick -> the robots silent then on their way to a liveliness death (module doc)."""
    out: dict[int, set[int]] = {}
    for i, rec in enumerate(ticks):
        for ev in rec.events:
            if ev.get("kind") != "death" or ev.get("why") != "liveliness_lost":
                continue
            rid, j = ev.get("robot"), i - 1
            while j >= 0 and rid in ticks[j].late:
                out.setdefault(ticks[j].tick, set()).add(rid)
                j -= 1
    return out


def comm_timeline(header: dict, ticks: Iterable[TickRecord]) -> Iterator[tuple[TickRecord, TickGraph]]:
    """(tick record, its communication graph) for every tick record, replaying the faults."""
    radius_m = params_from_header(header)[0].comm_radius_m
    faults = _FaultState()
    ticks = list(ticks)
    unheard = unheard_before_death(ticks)
    for rec in ticks:
        for ev in rec.events:
            faults.apply(ev)
        out = faults.out | unheard.get(rec.tick, set())
        pts = {p.robot: (float(p.x_m), float(p.y_m)) for p in rec.poses}
        ids = sorted(r for r in pts if r not in out)
        xy_m = np.array([pts[r] for r in ids]).reshape(-1, 2)
        spec = " + ".join(s for s, _r in faults.partitions) or None
        rules = [r for _s, r in faults.partitions]
        yield rec, TickGraph(rec.tick, ids, radio.linked_pairs(xy_m, radius_m, rules), out & set(pts), spec)
