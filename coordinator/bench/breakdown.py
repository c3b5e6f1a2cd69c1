"""Where a mission's time goes: one shoal run's mission time against the case's lower bound,
split into named terms measured from its tick log (``shoal bench compare``, issue forage).

The mission ends at the capture of the last target h*; let p* be the pilot of h*'s group in
the last decision before that capture (the robots' own claims in the log), G* that group, V
the speed limit V_max, g(i, h) the continuum geodesic from robot i's start to target h minus
d_f (``coordinator.bench.geodesic``; never below 0) and T_oct the bench's bound (octile grid
distances, ``coordinator.bench.bounds``). With T the mission time the gap T - T_oct is the sum of:

=============  ============================================================================
bound metric   T_cont - T_oct <= 0: the bound's octile distances against the continuum
               (T_cont: the bottleneck-optimal assignment on g, over V)
assignment     (D_som - D_opt) / V: D_som the SOM groups' bottleneck, max over targets of
               the nearest member's g; D_opt the bottleneck-optimal assignment's
last group     (m* - D_som) / V <= 0: h*'s nearest member against D_som (nonzero when the
               group that finishes last is not the one the SOM's bottleneck names)
pilot choice   (g(p*, h*) - m*) / V: the pilot's start against its group's member nearest h*
start-up       t_s - L_s / V: t_s the time of p*'s first step at speed (>= ``AT_SPEED`` of
               its cruise, the 90th percentile of its step speeds), L_s its path before
path           (L - g(p*, h*)) / V: L the pilot's path length until T
speed          sum over p*'s steps after t_s at speed of (dt - l_k / V): its cruise below V
waiting        the same over its slower steps: stopped or slowed by the robot guard, the
               safe-step filter or (tuned) its lagging group
=============  ============================================================================

The terms telescope (T_oct + bound metric + assignment + last group + pilot choice = g(p*, h*)/V
and start-up + path + speed + waiting = T - g(p*, h*)/V), so their sum is the gap exactly: each
is a measurement, none is a remainder, and ``residual_s`` (float rounding) says so.
"""

from __future__ import annotations

import math
from typing import Optional, Sequence

import numpy as np

from coordinator.bench.bounds import bottleneck_assignment
from coordinator.bench.geodesic import geodesic_distances
from wire.ticklog import TickRecord, load_run

__all__ = ["TERMS", "AT_SPEED", "case_breakdown", "mean_breakdown"]

TERMS = ("bound_metric", "assignment", "last_group", "pilot_choice", "start_up", "path", "speed", "waiting")
AT_SPEED = 0.98  # a step is "at speed" at >= 98 % of the pilot's cruise (eq. 19 gives one value)
_CRUISE_PERCENTILE = 90.0


def _last_capture(recs: Sequence[TickRecord]) -> Optional[tuple[int, dict]]:
    """(index of the tick record, event) of the last capture."""
    best = None
    for k, rec in enumerate(recs):
        for ev in rec.events:
            if ev.get("kind") == "capture":
                best = (k, ev)
    return best


def _group_at(rec: TickRecord, target: int) -> tuple[list[int], int]:
    """(members, pilot) of ``target``'s group in a tick's decisions: the robots claiming it and
    the pilot most of them name (ties: the claimed pilot, then the lowest id)."""
    members = sorted(c.robot for c in rec.cmds if c.group == target)
    votes: dict[int, int] = {}
    claimed = [c.robot for c in rec.cmds if c.group == target and c.is_pilot]
    for c in rec.cmds:
        if c.group == target and c.pilot_id >= 0:
            votes[c.pilot_id] = votes.get(c.pilot_id, 0) + 1
    if not votes:
        return members, (claimed[0] if claimed else -1)
    top = max(votes.values())
    best = sorted(r for r, v in votes.items() if v == top)
    pilot = next((r for r in best if r in claimed), best[0])
    return members, pilot


def case_breakdown(run_dir, case: dict, bound_time_s: float) -> Optional[dict]:
    """The breakdown (module doc) of one foraged shoal run; None when the run did not forage every
    target or its last group has no pilot. ``case``: the bench case (robots, targets, obstacles)."""
    header, ticks, _ = load_run(run_dir)
    recs = [TickRecord.of(r) for r in ticks]
    phys = header.get("physics") or {}
    V, d_f, dt = float(phys["V_max_mps"]), float(phys["capture_radius_m"]), float(header["dt_s"])
    tids = [int(t[0]) for t in header["targets"]]
    captured = {ev["target"] for rec in recs for ev in rec.events if ev.get("kind") == "capture"}
    last = _last_capture(recs)
    if last is None or captured != set(tids):
        return None
    k_cap, ev = last
    T = float(ev["s"])
    h_star = int(ev["target"])
    decided = next((recs[k] for k in range(k_cap - 1, -1, -1) if recs[k].cmds), None)
    if decided is None:
        return None
    groups = {h: _group_at(decided, h) for h in tids}
    members, pilot = groups[h_star]
    if pilot < 0:
        return None
    start = {p.robot: (p.x_m, p.y_m) for p in recs[0].poses}
    rids = sorted(start)
    targets_xy = [(float(t[1]), float(t[2])) for t in header["targets"]]
    geo = geodesic_distances([start[r] for r in rids], targets_xy, case["obstacles"], tuple(header["world"]))
    g = np.maximum(geo - d_f, 0.0)  # (robots, targets)
    col = {h: j for j, h in enumerate(tids)}
    row = {r: i for i, r in enumerate(rids)}
    d_opt, _ = bottleneck_assignment(g.T)
    nearest = {h: min((float(g[row[r], col[h]]) for r in groups[h][0]), default=math.inf) for h in tids}
    d_som = max(nearest.values())
    m_star = nearest[h_star]
    g_star = float(g[row[pilot], col[h_star]])
    # the pilot's steps from tick 0 to the capture
    track = [next((p for p in rec.poses if p.robot == pilot), None) for rec in recs[:k_cap + 1]]
    steps = np.array([math.hypot(b.x_m - a.x_m, b.y_m - a.y_m) if a is not None and b is not None else 0.0
                      for a, b in zip(track, track[1:])])
    speeds = steps / dt
    moving = speeds[speeds > 0]
    cruise = float(np.percentile(moving, _CRUISE_PERCENTILE)) if moving.size else 0.0
    at_speed = speeds >= AT_SPEED * cruise if cruise > 0 else np.zeros(speeds.shape, bool)
    k_s = int(np.argmax(at_speed)) if at_speed.any() else len(steps)
    n = len(steps)
    L_s, L = float(steps[:k_s].sum()), float(steps.sum())
    after = np.arange(n) >= k_s
    loss = dt - steps / V
    terms = {
        "bound_metric": d_opt / V - bound_time_s,
        "assignment": (d_som - d_opt) / V,
        "last_group": (m_star - d_som) / V,
        "pilot_choice": (g_star - m_star) / V,
        "start_up": k_s * dt - L_s / V,
        "path": (L - g_star) / V,
        "speed": float(loss[after & at_speed].sum()),
        "waiting": float(loss[after & ~at_speed].sum()),
    }
    gap = T - bound_time_s
    moving_s = (n - k_s) * dt
    return {
        "mission_time_s": T, "bound_time_s": bound_time_s, "gap_s": gap, "terms_s": terms,
        "residual_s": gap - math.fsum(terms.values()),
        "last_target": h_star, "pilot": pilot, "captured_by": int(ev["robot"]), "group": members,
        "pilot_start_m": g_star, "nearest_member_m": m_star, "som_bottleneck_m": d_som, "optimal_bottleneck_m": d_opt,
        "pilot_path_m": L, "pilot_cruise_mps": cruise, "start_up_s": k_s * dt,
        "pilot_mean_speed_over_vmax": ((L - L_s) / moving_s / V) if moving_s > 0 else None,
        "path_over_geodesic": (L / g_star) if g_star > 0 else None,
    }


def mean_breakdown(rows: Sequence[Optional[dict]]) -> Optional[dict]:
    """Means over the cases with a breakdown: each term (s), the gap, each term's share of the
    mean gap, and how much of the gap the named terms account for."""
    got = [r for r in rows if r is not None]
    if not got:
        return None
    gap = float(np.mean([r["gap_s"] for r in got]))
    terms = {t: float(np.mean([r["terms_s"][t] for r in got])) for t in TERMS}
    ratios = {k: float(np.mean([r[k] for r in got if r[k] is not None]))
              for k in ("pilot_mean_speed_over_vmax", "path_over_geodesic")}
    return {"cases": len(got), "gap_s": gap, "mission_time_s": float(np.mean([r["mission_time_s"] for r in got])),
            "bound_time_s": float(np.mean([r["bound_time_s"] for r in got])), "terms_s": terms,
            "share": {t: (v / gap if gap else None) for t, v in terms.items()},
            "accounted": (math.fsum(terms.values()) / gap) if gap else None,
            "residual_s": float(np.mean([r["residual_s"] for r in got])), **ratios}
