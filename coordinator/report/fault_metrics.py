"""What each injected fault did, computed from the tick log (``metrics.json`` ``faults``).

For each fault of the run (the header's ``fault_plan``, every ``--fault``): ``kind``, ``target``,
``at_s``, ``robots`` (who was hit), ``applied`` (False, with ``not_applied`` saying why, for a
fault that did nothing: its time came after the end of the run, or a kill/pause found no running
robot to hit, e.g. ``kill:pilot`` with no pilot or ``kill:r3`` after r3 died), and, in seconds
after ``at_s``:

- ``detected_after_s``: the first sign the system noticed: simworld dropped a hit robot (a
  ``death`` event), or any live robot reported an epoch newer than the newest at ``at_s``.
- ``recovered_after_s``:
  - kill/pause of a pilot: every surviving member of its group (at ``at_s``) reports a pilot
    that is not a hit robot, in an epoch newer than at ``at_s`` (they acknowledge the new pilot);
  - kill/pause of another robot, and partitions: every live robot reports one and the same
    epoch, newer than at ``at_s`` and started after the fault ended (for partitions: after the
    heal; ``one_grouping_after_heal_s`` is that time measured from the heal).
- ``dropped_after_s``: when simworld dropped a hit robot (its liveliness was lost), if it did.
- garbage: no detection or recovery times (see ``messages.rejected_total``).

In the processes runtime the log also carries wall-clock stamps, and each time above has a
``*_wall_s`` twin measured in wall seconds from the moment the fault was injected.
"""

from __future__ import annotations

from typing import Optional, Sequence

from agent.core.epoch import epoch_counter
from coordinator.runtime.faults import NETWORK_KINDS, PROCESS_TARGETS
from wire.ticklog import TickRecord

ROBOT_KINDS = ("kill", "pause", *NETWORK_KINDS)  # faults that hit robots: none hit, nothing done


def fault_outcomes(header: dict, ticks: list[dict], end: Optional[dict] = None) -> list[dict]:
    """One row per ``fault`` event of the tick records ``ticks`` (module doc), in log order, then
    one per planned fault that never started (``never_applied``)."""
    recs = [TickRecord.of(rec) for rec in ticks]
    faults = [(i, ev) for i, rec in enumerate(recs) for ev in rec.events if ev["kind"] == "fault"]
    return [_outcome(recs, i, f) for i, f in faults] + never_applied(header, [f for _i, f in faults], recs, end)


def never_applied(header: dict, started: list[dict], recs: Sequence[TickRecord], end: Optional[dict]) -> list[dict]:
    """Rows for the faults of the header's ``fault_plan`` that never started: the run ended (or
    its log stops) before their time."""
    from coordinator.runtime.faults import parse_fault

    left: dict[str, int] = {}
    for f in started:
        left[f.get("spec", "")] = left.get(f.get("spec", ""), 0) + 1
    last_s = end["s"] if end is not None else (recs[-1].time_s if recs else 0.0)
    how = "the run ended" if end is not None else "the log stops"
    rows = []
    for spec in header.get("fault_plan") or []:
        if left.get(spec, 0) > 0:
            left[spec] -= 1
            continue
        try:
            f = parse_fault(spec)
        except ValueError:
            rows.append({"spec": spec, "applied": False, "not_applied": "not a fault spec this version reads"})
            continue
        rows.append({"kind": f.kind, "target": f.target, "at_s": f.at_s, "duration_s": f.duration_s,
                     "robots": [], "applied": False, "detected_after_s": None, "recovered_after_s": None,
                     "spec": spec, "not_applied": f"{how} at {last_s:g} s, before {f.at_s:g} s"})
    return rows


def _outcome(recs: Sequence[TickRecord], index: int, f: dict) -> dict:
    """What the fault ``f``, logged with ``recs[index]``, did."""
    at = f["at_s"]
    hit = set(f.get("robots", []))
    row = {"kind": f["fault_kind"], "target": f["target"], "at_s": at, "duration_s": f.get("duration_s"),
           "robots": sorted(hit), "applied": True, "detected_after_s": None, "recovered_after_s": None,
           "spec": f.get("spec")}
    if f["fault_kind"] in ROBOT_KINDS and not hit and f["target"] not in PROCESS_TARGETS:
        row["applied"] = False
        row["not_applied"] = (f"no running robot was {f['target']} at {at:g} s" if f["target"].startswith("pilot")
                              else f"robot {f['target'][1:]} was not running at {at:g} s"
                              if f["target"].startswith("r") else f"no running robot at {at:g} s")
        return row
    if f["fault_kind"] == "garbage":
        return row
    before = [r for r in recs if r.time_s < at - 1e-9]  # hit robots are gone from the fault tick
    after = [r for r in recs if r.time_s > at + 1e-9]
    base_epoch = max((c.epoch for r in before[-1:] for c in r.cmds), default=-1)
    group_members: set[int] = set()
    hit_pilot = False
    if before:
        last = before[-1]
        for c in last.cmds:
            if c.robot in hit and c.is_pilot:
                hit_pilot = True
                group_members |= {d.robot for d in last.cmds if d.group == c.group and d.robot not in hit}
    wall0 = f.get("wall_s")

    def wall_after(rec_or_event) -> Optional[float]:
        w = rec_or_event.wall_s if isinstance(rec_or_event, TickRecord) else rec_or_event.get("wall_s")
        return None if w is None or wall0 is None else round(w - wall0, 3)

    for r in after:
        deaths = _deaths_of(r, hit)
        if deaths or any(epoch_counter(c.epoch) > epoch_counter(base_epoch) for c in r.cmds):
            row["detected_after_s"] = round(r.time_s - at, 3)
            row["detected_after_wall_s"] = wall_after(deaths[0] if deaths else r)
            break
    for r in recs[max(index - 1, 0):]:  # the drop may be logged next to the fault itself
        deaths = _deaths_of(r, hit)
        if deaths:
            row["dropped_after_s"] = round(deaths[0]["s"] - at, 3)
            row["dropped_after_wall_s"] = wall_after(deaths[0])
            break
    end_s = at + (f.get("duration_s") or 0.0) if f["fault_kind"] == "partition" else at
    for r in after:
        if r.time_s < end_s - 1e-9 or not r.cmds:
            continue
        if _recovered(recs, r, f["fault_kind"], hit, hit_pilot, group_members, base_epoch, end_s):
            row["recovered_after_s"] = round(r.time_s - at, 3)
            row["recovered_after_wall_s"] = wall_after(r)
            if f["fault_kind"] == "partition":
                row["one_grouping_after_heal_s"] = round(r.time_s - end_s, 3)
            break
    row["pilot_hit"] = hit_pilot
    return row


def _deaths_of(rec: TickRecord, hit: set[int]) -> list[dict]:
    return [e for e in rec.events if e["kind"] == "death" and e.get("robot") in hit]


def _recovered(recs: Sequence[TickRecord], r: TickRecord, kind: str, hit: set[int], hit_pilot: bool,
               group_members: set[int], base_epoch: int, end_s: float) -> bool:
    """Whether tick ``r`` shows the recovery of the module doc."""
    cmds = {c.robot: c for c in r.cmds}

    def newer(epoch: int) -> bool:
        return epoch_counter(epoch) > epoch_counter(base_epoch)

    if hit_pilot and kind in ("kill", "pause", "cut"):
        members = [m for m in group_members if m in cmds]
        return bool(members) and all(cmds[m].pilot_id >= 0 and cmds[m].pilot_id not in hit and newer(cmds[m].epoch)
                                     for m in members)
    live = {p.robot for p in r.poses} - (hit if kind == "kill" else set())
    epochs = {cmds[m].epoch for m in live if m in cmds}
    ok = len(epochs) == 1 and newer(next(iter(epochs))) and live <= set(cmds)
    if ok and kind == "partition":
        started = _epoch_start(recs, next(iter(epochs)))
        ok = started is not None and started >= end_s - 1e-9
    return ok


def _epoch_start(recs: Sequence[TickRecord], epoch: int) -> Optional[float]:
    return next((r.time_s for r in recs if any(c.epoch == epoch for c in r.cmds)), None)
