"""The bench's scenarios: the paper's three by name, and dense seeded swarms (``denseN-sK``)."""

from __future__ import annotations

import math

from coordinator.bench.harness import case_rng
from simworld.scenario import Scenario, load_scenario, load_scenario_text

PAPER = ("paper-4.1", "paper-4.2", "paper-4.3")
DENSE = (("dense25-s1", 25, 1), ("dense25-s2", 25, 2), ("dense25-s3", 25, 3), ("dense50-s1", 50, 1))
DEFAULT_SCENARIOS = PAPER + tuple(name for name, _n, _s in DENSE)


def dense_scenario(n: int, seed: int, target_distance_m: float = 35.0, max_time_s: float = 150.0) -> Scenario:
    """``n`` robots close together (a seeded region of about 13 m^2 per robot, robots >= 1 m
    apart) in a 70 x 70 m world, one target about ``target_distance_m`` from the region's
    centre, no obstacle; every robot hears every other (the default comm radius)."""
    rng = case_rng(seed, 0xD5, n)
    side = math.sqrt(13.0 * n)
    w, h = round(side * 1.25), round(side * 0.8)
    x0, y0 = int(rng.integers(5, 70 - 5 - w)), int(rng.integers(5, 70 - 5 - h))
    cx, cy = x0 + w / 2, y0 + h / 2
    for _ in range(1000):
        a = rng.uniform(0, 2 * math.pi)
        tx, ty = cx + target_distance_m * math.cos(a), cy + target_distance_m * math.sin(a)
        if 3 <= tx <= 66 and 3 <= ty <= 66 and not (x0 - 3 <= tx <= x0 + w + 3 and y0 - 3 <= ty <= y0 + h + 3):
            break
    else:  # pragma: no cover - the world is large enough
        raise ValueError(f"no target position {target_distance_m} m from the region")
    text = f"""
name = "dense{n}-s{seed}"
seed = {seed}
[world]
size_m = [70, 70]
dt_s = 0.1
max_time_s = {float(max_time_s)!r}
[robots]
count = {n}
region = [{x0}, {y0}, {x0 + w}, {y0 + h}]
[[targets]]
position = [{round(tx, 1)!r}, {round(ty, 1)!r}]
"""
    return load_scenario_text(text, f"<bench realtime dense{n}-s{seed}>")


def scenario_by_name(name: str) -> Scenario:
    """``denseN-sK`` (``dense_scenario(N, K)``), else a built-in name or a scenario file."""
    for dn, n, seed in DENSE:
        if name == dn:
            return dense_scenario(n, seed)
    if name.startswith("dense") and "-s" in name:
        n, seed = name[5:].split("-s", 1)
        if n.isdigit() and seed.isdigit():
            return dense_scenario(int(n), int(seed))
    return load_scenario(name)
