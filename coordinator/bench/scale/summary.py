"""The targets ``shoal bench scale`` checks over its sizes (``scale.json`` ``targets``):

- lockstep, 100 robots: at least 10 ticks per wall second;
- real time, 50 robots: 10 Hz (>= 9.5 ticks/s) with under 5 % late ticks;
- a steady-state gossip payload (nothing in flight) stays within
  ``agent.core.gossip.quiet_payload_bound_bytes(TARGETS)`` whatever N is;
- bytes out per robot tick (steady window) grow by at most 25 % from the smallest to the largest N.
"""

from __future__ import annotations

from typing import Optional

from agent.core.gossip import quiet_payload_bound_bytes
from coordinator.bench.scale.scenario import TARGETS


def steady_or_run(r: dict, k: str) -> tuple[Optional[float], bool]:
    """A steady-window rate, or the whole-run one (flagged) when the run never reached the window."""
    v = r.get(k)
    if v is None and k.startswith("steady_"):
        return r.get(k[len("steady_"):]), True
    return v, False


def targets_of(rows: list[dict], clock: str) -> dict:
    """{target name: {"measured", "met", ...}} of the sizes in ``rows`` (module doc)."""
    by_n = {r["robots"]: r for r in rows}
    out = {}
    if clock == "lockstep" and 100 in by_n:
        v = by_n[100].get("ticks_per_s")
        out["lockstep_100_robots_ticks_per_s>=10"] = {"measured": v, "met": v is not None and v >= 10}
    if clock == "realtime" and 50 in by_n:
        r = by_n[50]
        ok = (r.get("late_tick_fraction") is not None and r["late_tick_fraction"] < 0.05
              and (r.get("ticks_per_s") or 0) >= 9.5)
        out["realtime_50_robots_10Hz_late<5%"] = {"measured": {"ticks_per_s": r.get("ticks_per_s"),
                                                               "late_tick_fraction": r.get("late_tick_fraction")},
                                                  "met": ok}
    quiet = [(r["robots"], r.get("steady_gossip_quiet_bytes_per_beacon")) for r in rows]
    quiet = [q for q in quiet if q[1] is not None]
    if quiet:
        bound = quiet_payload_bound_bytes(TARGETS)
        out["gossip_steady_state_bytes_bounded_independent_of_N"] = {
            "measured": {str(n): round(v, 1) for n, v in quiet}, "bound_bytes": bound,
            "note": "a beacon's gossip with nothing in flight (digest + one heartbeat per pilot and the root); "
                    "censuses (membership events) are counted in steady_gossip_census_bytes_per_robot_tick",
            "met": all(v <= bound for _n, v in quiet)}
    vals = [(r["robots"], *steady_or_run(r, "steady_bytes_out_per_robot_tick")) for r in rows]
    vals = [v for v in vals if v[1]]
    if len(vals) >= 2:
        ratio = vals[-1][1] / vals[0][1]
        out["bytes_out_per_robot_tick_not_growing"] = {
            "measured": {str(n) + ("*" if whole else ""): round(v, 1) for n, v, whole in vals},
            "note": "steady window; * = whole run (that run never reached the window)",
            "ratio_largest_to_smallest_N": round(ratio, 3), "met": ratio <= 1.25}
    return out
