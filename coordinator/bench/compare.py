"""``shoal bench compare``: the paper's Table 1 (Li & Yang 2024 §4.4) on seeded random cases.

Each case k (0-based) is drawn by ``coordinator.bench.bounds.random_case`` from
``np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(0xC0, k)))`` — so case k does not depend on
how many cases are asked for — in a 70 x 70 m world with ``robots`` robots, ``targets`` targets and one or two
30 x 2 bar obstacles (collision-free starts, every target reachable). It becomes the scenario
``compare-<k>`` (seed ``seed * 1000 + k``, dt 0.1 s, max time 300 s, explicit robot positions, default
parameters) and is run in-process with method "shoal" and method "fira" into
``<out>/runs/case<kk>-<method>`` (run directories kept: ``trajectories.png``, ``metrics.json``, ...).

Lower bounds per case (``coordinator.bench.bounds``, algorithms.md §4.3), on obstacle-aware octile grid distances minus
d_f: mean travel of the coverage-constrained min-sum assignment, and mission time of the bottleneck
assignment divided by V_max. (Octile grid distance exceeds the straight line by up to 8.2 % in open space, so
these bound grid-constrained travel; a robot moving in the continuum could in principle beat them.)

Outputs in ``out``: ``compare.json``, ``compare.md`` (Table 1 layout with ratios and the paper's numbers),
``compare.png`` (per-case travel and time). One progress line per case and the final table go to stdout.

Means over cases: a method that did not forage a case counts that case's ``max_time_s`` as its mission time
(``mission_time_note`` in the json); its mean travel is the travel until the run ended. ``mean_over_foraged``
gives both means over the method's foraged cases only.
"""

from __future__ import annotations

import math
import shlex
import sys
from contextlib import closing
from pathlib import Path
from typing import Optional

import numpy as np

from coordinator.bench import bounds
from coordinator.bench.harness import BenchOutput, case_rng, pool_size, progress, pyplot, run_cases
from simworld.scenario import Scenario, load_scenario_text

__all__ = ["run_compare", "make_cases", "case_scenario", "case_bounds", "PAPER"]

METHODS = ("shoal", "fira")
WORLD = (70, 70)
DT_S = 0.1
MAX_TIME_S = 300.0
PAPER = {"fira": {"mean_travel_m": 58.7, "mission_time_s": 41.3},
         "shoal": {"mean_travel_m": 27.4, "mission_time_s": 23.5},
         "ratios": {"travel": round(27.4 / 58.7, 2), "time": round(23.5 / 41.3, 2)}}
RUN_KEYS = ("all_foraged", "mission_time_s", "mean_travel_m", "mean_arrival_time_s", "obstacle_collisions",
            "robot_collisions")
MISSION_TIME_NOTE = ("mean mission_time_s (and mean_arrival_time_s) counts a case the method did not forage as the "
                     f"case's max_time_s ({MAX_TIME_S:g} s); mean_travel_m counts such a case's travel until the run "
                     "ended; "
                     "mean_over_foraged averages over the method's foraged cases only")


def make_cases(cases: int, seed: int, robots: int = 9, targets: int = 2) -> list[dict]:
    """Cases 0..cases-1 (module doc): case k is drawn from the stream (seed, 0xC0, k)."""
    return [bounds.random_case(case_rng(seed, 0xC0, k), WORLD, robots=robots, targets=targets, bars=(1, 2))
            for k in range(cases)]


def case_scenario(case: dict, k: int, seed: int) -> Scenario:
    """The case as a scenario, through the strict TOML loader (so it is validated like a file)."""
    lines = [f'name = "compare-{k}"', f"seed = {int(seed) * 1000 + int(k)}", "[world]",
             f"size_m = [{WORLD[0]}, {WORLD[1]}]", f"dt_s = {DT_S!r}", f"max_time_s = {MAX_TIME_S!r}", "[robots]",
             "positions = [" + ", ".join(f"[{x!r}, {y!r}]" for x, y in case["robots"]) + "]"]
    for x, y in case["targets"]:
        lines += ["[[targets]]", f"position = [{x!r}, {y!r}]"]
    for rect in case["obstacles"]:
        lines += ["[[obstacles]]", "rect = [" + ", ".join(str(int(v)) for v in rect) + "]"]
    return load_scenario_text("\n".join(lines) + "\n", f"bench-compare:seed{seed}:case{k}")


def case_bounds(case: dict, scenario: Scenario) -> dict:
    physics = scenario.physics()
    d_f = physics.capture_radius_m
    grid = bounds.obstacle_grid(case["obstacles"], WORLD)
    dist = bounds.grid_distances(grid, case["targets"])
    return {"mean_travel_m": bounds.coverage_min_sum_travel_m(case["robots"], case["targets"], dist, d_f),
            "mission_time_s": bounds.bottleneck_time_s(case["robots"], case["targets"], dist, d_f,
                                                       physics.V_max_mps)}


def _run_one(job: tuple) -> dict:
    """Worker: one (scenario, method) run; returns the metrics subset. Top-level so it pickles."""
    scenario, method, run_dir, argv = job
    from coordinator.runtime.run import run_scenario

    _, metrics = run_scenario(scenario, runtime="inproc", method=method, out=Path(run_dir), quiet=True, argv=argv)
    out = {key: metrics[key] for key in RUN_KEYS}
    out["end_reason"] = metrics["end_reason"]
    out["captures"] = len(metrics["captures"])
    out["run_dir"] = str(run_dir)
    return out


def _mean(values: list[float]) -> Optional[float]:
    return float(np.mean(values)) if values else None


def _ratio(a: Optional[float], b: Optional[float]) -> Optional[float]:
    if a is None or b is None or b == 0 or not math.isfinite(a) or not math.isfinite(b):
        return None
    return a / b


def _method_means(rows: list[dict], method: str) -> dict:
    runs = [(r[method], r["max_time_s"]) for r in rows]
    foraged = [m for m, _ in runs if m["all_foraged"]]
    return {
        "mean_travel_m": _mean([m["mean_travel_m"] for m, _ in runs]),
        "mission_time_s": _mean([m["mission_time_s"] if m["all_foraged"] else t for m, t in runs]),
        "mean_arrival_time_s": _mean([m["mean_arrival_time_s"] if m["all_foraged"] else t for m, t in runs]),
        "mean_over_foraged": {"mean_travel_m": _mean([m["mean_travel_m"] for m in foraged]),
                              "mission_time_s": _mean([m["mission_time_s"] for m in foraged]),
                              "mean_arrival_time_s": _mean([m["mean_arrival_time_s"] for m in foraged])},
        "foraged_cases": len(foraged),
        "collision_free_foraged_cases": sum(1 for m in foraged
                                            if m["obstacle_collisions"] == 0 and m["robot_collisions"] == 0),
    }


def _fmt(v: Optional[float], unit: str = "", nd: int = 1) -> str:
    return "—" if v is None else f"{v:.{nd}f}{unit}"


def render_md(result: dict) -> str:
    mean, ratios, n = result["mean"], result["ratios"], result["n_cases"]
    sh, fi, bd = mean["shoal"], mean["fira"], mean["bound"]
    lines = [
        f"# Comparison (Li & Yang 2024 Table 1): {n} random cases, seed {result['seed']}, "
        f"{result['robots']} robots, {result['targets']} targets",
        "",
        "| Method | Average travel distance | Foraging time |",
        "|---|---|---|",
        f"| FIRA | {_fmt(fi['mean_travel_m'], ' m')} | {_fmt(fi['mission_time_s'], ' s')} |",
        f"| Proposed (shoal) | {_fmt(sh['mean_travel_m'], ' m')} | {_fmt(sh['mission_time_s'], ' s')} |",
        f"| Lower bound | {_fmt(bd['mean_travel_m'], ' m')} | {_fmt(bd['mission_time_s'], ' s')} |",
        f"| shoal / FIRA | {_fmt(ratios['shoal_fira']['travel'], '', 2)} "
        f"| {_fmt(ratios['shoal_fira']['time'], '', 2)} |",
        f"| shoal / bound | {_fmt(ratios['shoal_bound']['travel'], '', 2)} "
        f"| {_fmt(ratios['shoal_bound']['time'], '', 2)} |",
        "",
        f"Completion: FIRA foraged {fi['foraged_cases']}/{n} cases, shoal {sh['foraged_cases']}/{n} "
        f"(shoal fully foraged with zero obstacle and robot collisions: {result['shoal_success']}/{n}).",
        "",
        f"Foraging time is the mission time (last capture). {result['mission_time_note']}.",
        "",
        "Means over each method's foraged cases only: "
        f"FIRA {_fmt(fi['mean_over_foraged']['mean_travel_m'], ' m')} / "
        f"{_fmt(fi['mean_over_foraged']['mission_time_s'], ' s')} ({fi['foraged_cases']} cases); "
        f"shoal {_fmt(sh['mean_over_foraged']['mean_travel_m'], ' m')} / "
        f"{_fmt(sh['mean_over_foraged']['mission_time_s'], ' s')} ({sh['foraged_cases']} cases); "
        f"shoal mean arrival time {_fmt(sh['mean_over_foraged']['mean_arrival_time_s'], ' s')}.",
        "",
        f"Over the {ratios['shoal_fira_over_both_foraged']['cases']} cases both methods foraged, shoal / FIRA: "
        f"travel {_fmt(ratios['shoal_fira_over_both_foraged']['travel'], '', 2)}, "
        f"time {_fmt(ratios['shoal_fira_over_both_foraged']['time'], '', 2)}. "
        f"Mean per-robot arrival time (the paper's \"foraging time\" may be this, algorithms.md §5 item 24; a FIRA "
        f"robot arrives at the last capture): shoal {_fmt(sh['mean_arrival_time_s'], ' s')}, FIRA "
        f"{_fmt(fi['mean_arrival_time_s'], ' s')}, ratio {_fmt(ratios['shoal_fira']['arrival_time'], '', 2)}.",
        "",
        "Lower bounds: coverage-constrained min-sum assignment (mean travel) and bottleneck assignment / V_max "
        "(mission time), on obstacle-aware octile grid distances minus d_f (coordinator/bench/bounds.py).",
        "",
        "Paper, Table 1, for reference:",
        "",
        "| Method | Average travel distance | Foraging time |",
        "|---|---|---|",
        f"| FIRA | {PAPER['fira']['mean_travel_m']} m | {PAPER['fira']['mission_time_s']} s |",
        f"| Proposed | {PAPER['shoal']['mean_travel_m']} m | {PAPER['shoal']['mission_time_s']} s |",
        f"| Proposed / FIRA | {PAPER['ratios']['travel']:.2f} | {PAPER['ratios']['time']:.2f} |",
        "",
        "## Per case",
        "",
        "| case | shoal travel | shoal time | FIRA travel | FIRA time | bound travel | bound time "
        "| shoal collisions (obst/robot) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in result["cases"]:
        s, f, b = r["shoal"], r["fira"], r["bound"]
        lines.append(
            f"| {r['case']} | {s['mean_travel_m']:.1f} "
            f"| {_fmt(s['mission_time_s'], '', 1) if s['all_foraged'] else 'not foraged'} "
            f"| {f['mean_travel_m']:.1f} | {_fmt(f['mission_time_s'], '', 1) if f['all_foraged'] else 'not foraged'} "
            f"| {b['mean_travel_m']:.1f} | {b['mission_time_s']:.1f} "
            f"| {s['obstacle_collisions']}/{s['robot_collisions']} |")
    lines += ["", f"Command: `{result['command']}`", ""]
    return "\n".join(lines)


def plot_compare(result: dict, path: Path) -> Path:
    plt = pyplot()
    rows = result["cases"]
    ks = np.arange(len(rows))
    fig, axes = plt.subplots(2, 1, figsize=(max(6.4, 0.45 * len(rows) + 2), 6.4), dpi=110, sharex=True)
    colours = {"shoal": "tab:blue", "fira": "tab:orange", "bound": "tab:gray"}
    labels = {"shoal": "shoal (proposed)", "fira": "FIRA", "bound": "lower bound"}
    w = 0.27
    for ax, key, unit in ((axes[0], "mean_travel_m", "mean travel (m)"),
                          (axes[1], "mission_time_s", "mission time (s)")):
        for j, who in enumerate(("fira", "shoal", "bound")):
            vals, hatch = [], []
            for r in rows:
                rec = r[who]
                if who == "bound":
                    vals.append(rec[key])
                    hatch.append(False)
                elif key == "mission_time_s" and not rec["all_foraged"]:
                    vals.append(r["max_time_s"])
                    hatch.append(True)
                else:
                    vals.append(rec[key])
                    hatch.append(who != "bound" and not rec["all_foraged"])
            bars = ax.bar(ks + (j - 1) * w, vals, w, color=colours[who], label=labels[who])
            for bar, h in zip(bars, hatch):
                if h:
                    bar.set_hatch("//")
                    bar.set_alpha(0.5)
        ax.set_ylabel(unit)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper right")
    axes[0].set_title(f"bench compare: {len(rows)} cases, seed {result['seed']} (hatched = not foraged; "
                      f"time = max {MAX_TIME_S:g} s)", fontsize=9)
    axes[1].set_xticks(ks)
    axes[1].set_xticklabels([str(r["case"]) for r in rows])
    axes[1].set_xlabel("case")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def _progress_line(r: dict) -> str:
    def one(m):
        if m["all_foraged"]:
            return f"{m['mission_time_s']:6.1f} s {m['mean_travel_m']:6.1f} m"
        return f"  NOT   {m['mean_travel_m']:6.1f} m ({m['captures']} capt)"

    s = r["shoal"]
    coll = s["obstacle_collisions"] + s["robot_collisions"]
    return (f"case {r['case']:2d}: shoal {one(s)}{'' if coll == 0 else f' COLL {coll}'} | fira {one(r['fira'])} | "
            f"bound {r['bound']['mission_time_s']:5.1f} s {r['bound']['mean_travel_m']:5.1f} m")


def run_compare(out_dir: Path, cases: int = 20, seed: int = 1, robots: int = 9, targets: int = 2,
                jobs: Optional[int] = None) -> dict:
    """Run the comparison; writes compare.json, compare.md and compare.png in ``out_dir`` and returns the
    compare.json content. ``jobs`` worker processes run the (case, method) runs (default: the CPU count,
    at most 8); results do not depend on it."""
    out = BenchOutput(out_dir)
    argv = list(sys.argv)
    case_list = make_cases(cases, seed, robots, targets)
    scenarios = [case_scenario(c, k, seed) for k, c in enumerate(case_list)]
    jobs_list = [(sc, method, out.path("runs") / f"case{k:02d}-{method}", argv)
                 for k, sc in enumerate(scenarios) for method in METHODS]
    n_jobs = pool_size(jobs, len(jobs_list))
    progress(f"bench compare: {cases} cases, seed {seed}, {robots} robots, {targets} targets, "
             f"{n_jobs} worker(s) -> {out.dir}")
    rows: list[dict] = []
    with closing(run_cases(_run_one, jobs_list, n_jobs)) as results:
        for k, (case, sc) in enumerate(zip(case_list, scenarios)):
            row = {"case": k, "scenario": sc.name, "seed": sc.seed, "max_time_s": sc.max_time_s,
                   "robots": case["robots"], "targets": case["targets"], "obstacles": case["obstacles"]}
            for method in METHODS:
                row[method] = next(results)
            row["bound"] = case_bounds(case, sc)
            rows.append(row)
            progress(_progress_line(row))
    mean = {m: _method_means(rows, m) for m in METHODS}
    mean["bound"] = {"mean_travel_m": _mean([r["bound"]["mean_travel_m"] for r in rows]),
                     "mission_time_s": _mean([r["bound"]["mission_time_s"] for r in rows])}
    shoal_success = sum(1 for r in rows if r["shoal"]["all_foraged"] and r["shoal"]["obstacle_collisions"] == 0
                        and r["shoal"]["robot_collisions"] == 0)
    result = {
        "n_cases": cases, "seed": seed, "robots": robots, "targets": targets,
        "world_m": list(WORLD), "dt_s": DT_S, "max_time_s": MAX_TIME_S,
        "cases": rows, "mean": mean, "mission_time_note": MISSION_TIME_NOTE, "ratios": _ratios(rows, mean),
        "shoal_success": shoal_success, "fira_foraged": mean["fira"]["foraged_cases"],
        "paper": PAPER, "command": " ".join(shlex.quote(a) for a in argv), "argv": argv,
    }
    out.write_json("compare.json", result)
    md = render_md(result)
    out.write_text("compare.md", md)
    out.write_figure("compare.png", lambda path: plot_compare(result, path))
    print()
    print(md.split("\n## Per case")[0].rstrip())
    progress(f"\nwrote {out.path('compare.json')}, compare.md, compare.png")
    return result


def _ratios(rows: list[dict], mean: dict) -> dict:
    """shoal / FIRA and shoal / bound of the means, and shoal / FIRA over the cases both foraged."""
    both = [r for r in rows if r["shoal"]["all_foraged"] and r["fira"]["all_foraged"]]
    return {
        "shoal_fira": {"travel": _ratio(mean["shoal"]["mean_travel_m"], mean["fira"]["mean_travel_m"]),
                       "time": _ratio(mean["shoal"]["mission_time_s"], mean["fira"]["mission_time_s"]),
                       "arrival_time": _ratio(mean["shoal"]["mean_arrival_time_s"],
                                              mean["fira"]["mean_arrival_time_s"])},
        "shoal_bound": {"travel": _ratio(mean["shoal"]["mean_travel_m"], mean["bound"]["mean_travel_m"]),
                        "time": _ratio(mean["shoal"]["mission_time_s"], mean["bound"]["mission_time_s"])},
        "shoal_fira_over_both_foraged": {
            "cases": len(both),
            "travel": _ratio(_mean([r["shoal"]["mean_travel_m"] for r in both]),
                             _mean([r["fira"]["mean_travel_m"] for r in both])),
            "time": _ratio(_mean([r["shoal"]["mission_time_s"] for r in both]),
                           _mean([r["fira"]["mission_time_s"] for r in both]))},
        "paper_proposed_fira": PAPER["ratios"],
    }
