"""Invariants of a run, checked from its tick log only (``shoal check RUN_DIR``).

``check_run(run_dir)`` returns human-readable violations (empty: every invariant holds); each names
the tick and the robots. Tick-log rows used: ``cmds`` = [rid, heading, speed, epoch, group,
is_pilot, pilot_id, followed_epoch] and ``poses`` = [rid, x, y, heading] (``wire.ticklog``).

(a) **One pilot per group and epoch.** Over the whole run, at most one robot claims ``is_pilot``
    for a given (epoch, group); a claim that persists across ticks is one pilot. The SOM of an epoch
    is deterministic over the epoch's snapshot, so a second pilot means two robots ran it on
    different inputs under one epoch id.

(b) **Epoch fencing.** A robot never obeys a command or beacon of an older epoch: whenever its
    ``followed_epoch`` (the epoch of the pilot sighting it obeyed) is >= 0 it is >= the epoch the
    robot reports at that tick (epoch ids compare as integers, as ``agent.core.robot`` does).

(c) **Agreement within a bound.** The communication graph of tick t is rebuilt from the logged
    poses exactly as simworld's range model does (``World.neighbour_table``): two participating
    robots are linked when they are within ``physics.comm_radius_m`` (inclusive) and no
    active partition rule separates them. A partition is active from the tick whose events hold its
    ``fault`` (fault_kind "partition", target ``x<35`` or ``y<35``) up to, excluding, the tick whose
    events hold its ``fault_end``; as in ``World`` the latest started rule applies and any end
    clears it. Participants are the robots with a pose at t, minus robots hit by a ``kill`` fault
    (from its tick on: a killed process may linger in the world until simworld drops it) and
    robots hit by a ``pause`` or ``cut`` fault (from its tick up to, excluding, its ``fault_end``: a
    cut-off robot hears no one, like a paused one).

    A component's *clock* ``t0`` is the tick since which it has had exactly its current member
    set, or the latest tick at which a target appeared (a new target starts an epoch everywhere),
    whichever is later. ``D`` is the largest hop diameter the component had in [t0, t]. At every
    tick with ``t - t0 >= agreement_bound_ticks(D, s, h)`` every member that reported a
    command reports one and the same epoch, and no robot of another component whose clock has
    also run out reports that epoch (the sides of a split must each regroup on their own: epoch
    ids embed the robot that started the census, so two components never legitimately share one).

The bound (ticks are rounds in lockstep: a tick-t decision reads the tick-t beacons, so a gossip
record made while deciding tick t reaches hop k while deciding tick t+k; ``agent.core.gossip``):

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
Not covered (``agent.core.gossip``, *limits*): without liveliness, a member that dies unseen at
the edge of everyone's range, and the census timeout that recovers from it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Optional

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, shortest_path
from scipy.spatial import cKDTree

from agent.core.epoch import format_epoch
from coordinator.metrics import load_run

__all__ = ["check_run", "check_log", "agreement_bound_ticks", "comm_timeline", "TickGraph",
           "partition_rule"]


def agreement_bound_ticks(diameter: int, silence_ticks: int, beat_silence_ticks: int) -> int:
    """Ticks after a membership change by which a component of hop diameter ``diameter`` must
    report one epoch (module doc): ``2 * diameter + max(silence_ticks, beat_silence_ticks) + 1``."""
    return 2 * int(diameter) + max(int(silence_ticks), int(beat_silence_ticks)) + 1


def check_run(run_dir: Path) -> list[str]:
    """Every invariant violation of the run in ``run_dir`` (see the module doc)."""
    header, ticks, _end = load_run(Path(run_dir))
    return check_log(header, ticks)


def check_log(header: dict, ticks: list[dict]) -> list[str]:
    return check_one_pilot(ticks) + check_fencing(ticks) + check_agreement(header, ticks)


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


def check_one_pilot(ticks: list[dict]) -> list[str]:
    first_claim: dict[tuple[int, int], dict[int, int]] = {}  # (epoch, group) -> {robot: first tick}
    out = []
    for rec in ticks:
        for c in rec["cmds"]:
            rid, epoch, group, is_pilot = c[0], c[3], c[4], c[5]
            if not is_pilot or epoch < 0:
                continue
            claims = first_claim.setdefault((epoch, group), {})
            if rid in claims:
                continue
            if claims:
                earlier = ", ".join(f"r{r} since tick {t}" for r, t in sorted(claims.items()))
                out.append(f"[one pilot] tick {rec['t']}: r{rid} claims pilot of group {group} in epoch "
                           f"{_ep(epoch)}, already claimed by {earlier}")
            claims[rid] = rec["t"]
    return out


# ---------------------------------------------------------------------------------------------
# (b) epoch fencing


def check_fencing(ticks: list[dict]) -> list[str]:
    runs: dict[tuple[int, int, int], list[int]] = {}  # (robot, epoch, followed) -> [first, last, count]
    for rec in ticks:
        for c in rec["cmds"]:
            rid, epoch, followed = c[0], c[3], c[7]
            if followed >= 0 and followed < epoch:
                r = runs.setdefault((rid, epoch, followed), [rec["t"], rec["t"], 0])
                r[1] = rec["t"]
                r[2] += 1
    out = []
    for (rid, epoch, followed), (first, last, n) in sorted(runs.items(), key=lambda kv: (kv[1][0], kv[0])):
        span = f"tick {first}" if n == 1 else f"ticks {first}..{last} ({n} ticks)"
        out.append(f"[epoch fencing] {span}: r{rid} in epoch {_ep(epoch)} obeyed a pilot sighting of "
                   f"older epoch {_ep(followed)}")
    return out


# ---------------------------------------------------------------------------------------------
# (c) the communication graph, tick by tick


def partition_rule(target: str) -> tuple[int, float]:
    """``"x<35"`` -> (axis index 0, 35.0): robots on either side of the line cannot hear each other."""
    axis, thr = target.split("<", 1)
    if axis not in ("x", "y"):
        raise ValueError(f"partition target {target!r}: expected x<N or y<N")
    return (0 if axis == "x" else 1), float(thr)


@dataclass
class TickGraph:
    """The communication graph of one tick: ``ids`` participants (sorted), ``pairs`` int (k, 2)
    indices into ``ids`` of the linked pairs (each once), ``excluded`` robots with a pose but hit
    by a kill/pause, ``partition`` the spec of the active partition (None: none)."""

    tick: int
    ids: list[int]
    pairs: np.ndarray
    excluded: set[int] = field(default_factory=set)
    partition: Optional[str] = None

    @property
    def nbrs(self) -> dict[int, set[int]]:
        """{participant: the participants it hears} (symmetric)."""
        out: dict[int, set[int]] = {r: set() for r in self.ids}
        for a, b in self.pairs.tolist():
            out[self.ids[a]].add(self.ids[b])
            out[self.ids[b]].add(self.ids[a])
        return out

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


def comm_timeline(header: dict, ticks: list[dict]) -> Iterator[tuple[dict, TickGraph]]:
    """(tick record, its communication graph) for every tick record, replaying the faults."""
    radius = float(_param(header, "physics", "comm_radius_m"))
    partition: Optional[tuple[str, int, float]] = None  # (spec, axis, threshold)
    paused: dict[str, set[int]] = {}  # pause spec -> robots
    killed: set[int] = set()
    for rec in ticks:
        for ev in rec["ev"]:
            kind = ev.get("kind")
            fk = ev.get("fault_kind")
            if kind == "fault":
                if fk == "partition":
                    axis, thr = partition_rule(ev["target"])
                    partition = (ev.get("spec", ev["target"]), axis, thr)
                elif fk == "kill":
                    killed |= set(ev.get("robots", []))
                elif fk in ("pause", "cut"):
                    paused[ev.get("spec", fk)] = set(ev.get("robots", []))
            elif kind == "fault_end":
                if fk == "partition":
                    partition = None
                elif fk in ("pause", "cut"):
                    paused.pop(ev.get("spec", fk), None)
        out = killed.union(*paused.values())
        pts = {p[0]: (float(p[1]), float(p[2])) for p in rec["poses"]}
        ids = sorted(r for r in pts if r not in out)
        pairs = np.zeros((0, 2), np.int64)
        if len(ids) > 1:
            xy = np.array([pts[r] for r in ids])
            pairs = cKDTree(xy).query_pairs(radius, output_type="ndarray").astype(np.int64).reshape(-1, 2)
            if partition is not None and len(pairs):
                side = xy[:, partition[1]] < partition[2]
                pairs = pairs[side[pairs[:, 0]] == side[pairs[:, 1]]]
        yield rec, TickGraph(rec["t"], ids, pairs, out & set(pts),
                             partition[0] if partition is not None else None)


def _param(header: dict, group: str, name: str):
    """A parameter of the run from its header (group "physics" or a brain group), else today's
    default."""
    from coordinator.runtime.configs import params_from_header

    physics, brain = params_from_header(header)
    return getattr(physics, name) if group == "physics" else getattr(getattr(brain, group), name)


def target_appear_ticks(header: dict, ticks: list[dict]) -> set[int]:
    """Ticks at which a target became visible to the robots (as ``World._reveal_targets``)."""
    phase_start: dict[int, tuple[int, float]] = {0: (ticks[0]["t"], ticks[0]["s"])} if ticks else {}
    for rec in ticks:
        for ev in rec["ev"]:
            if ev.get("kind") == "phase":
                phase_start.setdefault(int(ev["phase"]), (rec["t"], rec["s"]))
    out = set()
    for _tid, _x, _y, phase, delay_s in header["targets"]:
        if phase not in phase_start:
            continue
        t_start, s_start = phase_start[phase]
        due = s_start + float(delay_s) - 1e-9
        t = next((r["t"] for r in ticks if r["t"] >= t_start and r["s"] >= due), None)
        if t is not None:
            out.add(t)
    return out


# ---------------------------------------------------------------------------------------------
# (c) agreement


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
                      participants: frozenset = frozenset()) -> int:
    """The protocol's waits that the plain bound leaves out, from the components these robots were
    in: D of one they split off from while the rest of it lives on among ``participants`` (a robot
    that sees a heartbeat stop waits its hop distance to the source, at most that D, so that the
    robot nearest the break starts the census; a death is noticed otherwise), plus 2·D if its
    grouping may be
    so recent that its new sources' first beats were still awaited at ``t`` (up to ``2 * hops``
    after the assignment, which comes at most ``agreement_bound_ticks`` after that component's
    clock)."""
    grace = 0
    for old_members, old in before.items():
        if old_members & members:
            recent = t - old.t0 < agreement_bound_ticks(old.diameter, silence, beat_silence) + old.grace + \
                2 * old.diameter
            split = members < old_members and bool((old_members - members) & participants)
            grace = max(grace, (old.diameter if split else 0) + (2 * old.diameter if recent else 0))
    return grace


def check_agreement(header: dict, ticks: list[dict]) -> list[str]:
    silence = int(_param(header, "gossip", "silence_ticks"))
    beat_silence = int(_param(header, "gossip", "beat_silence_ticks"))
    appear = target_appear_ticks(header, ticks)
    episodes: dict[frozenset[int], _Episode] = {}
    closed: list[tuple[frozenset[int], _Episode]] = []
    shared: dict[tuple[int, frozenset, frozenset], list[int]] = {}  # (epoch, compA, compB) -> [first, last, n]
    for rec, graph in comm_timeline(header, ticks):
        t = rec["t"]
        cmds = {c[0]: c for c in rec["cmds"]}
        current: dict[frozenset[int], _Episode] = {}
        components = list(graph.components())
        participants = frozenset().union(*(m for m, _ in components))
        for members, diameter in components:
            ep = episodes.get(members)
            if ep is None or t in appear:
                if ep is not None:
                    closed.append((members, ep))
                ep = _Episode(t, diameter)
                if t not in appear:
                    ep.grace = _protocol_waits(t, members, episodes, silence, beat_silence, participants)
            ep.diameter = max(ep.diameter, diameter)
            current[members] = ep
        for members, ep in episodes.items():
            if members not in current:
                closed.append((members, ep))
        episodes = current
        if not cmds:
            continue
        ripe: dict[int, list[frozenset[int]]] = {}  # epoch -> ripe components reporting it
        for members, ep in episodes.items():
            bound = agreement_bound_ticks(ep.diameter, silence, beat_silence) + ep.grace
            if t - ep.t0 < bound:
                continue
            by_epoch: dict[int, list[int]] = {}
            for r in members:
                if r in cmds:
                    by_epoch.setdefault(cmds[r][3], []).append(r)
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
        for e, comps in ripe.items():
            if e < 0 or len(comps) < 2:
                continue
            comps = sorted(comps, key=min)
            for i in range(len(comps)):
                for j in range(i + 1, len(comps)):
                    s = shared.setdefault((e, comps[i], comps[j]), [t, t, 0])
                    s[1] = t
                    s[2] += 1
    closed += list(episodes.items())
    out: list[tuple[int, str]] = []
    for members, ep in closed:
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
