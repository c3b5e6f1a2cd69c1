"""``shoal bench reelect``: how fast does a group acknowledge a new pilot after its pilot dies?

``trials`` runs of ``paper-4.2`` with ``--fault kill:pilot@4`` (SIGKILL of group 0's pilot at
t = 4 s in the processes runtime), seed ``1 + i`` for trial ``i``. Per trial, from
``metrics.json`` ``faults`` (``coordinator.report.fault_metrics``):

- ``recovered_after_s``: simulated seconds from the fault until every surviving member of the
  dead pilot's group reports a pilot that is not the dead robot, in a newer epoch (they
  acknowledge the new pilot); ``recovered_after_wall_s``: the same in wall seconds from the
  moment the coordinator sent SIGKILL (processes runtime only);
- ``detected_after_s`` / ``dropped_after_s`` (simworld dropped the dead robot), with wall twins;
- ``all_foraged``, ``mission_time_s``, ``end_reason``;
- ``violations``: ``coordinator.check.invariants.check_run`` of the run dir (the first 20),
  ``violation_count``.

Percentiles are nearest-rank over the trials whose pilot was hit and that recovered (with 20
trials p99 is the maximum); a hit trial that never recovered counts as infinitely slow for the
target (``within 1 s``). Writes ``reelect.json`` and ``reelect.png``; trial run dirs are
``<out>/trial-<i>/``.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path
from typing import Optional

from coordinator.bench.harness import BenchOutput, progress, pyplot, run_case
from coordinator.check.invariants import check_run
from simworld.scenario import load_scenario

SCENARIO = "paper-4.2"
FAULT = "kill:pilot@4"
TARGET_S = 1.0


def nearest_rank(values: list[float], q: float) -> Optional[float]:
    """Nearest-rank percentile (q in 0..1) of ``values``; None if empty."""
    if not values:
        return None
    xs = sorted(values)
    k = max(math.ceil(q * len(xs)) - 1, 0)
    return xs[min(k, len(xs) - 1)]


def _check(run_dir: Path) -> list[str]:
    try:
        return [str(v) for v in check_run(run_dir)]
    except Exception as exc:  # a crash of the checker is worth seeing, not fatal to the bench
        return [f"check_run raised {type(exc).__name__}: {exc}"]


def run_trial(i: int, out_dir: Path, runtime: str, clock: str = "lockstep",
              max_time_s: Optional[float] = None) -> dict:
    seed = 1 + i
    scenario = dataclasses.replace(load_scenario(SCENARIO), seed=seed)
    if max_time_s is not None:
        scenario = dataclasses.replace(scenario, max_time_s=float(max_time_s))
    run_dir = out_dir / f"trial-{i:02d}"
    t0 = time.monotonic()
    row: dict = {"trial": i, "seed": seed, "run_dir": str(run_dir), "error": None}
    run_dir, metrics, error = run_case(scenario, run_dir, ["bench", "reelect", str(i)], runtime=runtime,
                                       faults=[FAULT], clock=clock)
    if error is not None:
        row.update(error=error, wall_s=round(time.monotonic() - t0, 1))
        return row
    faults = metrics.get("faults") or []
    f = faults[0] if faults else {}
    row.update({
        "wall_s": round(time.monotonic() - t0, 1),
        "end_reason": metrics.get("end_reason"),
        "all_foraged": metrics.get("all_foraged"),
        "mission_time_s": metrics.get("mission_time_s"),
        "fault_applied": bool(faults),
        "killed": f.get("robots"),
        "pilot_hit": f.get("pilot_hit"),
        "detected_after_s": f.get("detected_after_s"),
        "detected_after_wall_s": f.get("detected_after_wall_s"),
        "dropped_after_s": f.get("dropped_after_s"),
        "dropped_after_wall_s": f.get("dropped_after_wall_s"),
        "recovered_after_s": f.get("recovered_after_s"),
        "recovered_after_wall_s": f.get("recovered_after_wall_s"),
        "late_commands": metrics.get("late_commands"),
        "epochs": len(metrics.get("groups", [])),
    })
    violations = _check(run_dir)
    row["violations"] = violations[:20]
    row["violation_count"] = len(violations)
    return row


def _stats(rows: list[dict], key: str) -> dict:
    vals = [r[key] for r in rows if r.get(key) is not None]
    return {"n": len(vals), "p50": nearest_rank(vals, 0.5), "p99": nearest_rank(vals, 0.99),
            "max": max(vals) if vals else None, "min": min(vals) if vals else None}


def plot_reelect(rows: list[dict], path: Path) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 3.4))
    idx = [r["trial"] for r in rows]
    sim = [r.get("recovered_after_s") if r.get("recovered_after_s") is not None else float("nan") for r in rows]
    wall = [r.get("recovered_after_wall_s") if r.get("recovered_after_wall_s") is not None else float("nan")
            for r in rows]
    ax.plot(idx, sim, "o", label="simulated s")
    ax.plot(idx, wall, "x", label="wall s")
    miss = [r["trial"] for r in rows if r.get("pilot_hit") and r.get("recovered_after_s") is None]
    if miss:
        ax.plot(miss, [0] * len(miss), "rv", label="never recovered")
    ax.axhline(TARGET_S, color="k", ls=":", lw=1, label="target 1 s")
    ax.set_xlabel("trial (seed = trial + 1)")
    ax.set_ylabel("fault -> every member acks new pilot")
    ax.set_ylim(bottom=0)
    ax.set_title(f"{SCENARIO}, {FAULT}")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_reelect(out_dir: Path, trials: int = 20, runtime: str = "processes", clock: str = "lockstep",
                max_time_s: Optional[float] = None) -> dict:
    """Run the trials; print and write the results (module doc); returns ``reelect.json``'s
    content. ``max_time_s`` (tests) cuts each run short: recovery is measured, foraging is not."""
    out = BenchOutput(out_dir)
    rows = []
    progress(f"bench reelect: {trials} trials of {SCENARIO} --fault {FAULT} ({runtime}, {clock})")
    for i in range(trials):
        row = run_trial(i, out.dir, runtime, clock, max_time_s)
        rows.append(row)
        progress(f"  trial {i:2d} seed {row['seed']:2d}: killed {row.get('killed')} pilot_hit {row.get('pilot_hit')} "
                 f"recovered {row.get('recovered_after_s')} s (wall {row.get('recovered_after_wall_s')} s), "
                 f"dropped {row.get('dropped_after_s')} s, all_foraged {row.get('all_foraged')}, "
                 f"violations {row.get('violation_count')}, wall {row.get('wall_s')} s"
                 + (f", ERROR {row['error']}" if row.get("error") else ""))
    summary = _summary(rows, trials)
    _print_summary(summary)
    result = {"scenario": SCENARIO, "fault": FAULT, "runtime": runtime, "clock": clock,
              "max_time_s": max_time_s, "summary": summary, "rows": rows}
    out.write_json("reelect.json", result)
    out.write_figure("reelect.png", lambda path: plot_reelect(rows, path))
    return result


def _summary(rows: list[dict], trials: int) -> dict:
    """Recovery percentiles over the hit trials, foraging, ``shoal check`` and the 1 s target."""
    hit = [r for r in rows if r.get("pilot_hit")]
    not_recovered = [r["trial"] for r in hit if r.get("recovered_after_s") is None]
    sim = _stats(hit, "recovered_after_s")
    wall = _stats(hit, "recovered_after_wall_s")
    viol = [r["violation_count"] for r in rows if r.get("violation_count") is not None]
    summary = {
        "trials": trials, "pilot_hit": len(hit), "not_recovered": not_recovered,
        "errors": [r["trial"] for r in rows if r.get("error")],
        "recovered_after_s": sim, "recovered_after_wall_s": wall,
        "detected_after_s": _stats(hit, "detected_after_s"),
        "dropped_after_wall_s": _stats(hit, "dropped_after_wall_s"),
        "all_foraged": sum(1 for r in rows if r.get("all_foraged")),
        "violations_total": sum(viol) if rows else None,
        "runs_with_violations": sum(1 for v in viol if v),
    }
    ok_sim = not not_recovered and sim["p99"] is not None and sim["p99"] <= TARGET_S
    ok_wall = not not_recovered and wall["p99"] is not None and wall["p99"] <= TARGET_S
    summary["target_within_1s"] = {"sim_met": ok_sim, "wall_met": ok_wall if wall["n"] else None}
    return summary


def _print_summary(summary: dict) -> None:
    def fmt(s):
        return "-" if s is None else f"{s:.3f}"

    sim, wall, trials = summary["recovered_after_s"], summary["recovered_after_wall_s"], summary["trials"]
    target = summary["target_within_1s"]
    print(f"acknowledgement of the new pilot after {FAULT}, over {sim['n']} recovered of {summary['pilot_hit']} "
          "hit trials:")
    for label, st in (("simulated:", sim), ("wall:     ", wall)):
        print(f"  {label} p50 {fmt(st['p50'])} s  p99 {fmt(st['p99'])} s  "
              f"(min {fmt(st['min'])}, max {fmt(st['max'])})")
    print(f"  not recovered: {summary['not_recovered'] or 'none'}; all foraged {summary['all_foraged']}/{trials}; "
          f"shoal check: {summary['runs_with_violations']} of {trials} runs with violations "
          f"({summary['violations_total']} in all)")
    print(f"  target within {TARGET_S:g} s: simulated {'MET' if target['sim_met'] else 'NOT MET'}, wall "
          f"{'-' if not wall['n'] else ('MET' if target['wall_met'] else 'NOT MET')}")
