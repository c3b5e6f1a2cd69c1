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

``presets`` (``agent.core.params.PRESETS``) run the shoal method once per preset, each an *arm*
(``shoal`` for the paper's, ``shoal_<preset>`` else; ``coordinator.bench.compare_stats``); FIRA runs
once (no preset touches it). Run directories are ``case<kk>-<arm>``.

Outputs in ``out``: ``compare.json``, ``compare.md`` (``coordinator.bench.compare_report``: the ratios over
the cases both methods forage with per-case wins first, Table 1 over all cases with each method's failures,
where the mission time goes, the per-case table), ``compare.png`` (per-case travel and time) and
``compare_breakdown.png``. One progress line per case and the tables go to stdout.

Means over all cases: a method that did not forage a case counts that case's ``max_time_s`` as its mission
time (``mission_time_note`` in the json); its mean travel is the travel until the run ended. ``both_foraged``
compares each shoal arm with FIRA over the cases both forage; ``breakdown`` (per case, in each shoal run's
record, and on average) splits each foraged case's mission time against its bound
(``coordinator.bench.breakdown``).
"""

from __future__ import annotations

import shlex
import sys
from contextlib import closing
from pathlib import Path
from typing import Optional, Sequence

from agent.core.params import preset_overrides
from coordinator.bench import bounds
from coordinator.bench import compare_stats as stats
from coordinator.bench.breakdown import case_breakdown, mean_breakdown
from coordinator.bench.compare_report import plot_breakdown, plot_compare, render_md
from coordinator.bench.harness import BenchOutput, case_rng, pool_size, progress, run_cases
from simworld.scenario import Scenario, load_scenario_text

__all__ = ["run_compare", "make_cases", "case_scenario", "case_bounds", "PAPER"]

WORLD = (70, 70)
DT_S = 0.1
MAX_TIME_S = 300.0
PAPER = {"fira": {"mean_travel_m": 58.7, "mission_time_s": 41.3},
         "shoal": {"mean_travel_m": 27.4, "mission_time_s": 23.5},
         "ratios": {"travel": round(27.4 / 58.7, 2), "time": round(23.5 / 41.3, 2)}}
RUN_KEYS = ("all_foraged", "mission_time_s", "mean_travel_m", "mean_arrival_time_s", "obstacle_collisions",
            "robot_collisions")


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
    """Worker: one (scenario, method, preset) run; returns the metrics subset and, for a foraged
    shoal run, its breakdown. Top-level so it pickles."""
    scenario, method, preset, run_dir, argv, case, bound_time_s = job
    from coordinator.runtime.run import run_scenario

    _, metrics = run_scenario(scenario, runtime="inproc", method=method, out=Path(run_dir), quiet=True, argv=argv,
                              preset=preset)
    out = {key: metrics[key] for key in RUN_KEYS}
    out["end_reason"] = metrics["end_reason"]
    out["captures"] = len(metrics["captures"])
    out["run_dir"] = str(run_dir)
    if method == "shoal" and metrics["all_foraged"]:
        out["breakdown"] = case_breakdown(run_dir, case, bound_time_s)
    return out


def _progress_line(r: dict, arms: list[str]) -> str:
    def one(m):
        coll = m["obstacle_collisions"] + m["robot_collisions"]
        text = (f"{m['mission_time_s']:6.1f} s {m['mean_travel_m']:6.1f} m" if m["all_foraged"]
                else f"  NOT   {m['mean_travel_m']:6.1f} m ({m['captures']} capt)")
        return text + ("" if coll == 0 else f" COLL {coll}")

    return (f"case {r['case']:2d}: " + " | ".join(f"{a} {one(r[a])}" for a in arms)
            + f" | bound {r['bound']['mission_time_s']:5.1f} s {r['bound']['mean_travel_m']:5.1f} m")


def _arms(presets: Sequence[str]) -> list[tuple[str, str, str]]:
    """(arm, method, preset) in the order they run and print: FIRA, then shoal per preset."""
    for p in presets:
        preset_overrides(p)  # an unknown preset fails before anything runs
    if len(set(presets)) != len(presets) or not presets:
        raise ValueError(f"presets: expected distinct names, got {list(presets)}")
    return [("fira", "fira", "paper")] + [(stats.arm_label(p), "shoal", p) for p in presets]


def run_compare(out_dir: Path, cases: int = 20, seed: int = 1, robots: int = 9, targets: int = 2,
                jobs: Optional[int] = None, presets: Sequence[str] = ("paper",)) -> dict:
    """Run the comparison; writes compare.json, compare.md, compare.png and compare_breakdown.png in
    ``out_dir`` and returns the compare.json content. ``presets``: the shoal arms (module doc).
    ``jobs`` worker processes run the (case, arm) runs (default: the CPU count, at most 8); results
    do not depend on it."""
    arms = _arms(list(presets))
    labels = [a for a, _, _ in arms]
    out = BenchOutput(out_dir)
    argv = list(sys.argv)
    case_list = make_cases(cases, seed, robots, targets)
    scenarios = [case_scenario(c, k, seed) for k, c in enumerate(case_list)]
    bound_list = [case_bounds(c, sc) for c, sc in zip(case_list, scenarios)]
    jobs_list = [(sc, method, preset, out.path("runs") / f"case{k:02d}-{arm}", argv, case_list[k],
                  bound_list[k]["mission_time_s"])
                 for k, sc in enumerate(scenarios) for arm, method, preset in arms]
    n_jobs = pool_size(jobs, len(jobs_list))
    progress(f"bench compare: {cases} cases, seed {seed}, {robots} robots, {targets} targets, shoal presets "
             f"{', '.join(presets)}, {n_jobs} worker(s) -> {out.dir}")
    rows: list[dict] = []
    with closing(run_cases(_run_one, jobs_list, n_jobs)) as results:
        for k, (case, sc) in enumerate(zip(case_list, scenarios)):
            row = {"case": k, "scenario": sc.name, "seed": sc.seed, "max_time_s": sc.max_time_s,
                   "robots": case["robots"], "targets": case["targets"], "obstacles": case["obstacles"]}
            for arm in labels:
                row[arm] = next(results)
            row["bound"] = bound_list[k]
            rows.append(row)
            progress(_progress_line(row, labels))
    shoal_arms = labels[1:]
    mean = {a: stats.method_means(rows, a) for a in labels}
    mean["bound"] = {"mean_travel_m": stats.mean([r["bound"]["mean_travel_m"] for r in rows]),
                     "mission_time_s": stats.mean([r["bound"]["mission_time_s"] for r in rows])}
    result = {
        "n_cases": cases, "seed": seed, "robots": robots, "targets": targets,
        "world_m": list(WORLD), "dt_s": DT_S, "max_time_s": MAX_TIME_S,
        "presets": list(presets), "preset_overrides": {p: preset_overrides(p) for p in presets}, "arms": labels,
        "cases": rows, "mean": mean, "mission_time_note": stats.MISSION_TIME_NOTE,
        "both_foraged": {a: stats.both_foraged(rows, a) for a in shoal_arms},
        "ratios": {a: stats.all_case_ratios(mean, a) for a in shoal_arms},
        "failures": {a: stats.failures(rows, a) for a in labels},
        "success": {a: mean[a]["collision_free_foraged_cases"] for a in labels},
        "breakdown": {a: mean_breakdown([r[a].get("breakdown") for r in rows]) for a in shoal_arms},
        "paper": PAPER, "command": " ".join(shlex.quote(a) for a in argv), "argv": argv,
    }
    out.write_json("compare.json", result)
    md = render_md(result)
    out.write_text("compare.md", md)
    out.write_figure("compare.png", lambda path: plot_compare(result, path))
    out.write_figure("compare_breakdown.png", lambda path: plot_breakdown(result, path))
    print()
    print(md.split("\n## Per case")[0].rstrip())
    progress(f"\nwrote {out.path('compare.json')}, compare.md, compare.png, compare_breakdown.png")
    return result
