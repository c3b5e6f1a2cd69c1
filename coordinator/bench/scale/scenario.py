"""The world of ``shoal bench scale`` at N robots, and its steady window.

A 200 x 200 m world, N robots placed at random (seeded) in [20, 180]^2, comm radius 25 m via
``[params] comm_radius_m``, four targets in the corners, at least ~25 m from every robot, so
nobody forages within the run and everyone keeps moving; ``max_time_s = seconds``.

Steady state = the ticks from ``warm_tick`` (the first robot report tick >= 30 % of the run) to
the end.
"""

from __future__ import annotations

import math

from agent.node import REPORT_EVERY_TICKS
from simworld.scenario import Scenario, load_scenario_text

WORLD_M = 200
COMM_RADIUS_M = 25.0
TARGETS = 4  # in the corners (scale_scenario)


def scale_scenario(n: int, seconds: float, seed: int = 11) -> Scenario:
    """N robots spread over a 200 x 200 m world, targets in the corners (far from everyone)."""
    w = WORLD_M
    text = f"""
name = "scale-{n}"
seed = {seed}
[world]
size_m = [{w}, {w}]
dt_s = 0.1
max_time_s = {float(seconds)!r}
[robots]
count = {n}
region = [20, 20, {w - 20}, {w - 20}]
[[targets]]
position = [2, 2]
[[targets]]
position = [{w - 3}, 2]
[[targets]]
position = [2, {w - 3}]
[[targets]]
position = [{w - 3}, {w - 3}]
[params]
comm_radius_m = {COMM_RADIUS_M!r}
"""
    return load_scenario_text(text, f"<bench scale n={n}>")


def warm_tick(total_ticks: int) -> int:
    """The first tick of the steady window: the first report tick >= 30 % of ``total_ticks`` (0
    when the run is too short to have one)."""
    tick = REPORT_EVERY_TICKS * math.ceil(0.3 * total_ticks / REPORT_EVERY_TICKS)
    return 0 if tick >= total_ticks else tick
