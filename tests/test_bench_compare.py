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
    return out, run_compare(out, cases=2, seed=1)


def test_outputs(compared):
    out, result = compared
    data = json.loads((out / "compare.json").read_text())
    assert data == json.loads(json.dumps(result))
    assert len(data["cases"]) == 2
    for row in data["cases"]:
        for method in ("shoal", "fira"):
            assert RUN_KEYS <= set(row[method])
            assert (out / "runs" / f"case{row['case']:02d}-{method}" / "trajectories.png").is_file()
        assert set(row["bound"]) == {"mean_travel_m", "mission_time_s"}
    for who in ("shoal", "fira"):
        m = data["mean"][who]
        assert {"mean_travel_m", "mission_time_s", "mean_over_foraged", "foraged_cases"} <= set(m)
        times = [r[who]["mission_time_s"] if r[who]["all_foraged"] else r["max_time_s"] for r in data["cases"]]
        assert m["mission_time_s"] == pytest.approx(np.mean(times))
        assert m["mean_travel_m"] == pytest.approx(np.mean([r[who]["mean_travel_m"] for r in data["cases"]]))
    assert set(data["mean"]["bound"]) == {"mean_travel_m", "mission_time_s"}
    assert "max_time_s" in data["mission_time_note"]
    sf, sb = data["ratios"]["shoal_fira"], data["ratios"]["shoal_bound"]
    mean = data["mean"]
    assert sf["travel"] == pytest.approx(mean["shoal"]["mean_travel_m"] / mean["fira"]["mean_travel_m"])
    assert sf["time"] == pytest.approx(mean["shoal"]["mission_time_s"] / mean["fira"]["mission_time_s"])
    assert sb["travel"] == pytest.approx(mean["shoal"]["mean_travel_m"] / mean["bound"]["mean_travel_m"])
    assert sb["time"] == pytest.approx(mean["shoal"]["mission_time_s"] / mean["bound"]["mission_time_s"])
    assert data["shoal_success"] == sum(r["shoal"]["all_foraged"] and r["shoal"]["obstacle_collisions"] == 0
                                        and r["shoal"]["robot_collisions"] == 0 for r in data["cases"])
    assert isinstance(data["command"], str)

    md = (out / "compare.md").read_text()
    assert "| Method | Average travel distance | Foraging time |" in md
    for row in ("| FIRA |", "| Proposed (shoal) |", "| Lower bound |", "| shoal / FIRA |", "| shoal / bound |",
                "58.7 m", "41.3 s", "27.4 m", "23.5 s", "0.47", "0.57"):
        assert row in md
    assert "FIRA foraged" in md and "shoal" in md
    png = (out / "compare.png").read_bytes()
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
