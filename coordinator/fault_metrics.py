"""What each injected fault did, computed from the tick log (``metrics.json`` ``faults``).

For each fault: ``kind``, ``target``, ``at_s``, ``robots`` (who was hit), and, in seconds after
``at_s``:

- ``detected_after_s``: the first sign the system noticed: simworld dropped a hit robot (a
  ``death`` event), or any live robot reported an epoch newer than the newest at ``at_s``.
- ``recovered_after_s``:
  - kill/pause/cut of a pilot: every surviving member of its group (at ``at_s``) reports a pilot
    that is not a hit robot, in an epoch newer than at ``at_s`` (they acknowledge the new pilot);
  - kill/pause of another robot, and partitions: every live robot reports one and the same
    epoch, newer than at ``at_s`` and started after the fault ended (for partitions: after the
    heal; ``one_grouping_after_heal_s`` is that time measured from the heal).
- ``dropped_after_s``: when simworld dropped a hit robot (its liveliness was lost), if it did.
- garbage: no detection or recovery times (see ``messages.rejected_total``).
- ``spec``: the fault as given; network faults (loss, delay, cut, bandwidth) also get ``network``,
  what the network layer measured (``coordinator.runtime.netfaults``, attached by ``finish_run``).

In the processes runtime the log also carries wall-clock stamps, and each time above has a
``*_wall_s`` twin measured in wall seconds from the moment the fault was injected.
"""

from __future__ import annotations

from typing import Optional

from agent.core.epoch import epoch_counter


def fault_outcomes(header: dict, ticks: list[dict]) -> list[dict]:
    faults = []
    for i, rec in enumerate(ticks):
        for ev in rec["ev"]:
            if ev["kind"] == "fault":
                faults.append({**ev, "_index": i})
    out = []
    for f in faults:
        at = f["at_s"]
        hit = set(f.get("robots", []))
        dur = f.get("duration_s")
        row = {"kind": f["fault_kind"], "target": f["target"], "at_s": at, "duration_s": dur,
               "robots": sorted(hit), "detected_after_s": None, "recovered_after_s": None,
               "spec": f.get("spec")}
        before = [r for r in ticks if r["s"] < at - 1e-9]  # hit robots are gone from the fault tick
        after = [r for r in ticks if r["s"] > at + 1e-9]
        base_epoch = max((c[3] for r in before[-1:] for c in r["cmds"]), default=-1)
        group_members: set[int] = set()
        hit_pilot = False
        if before:
            last = before[-1]
            for c in last["cmds"]:
                if c[0] in hit and c[5]:
                    hit_pilot = True
                    group_members |= {d[0] for d in last["cmds"] if d[4] == c[4] and d[0] not in hit}
        if f["fault_kind"] == "garbage":
            out.append(row)
            continue
        wall0 = f.get("wall_s")

        def wall_after(rec_or_event):
            w = rec_or_event.get("wall_s")
            return None if w is None or wall0 is None else round(w - wall0, 3)

        for r in after:
            deaths = [e for e in r["ev"] if e["kind"] == "death" and e.get("robot") in hit]
            newer = any(epoch_counter(c[3]) > epoch_counter(base_epoch) for c in r["cmds"])
            if deaths or newer:
                row["detected_after_s"] = round(r["s"] - at, 3)
                row["detected_after_wall_s"] = wall_after(deaths[0] if deaths else r)
                break
        for r in ticks[max(f["_index"] - 1, 0):]:  # the drop may be logged next to the fault itself
            deaths = [e for e in r["ev"] if e["kind"] == "death" and e.get("robot") in hit]
            if deaths:
                row["dropped_after_s"] = round(deaths[0]["s"] - at, 3)
                row["dropped_after_wall_s"] = wall_after(deaths[0])
                break
        end_s = at + (dur or 0.0) if f["fault_kind"] == "partition" else at
        for r in after:
            if r["s"] < end_s - 1e-9 or not r["cmds"]:
                continue
            cmds = {c[0]: c for c in r["cmds"]}
            if hit_pilot and f["fault_kind"] in ("kill", "pause", "cut"):
                members = [m for m in group_members if m in cmds]
                ok = members and all(cmds[m][6] >= 0 and cmds[m][6] not in hit
                                     and epoch_counter(cmds[m][3]) > epoch_counter(base_epoch)
                                     for m in members)
            else:
                live = {p[0] for p in r["poses"]} - (hit if f["fault_kind"] == "kill" else set())
                epochs = {cmds[m][3] for m in live if m in cmds}
                ok = (len(epochs) == 1 and epoch_counter(next(iter(epochs))) > epoch_counter(base_epoch)
                      and live <= set(cmds))
                if ok and f["fault_kind"] == "partition":
                    started = _epoch_start(ticks, next(iter(epochs)))
                    ok = started is not None and started >= end_s - 1e-9
            if ok:
                row["recovered_after_s"] = round(r["s"] - at, 3)
                row["recovered_after_wall_s"] = wall_after(r)
                if f["fault_kind"] == "partition":
                    row["one_grouping_after_heal_s"] = round(r["s"] - end_s, 3)
                break
        row["pilot_hit"] = hit_pilot
        out.append(row)
    return out


def _epoch_start(ticks: list[dict], epoch: int) -> Optional[float]:
    for r in ticks:
        if any(c[3] == epoch for c in r["cmds"]):
            return r["s"]
    return None
