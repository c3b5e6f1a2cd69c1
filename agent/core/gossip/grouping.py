"""``GossipGrouping``: one robot's sub-group state machine, composing the gossip package's parts.

Contract. Pure (no clock, no I/O, no global randomness): the output (beacon payloads and the
assignment) is a function of the constructor arguments and the inputs so far. Every input is put
in canonical order here (beacons by sender then tick, targets and gone robots by id), so no
reduction behind it depends on the order a runtime delivered them in. Members of one component
agree on one assignment within ``shoal check``'s bound. docs/gossip.md §1 and §9.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from dataclasses import dataclass, field

from agent.core.gossip.assignment import central_assignment
from agent.core.gossip.census import FullCensus, MemberRecord, hop_distances
from agent.core.gossip.delta_census import DeltaBlock, DeltaCensus, DeltaCensuses, DeltaEntry
from agent.core.gossip.digest import MismatchWatch, census_digest
from agent.core.gossip.epochs import EVENT_CAUSES, EpochRecord, EpochTriggers, Patience, stay_radius_m
from agent.core.gossip.heartbeats import Heartbeats
from agent.core.gossip.history import History, Neighbourhood
from agent.core.gossip.payload import MAX_WANT, GossipPayload, encode_payload, parse_payload
from agent.core.gossip.schema import GossipFormatError, quantise_m
from agent.core.gossip.views import View, ViewCache, view_id
from agent.core.params import BrainParams
from agent.core.robot import Assignment, canonical_beacons, canonical_targets
from wire.messages import Beacon, Sense, Target
from wire.physics import Physics


@dataclass
class _Brought:
    """What this tick's payloads brought that is taken once all are read."""

    best_epoch: EpochRecord | None = None  # the best epoch offered that beats mine
    new_snaps: set[int] = field(default_factory=set)  # snapshots of the census records that were news
    blocks: list[DeltaBlock] = field(default_factory=list)
    wants: list[tuple[int, tuple[int, ...]]] = field(default_factory=list)  # (snapshot, robots) asked for
    views: list[View] = field(default_factory=list)  # views pushed to me


class GossipGrouping:
    """The per-robot state machine. Driven by ``RobotAgent``: ``outgoing`` when the robot
    beacons at tick t, ``incoming`` with the tick-t beacons it heard (each with the sender's
    position), ``assignment`` any time."""

    def __init__(self, robot_id: int, params: BrainParams, run_seed: int, dt_s: float,
                 physics: Physics = Physics(), realtime: bool = False):  # noqa: B008 (frozen: a shared default is safe)
        """``realtime``: the real-time clock (``RobotConfig.clock``): beacons of different ticks,
        late ones, and ticks my loop skipped (docs/gossip.md §10); lockstep reads none of it."""
        self.robot_id = robot_id
        self.realtime = realtime
        self.params = params
        self.physics = physics
        self.run_seed = run_seed
        self.epoch: EpochRecord | None = None
        self._census = FullCensus(robot_id)
        self._census_moved = 0  # tick a record of my current census last arrived (or I adopted it)
        self._pending: tuple[EpochRecord, int] | None = None  # an offered epoch, when offered
        # (a silent neighbour closer than the stay radius cannot have driven out of range)
        late = Patience.for_realtime(params.gossip).late_ticks if realtime else None
        self._triggers = EpochTriggers(robot_id, stay_radius_m(physics, params.gossip, dt_s, late))
        self._history = History(realtime)
        self._neighbours = Neighbourhood()
        self._heartbeats = Heartbeats(robot_id)
        self._gone_since: dict[int, int] = {}  # robot whose liveliness is lost -> tick I was told
        # my assignment and the view it was computed over
        self._assignment: Assignment | None = None
        self._assigned_epoch: int | None = None
        self._members: tuple[int, ...] = ()
        self._views = ViewCache()  # SOM inputs of my last assigned epochs (bases of delta censuses)
        self._view_id = -1  # the view of my assignment
        self._settled: View | None = None  # my epoch's result, pushed by a neighbour (I lack its base)
        self._deltas = DeltaCensuses()  # (snapshot, base) -> census: mine, offered
        # what my next beacon carries beyond the digest and the heartbeats
        self._want: tuple[int, ...] = ()  # census records I lack and ask my neighbours for
        self._want_view = -1  # the base view I lack and ask my neighbours for
        self._push_view = -1  # a view a neighbour asked for
        self._fresh_epoch = False
        self._push_full = False
        self._mismatch = MismatchWatch()
        self._rev = 0  # bumped on every change of records or epoch: keys the digest cache
        self._digest_cache: tuple[int, int] | None = None
        self.rejected = 0  # gossip payloads that failed validation (counted, dropped)
        self.bytes_out = 0
        self.quiet_beacons = 0  # beacons with nothing in flight (no record, epoch or want): steady state
        self.quiet_bytes = 0
        self.epochs_started = 0
        self.events: dict[str, int] = {c: 0 for c in EVENT_CAUSES}  # epochs I started, by cause

    # -- runtime hooks -------------------------------------------------------------------------
    def outgoing(self, sensed: Sense) -> bytes:
        """My gossip for the beacon of tick ``sensed.tick``."""
        everything = self._push_full
        records = self._census.take_fresh(everything)
        epoch = self.epoch if everything or self._fresh_epoch else None
        st = self._my_delta()
        delta = st.take_fresh(everything) if st is not None else None
        view = self._views.get(self._push_view)
        self._push_view = -1
        self._fresh_epoch = False
        self._push_full = False
        beats = self._heartbeats.pairs(sensed.tick)
        want_snap = self.epoch.snapshot_tick if self._want else -1
        p = GossipPayload(self.digest(), records, epoch, beats, want_snap, self._want, delta, view, self._want_view)
        blob = encode_payload(p)
        self.bytes_out += len(blob)
        if p.is_quiet():
            self.quiet_beacons += 1
            self.quiet_bytes += len(blob)
        return blob

    def incoming(self, sensed: Sense, beacons: Sequence[Beacon], backlog: Sequence[Beacon] = (),
                 gone: Collection[int] = ()) -> None:
        """``beacons``: this tick's, one per robot heard. ``backlog``: older beacons the runtime
        received but superseded before this decision (real time): their gossip is taken, their
        hearing is not (adjacency and liveness come from ``beacons`` only). ``gone``: the robots
        whose liveliness the runtime sees lost now (all of them, not only new ones; a robot that
        comes back leaves the set). Any order: each is put in canonical order first."""
        tick = sensed.tick
        beacons, backlog = canonical_beacons(beacons), canonical_beacons(backlog)
        self._gone_since = {r: self._gone_since.get(r, tick) for r in sorted(gone) if r != self.robot_id}
        my_digest = self.digest()
        brought = _Brought()
        patience = Patience.for_realtime(self.params.gossip) if self.realtime else None
        for b, current in [(b, False) for b in backlog] + [(b, True) for b in beacons]:
            if current:  # real time: heard as of its beacon's own tick (lockstep: it is mine)
                self._neighbours.heard(b.sender, b.tick if patience else tick, b.x_m, b.y_m)
            if not b.gossip:
                continue
            try:  # validated at the edge already (the node); a parse is cached
                payload = parse_payload(b.gossip)
            except GossipFormatError:
                self.rejected += 1
                continue
            self._take_payload(payload, b.tick, brought)
            if current:
                self._compare_digests(b.sender, my_digest, payload.digest)
        self._heartbeats.settle(tick)
        if patience is None:
            lost = self._neighbours.update(tick, self.params.gossip.silence_ticks)
            self._history.note(tick, sensed.x_m, sensed.y_m, tuple(sorted(b.sender for b in beacons)))
        else:  # whom I hear at a tick: my neighbours then that the radio has in range, not the
            # beacons that happened to be in (a census lists nobody the radio model cuts off now)
            lost = self._neighbours.update_realtime(tick, sensed.in_range, self.params.gossip.silence_ticks,
                                                    patience.late_ticks, patience.patient_ticks, self._gone_since)
            in_range = set(sensed.in_range)
            self._history.note(tick, sensed.x_m, sensed.y_m, tuple(j for j in self._neighbours.nbrs if j in in_range))
        best = brought.best_epoch
        if best is not None and (self._pending is None or best.key() > self._pending[0].key()):
            self._pending = (best, tick)
        self._take_deltas(tick, brought.blocks, brought.views)
        cause = self._take_offer(tick, patience.offer_ticks if patience else 2)
        if self.epoch is not None and self.epoch.snapshot_tick in brought.new_snaps:
            self._census_moved = tick
        st = self._my_delta()
        if st is not None:
            for snap, robots in brought.wants:  # a neighbour's delta census is stuck without these
                if snap == self.epoch.snapshot_tick:
                    st.resend(robots)
        targets = canonical_targets(sensed.targets)
        cause = cause or self._triggers.cause(
            self.params.gossip, tick, sensed.x_m, sensed.y_m, targets, beacons, lost, self.epoch,
            first_tick=self._history.first_tick, neighbours=self._neighbours, assigned=self._assigned_current(),
            census_moved=self._census_moved, base_held=self.epoch is not None and self.epoch.base in self._views,
            members=self._members, gone_since=self._gone_since, heartbeats=self._heartbeats, patience=patience)
        if cause is not None:
            self._start_epoch(tick, targets, cause)
        self._maybe_assign(tick)

    def assignment(self) -> Assignment | None:
        return self._assignment

    def view(self) -> View | None:
        """The SOM input of the epoch I last computed an assignment for (members and positions)."""
        return self._views.get(self._view_id)

    def members(self) -> tuple[int, ...]:
        """The members of the epoch I last computed an assignment for (sorted)."""
        return self._members

    @property
    def records(self) -> dict[int, MemberRecord]:
        """The census records I hold, by robot (read-only by contract)."""
        return self._census.records

    def digest(self) -> int:
        """64-bit digest of (epoch, versions of its census records I hold)."""
        if self._digest_cache is not None and self._digest_cache[0] == self._rev:
            return self._digest_cache[1]
        value = census_digest(self.epoch, self._members if self._assigned_current() else None, self._my_delta(),
                              self._census.records)
        self._digest_cache = (self._rev, value)
        return value

    # -- internals -----------------------------------------------------------------------------
    def _assigned_current(self) -> bool:
        return self.epoch is not None and self._assigned_epoch == self.epoch.epoch

    def _offered(self) -> EpochRecord | None:
        return self._pending[0] if self._pending else None

    def _protected_bases(self) -> set[int]:
        """The views my epoch and the one offered to me run over."""
        return {e.base for e in (self.epoch, self._offered()) if e is not None and e.base >= 0}

    def _take_payload(self, payload: GossipPayload, beacon_tick: int, brought: _Brought) -> None:
        """Take what one payload (of a beacon of ``beacon_tick``) says: census records, heartbeats
        and requests at once; its epoch, delta block, pushed view and wants into ``brought``."""
        for rec in payload.records:
            if self._census.take(rec):
                self._rev += 1
                brought.new_snaps.add(rec.snap_tick)
        e = payload.epoch
        if e is not None and (self.epoch is None or e.key() > self.epoch.key()) and (
                brought.best_epoch is None or e.key() > brought.best_epoch.key()):
            brought.best_epoch = e
        if payload.want:  # a neighbour's census is stuck without these: send mine
            self._census.resend(payload.want, payload.want_snap)
            brought.wants.append((payload.want_snap, payload.want))
        if payload.delta is not None:
            brought.blocks.append(payload.delta)
        if payload.view is not None:
            brought.views.append(payload.view)
        if payload.want_view >= 0:
            if payload.want_view in self._views:
                self._push_view = payload.want_view
            elif self.epoch is not None and self.epoch.base == payload.want_view and self._assigned_current():
                self._push_view = self._view_id  # the census's result stands in for its base
        self._heartbeats.hear(beacon_tick, payload.beats)

    def _compare_digests(self, sender: int, mine: int, theirs: int) -> None:
        """Repair only a *stuck* mismatch: the same pair of digests for some ticks (while a census
        floods digests change: no push then). At 2 ticks my epoch record again (cheap first: a
        sibling epoch the flood did not carry there), at ``repair_after_ticks`` everything."""
        lasted = self._mismatch.lasted(sender, mine, theirs)
        if lasted == 2 and self.epoch is not None:
            self._fresh_epoch = True
        if lasted >= self.params.gossip.repair_after_ticks:
            self._push_full = True
            self._mismatch.clear()

    def _take_offer(self, tick: int, wait_ticks: int = 2) -> str | None:
        """Adopt the best epoch offered to me if it wins and I am in its census; an offer that
        does not include me after ``wait_ticks`` (2; real time: more) is an arrival (its robots
        and mine have met since)."""
        if self._pending is None:
            return None
        offered, since = self._pending
        if self.epoch is not None and offered.key() <= self.epoch.key():
            self._pending = None
        elif (self.epoch is None and offered.base < 0) or self._in_census(offered):
            self._pending = None
            self._adopt(offered, tick)
        elif tick - since >= wait_ticks:
            self._pending = None
            self._triggers.note_foreign(offered.counter)
            return "arrival"
        return None

    def _in_census(self, e: EpochRecord) -> bool:
        """Whether my snapshot at ``e`` links me to a robot that answered ``e``'s census."""
        if e.initiator == self.robot_id:
            return True
        if e.base >= 0:
            st = self._deltas.get((e.snapshot_tick, e.base))
            if st is None:
                return False
            heard = self._history.heard_at(e.snapshot_tick)
            base = self._views.get(e.base)
            if base is None:  # I cannot read its entries yet: join if someone I heard answered (the
                return any(j in st.entries for j in heard)  # closure decides membership anyway)
            return st.linked(self.robot_id, heard, base)
        return self._census.lists(self.robot_id, self._history.state_at(e.snapshot_tick)[2], e.snapshot_tick)

    def _start_epoch(self, tick: int, targets: Sequence[Target], cause: str) -> None:
        view = None  # the base: my grouping's view, else the one the census I am in runs over
        if self._assigned_current():
            view = self._views.get(self._view_id)
        elif self.epoch is not None and self.epoch.base >= 0:
            view = self._views.get(self.epoch.base)
        epoch = self._triggers.new_epoch(self.params.gossip, tick, targets, cause, self.epoch, view)
        if cause == "arrival" and epoch.base >= 0:
            self._push_view = epoch.base  # the robots I heard arrive lack my view
        self.epochs_started += 1
        self.events[cause] += 1
        self._adopt(epoch, tick)

    def _adopt(self, epoch: EpochRecord, tick: int) -> None:
        """Make ``epoch`` mine and answer its census."""
        self.epoch = epoch
        self._census_moved = tick
        self._rev += 1
        self._fresh_epoch = True
        x, y, nbrs = self._history.state_at(epoch.snapshot_tick)
        heard = self._history.heard_at(epoch.snapshot_tick)
        if self.realtime:  # never list a robot that will not answer (docs/gossip.md §10)
            nbrs, heard = self._answerable(nbrs, epoch.snapshot_tick), self._answerable(heard, epoch.snapshot_tick)
        if epoch.base >= 0:
            st = self._delta_census((epoch.snapshot_tick, epoch.base))
            st.add(DeltaEntry.of(self.robot_id, heard, self._views.get(epoch.base), (quantise_m(x), quantise_m(y))))
        else:
            self._census.answer(epoch.snapshot_tick, quantise_m(x), quantise_m(y), nbrs)

    def _absent(self, e: EpochRecord, tick: int) -> frozenset[int]:
        """Real time: the robots ``e``'s census need not wait for: their liveliness token has been
        lost (as I see it) for long enough that an answer of theirs, had they made one, would have
        reached me (``census_stall_ticks``, or twice their hops from me in my view and 2 more), and
        their newest beacon is not newer than the snapshot. A robot that died at a snapshot may
        be listed by a robot that had not yet heard of its death (news reaches robots up to a few
        ticks apart); lockstep has no such robot (nobody hears a beacon it never sent)."""
        if not self.realtime or not self._gone_since:
            return frozenset()
        view = self._views.get(self._view_id)
        hops = hop_distances(self.robot_id, view.nbrs_of(), view.members) if view is not None else {}
        last = self._neighbours.last_heard
        return frozenset(r for r, since in self._gone_since.items()
                         if last.get(r, -1) <= e.snapshot_tick
                         and tick - since >= max(self.params.gossip.census_stall_ticks, 2 * hops.get(r, 2) + 2))

    def _answerable(self, robots: tuple[int, ...], snapshot_tick: int) -> tuple[int, ...]:
        """Real time: ``robots`` less those whose liveliness I now see lost and whose newest
        beacon is not newer than the snapshot: such a robot cannot have answered this census
        (an answer travels in a beacon after the snapshot) and never will. My history of the
        snapshot tick may list one whose death I learnt of since, while its last beacon was
        still younger than ``late_ticks``; listed, the census would wait for it to its stall."""
        last = self._neighbours.last_heard
        return tuple(j for j in robots if not (j in self._gone_since and last.get(j, -1) <= snapshot_tick))

    def _take_deltas(self, tick: int, blocks: list[DeltaBlock], views: list[View]) -> None:
        """Keep this tick's delta entries (of every census, not only my epoch's: I may adopt one
        of them), and cache a pushed view that my epoch or the one offered to me is based on."""
        for e in (self.epoch, self._offered()):
            if e is None or e.base < 0 or e.base in self._views:
                continue
            v = next((v for v in views if v.view_id == e.base), None)
            if v is not None:
                self._keep_view(v)
                self._push_view = v.view_id  # my neighbours on this side likely lack it too
            elif e is self.epoch:
                # a neighbour that settled my census without the base still around sent the
                # result: the view every member of the census computes (its id says so)
                done = next((v for v in views if e.initiator in v.members
                             and v.view_id == view_id(e.snapshot_tick, v.members[0], e.base)), None)
                if done is not None:
                    self._keep_view(done)
                    self._settled = done
        mine = (self.epoch.snapshot_tick, self.epoch.base) if self.epoch is not None else None
        for blk in blocks:
            key = (blk.snap, blk.base)
            st = self._delta_census(key)
            grew = False
            for entry in blk.entries:
                if entry.robot != self.robot_id:  # nobody speaks for me but me
                    grew |= st.add(entry)
            if grew and key == mine:
                self._census_moved = tick
                self._rev += 1

    def _delta_census(self, key: tuple[int, int]) -> DeltaCensus:
        """My state of the delta census ``key``, made if new (never dropping my epoch's or the
        offered one's)."""
        protected = {(e.snapshot_tick, e.base) for e in (self.epoch, self._offered()) if e is not None and e.base >= 0}
        return self._deltas.census(key, protected)

    def _keep_view(self, view: View) -> None:
        self._views.keep(view, {self._view_id} | self._protected_bases())

    def _my_delta(self) -> DeltaCensus | None:
        """The delta census my epoch is settled by, if it is one."""
        if self.epoch is None or self.epoch.base < 0:
            return None
        return self._deltas.get((self.epoch.snapshot_tick, self.epoch.base))

    def _maybe_assign(self, tick: int) -> None:
        """Compute my epoch's assignment once its census is complete here; until then ask my
        neighbours for what I lack when the census made no progress for 2 ticks (pull repair)."""
        e = self.epoch
        self._want = ()
        self._want_view = -1
        if e is None or self._assigned_current():
            return
        if e.base >= 0:
            self._maybe_assign_delta(e, tick)
            return
        members, missing = self._census.members(e.initiator, e.snapshot_tick, self._absent(e, tick))
        if members is None:
            if tick - self._census_moved >= 2:
                self._want = tuple(sorted(missing))[:MAX_WANT]
            return
        records = self._census.records
        positions = {m: (records[m].x_m, records[m].y_m) for m in members}
        adjacency = {m: records[m].nbrs for m in members}
        self._assign(e, members, positions, tick, e.snapshot_tick, adjacency)

    def _maybe_assign_delta(self, e: EpochRecord, tick: int) -> None:
        st = self._my_delta()
        base = self._views.get(e.base)
        done, self._settled = self._settled, None
        if base is None and done is not None:
            self._assign(e, done.members, done.position_of(), tick, done.born_tick, done.nbrs_of())
            return
        if base is None:
            self._want_view = e.base  # no entry in diff form can be read without it
            return
        members, missing = st.members(e.initiator, base, self._absent(e, tick))
        positions = st.positions(members, base) if members is not None else None
        if positions is None:
            if tick - self._census_moved >= 2:
                self._want = tuple(sorted(missing))[:MAX_WANT]
            return
        adjacency = st.adjacency(base)
        self._assign(e, members, positions, tick, base.born_tick, {m: adjacency[m] for m in members},
                     hops_over=adjacency)

    def _assign(self, e: EpochRecord, members: tuple[int, ...], positions: dict[int, tuple[float, float]],
                tick: int, born_tick: int, adjacency: dict[int, tuple[int, ...]],
                hops_over: dict[int, tuple[int, ...]] | None = None) -> None:
        """Compute and hold the grouping of ``e`` over ``positions`` (every member computes the same),
        keep its view (with the members' ``adjacency``) as a base for delta censuses, and watch its
        sources' heartbeats (hop distances over ``hops_over``, default ``adjacency``)."""
        self._assignment = central_assignment(e, positions, self.params, self.run_seed, self.physics)
        self._assigned_epoch = e.epoch
        self._members = members
        self._triggers.assigned()
        self._view_id = view_id(e.snapshot_tick, members[0], e.base)
        self._keep_view(View(self._view_id, members, tuple(positions[m] for m in members),
                             tuple(adjacency[m] for m in members), born_tick))
        sources = tuple(sorted(set(self._assignment.pilot_of.values()) | {members[0]}))
        hops = hop_distances(self.robot_id, adjacency if hops_over is None else hops_over, members)
        self._heartbeats.watch(sources, tick, hops)
        self._rev += 1  # the digest now covers the members' records
