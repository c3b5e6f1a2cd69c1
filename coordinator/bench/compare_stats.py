"""The numbers of ``shoal bench compare``: each arm's means, its ratios to FIRA and to the bound
over every case, and the honest ones over the cases both it and FIRA forage.

An *arm* is a method under a parameter preset: ``fira``, ``shoal`` (the paper preset) and
``shoal_<preset>`` for another preset (``arm_label``). A case an arm does not forage counts its
``max_time_s`` as its mission and arrival times in the all-case means (``MISSION_TIME_NOTE``):
such means reward the method that fails less, so ``both_foraged`` restricts each shoal arm and
FIRA to the cases both forage and counts, case by case, which is faster (per-case wins).
"""

from __future__ import annotations

import math
from typing import Optional, Sequence

import numpy as np

__all__ = ["arm_label", "MISSION_TIME_NOTE", "method_means", "both_foraged", "all_case_ratios", "failures",
           "ratio", "mean"]

MISSION_TIME_NOTE = ("mean mission_time_s (and mean_arrival_time_s) over all cases counts a case the method did not "
                     "forage as the case's max_time_s; mean_travel_m counts such a case's travel until the run ended; "
                     "mean_over_foraged averages over the method's foraged cases only; both_foraged compares an arm "
                     "with FIRA over the cases both foraged")


def arm_label(preset: str) -> str:
    """The arm of the shoal method under ``preset``: ``shoal`` for the paper, else ``shoal_<preset>``."""
    return "shoal" if preset == "paper" else f"shoal_{preset}"


def mean(values: Sequence[float]) -> Optional[float]:
    return float(np.mean(values)) if len(values) else None


def ratio(a: Optional[float], b: Optional[float]) -> Optional[float]:
    if a is None or b is None or b == 0 or not math.isfinite(a) or not math.isfinite(b):
        return None
    return a / b


def method_means(rows: list[dict], arm: str) -> dict:
    """Means of one arm over all cases (a failure counted as in the module doc) and over its
    foraged cases."""
    runs = [(r[arm], r["max_time_s"]) for r in rows]
    foraged = [m for m, _ in runs if m["all_foraged"]]
    return {
        "mean_travel_m": mean([m["mean_travel_m"] for m, _ in runs]),
        "mission_time_s": mean([m["mission_time_s"] if m["all_foraged"] else t for m, t in runs]),
        "mean_arrival_time_s": mean([m["mean_arrival_time_s"] if m["all_foraged"] else t for m, t in runs]),
        "mean_over_foraged": {"mean_travel_m": mean([m["mean_travel_m"] for m in foraged]),
                              "mission_time_s": mean([m["mission_time_s"] for m in foraged]),
                              "mean_arrival_time_s": mean([m["mean_arrival_time_s"] for m in foraged])},
        "foraged_cases": len(foraged),
        "collision_free_foraged_cases": sum(1 for m in foraged
                                            if m["obstacle_collisions"] == 0 and m["robot_collisions"] == 0),
        "collisions": sum(m["obstacle_collisions"] + m["robot_collisions"] for m, _ in runs),
    }


def failures(rows: list[dict], arm: str) -> int:
    """Cases the arm did not forage."""
    return sum(1 for r in rows if not r[arm]["all_foraged"])


def both_foraged(rows: list[dict], arm: str, other: str = "fira") -> dict:
    """``arm`` against ``other`` over the cases both foraged: each one's means (travel, mission
    time, per-robot arrival time), their ratios, the bound's, per-case wins (strictly faster,
    strictly shorter travel) and the cases."""
    both = [r for r in rows if r[arm]["all_foraged"] and r[other]["all_foraged"]]

    def means(who: str) -> dict:
        return {k: mean([r[who][k] for r in both]) for k in ("mean_travel_m", "mission_time_s", "mean_arrival_time_s")}

    a, b = means(arm), means(other)
    bound = {k: mean([r["bound"][k] for r in both]) for k in ("mean_travel_m", "mission_time_s")}
    return {
        "cases": len(both), "case_ids": [r["case"] for r in both],
        arm: a, other: b, "bound": bound,
        "travel": ratio(a["mean_travel_m"], b["mean_travel_m"]),
        "time": ratio(a["mission_time_s"], b["mission_time_s"]),
        "arrival_time": ratio(a["mean_arrival_time_s"], b["mean_arrival_time_s"]),
        "bound_time": ratio(a["mission_time_s"], bound["mission_time_s"]),
        "bound_travel": ratio(a["mean_travel_m"], bound["mean_travel_m"]),
        "wins_time": sum(1 for r in both if r[arm]["mission_time_s"] < r[other]["mission_time_s"]),
        "wins_travel": sum(1 for r in both if r[arm]["mean_travel_m"] < r[other]["mean_travel_m"]),
        "wins_arrival_time": sum(1 for r in both if r[arm]["mean_arrival_time_s"] < r[other]["mean_arrival_time_s"]),
    }


def all_case_ratios(mean_of: dict, arm: str, other: str = "fira") -> dict:
    """``arm`` over ``other`` and over the bound, of the all-case means (module doc)."""
    a, b, bd = mean_of[arm], mean_of[other], mean_of["bound"]
    return {"vs_" + other: {"travel": ratio(a["mean_travel_m"], b["mean_travel_m"]),
                            "time": ratio(a["mission_time_s"], b["mission_time_s"]),
                            "arrival_time": ratio(a["mean_arrival_time_s"], b["mean_arrival_time_s"])},
            "vs_bound": {"travel": ratio(a["mean_travel_m"], bd["mean_travel_m"]),
                         "time": ratio(a["mission_time_s"], bd["mission_time_s"])}}
