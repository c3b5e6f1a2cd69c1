"""A run of the world: the world model plus its tick-log records and its end conditions.

The one definition of the tick order, driven by ``simworld.node.SimworldNode`` in every runtime:

    sensed = session.sense_all()        # tick t: what every live robot senses
    ... robots beacon, hear each other, decide ...
    session.advance(commands)           # log tick t (poses, commands, events), apply eqs. 1-2
    session.finished                    # None, "foraged" or "max_time"

The session does no I/O: every tick-log record goes to ``sink`` (the driver writes it to
``ticks.log`` and streams it), so a lockstep run writes the same log (and the same
``trajectory_sha256``) in every runtime.
"""

from __future__ import annotations

from typing import Any, Callable, Mapping, Optional, Sequence

from simworld.radio import Partition, parse_partition
from simworld.scenario import Scenario
from simworld.world import Event, World
from wire.messages import Cmd, Sense
from wire.physics import Physics
from wire.ticklog import CmdRecord, TickRecord, TrajectoryHash

RecordSink = Callable[[dict], Any]  # takes one tick-log record (``wire.ticklog``)



class WorldSession:
    def __init__(self, scenario: Scenario, sink: RecordSink, header: Mapping[str, Any],
                 physics: Optional[Physics] = None, wall_clock=None, write_header: bool = True):
        """``header``: extra header fields (method, runtime, clock, the brain parameters the
        robots run with, ...). ``wall_clock``: optional callable returning wall seconds since
        the run began; when given (the simworld process), every tick record and runtime event
        carries ``wall_s``. ``write_header=False``: the log has its header already (a resumed run,
        ``simworld.recovery``)."""
        self.wall_clock = wall_clock
        self.scenario = scenario
        self.world = World(scenario, physics)
        self.sink = sink
        self.closed = False
        self.trajectory = TrajectoryHash()
        self._pending: list[dict] = []  # events to log with the next tick record
        self.end_reason: Optional[str] = None
        self._partitions: list[Partition] = []  # the active partition rules, oldest first
        self._leaving: set[int] = set()  # robots a kill fault hit: off the field once dropped
        obstacles = [[o.phase, "rect", *o.rect] if o.rect else [o.phase, "disc", *o.disc]
                     for o in scenario.obstacles]
        self.header = {
            "k": "header", "scenario": scenario.name, "seed": scenario.seed,
            "robots": sorted(self.world.robots), "dt_s": scenario.dt_s,
            "world": [scenario.width_m, scenario.height_m],
            "targets": [[t.target_id, t.x_m, t.y_m, t.phase, t.delay_s] for t in scenario.targets],
            "obstacles": obstacles, "max_time_s": scenario.max_time_s,
            "physics": self.world.physics.as_dict(), **header}
        if write_header:
            self.sink(self.header)

    @property
    def tick(self) -> int:
        return self.world.tick

    def sense_all(self) -> dict[int, Sense]:
        return {rid: self.world.sense(rid) for rid in self.world.live_ids}

    def note(self, kind: str, **data: Any) -> None:
        """Record a runtime event (fault, epoch, drop, ...) with the current tick's record."""
        if self.wall_clock is not None and "wall_s" not in data:
            data["wall_s"] = round(self.wall_clock(), 4)
        self._pending.append({"kind": kind, "t": self.world.tick, "s": self.world.time_s, **data})

    def kill(self, robot_id: int, why: str) -> None:
        """Drop a live robot from the run (event ``death``); its body stays on the field
        (``simworld.world``) unless a kill fault hit it (``leave``)."""
        if self.world.robots[robot_id].alive:
            self.world.drop(robot_id)
            self.note("death", robot=robot_id, why=why)
        self._leave_if_dropped(robot_id)

    def leave(self, robot_id: int) -> None:
        """A kill fault hit the robot (its process was killed): once dropped (now, or when its
        liveliness loss comes), its body is taken off the field (event ``removed``)."""
        if robot_id in self.world.robots:
            self._leaving.add(robot_id)
            self._leave_if_dropped(robot_id)

    def _leave_if_dropped(self, robot_id: int) -> None:
        r = self.world.robots[robot_id]
        if robot_id in self._leaving and not r.alive and r.present:
            self.world.remove(robot_id)
            self.note("removed", robot=robot_id)

    def revive(self, robot_id: int, why: str) -> None:
        if not self.world.robots[robot_id].alive:
            self.world.revive(robot_id)
            self.note("revive", robot=robot_id, why=why)

    def set_partition(self, rule: Optional[str], end: bool = False) -> None:
        """``"x<35"`` / ``"y<20"`` (``simworld.radio.parse_partition``): robots on either side
        cannot hear each other. The rules are a stack: each one applies until its own end
        (``end=True`` removes that rule only), so overlapping partitions compose (a pair hears
        each other when no active rule separates it); None heals every one."""
        if rule is None:
            self._partitions.clear()
        elif end:
            for i, p in enumerate(self._partitions):
                if p.rule == rule:
                    del self._partitions[i]
                    break
        else:
            self._partitions.append(parse_partition(rule))
        self.world.set_partition(tuple(self._partitions))
    def replay(self, rec: TickRecord) -> None:
        """Redo a logged tick without logging it: the runtime events it records (deaths,
        removals, revivals, partitions, kill faults) first, then eqs. 1-2 with its commands. The
        world, the trajectory hash and the pending events end exactly as when the tick was first
        run."""
        w = self.world
        if rec.tick != w.tick:
            raise ValueError(f"tick log has tick {rec.tick} where tick {w.tick} was due")
        for ev in rec.events:
            kind = ev.get("kind")
            if kind == "death":
                w.drop(int(ev["robot"]))
            elif kind == "removed":
                w.remove(int(ev["robot"]))
            elif kind == "fault" and ev.get("fault_kind") == "kill":
                self._leaving.update(int(r) for r in ev.get("robots") or () if int(r) in w.robots)
            elif kind == "revive":
                w.revive(int(ev["robot"]))
            elif kind == "partition":
                self.set_partition(ev.get("rule"), end=ev.get("op") == "end")
        self.trajectory.add_tick(w.tick, w.poses())
        events = w.step({c.robot: (c.heading_rad, c.speed_mps) for c in sorted(rec.cmds)})
        self._pending = [{"kind": e.kind, "t": e.tick, "s": e.time_s, **e.data} for e in events]
        if w.all_foraged:
            self.end_reason = "foraged"
        elif w.tick >= self.scenario.max_ticks:
            self.end_reason = "max_time"

    def advance(self, commands: Mapping[int, Cmd], late: Sequence[int] = ()) -> list[Event]:
        """Log tick t and apply the commands (robot -> its ``Cmd`` for tick t); returns the
        events of arriving at tick t+1."""
        w = self.world
        poses = w.poses()
        self.trajectory.add_tick(w.tick, poses)
        cmds = [list(CmdRecord(rid, c.heading_rad, c.speed_mps, c.epoch, c.group, c.is_pilot, c.pilot_id,
                               c.followed_epoch)) for rid, c in sorted(commands.items())]
        record = {"k": "tick", "t": w.tick, "s": w.time_s, "poses": [list(p) for p in poses],
                  "cmds": cmds, "ev": self._pending, "late": list(late)}
        bodies = w.dropped_bodies()
        if bodies:
            record["bodies"] = [list(b) for b in bodies]
        if self.wall_clock is not None:
            record["wall_s"] = round(self.wall_clock(), 4)
        self.sink(record)
        self._pending = []
        events = w.step({rid: (c.heading_rad, c.speed_mps) for rid, c in sorted(commands.items())})
        for e in events:
            self._pending.append({"kind": e.kind, "t": e.tick, "s": e.time_s, **e.data})
        if w.all_foraged:
            self.end_reason = "foraged"
        elif w.tick >= self.scenario.max_ticks:
            self.end_reason = "max_time"
        return events

    @property
    def finished(self) -> Optional[str]:
        return self.end_reason

    def close(self, reason: Optional[str] = None, **extra: Any) -> str:
        """Write the final tick's poses and the end record. Idempotent."""
        if self.closed:
            return self.end_reason or reason or "error"
        self.closed = True
        reason = reason or self.end_reason or "interrupted"
        self.end_reason = reason
        w = self.world
        poses = w.poses()
        self.trajectory.add_tick(w.tick, poses)
        record = {"k": "tick", "t": w.tick, "s": w.time_s, "poses": [list(p) for p in poses],
                  "cmds": [], "ev": self._pending, "late": []}
        bodies = w.dropped_bodies()
        if bodies:
            record["bodies"] = [list(b) for b in bodies]
        self.sink(record)
        self._pending = []
        self.sink({"k": "end", "reason": reason, "t": w.tick, "s": w.time_s,
                   "trajectory_sha256": self.trajectory.hexdigest(), **extra})
        return reason

