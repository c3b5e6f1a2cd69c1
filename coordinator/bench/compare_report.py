"""What ``shoal bench compare`` writes for people: ``compare.md`` (the honest ratios first, then
Table 1 over every case, where the mission time goes, the per-case table) and its figures
``compare.png`` (per-case travel and time) and ``compare_breakdown.png`` (the breakdown of
``coordinator.bench.breakdown`` per case and on average). Rendering only: the numbers are
``compare.json``'s.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np

from coordinator.bench.breakdown import TERMS
from coordinator.bench.harness import pyplot

__all__ = ["render_md", "plot_compare", "plot_breakdown", "TERM_NAMES"]

TERM_NAMES = {"bound_metric": "bound's octile metric", "assignment": "assignment (SOM vs bottleneck-optimal)",
              "last_group": "last group nearer than the SOM's bottleneck", "pilot_choice": "pilot choice",
              "start_up": "start-up", "path": "path (vs continuum geodesic)", "speed": "speed (below V_max)",
              "waiting": "waiting (guard, group)"}
_COLOURS = {"bound_metric": "tab:gray", "assignment": "tab:purple", "last_group": "tab:pink",
            "pilot_choice": "tab:red", "start_up": "tab:olive", "path": "tab:green", "speed": "tab:blue",
            "waiting": "tab:orange"}


def _fmt(v: Optional[float], unit: str = "", nd: int = 1) -> str:
    return "—" if v is None else f"{v:.{nd}f}{unit}"


def _shoal_arms(result: dict) -> list[str]:
    return [a for a in result["arms"] if a != "fira"]


def _honest(result: dict) -> list[str]:
    n = result["n_cases"]
    lines = ["## Over the cases both methods forage", "",
             "| arm | cases | mission time (arm / FIRA) | ratio | travel (arm / FIRA) | ratio "
             "| per-robot arrival (arm / FIRA) | ratio | faster in | shorter travel in | arm / bound (time) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for arm in _shoal_arms(result):
        b = result["both_foraged"][arm]
        a, f = b[arm], b["fira"]
        lines.append(
            f"| {arm} | {b['cases']}/{n} | {_fmt(a['mission_time_s'], ' s')} / {_fmt(f['mission_time_s'], ' s')} "
            f"| **{_fmt(b['time'], '', 2)}** | {_fmt(a['mean_travel_m'], ' m')} / {_fmt(f['mean_travel_m'], ' m')} "
            f"| **{_fmt(b['travel'], '', 2)}** | {_fmt(a['mean_arrival_time_s'], ' s')} / "
            f"{_fmt(f['mean_arrival_time_s'], ' s')} | {_fmt(b['arrival_time'], '', 2)} "
            f"| {b['wins_time']}/{b['cases']} | {b['wins_travel']}/{b['cases']} | {_fmt(b['bound_time'], '', 2)} |")
    fails = ", ".join(f"{arm} {result['failures'][arm]}" for arm in result["arms"])
    lines += ["", f"Cases not foraged (of {n}): {fails}. A FIRA robot arrives at the last capture (it has no "
                  "group); a shoal robot when its group's target is captured.", ""]
    return lines


def _table1(result: dict) -> list[str]:
    mean, n = result["mean"], result["n_cases"]
    lines = ["## Table 1 over every case", "", "| Method | Average travel distance | Foraging time | foraged "
             "| collisions |", "|---|---|---|---|---|"]
    for arm in result["arms"]:
        m = mean[arm]
        lines.append(f"| {arm} | {_fmt(m['mean_travel_m'], ' m')} | {_fmt(m['mission_time_s'], ' s')} "
                     f"| {m['foraged_cases']}/{n} | {m['collisions']} |")
    bd = mean["bound"]
    lines.append(f"| Lower bound | {_fmt(bd['mean_travel_m'], ' m')} | {_fmt(bd['mission_time_s'], ' s')} | | |")
    for arm in _shoal_arms(result):
        r = result["ratios"][arm]
        lines.append(f"| {arm} / FIRA | {_fmt(r['vs_fira']['travel'], '', 2)} | {_fmt(r['vs_fira']['time'], '', 2)} "
                     "| | |")
        lines.append(f"| {arm} / bound | {_fmt(r['vs_bound']['travel'], '', 2)} "
                     f"| {_fmt(r['vs_bound']['time'], '', 2)} | | |")
    paper = result["paper"]
    lines += [f"| *paper, Table 1: proposed / FIRA* | *{paper['shoal']['mean_travel_m']} / "
              f"{paper['fira']['mean_travel_m']} = {paper['ratios']['travel']:.2f}* | *{paper['shoal']['mission_time_s']}"
              f" / {paper['fira']['mission_time_s']} = {paper['ratios']['time']:.2f}* | | |", "",
              f"{result['mission_time_note']} (max_time_s = {result['max_time_s']:g} s).", "",
              "Lower bounds: coverage-constrained min-sum assignment (mean travel) and bottleneck assignment / V_max "
              "(mission time), on obstacle-aware octile grid distances minus d_f (coordinator/bench/bounds.py).", ""]
    return lines


def _breakdown(result: dict) -> list[str]:
    arms = [a for a in _shoal_arms(result) if result["breakdown"].get(a)]
    if not arms:
        return []
    lines = ["## Where the mission time goes", "",
             "Each foraged case's mission time minus its bound, split into terms measured from the tick log of the "
             "last group's pilot (coordinator/bench/breakdown.py): they telescope, so they sum to the gap. "
             "Mean seconds over the arm's foraged cases, and in per cent of the mean bound (so the terms add up "
             "to mission time / bound - 1; compare.json has each term's share of the gap too).", "",
             "| term | " + " | ".join(f"{a} (s) | % of bound" for a in arms) + " |",
             "|---|" + "---|---|" * len(arms)]
    for t in TERMS:
        lines.append(f"| {TERM_NAMES[t]} | " + " | ".join(
            f"{result['breakdown'][a]['terms_s'][t]:+.2f} | "
            f"{100 * result['breakdown'][a]['terms_s'][t] / result['breakdown'][a]['bound_time_s']:+.1f} %"
            for a in arms) + " |")
    lines.append("| **gap to the bound** | " + " | ".join(
        f"**{result['breakdown'][a]['gap_s']:.2f}** | {100 * (result['breakdown'][a]['accounted'] or 0):.0f} % "
        "accounted" for a in arms) + " |")
    lines.append("| mission time / bound | " + " | ".join(
        f"{result['breakdown'][a]['mission_time_s']:.1f} s / {result['breakdown'][a]['bound_time_s']:.1f} s | "
        f"({result['breakdown'][a]['cases']} cases)" for a in arms) + " |")
    lines.append("| pilot mean speed / V_max, path / geodesic | " + " | ".join(
        f"{result['breakdown'][a]['pilot_mean_speed_over_vmax']:.3f} | {result['breakdown'][a]['path_over_geodesic']:.3f}"
        for a in arms) + " |")
    lines += ["", "![breakdown](compare_breakdown.png)", ""]
    return lines


def render_md(result: dict) -> str:
    n = result["n_cases"]
    lines = [f"# Comparison (Li & Yang 2024 Table 1): {n} random cases, seed {result['seed']}, "
             f"{result['robots']} robots, {result['targets']} targets; shoal presets: {', '.join(result['presets'])}",
             ""]
    lines += _honest(result) + _table1(result) + _breakdown(result)
    arms = result["arms"]
    lines += ["## Per case", "", "| case | " + " | ".join(f"{a} travel | {a} time" for a in arms)
              + " | bound travel | bound time | collisions (obst/robot) |",
              "|---|" + "---|---|" * len(arms) + "---|---|---|"]
    for r in result["cases"]:
        cells = []
        for a in arms:
            m = r[a]
            cells.append(f"{m['mean_travel_m']:.1f} | {_fmt(m['mission_time_s']) if m['all_foraged'] else 'not foraged'}")
        coll = ", ".join(f"{r[a]['obstacle_collisions']}/{r[a]['robot_collisions']}" for a in _shoal_arms(result))
        lines.append(f"| {r['case']} | " + " | ".join(cells)
                     + f" | {r['bound']['mean_travel_m']:.1f} | {r['bound']['mission_time_s']:.1f} | {coll} |")
    lines += ["", f"Command: `{result['command']}`", ""]
    return "\n".join(lines)


def plot_compare(result: dict, path: Path) -> Path:
    plt = pyplot()
    rows, arms = result["cases"], list(result["arms"]) + ["bound"]
    ks = np.arange(len(rows))
    fig, axes = plt.subplots(2, 1, figsize=(max(6.4, 0.6 * len(rows) + 2), 6.4), dpi=110, sharex=True)
    palette = ["tab:orange", "tab:blue", "tab:green", "tab:purple", "tab:brown"]
    w = 0.8 / len(arms)
    for ax, key, unit in ((axes[0], "mean_travel_m", "mean travel (m)"), (axes[1], "mission_time_s", "mission time (s)")):
        for j, who in enumerate(arms):
            vals, failed = [], []
            for r in rows:
                rec = r[who]
                fail = who != "bound" and not rec["all_foraged"]
                vals.append(r["max_time_s"] if fail and key == "mission_time_s" else rec[key])
                failed.append(fail)
            colour = "tab:gray" if who == "bound" else palette[j % len(palette)]
            bars = ax.bar(ks + (j - (len(arms) - 1) / 2) * w, vals, w, color=colour,
                          label="lower bound" if who == "bound" else who)
            for bar, fail in zip(bars, failed):
                if fail:
                    bar.set_hatch("//")
                    bar.set_alpha(0.5)
        ax.set_ylabel(unit)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper right")
    axes[0].set_title(f"bench compare: {len(rows)} cases, seed {result['seed']} (hatched = not foraged; "
                      f"time = max {result['max_time_s']:g} s)", fontsize=9)
    axes[1].set_xticks(ks)
    axes[1].set_xticklabels([str(r["case"]) for r in rows])
    axes[1].set_xlabel("case")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_breakdown(result: dict, path: Path) -> Path:
    """One panel per shoal arm: per case and on average, the terms as stacked bars (positive up,
    negative down) and the gap to the bound as a black tick."""
    plt = pyplot()
    arms = [a for a in _shoal_arms(result) if result["breakdown"].get(a)]
    rows = result["cases"]
    fig, axes = plt.subplots(len(arms), 1, figsize=(max(7.0, 0.45 * len(rows) + 3), 3.4 * len(arms) + 0.4), dpi=110,
                             squeeze=False)
    for ax, arm in zip(axes[:, 0], arms):
        labels, stacks, gaps = [], [], []
        for r in rows:
            b = r[arm].get("breakdown")
            if b is not None:
                labels.append(str(r["case"]))
                stacks.append(b["terms_s"])
                gaps.append(b["gap_s"])
        mb = result["breakdown"][arm]
        labels.append("mean")
        stacks.append(mb["terms_s"])
        gaps.append(mb["gap_s"])
        x = np.arange(len(labels))
        up, down = np.zeros(len(labels)), np.zeros(len(labels))
        for t in TERMS:
            v = np.array([s[t] for s in stacks])
            pos, neg = np.maximum(v, 0), np.minimum(v, 0)
            ax.bar(x, pos, 0.7, bottom=up, color=_COLOURS[t], label=TERM_NAMES[t])
            ax.bar(x, neg, 0.7, bottom=down, color=_COLOURS[t])
            up, down = up + pos, down + neg
        ax.scatter(x, gaps, marker="_", s=250, color="black", zorder=3, label="gap to the bound")
        ax.axhline(0, color="black", lw=0.6)
        span = max(float(up.max()), 0.0) - min(float(down.min()), 0.0) or 1.0
        ax.set_ylim(min(float(down.min()), 0.0) - 0.05 * span, max(float(up.max()), 0.0) + 0.05 * span)
        ax.set_xticks(x)
        ax.set_xticklabels(labels, fontsize=8)
        ax.set_ylabel("seconds")
        ax.set_title(f"{arm}: mission time minus bound, by term (mean gap {mb['gap_s']:.1f} s over "
                     f"{mb['cases']} cases)", fontsize=9)
        ax.grid(axis="y", alpha=0.3)
    handles, names = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, names, fontsize=7, loc="upper center", ncol=5, frameon=False)
    axes[-1, 0].set_xlabel("case")
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.35 / (3.4 * len(arms) + 0.4)))
    fig.savefig(path)
    plt.close(fig)
    return path
