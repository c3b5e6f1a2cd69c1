"""``shoal bench compare`` (coordinator/bench/compare.py) on two seeded cases."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from coordinator.bench import bounds
from coordinator.bench.compare import case_scenario, make_cases, run_compare
from wire.ticklog import load_run

RUN_KEYS = {"all_foraged", "mission_time_s", "mean_travel_m", "mean_arrival_time_s", "obstacle_collisions",
            "robot_collisions"}
OCTILE_SLACK = 1.0 / math.cos(math.radians(22.5))  # octile distance / straight line, at most (bounds.py doc)


def test_cases_are_seeded_and_valid():
    a, b = make_cases(3, seed=5), make_cases(2, seed=5)
    assert a[:2] == b  # case k does not depend on the number of cases
    assert make_cases(1, seed=6)[0] != a[0]
    for k, case in enumerate(a):
        sc = case_scenario(case, k, 5)
        assert sc.name == f"compare-{k}" and sc.seed == 5000 + k
        assert (sc.width_m, sc.height_m, sc.dt_s, sc.max_time_s) == (70, 70, 0.1, 300.0)
        assert [list(p) for p in sc.robots] == case["robots"] and len(sc.robots) == 9 and len(sc.targets) == 2
        assert 1 <= len(sc.obstacles) <= 2


@pytest.fixture(scope="module")
def compared(tmp_path_factory):
    out = tmp_path_factory.mktemp("cmp")
    return out, run_compare(out, cases=2, seed=1, presets=("paper", "tuned"))


def test_outputs(compared):
    out, result = compared
    data = json.loads((out / "compare.json").read_text())
    assert data == json.loads(json.dumps(result))
    assert data["arms"] == ["fira", "shoal", "shoal_tuned"] and data["presets"] == ["paper", "tuned"]
    assert len(data["cases"]) == 2
    for row in data["cases"]:
        for arm in data["arms"]:
            assert RUN_KEYS <= set(row[arm])
            assert (out / "runs" / f"case{row['case']:02d}-{arm}" / "trajectories.png").is_file()
        assert set(row["bound"]) == {"mean_travel_m", "mission_time_s"}
        tuned_toml = (out / "runs" / f"case{row['case']:02d}-shoal_tuned" / "scenario.toml").read_text()
        assert 'pilot_choice = "nearest"' in tuned_toml
        assert "[params]" not in (out / "runs" / f"case{row['case']:02d}-shoal" / "scenario.toml").read_text()
    for who in data["arms"]:
        m = data["mean"][who]
        assert {"mean_travel_m", "mission_time_s", "mean_over_foraged", "foraged_cases"} <= set(m)
        times = [r[who]["mission_time_s"] if r[who]["all_foraged"] else r["max_time_s"] for r in data["cases"]]
        assert m["mission_time_s"] == pytest.approx(np.mean(times))
        assert m["mean_travel_m"] == pytest.approx(np.mean([r[who]["mean_travel_m"] for r in data["cases"]]))
        assert data["failures"][who] == sum(not r[who]["all_foraged"] for r in data["cases"])
    assert set(data["mean"]["bound"]) == {"mean_travel_m", "mission_time_s"}
    assert "max_time_s" in data["mission_time_note"]
    mean = data["mean"]
    for arm in ("shoal", "shoal_tuned"):
        sf, sb = data["ratios"][arm]["vs_fira"], data["ratios"][arm]["vs_bound"]
        assert sf["travel"] == pytest.approx(mean[arm]["mean_travel_m"] / mean["fira"]["mean_travel_m"])
        assert sf["time"] == pytest.approx(mean[arm]["mission_time_s"] / mean["fira"]["mission_time_s"])
        assert sb["travel"] == pytest.approx(mean[arm]["mean_travel_m"] / mean["bound"]["mean_travel_m"])
        assert sb["time"] == pytest.approx(mean[arm]["mission_time_s"] / mean["bound"]["mission_time_s"])
        assert data["success"][arm] == sum(r[arm]["all_foraged"] and r[arm]["obstacle_collisions"] == 0
                                           and r[arm]["robot_collisions"] == 0 for r in data["cases"])
        both = [r for r in data["cases"] if r[arm]["all_foraged"] and r["fira"]["all_foraged"]]
        bf = data["both_foraged"][arm]
        assert bf["cases"] == len(both) and bf["case_ids"] == [r["case"] for r in both]
        if both:
            assert bf["time"] == pytest.approx(np.mean([r[arm]["mission_time_s"] for r in both])
                                               / np.mean([r["fira"]["mission_time_s"] for r in both]))
            assert bf["travel"] == pytest.approx(np.mean([r[arm]["mean_travel_m"] for r in both])
                                                 / np.mean([r["fira"]["mean_travel_m"] for r in both]))
            assert bf["wins_time"] == sum(r[arm]["mission_time_s"] < r["fira"]["mission_time_s"] for r in both)
        for r in data["cases"]:  # every foraged shoal run has its breakdown, and it sums to its gap
            if r[arm]["all_foraged"]:
                b = r[arm]["breakdown"]
                assert b["gap_s"] == pytest.approx(r[arm]["mission_time_s"] - r["bound"]["mission_time_s"])
                assert sum(b["terms_s"].values()) == pytest.approx(b["gap_s"], abs=1e-6)
        assert data["breakdown"][arm]["accounted"] == pytest.approx(1.0)
    assert isinstance(data["command"], str)

    md = (out / "compare.md").read_text()
    assert md.index("## Over the cases both methods forage") < md.index("## Table 1 over every case") \
        < md.index("## Where the mission time goes")
    for row in ("| fira |", "| shoal |", "| shoal_tuned |", "| Lower bound |", "| shoal / FIRA |",
                "| shoal_tuned / bound |", "58.7", "41.3", "27.4", "23.5", "0.47", "0.57", "pilot choice",
                "compare_breakdown.png", "Cases not foraged"):
        assert row in md
    for name in ("compare.png", "compare_breakdown.png"):
        png = (out / name).read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000


def test_bounds_below_shoal(compared):
    """Per case where shoal foraged: the bottleneck time bound is below its mission time. The min-sum travel
    bound assumes *every* robot ends within d_f of a target, while a run's travel stops at the last capture
    with foragers still on their way (measured: up to 22 m short), so it is compared with shoal's travel
    plus each robot's remaining way to its nearest target (minus d_f) at the end, with the octile slack."""
    out, result = compared
    for row in result["cases"]:
        s, b = row["shoal"], row["bound"]
        if not s["all_foraged"]:
            continue
        assert 0 < b["mission_time_s"] <= s["mission_time_s"]
        sc = case_scenario(row, row["case"], 1)
        d_f = sc.physics().capture_radius_m
        _header, ticks, _end = load_run(out / "runs" / f"case{row['case']:02d}-shoal")
        end = {p[0]: (p[1], p[2]) for p in ticks[-1]["poses"]}
        dist = bounds.grid_distances(bounds.obstacle_grid(row["obstacles"], (70, 70)), row["targets"])
        left = bounds.robot_target_distances([end[r] for r in sorted(end)], row["targets"], dist).min(axis=1)
        remaining = float(np.maximum(left - d_f, 0.0).mean())
        assert 0 < b["mean_travel_m"] <= OCTILE_SLACK * s["mean_travel_m"] + remaining
