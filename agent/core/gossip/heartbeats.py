"""Heartbeats: how a robot notices that a pilot or the root left its component.

Contract. The *sources* of an assigned epoch are its pilots and its root (lowest member). A
source beats with its tick; every member forwards the freshest beat tick it knows of each source
as a ``(source, age)`` pair (at most targets + 1 pairs, whatever N is). A beat is a fact about a
robot ("alive at tick t"), valid in any epoch. A source has left my component once its beat has
not advanced for ``beat_silence_ticks`` plus the age it had when it last advanced (about my hop
distance from it), counted from when its first beat can arrive. docs/gossip.md §5.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

# heartbeat ages are clamped below this on the wire (its largest value); a clamped age is no beat
AGE_UNKNOWN = 0xFFFF


class Heartbeats:
    """The beats one robot knows of, and the sources of its assignment it watches."""

    def __init__(self, me: int) -> None:
        self.me = me
        self.sources: tuple[int, ...] = ()  # of my assigned epoch, sorted
        self.latest: dict[int, int] = {}  # source -> freshest beat tick known
        self._moved: dict[int, int] = {}  # source -> tick its beat last advanced here
        self._age: dict[int, int] = {}  # source -> age of its beat then (~ my hops from it)
        self._watch_from: dict[int, int] = {}  # source -> tick from which its silence counts
        self._advanced: set[int] = set()  # sources whose beat advanced while hearing this tick

    def pairs(self, tick: int) -> tuple[tuple[int, int], ...]:
        """What my beacon of ``tick`` carries: I beat if I am a source; ``(source, age)`` of every
        source whose beat I know, by source id, ages clamped below ``AGE_UNKNOWN``."""
        if self.me in self.sources:
            self.latest[self.me] = tick
        return tuple((s, min(max(tick - self.latest[s], 0), AGE_UNKNOWN - 1))
                     for s in self.sources if s in self.latest)

    def hear(self, beacon_tick: int, pairs: Iterable[tuple[int, int]]) -> None:
        """A beacon of ``beacon_tick`` says each source was alive ``age`` ticks before it (true in
        any epoch); a clamped age is too old to be a beat and never advances one."""
        for s, age in pairs:
            if age >= AGE_UNKNOWN - 1:
                continue
            if beacon_tick - age > self.latest.get(s, -1):
                self.latest[s] = beacon_tick - age
                self._advanced.add(s)

    def settle(self, tick: int) -> None:
        """End of hearing at ``tick``: note when and at what age each advanced beat moved."""
        for s in sorted(self._advanced):
            self._moved[s] = tick
            self._age[s] = max(tick - self.latest[s], 0)  # real time: a beacon newer than my tick
        self._advanced.clear()

    def watch(self, sources: tuple[int, ...], tick: int, hops: Mapping[int, int]) -> None:
        """Watch the ``sources`` of the assignment I computed at ``tick``: a source that was not
        beating here already may take 2 d ticks for its first beat (it may complete the census up
        to d ticks after me, and its beat travels d more: d = its ``hops`` from me)."""
        self.sources = sources
        if self.me in sources:
            self.latest[self.me] = tick
        self._watch_from = {}
        for s in sources:
            if s != self.me:
                beating = self._moved.get(s, -1) >= tick - 2
                self._watch_from[s] = tick if beating else tick + 2 * hops.get(s, 0)

    def stopped(self, tick: int, beat_silence_ticks: int, neighbours: Iterable[int] = ()) -> bool:
        """Whether a watched source's beat has stopped: the robots nearest the break notice first;
        farther ones wait their distance more, by which time the census of the nearest has
        reached them (no redundant census). ``neighbours`` (real time: my neighbours now) are
        not watched: a source I count as a neighbour has not left my component, its beacons are
        only late."""
        skip = set(neighbours)
        return any(tick - max(since, self._moved.get(s, -1)) >= beat_silence_ticks + self._age.get(s, 0)
                   for s, since in sorted(self._watch_from.items()) if s not in skip)
