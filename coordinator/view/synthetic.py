"""A synthetic run directory: a tick log of many robots written with ``wire.ticklog.TickLogWriter``
in the layout simworld writes, for the viewer's fps bench and tests (a real 100-robot run takes
minutes on a 2-core machine; the viewer only reads the log).

The robots start in a block, split into one group per target (the nearest), and drift towards
their group's target with seeded noise; each group's lowest id is its pilot; epochs change when
the grouping is first claimed and when a robot dies (``kill_at``); a target is captured when a
robot comes within the capture radius. Deterministic in ``seed``. Not a simulation of the paper.
"""

from __future__ import annotations

import json
import math
import random
from pathlib import Path

from wire.ticklog import TickLogWriter


def write_synthetic_run(run_dir: Path | str, robots: int = 100, ticks: int = 1200, seed: int = 1,
                        world_m: int = 200, comm_radius_m: float = 25.0, kill_at: int | None = 300) -> Path:
    """Write ``RUN_DIR/ticks.log`` (header, ``ticks`` tick records, end) and return ``RUN_DIR``."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=False)
    rng = random.Random(seed)
    dt, vmax, capture = 0.1, 1.4, 1.5
    w = h = world_m
    targets = [[0, 0.15 * w, 0.85 * h, 0, 0.0], [1, 0.85 * w, 0.85 * h, 0, 0.0],
               [2, 0.85 * w, 0.2 * h, 0, 0.0], [3, 0.2 * w, 0.3 * h, 1, 5.0]]
    obstacles = [[0, "rect", int(0.3 * w), int(0.55 * h), int(0.7 * w), int(0.55 * h) + 1],
                 [0, "disc", 0.7 * w, 0.35 * h, 40.0], [1, "rect", int(0.45 * w), int(0.1 * h), int(0.45 * w) + 1, int(0.3 * h)]]
    side = math.ceil(math.sqrt(robots))
    pose = {r: [0.5 * w + 2.0 * (r % side - side / 2), 0.4 * h + 2.0 * (r // side - side / 2), math.pi / 2]
            for r in range(robots)}
    alive = set(pose)
    victim = robots // 2
    physics = {"V_max_mps": vmax, "sensing_radius_m": 8.0, "comm_radius_m": comm_radius_m,
               "capture_radius_m": capture, "robot_collision_m": 0.5}
    with TickLogWriter(run_dir / "ticks.log") as log:
        log.write({"k": "header", "scenario": f"synthetic-{robots}", "seed": seed, "robots": sorted(pose), "dt_s": dt,
                   "world": [w, h], "targets": targets, "obstacles": obstacles, "max_time_s": ticks * dt,
                   "physics": physics, "method": "synthetic", "runtime": "synthetic", "clock": "lockstep"})
        captured: set[int] = set()
        phase, pending, epoch = 0, [], -1
        for t in range(ticks):
            s = round(t * dt, 6)
            open_targets = [tg for tg in targets if tg[3] <= phase and tg[0] not in captured]
            group = {r: min(open_targets, key=lambda tg: math.dist(pose[r][:2], tg[1:3]))[0] if open_targets else -1
                     for r in alive}
            if t == 1:
                epoch = 1
            if kill_at is not None and t == kill_at and victim in alive:
                alive.discard(victim)
                pending.append({"kind": "death", "t": t, "s": s, "robot": victim, "why": "killed"})
                pending.append({"kind": "fault", "t": t, "s": s, "fault_kind": "kill", "target": f"r{victim}",
                                "at_s": s, "duration_s": None, "robots": [victim], "spec": f"kill:r{victim}@{s}"})
                epoch += 1
            pilots = {}
            for r in sorted(alive):
                pilots.setdefault(group[r], r)
            live = sorted(alive)
            cmds = []
            for r in live:
                g = group[r]
                tg = next((x for x in targets if x[0] == g), None)
                x, y, _hd = pose[r]
                heading = math.atan2(tg[2] - y, tg[1] - x) + rng.gauss(0, 0.35) if tg else rng.uniform(-math.pi, math.pi)
                speed = vmax * (0.87 if pilots.get(g) == r else 0.8) if t > 0 else 0.0
                cmds.append([r, heading, speed, epoch if t > 0 else -1, g if t > 0 else -1,
                             t > 0 and pilots.get(g) == r, pilots.get(g, -1) if t > 0 else -1, epoch])
            log.write({"k": "tick", "t": t, "s": s, "poses": [[r, *pose[r]] for r in live], "cmds": cmds,
                       "ev": pending, "late": []})
            pending = []
            for r, heading, speed, *_ in cmds:
                x, y, _hd = pose[r]
                nx = min(max(x + speed * dt * math.cos(heading), 0.0), w - 1.0)
                ny = min(max(y + speed * dt * math.sin(heading), 0.0), h - 1.0)
                pose[r] = [nx, ny, heading]
            for tg in open_targets:
                near = [r for r in live if math.dist(pose[r][:2], tg[1:3]) <= capture]
                if near:
                    captured.add(tg[0])
                    pending.append({"kind": "capture", "t": t + 1, "s": round((t + 1) * dt, 6), "target": tg[0],
                                    "robot": min(near)})
            if phase == 0 and all(tg[0] in captured for tg in targets if tg[3] == 0):
                phase = 1
                pending.append({"kind": "phase", "t": t + 1, "s": round((t + 1) * dt, 6), "phase": 1})
        log.write({"k": "end", "reason": "max_time", "t": ticks - 1, "s": round((ticks - 1) * dt, 6)})
    (run_dir / "run.json").write_text(json.dumps({"synthetic": True, "robots": robots, "ticks": ticks}) + "\n")
    return run_dir
