"""Invariants of a run, checked from its tick log only (``shoal check RUN_DIR``).

``check_run(run_dir)`` returns human-readable violations (empty: every invariant holds); each names
the tick and the robots. It reads the tick records as ``wire.ticklog.TickRecord`` (poses and
commands with their beliefs: epoch, group, is_pilot, pilot_id, followed_epoch).

(a) **One pilot per group and epoch.** Over the whole run, at most one robot claims ``is_pilot``
    for a given (epoch, group); a claim that persists across ticks is one pilot. The SOM of an epoch
    is deterministic over the epoch's snapshot, so a second pilot means two robots ran it on
    different inputs under one epoch id.

(b) **Epoch fencing.** A robot never obeys a command or beacon of an older epoch: whenever its
    ``followed_epoch`` (the epoch of the pilot sighting it obeyed) is >= 0 it is >= the epoch the
    robot reports at that tick (epoch ids compare as integers, as ``agent.core.robot`` does).

(c) **Agreement within a bound.** The communication graph of tick t is rebuilt from the tick log
    with simworld's own radio model (``coordinator.check.comm_graph``: the logged poses, the comm
    radius, the partitions in force; killed and paused robots take no part).

    A component's *clock* ``t0`` is the tick since which it has had exactly its current member
    set, or the latest tick at which a target appeared (a new target starts an epoch everywhere),
    whichever is later. ``D`` is the largest hop diameter the component had in [t0, t]. At every
    tick with ``t - t0 >= agreement_bound_ticks(D, s, h)`` every member that reported a
    command reports one and the same epoch, and no robot of another component whose clock has
    also run out reports that epoch (the sides of a split must each regroup on their own: epoch
    ids embed the robot that started the census, so two components never legitimately share one).

The bound (ticks are rounds in lockstep: a tick-t decision reads the tick-t beacons, so a gossip
record made while deciding tick t reaches hop k while deciding tick t+k; docs/gossip.md §8):

- the change is noticed by some member x at the latest at ``t0 + max(s, h) - 1``: a robot that
  stops being heard from t0 leaves its neighbours' adjacency at ``t0 + s - 1`` (s =
  ``gossip.silence_ticks``; a *silent* event if it was well within range), a heartbeat that stops
  crossing a broken link at t0 is missed by the robot behind it at ``t0 + h - 1`` (h =
  ``gossip.beat_silence_ticks``; the *beat* event of a split by motion), a new neighbour is heard
  at t0 itself (an *arrival*), and x starts a census epoch at once;
- the epoch record floods to every member y within ``d(x, y) <= D`` ticks (a competing epoch
  started later loses to it: the earlier snapshot wins), and y answers with its census record;
- each member computes the assignment (and so reports the epoch) once every member's census
  record has reached it: the last record starts at most D ticks after x's start and travels at
  most D more.

So all members report the new epoch at the latest at ``t0 + max(s, h) - 1 + 2D``. We allow two
ticks of slack (a one-tick skew between a runtime's poses and its hearing on either end of the
change): ``agreement_bound_ticks(D, s, h) = 2D + max(s, h) + 1``; with the paper's comm radius (the
star topology, D = 1), s = 3 and h = 10 that is 13 ticks (1.3 s). D is the largest diameter seen
since t0 to stay on the safe side. Two waits of the protocol come on top, from the component the
robots were in before the change (its D): after a split, a robot that sees a heartbeat stop waits
its hop distance to the source (at most D) before it starts a census, and a robot waits up to 2·hops
after an assignment for a new source's first beat before it counts that source's silence, so a
change within that long of the previous component's grouping (its clock + its bound + 2·its D)
gets 2·D more.
Real time (a ``clock = "realtime"`` header; docs/gossip.md §10): a neighbour whose beacons stop
while its liveliness token is up is a robot whose loop stalls, not one that left, and counts as a
neighbour for 4·max(s, h) ticks; a robot that leaves the graph altogether (paused, cut off, killed:
it takes no part) is therefore noticed when its liveliness token is lost, ``ROBOT_LEASE_S`` after
its last keep-alive (``wire.liveliness``) plus the loss's settle time (``LOSS_SETTLE_S``) and a
tick for the news, if that is later than
max(s, h) - 1. A component that lost such a member gets the difference on top of its bound
(``realtime_departure_grace``). And a hop takes up to two ticks: a decision does not wait for
the beacons of its own tick, it reads what has arrived, mostly the tick before's (``shoal bench
realtime``: 78 % of the beacons used are 1 tick old at 9 robots on an idle link), so a record
made while deciding tick t reaches hop k while deciding tick t + 2k: the bound's 2D is 4D
(``REALTIME_HOP_TICKS``).
Not covered (docs/gossip.md §9, *limits*): without liveliness, a member that dies unseen at
the edge of everyone's range, and the census timeout that recovers from it; in real time, hops
slower than two ticks (a delayed or lossy link: the bound counts two ticks per hop).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence

from agent.core.epoch import format_epoch
from coordinator.check.comm_graph import comm_timeline
from coordinator.runtime.configs import params_from_header
from wire.liveliness import LOSS_SETTLE_S, ROBOT_LEASE_S
from wire.ticklog import TickRecord

__all__ = ["REALTIME_HOP_TICKS", "check_run", "check_log", "agreement_bound_ticks", "realtime_departure_grace"]


def agreement_bound_ticks(diameter: int, silence_ticks: int, beat_silence_ticks: int) -> int:
    """Ticks after a membership change by which a component of hop diameter ``diameter`` must
    report one epoch (module doc): ``2 * diameter + max(silence_ticks, beat_silence_ticks) + 1``."""
    return 2 * int(diameter) + max(int(silence_ticks), int(beat_silence_ticks)) + 1


REALTIME_HOP_TICKS = 2  # ticks a gossip hop may take in real time (module doc)


def realtime_departure_grace(dt_s: float, silence_ticks: int, beat_silence_ticks: int,
                             lease_s: float = ROBOT_LEASE_S + LOSS_SETTLE_S) -> int:
    """Real time: the ticks a departure's notice comes later than the bound's max(s, h) - 1 (the
    lease and the loss's settle time in ticks, plus one for the liveliness news; module doc); 0
    if it does not."""
    notice = math.ceil(lease_s / dt_s - 1e-9) + 1
    return max(0, notice - (max(int(silence_ticks), int(beat_silence_ticks)) - 1))


def check_run(run_dir: Path) -> list[str]:
    """Every invariant violation of the run in ``run_dir`` (see the module doc), after the log
    itself (``wire.logcheck``): a damaged log's first violation is ``[log] <the damage>``, and
    the invariants are checked on the ticks before the damage only."""
    from wire.logcheck import scan_ticklog

    scan = scan_ticklog(Path(run_dir) / "ticks.log")
    out = [f"[log] {scan.damage}"] if scan.damage is not None else []
    if scan.header is not None:
        out += check_log(scan.header, scan.ticks)
    return out


def check_log(header: dict, ticks: list[dict]) -> list[str]:
    """Every invariant violation of the tick records ``ticks`` (as logged) under ``header``."""
    recs = [TickRecord.of(rec) for rec in ticks]
    return check_one_pilot(recs) + check_fencing(recs) + check_agreement(header, recs)


# ---------------------------------------------------------------------------------------------
# helpers


def _ep(e: int) -> str:
    """An epoch id as ``counter/r<initiator>`` (raw id in parentheses)."""
    if e < 0:
        return "none (-1)"
    return f"{format_epoch(e)} ({e})"


def _robots(ids) -> str:
    return ", ".join(f"r{i}" for i in sorted(ids))


# ---------------------------------------------------------------------------------------------
# (a) one pilot per (epoch, group)


def check_one_pilot(ticks: Sequence[TickRecord]) -> list[str]:
    first_claim: dict[tuple[int, int], dict[int, int]] = {}  # (epoch, group) -> {robot: first tick}
    out = []
    for rec in ticks:
        for c in rec.cmds:
            if not c.is_pilot or c.epoch < 0:
                continue
            claims = first_claim.setdefault((c.epoch, c.group), {})
            if c.robot in claims:
                continue
            if claims:
                earlier = ", ".join(f"r{r} since tick {t}" for r, t in sorted(claims.items()))
                out.append(f"[one pilot] tick {rec.tick}: r{c.robot} claims pilot of group {c.group} in epoch "
                           f"{_ep(c.epoch)}, already claimed by {earlier}")
            claims[c.robot] = rec.tick
    return out


# ---------------------------------------------------------------------------------------------
# (b) epoch fencing


def check_fencing(ticks: Sequence[TickRecord]) -> list[str]:
    runs: dict[tuple[int, int, int], list[int]] = {}  # (robot, epoch, followed) -> [first, last, count]
    for rec in ticks:
        for c in rec.cmds:
            if 0 <= c.followed_epoch < c.epoch:
                r = runs.setdefault((c.robot, c.epoch, c.followed_epoch), [rec.tick, rec.tick, 0])
                r[1] = rec.tick
                r[2] += 1
    out = []
    for (rid, epoch, followed), (first, last, n) in sorted(runs.items(), key=lambda kv: (kv[1][0], kv[0])):
        span = f"tick {first}" if n == 1 else f"ticks {first}..{last} ({n} ticks)"
        out.append(f"[epoch fencing] {span}: r{rid} in epoch {_ep(epoch)} obeyed a pilot sighting of "
                   f"older epoch {_ep(followed)}")
    return out


# ---------------------------------------------------------------------------------------------
# (c) agreement


def target_appear_ticks(header: dict, ticks: Sequence[TickRecord]) -> set[int]:
    """Ticks at which a target became visible to the robots (as ``World._reveal_targets``)."""
    phase_start: dict[int, tuple[int, float]] = {0: (ticks[0].tick, ticks[0].time_s)} if ticks else {}
    for rec in ticks:
        for ev in rec.events:
            if ev.get("kind") == "phase":
                phase_start.setdefault(int(ev["phase"]), (rec.tick, rec.time_s))
    out = set()
    for _tid, _x, _y, phase, delay_s in header["targets"]:
        if phase not in phase_start:
            continue
        t_start, s_start = phase_start[phase]
        due = s_start + float(delay_s) - 1e-9
        t = next((r.tick for r in ticks if r.tick >= t_start and r.time_s >= due), None)
        if t is not None:
            out.add(t)
    return out


@dataclass
class _Episode:
    t0: int
    diameter: int
    grace: int = 0  # extra ticks: the change fell in a new source's first-beat wait (module doc)
    bad_first: Optional[int] = None
    bad_last: int = -1
    bad_ticks: int = 0
    detail: str = ""


def _protocol_waits(t: int, members: frozenset, before: dict, silence: int, beat_silence: int,
                      participants: frozenset = frozenset(), departure: int = 0) -> int:
    """The protocol's waits that the plain bound leaves out, from the components these robots were
    in: D of one they split off from while the rest of it lives on among ``participants`` (a robot
    that sees a heartbeat stop waits its hop distance to the source, at most that D, so that the
    robot nearest the break starts the census; a death is noticed otherwise), plus 2·D if its
    grouping may be
    so recent that its new sources' first beats were still awaited at ``t`` (up to ``2 * hops``
    after the assignment, which comes at most ``agreement_bound_ticks`` after that component's
    clock). ``departure``: real time, the ticks added when a member left the graph altogether
    (``realtime_departure_grace``)."""
    grace = 0
    for old_members, old in before.items():
        if old_members & members:
            recent = t - old.t0 < agreement_bound_ticks(old.diameter, silence, beat_silence) + old.grace + \
                2 * old.diameter
            split = members < old_members and bool((old_members - members) & participants)
            left = departure if (old_members - members) - participants else 0
            grace = max(grace, (old.diameter if split else 0) + (2 * old.diameter if recent else 0) + left)
    return grace


def check_agreement(header: dict, ticks: Sequence[TickRecord]) -> list[str]:
    """(c) of the module doc: the violations of agreement, in order of their first tick."""
    gossip = params_from_header(header)[1].gossip
    departure = 0
    if header.get("clock") == "realtime":
        departure = realtime_departure_grace(float(header["dt_s"]), gossip.silence_ticks, gossip.beat_silence_ticks)
    hop = REALTIME_HOP_TICKS if header.get("clock") == "realtime" else 1
    wait = _Waits(int(gossip.silence_ticks), int(gossip.beat_silence_ticks), departure, hop)
    appear = target_appear_ticks(header, ticks)
    episodes: dict[frozenset[int], _Episode] = {}
    closed: list[tuple[frozenset[int], _Episode]] = []
    shared: dict[tuple[int, frozenset, frozenset], list[int]] = {}  # (epoch, compA, compB) -> [first, last, n]
    for rec, graph in comm_timeline(header, ticks):
        episodes = _next_episodes(rec.tick, graph.components(), episodes, rec.tick in appear, wait, closed)
        if rec.cmds:
            ripe = _judge_components(rec.tick, episodes, {c.robot: c.epoch for c in rec.cmds}, wait)
            _note_shared_epochs(rec.tick, ripe, shared)
    closed += list(episodes.items())
    return _agreement_report(closed, shared)


@dataclass(frozen=True)
class _Waits:
    silence: int  # gossip.silence_ticks
    beat_silence: int  # gossip.beat_silence_ticks
    departure: int = 0  # real time: realtime_departure_grace
    hop: int = 1  # ticks per gossip hop (real time: REALTIME_HOP_TICKS)

    def bound(self, ep: _Episode) -> int:
        return agreement_bound_ticks(self.hop * ep.diameter, self.silence, self.beat_silence) + ep.grace


def _next_episodes(t: int, components: list[tuple[frozenset[int], int]], episodes: dict, target_appeared: bool,
                   wait: _Waits, closed: list) -> dict[frozenset[int], _Episode]:
    """The episodes of tick ``t``'s components: a component with the members of an episode of
    the previous tick continues it (unless a target appeared: its clock restarts); the episodes
    that end go to ``closed``."""
    current: dict[frozenset[int], _Episode] = {}
    participants = frozenset().union(*(m for m, _ in components))
    for members, diameter in components:
        ep = episodes.get(members)
        if ep is None or target_appeared:
            if ep is not None:
                closed.append((members, ep))
            ep = _Episode(t, diameter)
            if not target_appeared:
                ep.grace = _protocol_waits(t, members, episodes, wait.silence, wait.beat_silence, participants,
                                           wait.departure)
        ep.diameter = max(ep.diameter, diameter)
        current[members] = ep
    closed += [(members, ep) for members, ep in episodes.items() if members not in current]
    return current


def _judge_components(t: int, episodes: dict[frozenset[int], _Episode], epoch_of: dict[int, int],
                      wait: _Waits) -> dict[int, list[frozenset[int]]]:
    """Marks every ripe component (its bound has run out) whose members report more than one
    epoch at ``t``; returns {epoch: the ripe components reporting it}."""
    ripe: dict[int, list[frozenset[int]]] = {}
    for members, ep in episodes.items():
        bound = wait.bound(ep)
        if t - ep.t0 < bound:
            continue
        by_epoch: dict[int, list[int]] = {}
        for r in members:
            if r in epoch_of:
                by_epoch.setdefault(epoch_of[r], []).append(r)
        for e in by_epoch:
            ripe.setdefault(e, []).append(members)
        if len(by_epoch) > 1:
            if ep.bad_first is None:
                ep.bad_first = t
                parts = "; ".join(f"epoch {_ep(e)} by {_robots(rs)}" for e, rs in sorted(by_epoch.items()))
                ep.detail = (f"component {{{_robots(members)}}} (stable since tick {ep.t0}, "
                             f"hop diameter {ep.diameter}, bound {bound} ticks) reports {len(by_epoch)} "
                             f"epochs: {parts}")
            ep.bad_last = t
            ep.bad_ticks += 1
    return ripe


def _note_shared_epochs(t: int, ripe: dict[int, list[frozenset[int]]], shared: dict) -> None:
    """Counts every pair of ripe, disconnected components that report the same epoch at ``t``."""
    for e, comps in ripe.items():
        if e < 0 or len(comps) < 2:
            continue
        comps = sorted(comps, key=min)
        for i in range(len(comps)):
            for j in range(i + 1, len(comps)):
                s = shared.setdefault((e, comps[i], comps[j]), [t, t, 0])
                s[1] = t
                s[2] += 1


def _agreement_report(closed: list[tuple[frozenset[int], _Episode]], shared: dict) -> list[str]:
    out: list[tuple[int, str]] = []
    for _members, ep in closed:
        if ep.bad_first is None:
            continue
        span = (f"tick {ep.bad_first}" if ep.bad_ticks == 1
                else f"ticks {ep.bad_first}..{ep.bad_last} ({ep.bad_ticks} ticks)")
        out.append((ep.bad_first, f"[agreement] {span}: {ep.detail}"))
    for (e, a, b), (first, last, n) in shared.items():
        span = f"tick {first}" if n == 1 else f"ticks {first}..{last} ({n} ticks)"
        out.append((first, f"[agreement] {span}: disconnected components {{{_robots(a)}}} and "
                           f"{{{_robots(b)}}} both still report epoch {_ep(e)} past their bound"))
    out.sort(key=lambda tv: tv[0])
    return [v for _t, v in out]
