"""History: where I was and whom I heard at each tick, and when I last heard each neighbour.

Contract. A census answer is made from this history alone, so it is a pure function of the
robot's past: ``History`` keeps the last ``HISTORY_TICKS`` ticks (a snapshot older than that is
answered from the oldest kept); ``Neighbourhood`` says whom I hear now and whom I just lost.
docs/gossip.md §3; the real-time clock's reading of both, docs/gossip.md §10.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping

HISTORY_TICKS = 6000  # ticks of history kept (10 min at 10 Hz)


class History:
    """My (x, y, heard) per tick, ``heard`` sorted; ticks only grow (a paused robot skips some).
    ``realtime``: a tick I skipped (my loop took a newer sensing) is no silence: ``heard_at`` it
    is what I heard last before it, as ``state_at`` reads it. Memory: ~200 B a tick, 1.2 MB when
    full (``HISTORY_TICKS``, reached after 10 simulated minutes), equal heard sets sharing one
    tuple."""

    def __init__(self, realtime: bool = False) -> None:
        self.realtime = realtime
        self.ticks_kept = HISTORY_TICKS
        self.first_tick: int | None = None
        self._at: dict[int, tuple[float, float, tuple[int, ...]]] = {}  # tick -> (x, y, heard), in tick order
        self._heard_last: tuple[int, ...] = ()  # the heard tuple of the newest tick, shared by equal ones

    def __len__(self) -> int:
        return len(self._at)

    def __iter__(self) -> Iterator[int]:
        """The ticks held, oldest first."""
        return iter(self._at)

    def note(self, tick: int, x_m: float, y_m: float, heard: tuple[int, ...]) -> None:
        if self.first_tick is None:
            self.first_tick = tick
        if heard == self._heard_last:
            heard = self._heard_last  # whom I hear changes rarely: one tuple for a run of equal ticks
        self._heard_last = heard
        self._at[tick] = (x_m, y_m, heard)
        while self._at:
            oldest = next(iter(self._at))
            if oldest > tick - self.ticks_kept:
                break
            del self._at[oldest]

    def state_at(self, tick: int) -> tuple[float, float, tuple[int, ...]]:
        """My (x, y, heard) at ``tick``: the latest I had at or before it; before my first tick my
        earliest position and nobody heard (I was not there)."""
        if tick in self._at:
            return self._at[tick]
        earlier = [t for t in self._at if t <= tick]
        if earlier:
            return self._at[max(earlier)]
        x, y, _ = self._at[min(self._at)]
        return x, y, ()

    def heard_at(self, tick: int) -> tuple[int, ...]:
        """Whom I heard at ``tick`` exactly (nobody if I did not run then: paused, or a skipped
        tick). Real time: a skipped tick reads my latest state before it (``state_at``)."""
        h = self._at.get(tick)
        if h is None and self.realtime and self._at:
            return self.state_at(tick)[2]
        return h[2] if h is not None else ()


class Neighbourhood:
    """When and where I last heard each robot, and whom I count as a neighbour now."""

    def __init__(self) -> None:
        self.last_heard: dict[int, int] = {}  # robot -> tick (real time: of its newest beacon)
        self.last_xy: dict[int, tuple[float, float]] = {}  # robot -> where it was then (metres)
        self.last_in_range: dict[int, int] = {}  # real time: robot -> my last tick the radio had it in range
        self.nbrs: tuple[int, ...] = ()  # sorted

    def heard(self, robot: int, tick: int, x_m: float, y_m: float) -> None:
        if tick < self.last_heard.get(robot, tick):
            return  # real time: an older beacon than one I had (lockstep ticks only grow)
        self.last_heard[robot] = tick
        self.last_xy[robot] = (x_m, y_m)

    def update(self, tick: int, silence_ticks: int) -> list[int]:
        """Recount my neighbours at ``tick`` (the robots heard within ``silence_ticks``); returns
        those lost since the last count, by id."""
        nbrs = tuple(sorted(j for j, t in self.last_heard.items() if tick - t < silence_ticks))
        lost = [j for j in self.nbrs if j not in nbrs]
        self.nbrs = nbrs
        return lost

    def update_realtime(self, tick: int, in_range: Iterable[int], range_ticks: int, late_ticks: int,
                        patient_ticks: int, gone: Mapping[int, int]) -> list[int]:
        """Real time (docs/gossip.md §10): recount my neighbours at ``tick``. A robot counts while
        the radio model had it in my range within ``range_ticks`` (``Sense.in_range``: out of
        range or cut off by a partition, it goes as in lockstep) and its newest beacon is younger
        than ``late_ticks``, or, while its liveliness token is up, younger than ``patient_ticks``:
        a late beacon, or a robot whose loop stalls, is no silence. A robot whose token I saw lost
        (``gone``: robot -> the tick I was told) counts only by a beacon newer than that news.
        Returns those lost since the last count, by id."""
        for j in in_range:
            self.last_in_range[j] = tick

        def counts(j: int, heard_tick: int) -> bool:
            if tick - self.last_in_range.get(j, tick - range_ticks) >= range_ticks:
                return False
            if j in gone:
                return heard_tick > gone[j] and tick - heard_tick < late_ticks
            age = tick - heard_tick
            return age < patient_ticks

        nbrs = tuple(sorted(j for j, t in self.last_heard.items() if counts(j, t)))
        lost = [j for j in self.nbrs if j not in nbrs]
        self.nbrs = nbrs
        return lost

    def lost_within(self, lost: Iterable[int], since_tick: int, x_m: float, y_m: float, radius_m: float) -> bool:
        """Whether a robot of ``lost`` that I still heard at or after ``since_tick`` was last heard
        closer to (x_m, y_m) than ``radius_m``."""
        r2 = radius_m ** 2
        for j in lost:
            if self.last_heard[j] < since_tick:
                continue
            x, y = self.last_xy[j]
            if (x - x_m) ** 2 + (y - y_m) ** 2 < r2:
                return True
        return False
