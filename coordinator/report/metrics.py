"""Metrics of a run, computed from its tick log only (never from live state). Pure.

Definitions:
- ``mean_travel_m``: mean over robots of the path length (sum of pose-to-pose distances) until
  the run ends.
- ``mission_time_s``: time of the last capture, None unless every target was foraged.
- ``mean_arrival_time_s``: mean over robots of the capture time of the target of the group the
  robot was in when that target was captured; a robot with no group (FIRA) arrives when the
  last target is captured. None unless every target was foraged.
- ``groups``: one entry per epoch seen in the commands: ``epoch``, ``start_s`` (first tick any
  robot reported it), and, at the first tick when every live robot reports it (else the last
  tick it was reported), ``members`` per group and ``pilots``.
- ``trajectory_sha256``: see ``wire.ticklog``.
"""

from __future__ import annotations

import math
from collections import defaultdict
from typing import Any, Optional

from scipy.spatial import cKDTree

from wire.ticklog import TickRecord, TrajectoryHash


def compute_metrics(header: dict, ticks: list[dict], end: Optional[dict]) -> dict[str, Any]:
    """The metrics of a run (module doc) from its header, tick records and end record (None: the
    writer crashed)."""
    robots = header["robots"]
    motion, tally, groupings = _Motion(robots), _EventTally(), _Groupings()
    late_total = 0
    recs = [TickRecord.of(rec) for rec in ticks]
    for rec in recs:
        motion.add(rec)
        late_total += len(rec.late)
        for ev in rec.events:
            tally.add(ev, groupings.group_at)
        groupings.add(rec)
    captures = tally.captures
    all_foraged = len({c["target"] for c in captures}) == len(header["targets"])
    mission = max((c["time_s"] for c in captures), default=None) if all_foraged else None
    return {
        "scenario": header["scenario"], "seed": header["seed"], "method": header.get("method"),
        "runtime": header.get("runtime"), "clock": header.get("clock"), "robots": len(robots),
        "end_reason": end["reason"] if end else "crashed",
        "ticks": recs[-1].tick if recs else 0,
        "all_foraged": all_foraged, "mission_time_s": mission,
        "mean_travel_m": sum(motion.travel.values()) / max(len(motion.travel), 1),
        "mean_arrival_time_s": _mean_arrival_s(robots, captures, mission) if all_foraged else None,
        "captures": [{k: c[k] for k in ("target", "time_s", "robot")} for c in captures],
        "obstacle_collisions": tally.obstacle_collisions, "robot_collisions": tally.robot_collisions,
        "min_robot_separation_m": None if motion.min_sep_m == math.inf else motion.min_sep_m,
        "late_commands": late_total,
        "groups": groupings.groups(), "faults": tally.faults,
        "trajectory_sha256": motion.trajectory.hexdigest(),
    }


class _Motion:
    """Path length per robot, the smallest separation (among live robots and dropped robots'
    bodies) and the trajectory hash, tick by tick."""

    def __init__(self, robots: list[int]) -> None:
        self.travel = {r: 0.0 for r in robots}
        self.min_sep_m = math.inf
        self.trajectory = TrajectoryHash()
        self._last: dict[int, tuple[float, float]] = {}

    def add(self, rec: TickRecord) -> None:
        self.trajectory.add_tick(rec.tick, rec.poses)
        pts = []
        for p in rec.poses:
            if p.robot in self._last:
                px, py = self._last[p.robot]
                self.travel[p.robot] += math.hypot(p.x_m - px, p.y_m - py)
            self._last[p.robot] = (p.x_m, p.y_m)
            pts.append((p.x_m, p.y_m))
        pts += [(b.x_m, b.y_m) for b in rec.bodies]  # dropped robots' bodies stand on the field
        if len(pts) > 1:
            dist, _ = cKDTree(pts).query(pts, k=2)
            self.min_sep_m = min(self.min_sep_m, float(dist[:, 1].min()))


class _EventTally:
    """Captures (with the members of the captured target's group then), collisions and faults."""

    def __init__(self) -> None:
        self.captures: list[dict] = []
        self.obstacle_collisions = self.robot_collisions = 0
        self.faults: list[dict] = []

    def add(self, ev: dict, group_at: dict[int, int]) -> None:
        kind = ev["kind"]
        if kind == "capture":
            self.captures.append({"target": ev["target"], "time_s": ev["s"], "robot": ev["robot"],
                                  "group_members": sorted(r for r, g in group_at.items() if g == ev["target"])})
        elif kind == "obstacle_collision":
            self.obstacle_collisions += 1
        elif kind == "robot_collision":
            self.robot_collisions += 1
        elif kind == "fault":
            self.faults.append(ev)


class _Groupings:
    """Each robot's latest group, and per epoch its first tick and the snapshot of its grouping
    (``groups`` in the module doc)."""

    def __init__(self) -> None:
        self.group_at: dict[int, int] = {}
        self._epochs: dict[int, dict] = {}

    def add(self, rec: TickRecord) -> None:
        live = {p.robot for p in rec.poses}
        for cmd in rec.cmds:
            self.group_at[cmd.robot] = cmd.group
            if cmd.epoch < 0:
                continue
            e = self._epochs.setdefault(cmd.epoch, {"epoch": cmd.epoch, "start_s": rec.time_s, "agreed": False,
                                                    "snap": None})
            if not e["agreed"]:
                e["snap"] = (rec.time_s, [(c.robot, c.group, c.is_pilot) for c in rec.cmds if c.epoch == cmd.epoch])
                if all(c.epoch == cmd.epoch for c in rec.cmds) and {c.robot for c in rec.cmds} >= live:
                    e["agreed"] = True

    def groups(self) -> list[dict]:
        out = []
        for epoch in sorted(self._epochs):
            e = self._epochs[epoch]
            members: dict[int, list[int]] = defaultdict(list)
            pilots = []
            for rid, group, is_pilot in e["snap"][1]:
                members[group].append(rid)
                if is_pilot:
                    pilots.append(rid)
            out.append({"epoch": epoch, "start_s": e["start_s"], "agreed": e["agreed"], "agreed_s": e["snap"][0],
                        "members": {str(g): sorted(m) for g, m in sorted(members.items())},
                        "pilots": sorted(pilots)})
        return out


def _mean_arrival_s(robots: list[int], captures: list[dict], mission_s: float) -> float:
    """Mean over robots of the capture time of its group's target (``mission_s`` for a robot in
    no captured target's group)."""
    times = []
    for rid in robots:
        t = next((c["time_s"] for c in captures if rid in c["group_members"]), None)
        times.append(mission_s if t is None else t)
    return sum(times) / len(times)
