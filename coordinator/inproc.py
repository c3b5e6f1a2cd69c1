"""The in-process runner: N robot agents and the world stepped in lockstep, in one process.

It implements the same per-tick semantics as the robot processes (``agent.core.robot``): each
robot's tick-``t`` decision reads the tick-``t`` beacons of exactly the robots the world reports
in range, and every beacon goes through the wire codec as it would on zenoh, so a lockstep
process run reproduces this runner's ``trajectory_sha256``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Optional

from agent.core.robot import RobotAgent, SensedInput
from coordinator.faults import FaultPlan
from simworld.scenario import Scenario
from simworld.session import WorldSession
from agent import beacons as beacon_codec


def sensed_input(s) -> SensedInput:
    return SensedInput(s.tick, s.x_m, s.y_m, s.heading_rad, s.obstacle_cells, s.targets, s.in_range)


def run_inproc(scenario: Scenario, run_dir: Path, method: str = "shoal",
               faults: Optional[FaultPlan] = None, progress: Optional[Callable[[dict], None]] = None,
               grouping_factory=None) -> WorldSession:
    """Run ``scenario`` to its end; the tick log is written to ``run_dir``. Returns the closed
    session. ``grouping_factory(robot_id, params, scenario)`` builds each robot's grouping state
    machine (gossip); the default is ``agent.core.gossip.GossipGrouping``."""
    params = scenario.params()
    session = WorldSession(scenario, run_dir, {"method": method, "runtime": "inproc",
                                               "clock": "lockstep"}, params)
    world = session.world
    if grouping_factory is None and method == "shoal":
        from agent.core.gossip import GossipGrouping

        def grouping_factory(rid, p, sc):
            return GossipGrouping(rid, p, sc.seed, sc.dt_s)
    agents = {rid: RobotAgent(rid, params, (scenario.width_m, scenario.height_m), scenario.dt_s,
                              scenario.seed, method,
                              grouping_factory(rid, params, scenario) if grouping_factory else None)
              for rid in world.live_ids}
    faults = faults or FaultPlan([])
    paused: set[int] = set()
    started = frozenset(world.live_ids)
    try:
        while session.finished is None:
            paused = faults.apply_inproc(session, agents, paused)
            sensed = session.sense_all()
            inputs = {rid: sensed_input(s) for rid, s in sensed.items()}
            active = [rid for rid in inputs if rid not in paused]
            gone = started - set(world.live_ids)  # liveliness: the world dropped them (killed)
            wire_beacons = {rid: beacon_codec.encode(agents[rid].beacon(inputs[rid])) for rid in active}
            commands = {}
            for rid in active:
                heard = [beacon_codec.decode(wire_beacons[o]) for o in inputs[rid].in_range
                         if o in wire_beacons]
                d = agents[rid].decide(inputs[rid], heard, gone=gone)
                commands[rid] = (d.command.heading_rad, d.command.speed_mps, d.epoch, d.group,
                                 d.is_pilot, d.pilot_id, d.followed_epoch)
            session.advance(commands)
            if progress is not None and (world.tick % 50 == 0 or session.finished):
                progress(status_line(session, commands))
    except KeyboardInterrupt:
        session.close("interrupted")
        raise
    except BaseException:
        session.close("error")
        raise
    session.close()
    return session


def status_line(session: WorldSession, commands: dict) -> dict:
    w = session.world
    groups = {c[3] for c in commands.values() if c[3] >= 0}
    epochs = {c[2] for c in commands.values()}
    return {"tick": w.tick, "time_s": round(w.time_s, 2), "alive": len(w.live_ids),
            "groups": len(groups), "epoch": max(epochs) if epochs else -1,
            "captures": sum(t.foraged_s is not None for t in w.targets), "targets": len(w.targets)}
