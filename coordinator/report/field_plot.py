"""``shoal plot field``: one robot's neural activity landscape at one tick, as the paper's fig. 3b.

Reconstructed from the tick log only (never from live state):

- the robot's pose at tick T and the poses at T of the robots it heard (the communication graph of
  ``coordinator.check.comm_graph.comm_timeline``: simworld's radio model, paused and killed robots
  excluded);
- its role from its ``cmds`` row at T (epoch, group, is_pilot, pilot_id); the group's target
  position from the header (group id = target id); ``holding`` if that target was captured before T;
  for a forager the pilot's pose at T (else the pilot's last logged pose before T);
- its obstacle memory: at every logged tick t <= T, the obstacle cells within
  ``sensing_radius_m`` of its pose, with the obstacles of the phases begun by t (simworld's
  sensing, ``simworld.world.sensed_cells``), folded in as the robot does
  (``agent.core.patch.ObstacleMemory.update``).

A fresh ``ShoalBrain`` gets one ``Observation`` (its first tick runs ``warmup_substeps`` sub-steps
per field), and every field of ``brain.fields()`` is drawn by ``coordinator.report.figures.plot_field``:
attraction and repulsion for a forager, target for a pilot. A robot whose group's target is
already foraged holds still and advances no field; we draw the landscape its sources give (the one
it would follow if it moved) and say so in the title.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from agent.core.brain import ShoalBrain
from agent.core.epoch import format_epoch
from agent.core.percept import NeighbourPose, Observation, Role
from coordinator.check.comm_graph import comm_timeline
from coordinator.report.figures import obstacle_mask_from_header, plot_field
from coordinator.runtime.configs import params_from_header
from simworld.world import sensed_cells
from wire.messages import Target
from wire.ticklog import CmdRecord, TickRecord, load_run

__all__ = ["plot_run_field", "plot_run_fields", "run_fields"]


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
    recs = [TickRecord.of(rec) for rec in ticks]
    k, cmd, target = _robot_at(header, recs, robot, tick)
    rec = recs[k]
    physics, params = params_from_header(header)
    brain = ShoalBrain(robot, params, tuple(header["world"]), float(header["dt_s"]), physics=physics)
    seen = _replay(header, recs[: k + 1], cmd, brain, physics.sensing_radius_m)
    poses = {p.robot: p for p in rec.poses}
    me = poses[robot]
    neighbours = tuple(NeighbourPose(o, float(poses[o].x_m), float(poses[o].y_m), float(poses[o].heading_rad))
                       for o in seen.heard if o in poses)
    if cmd.is_pilot or cmd.pilot_id == robot:
        role_name, pilot_pos = "pilot", None
    elif cmd.pilot_id < 0 or seen.pilot_xy is None:
        raise ValueError(f"robot {robot} is a forager at tick {tick} but its pilot r{cmd.pilot_id} has no pose "
                         "in the log up to that tick: no attraction source")
    else:
        role_name, pilot_pos = f"forager (pilot r{cmd.pilot_id})", seen.pilot_xy
    role = Role(cmd.epoch, cmd.group, cmd.pilot_id if cmd.pilot_id >= 0 else robot, cmd.group,
                (float(target[1]), float(target[2])), holding=False, pilot_xy_m=pilot_pos)
    targets = tuple(Target(id=t[0], x_m=float(t[1]), y_m=float(t[2]), open=t[0] not in seen.captured)
                    for t in header["targets"])
    brain.step(Observation(tick, float(me.x_m), float(me.y_m), float(me.heading_rad), seen.cells_now, targets,
                           neighbours, role))
    fields = brain.fields()
    if not fields:
        raise ValueError(f"robot {robot} has no field at tick {tick}")
    holding = cmd.group in seen.captured
    title = (f"{header['scenario']} r{robot} tick {tick} (t = {rec.time_s:.1f} s)\n{role_name}, group {cmd.group}, "
             f"epoch {format_epoch(cmd.epoch)}" + (" (target foraged: holds)" if holding else ""))
    return fields, title


def _robot_at(header: dict, recs: list[TickRecord], robot: int, tick: int) -> tuple[int, CmdRecord, list]:
    """The index of the tick's record, the robot's command there and its group's target (header
    row); ValueError when the robot has no field to draw at that tick."""
    robots = set(header["robots"])
    if robot not in robots:
        raise ValueError(f"robot {robot} is not in this run (robots {min(robots)}..{max(robots)})")
    k = next((k for k, r in enumerate(recs) if r.tick == tick), None)
    if k is None:
        raise ValueError(f"tick {tick} is not in the log (ticks 0..{recs[-1].tick if recs else -1})")
    rec = recs[k]
    if robot not in {p.robot for p in rec.poses}:
        raise ValueError(f"robot {robot} has no pose at tick {tick} (dead or not yet started)")
    cmd = next((c for c in rec.cmds if c.robot == robot), None)
    if cmd is None:
        raise ValueError(f"robot {robot} reported no command at tick {tick} (paused, late or the final tick)")
    if header.get("method", "shoal") != "shoal":
        raise ValueError(f"run method {header.get('method')!r} has no neural fields (only 'shoal')")
    if cmd.group < 0:
        raise ValueError(f"robot {robot} has no group at tick {tick} (epoch {cmd.epoch}): its brain holds still "
                         "and has no field yet")
    target = next((t for t in header["targets"] if t[0] == cmd.group), None)
    if target is None:
        raise ValueError(f"robot {robot} is in group {cmd.group} at tick {tick} but the header has no target "
                         f"{cmd.group}")
    return k, cmd, target


@dataclass
class _Seen:
    """What the replay up to tick T gives: targets captured by T, the pilot's last pose, the
    obstacle cells the robot senses at T and the robots it hears at T."""

    captured: set = field(default_factory=set)
    pilot_xy: Optional[tuple[float, float]] = None
    cells_now: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    heard: list = field(default_factory=list)


def _replay(header: dict, recs: list[TickRecord], cmd: CmdRecord, brain: ShoalBrain, radius_m: float) -> _Seen:
    """Replays the ticks up to T (the last of ``recs``): phases begun, captures, the pilot's pose,
    and the robot's obstacle memory folded into ``brain`` at every tick before T."""
    robot, tick = cmd.robot, recs[-1].tick
    seen = _Seen()
    phase = 0
    masks: dict[int, np.ndarray] = {}
    for r, graph in comm_timeline(header, recs):
        for ev in r.events:
            if ev.get("kind") == "phase":
                phase = max(phase, int(ev["phase"]))
            elif ev.get("kind") == "capture" and r.tick <= tick:
                seen.captured.add(ev["target"])
        ps = {p.robot: p for p in r.poses}
        if cmd.pilot_id in ps:
            seen.pilot_xy = (float(ps[cmd.pilot_id].x_m), float(ps[cmd.pilot_id].y_m))
        if robot not in ps:
            continue
        if phase not in masks:
            masks[phase] = obstacle_mask_from_header(header, phase)
        x, y = float(ps[robot].x_m), float(ps[robot].y_m)
        cells = sensed_cells(masks[phase], x, y, radius_m)
        if r.tick == tick:
            seen.cells_now = cells  # the brain's own step folds in tick T's sensing
            seen.heard = sorted(graph.nbrs.get(robot, ()))
        else:
            brain.memory.update((x, y), radius_m, cells)
    return seen
