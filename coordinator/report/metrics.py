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

from wire.ticklog import TrajectoryHash


def compute_metrics(header: dict, ticks: list[dict], end: Optional[dict]) -> dict[str, Any]:
    robots = header["robots"]
    travel = {r: 0.0 for r in robots}
    last_pose: dict[int, tuple[float, float]] = {}
    traj = TrajectoryHash()
    captures = []
    obstacle_collisions = robot_collisions = 0
    min_sep = math.inf
    group_at: dict[int, int] = {}
    epochs: dict[int, dict] = {}
    faults = []
    late_total = 0
    for rec in ticks:
        poses = rec["poses"]
        traj.add_tick(rec["t"], poses)
        pts = []
        for rid, x, y, _h in poses:
            if rid in last_pose:
                px, py = last_pose[rid]
                travel[rid] += math.hypot(x - px, y - py)
            last_pose[rid] = (x, y)
            pts.append((x, y))
        if len(pts) > 1:
            dist, _ = cKDTree(pts).query(pts, k=2)
            min_sep = min(min_sep, float(dist[:, 1].min()))
        late_total += len(rec.get("late", []))
        for ev in rec["ev"]:
            kind = ev["kind"]
            if kind == "capture":
                captures.append({"target": ev["target"], "time_s": ev["s"], "robot": ev["robot"],
                                 "group_members": sorted(r for r, g in group_at.items() if g == ev["target"])})
            elif kind == "obstacle_collision":
                obstacle_collisions += 1
            elif kind == "robot_collision":
                robot_collisions += 1
            elif kind == "fault":
                faults.append(ev)
        live = {p[0] for p in poses}
        for rid, _hd, _sp, epoch, group, is_pilot, pilot_id, _fe in rec["cmds"]:
            group_at[rid] = group
            if epoch < 0:
                continue
            e = epochs.setdefault(epoch, {"epoch": epoch, "start_s": rec["s"], "agreed": False,
                                          "snap": None})
            if not e["agreed"]:
                e["snap"] = (rec["s"], [(c[0], c[4], c[5]) for c in rec["cmds"] if c[3] == epoch])
                if all(c[3] == epoch for c in rec["cmds"]) and {c[0] for c in rec["cmds"]} >= live:
                    e["agreed"] = True
    groups = []
    for epoch in sorted(epochs):
        e = epochs[epoch]
        members: dict[int, list[int]] = defaultdict(list)
        pilots = []
        for rid, group, is_pilot in e["snap"][1]:
            members[group].append(rid)
            if is_pilot:
                pilots.append(rid)
        groups.append({"epoch": epoch, "start_s": e["start_s"], "agreed": e["agreed"],
                       "agreed_s": e["snap"][0],
                       "members": {str(g): sorted(m) for g, m in sorted(members.items())},
                       "pilots": sorted(pilots)})
    n_targets = len(header["targets"])
    foraged = {c["target"] for c in captures}
    all_foraged = len(foraged) == n_targets
    mission = max((c["time_s"] for c in captures), default=None) if all_foraged else None
    arrival = None
    if all_foraged:
        times = []
        for rid in robots:
            t = next((c["time_s"] for c in captures if rid in c["group_members"]), None)
            times.append(mission if t is None else t)
        arrival = sum(times) / len(times)
    return {
        "scenario": header["scenario"], "seed": header["seed"], "method": header.get("method"),
        "runtime": header.get("runtime"), "clock": header.get("clock"), "robots": len(robots),
        "end_reason": end["reason"] if end else "crashed",
        "ticks": ticks[-1]["t"] if ticks else 0,
        "all_foraged": all_foraged, "mission_time_s": mission,
        "mean_travel_m": sum(travel.values()) / max(len(travel), 1),
        "mean_arrival_time_s": arrival,
        "captures": [{k: c[k] for k in ("target", "time_s", "robot")} for c in captures],
        "obstacle_collisions": obstacle_collisions, "robot_collisions": robot_collisions,
        "min_robot_separation_m": None if min_sep == math.inf else min_sep,
        "late_commands": late_total,
        "groups": groups, "faults": faults,
        "trajectory_sha256": traj.hexdigest(),
    }

