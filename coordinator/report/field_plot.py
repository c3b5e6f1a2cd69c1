"""``shoal plot field``: one robot's neural activity landscape at one tick, as the paper's fig. 3b.

Reconstructed from the tick log only (never from live state):

- the robot's pose at tick T and the poses at T of the robots it heard (the communication graph of
  ``coordinator.check.comm_graph.comm_timeline``: simworld's radio model, paused/killed robots excluded);
- its role from its ``cmds`` row at T (epoch, group, is_pilot, pilot_id); the group's target
  position from the header (group id = target id); ``holding`` if that target was captured before T;
  for a forager the pilot's pose at T (else the pilot's last logged pose before T);
- its obstacle memory: at every logged tick t <= T, the obstacle cells within
  ``sensing_radius_m`` of its pose, with the obstacles of the phases begun by t (as simworld's
  sensing), folded in as the robot does (``agent.core.patch.ObstacleMemory.update``).

A fresh ``ShoalBrain`` gets one ``Observation`` (its first tick runs ``warmup_substeps`` sub-steps
per field), and every field of ``brain.fields()`` is drawn by ``coordinator.report.figures.plot_field``:
attraction and repulsion for a forager, target for a pilot. A robot whose group's target is
already foraged holds still and advances no field; we draw the landscape its sources give (the one
it would follow if it moved) and say so in the title.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Optional

import numpy as np

from agent.core.brain import ShoalBrain
from agent.core.epoch import format_epoch
from agent.core.percept import NeighbourPose, Observation, Role
from coordinator.check.comm_graph import comm_timeline
from coordinator.report.figures import obstacle_mask_from_header, plot_field
from coordinator.runtime.configs import params_from_header
from wire.messages import Target
from wire.ticklog import load_run

__all__ = ["plot_run_field", "plot_run_fields"]

def plot_run_field(run_dir: Path, robot: int, tick: int, out: Optional[Path] = None) -> Path:
    """Draw the robot's fields at ``tick``; returns the first PNG (the attraction field of a
    forager, the target field of a pilot). Files: ``out`` None -> ``RUN/field-r{robot}-t{tick}-{name}.png``;
    ``out`` a directory (no ``.png`` suffix) -> the same names in it; ``out`` a ``.png`` path -> the
    first field there, any other beside it as ``{stem}-{name}.png``. Raises ValueError when the
    robot or the tick is not in the log or the robot has no field at that tick."""
    return plot_run_fields(run_dir, robot, tick, out)[0]


def plot_run_fields(run_dir: Path, robot: int, tick: int, out: Optional[Path] = None) -> list[Path]:
    run_dir = Path(run_dir)
    header, ticks, _end = load_run(run_dir)
    fields, title = run_fields(header, ticks, robot, tick)
    order = [n for n in ("target", "attraction", "repulsion") if n in fields]
    paths = []
    for k, name in enumerate(order):
        if out is None or Path(out).suffix.lower() != ".png":
            folder = run_dir if out is None else Path(out)
            folder.mkdir(parents=True, exist_ok=True)
            path = folder / f"field-r{robot}-t{tick}-{name}.png"
        else:
            out = Path(out)
            out.parent.mkdir(parents=True, exist_ok=True)
            path = out if k == 0 else out.with_name(f"{out.stem}-{name}.png")
        activity, origin = fields[name]
        plot_field(activity, origin, path, f"{title}: {name} field")
        paths.append(path)
    return paths


def run_fields(header: dict, ticks: list[dict], robot: int, tick: int
               ) -> tuple[dict[str, tuple[np.ndarray, tuple[int, int]]], str]:
    """The robot's fields at ``tick`` ({name: (activity [x, y], origin cell)}) and a title."""
    robots = set(header["robots"])
    if robot not in robots:
        raise ValueError(f"robot {robot} is not in this run (robots {min(robots)}..{max(robots)})")
    by_tick = {r["t"]: k for k, r in enumerate(ticks)}
    if tick not in by_tick:
        last = ticks[-1]["t"] if ticks else -1
        raise ValueError(f"tick {tick} is not in the log (ticks 0..{last})")
    rec = ticks[by_tick[tick]]
    poses = {p[0]: p for p in rec["poses"]}
    if robot not in poses:
        raise ValueError(f"robot {robot} has no pose at tick {tick} (dead or not yet started)")
    cmd = next((c for c in rec["cmds"] if c[0] == robot), None)
    if cmd is None:
        raise ValueError(f"robot {robot} reported no command at tick {tick} (paused, late or the final tick)")
    if header.get("method", "shoal") != "shoal":
        raise ValueError(f"run method {header.get('method')!r} has no neural fields (only 'shoal')")
    _rid, _hd, _sp, epoch, group, is_pilot, pilot_id, _followed = cmd
    if group < 0:
        raise ValueError(f"robot {robot} has no group at tick {tick} (epoch {epoch}): its brain holds still "
                         "and has no field yet")
    target = next((t for t in header["targets"] if t[0] == group), None)
    if target is None:
        raise ValueError(f"robot {robot} is in group {group} at tick {tick} but the header has no target {group}")
    physics, params = params_from_header(header)
    W, H = header["world"]
    dt_s = float(header["dt_s"])
    R = physics.sensing_radius_m

    # phases begun by each tick, captures before T, the pilot's last pose, the robot's memory
    phase = 0
    captured_before = set()
    pilot_xy = None
    brain = ShoalBrain(robot, params, (W, H), dt_s, physics=physics)
    masks: dict[int, np.ndarray] = {}
    cells_now = np.zeros((0, 2), np.int64)
    heard: list = []
    for r, graph in comm_timeline(header, ticks[: by_tick[tick] + 1]):
        for ev in r["ev"]:
            if ev.get("kind") == "phase":
                phase = max(phase, int(ev["phase"]))
            elif ev.get("kind") == "capture" and r["t"] <= tick:
                captured_before.add(ev["target"])
        ps = {p[0]: p for p in r["poses"]}
        if pilot_id in ps:
            pilot_xy = (float(ps[pilot_id][1]), float(ps[pilot_id][2]))
        if robot not in ps:
            continue
        if phase not in masks:
            masks[phase] = obstacle_mask_from_header(header, phase)
        x, y = float(ps[robot][1]), float(ps[robot][2])
        cells = _sensed_cells(masks[phase], x, y, R)
        if r["t"] == tick:
            cells_now = cells  # the brain's own step folds in tick T's sensing
            heard = sorted(graph.nbrs.get(robot, ()))
        else:
            brain.memory.update((x, y), R, cells)

    x, y, heading = float(poses[robot][1]), float(poses[robot][2]), float(poses[robot][3])
    holding = group in captured_before
    neighbours = tuple(NeighbourPose(o, float(poses[o][1]), float(poses[o][2]), float(poses[o][3]))
                       for o in heard if o in poses)
    if is_pilot or pilot_id == robot:
        role_name = "pilot"
        pilot_pos = None
    else:
        role_name = f"forager (pilot r{pilot_id})"
        if pilot_id < 0 or pilot_xy is None:
            raise ValueError(f"robot {robot} is a forager at tick {tick} but its pilot r{pilot_id} has no pose "
                             "in the log up to that tick: no attraction source")
        pilot_pos = pilot_xy
    role = Role(epoch, group, pilot_id if pilot_id >= 0 else robot, group,
                (float(target[1]), float(target[2])), holding=False, pilot_xy_m=pilot_pos)
    targets = tuple(Target(id=t[0], x_m=float(t[1]), y_m=float(t[2]), open=t[0] not in captured_before) for t in header["targets"])
    brain.step(Observation(tick, x, y, heading, cells_now, targets, neighbours, role))
    fields = brain.fields()
    if not fields:
        raise ValueError(f"robot {robot} has no field at tick {tick}")
    title = (f"{header['scenario']} r{robot} tick {tick} (t = {rec['s']:.1f} s)\n{role_name}, group {group}, "
             f"epoch {format_epoch(epoch)}" + (" (target foraged: holds)" if holding else ""))
    return fields, title


def _sensed_cells(mask: np.ndarray, x: float, y: float, radius: float) -> np.ndarray:
    """Obstacle cells within ``radius`` of (x, y): int (k, 2), as ``simworld.world.World.sense``."""
    W, H = mask.shape
    cx, cy = int(round(x)), int(round(y))
    k = int(math.ceil(radius))
    x0, x1 = max(cx - k, 0), min(cx + k, W - 1)
    y0, y1 = max(cy - k, 0), min(cy + k, H - 1)
    xs, ys = np.nonzero(mask[x0 : x1 + 1, y0 : y1 + 1])
    xs = xs + x0
    ys = ys + y0
    near = (xs - x) ** 2 + (ys - y) ** 2 <= radius * radius
    return np.stack([xs[near], ys[near]], axis=1).astype(np.int64) if near.any() else np.zeros((0, 2), np.int64)
