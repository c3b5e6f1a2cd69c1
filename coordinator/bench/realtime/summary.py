"""A scenario's runs summed up (``summarise``) and the bench's markdown table (``format_table``)."""

from __future__ import annotations

from typing import Optional

from coordinator.bench.realtime.runs import AGE_LABELS


def _mean(xs: list) -> Optional[float]:
    xs = [x for x in xs if x is not None]
    return sum(xs) / len(xs) if xs else None


def _max(xs: list) -> Optional[float]:
    return max((x for x in xs if x is not None), default=None)


def summarise(lockstep: dict, runs: list[dict]) -> dict:
    """The summary of one scenario's real-time ``runs`` against its ``lockstep`` reference (and
    each run's ``mission_ratio`` set on it)."""
    ref = lockstep.get("mission_time_s")
    for r in runs:
        mt = r["mission_time_s"]
        r["mission_ratio"] = mt / ref if (mt is not None and ref) else None
    ages: dict[str, int] = {label: 0 for label in AGE_LABELS}
    for r in runs:
        for label, v in (r.get("beacon_age") or {}).items():
            ages[label] = ages.get(label, 0) + v
    n_age = sum(ages.values())
    return {
        "runs": len(runs), "successes": sum(r["success"] for r in runs),
        "foraged": sum(bool(r["all_foraged"]) for r in runs),
        "errors": sum(1 for r in runs if r.get("error")),
        "robot_collisions": sum(r["robot_collisions"] for r in runs),
        "obstacle_collisions": sum(r["obstacle_collisions"] for r in runs),
        "min_separation_m": min((r["min_separation_m"] for r in runs if r["min_separation_m"] is not None), default=None),
        "violations": sum(r["violation_count"] for r in runs),
        "late_tick_fraction_mean": _mean([r["late_tick_fraction"] for r in runs]),
        "late_tick_fraction_max": _max([r["late_tick_fraction"] for r in runs]),
        "late_command_fraction_mean": _mean([r["late_command_fraction"] for r in runs]),
        "mission_time_s_mean": _mean([r["mission_time_s"] for r in runs]),
        "mission_time_s_max": _max([r["mission_time_s"] for r in runs]),
        "lockstep_mission_time_s": ref,
        "mission_ratio_mean": _mean([r.get("mission_ratio") for r in runs]),
        "mission_ratio_max": _max([r.get("mission_ratio") for r in runs]),
        "beacon_age": ages,
        "beacon_age_fraction": {k: v / n_age for k, v in ages.items()} if n_age else None,
        "held_fraction_mean": _mean([r.get("held_fraction") for r in runs]),
        "capped_fraction_mean": _mean([r.get("capped_fraction") for r in runs]),
    }


def pct(x: Optional[float], digits: int = 1) -> str:
    return "-" if x is None else f"{100 * x:.{digits}f} %"


def num(x: Optional[float], fmt: str = "{:.1f}") -> str:
    return "-" if x is None else fmt.format(x)


def format_table(result: dict) -> str:
    """The bench's table (markdown, for ``realtime.md`` and the README), one row per scenario."""
    hog = " (with a CPU hog)" if result["config"]["hog"] else ""
    lines = [f"Real-time runs{hog}: {result['config']['runs']} per scenario; mission time against lockstep's.",
             "",
             "| scenario | robots | success | collisions (robot / obstacle) | min sep | check violations | "
             "late ticks (mean / max) | mission time (mean / max) | lockstep | ratio (mean / max) | "
             "beacon age at use: 0 / 1 / 2 / 3-4 / 5+ / newer | held / capped decisions |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, sc in result["scenarios"].items():
        s = sc["summary"]
        if not s:
            continue
        a = s["beacon_age_fraction"]
        ages = " / ".join(pct(a[k], 0) for k in ("0", "1", "2", "3-4", "5+", "newer")) if a else "-"
        lines.append(
            f"| {name} | {sc['robots']} | {s['successes']}/{s['runs']} | {s['robot_collisions']} / "
            f"{s['obstacle_collisions']} | {num(s['min_separation_m'], '{:.2f} m')} | {s['violations']} | "
            f"{pct(s['late_tick_fraction_mean'])} / {pct(s['late_tick_fraction_max'])} | "
            f"{num(s['mission_time_s_mean'], '{:.1f} s')} / {num(s['mission_time_s_max'], '{:.1f} s')} | "
            f"{num(s['lockstep_mission_time_s'], '{:.1f} s')} | {num(s['mission_ratio_mean'], '{:.2f}')} / "
            f"{num(s['mission_ratio_max'], '{:.2f}')} | {ages} | {pct(s['held_fraction_mean'])} / "
            f"{pct(s['capped_fraction_mean'])} |")
    return "\n".join(lines) + "\n"
