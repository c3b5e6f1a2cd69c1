"""Micro-benchmark of one forager's ``ShoalBrain.step`` (attraction + repulsion fields).

Scenario: 70x70 world, a 20-cell wall in the robot's memory (sensed every tick), a stationary
pilot 12 m away, three other neighbours; the forager moves by its own commands (so the patch
shifts). The first tick (warm-up: ``warmup_substeps`` sub-steps per field) is excluded from the
statistics. Sizes: the default 41x41 patch (patch_radius_cells=20) and a patch covering the whole
70x70 world's size (patch_radius_cells=35, a 71x71 window: as many cells as the world). Wall-clock
timing lives here only.
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
import time

import numpy as np

from agent.core.brain import ShoalBrain
from agent.core.params import BrainParams
from agent.core.percept import NeighbourPose, Observation, Role
from coordinator.bench.harness import BenchOutput
from wire.physics import Physics

__all__ = ["run_brain_bench"]


def _bench_one(params: BrainParams, ticks: int) -> list[float]:
    W = H = 70
    dt = 0.1
    wall = np.array([(30, y) for y in range(25, 45)], dtype=np.int64)
    brain = ShoalBrain(1, params, (W, H), dt)
    x, y, th = 22.0, 33.0, 0.0
    pilot = (34.0, 36.0)
    others = [NeighbourPose(0, *pilot), NeighbourPose(2, 20.0, 30.0), NeighbourPose(3, 25.0, 40.0),
              NeighbourPose(4, 18.0, 36.0)]
    R = Physics().sensing_radius_m
    times = []
    for t in range(ticks + 1):
        near = wall[np.hypot(wall[:, 0] - x, wall[:, 1] - y) <= R]
        role = Role(epoch=0, group=0, pilot_id=0, target_id=0, target_xy_m=(60.0, 60.0),
                    pilot_xy_m=pilot)
        obs = Observation(t, x, y, th, near, (), tuple(others), role)
        t0 = time.perf_counter()
        cmd = brain.step(obs)
        t1 = time.perf_counter()
        if t > 0:
            times.append((t1 - t0) * 1e3)
        th = cmd.heading_rad
        x += cmd.speed_mps * dt * math.cos(th)
        y += cmd.speed_mps * dt * math.sin(th)
    return times


def run_brain_bench(out_dir: pathlib.Path, ticks: int = 300) -> dict:
    """Time ``ticks`` forager steps per patch size; print median/p99 (ms) and write
    ``out_dir/brain.json`` = {"rows": [{"patch", "median_ms", "p99_ms", "ticks"}, ...]}."""
    out = BenchOutput(out_dir)
    base = BrainParams()
    rows = []
    for label, r in (("41x41", 20), ("71x71 (whole 70x70 world)", 35)):
        params = dataclasses.replace(base, field=dataclasses.replace(base.field, patch_radius_cells=r))
        ms = np.array(_bench_one(params, ticks))
        row = {"patch": label, "median_ms": float(np.median(ms)),
               "p99_ms": float(np.percentile(ms, 99)), "ticks": int(ms.size)}
        rows.append(row)
        print(f"brain step {label:>12}: median {row['median_ms']:.3f} ms  p99 {row['p99_ms']:.3f} ms"
              f"  ({row['ticks']} ticks)")
    result = {"rows": rows}
    out.write_json("brain.json", result)
    return result
