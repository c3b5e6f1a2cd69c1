"""The in-process runtime: simworld, every robot and the coordinator in one process, on the
in-memory bus (``wire.memory_bus``), lockstep.

It keeps no tick logic of its own: it drives the very node and driver classes the processes
runtime runs (``simworld.node.SimworldNode`` in a ``simworld.process.SimworldDriver``, one
``agent.node.RobotNode`` in an ``agent.process.RobotDriver`` per robot), each on its own
endpoint of one ``MemoryNetwork``, so every payload goes through the codec and the key matching
it takes on zenoh. Delivery on the in-memory bus is synchronous, so a tick is:

1. faults due now (``FaultInjector`` with ``NodeActuator``: node calls instead of signals);
2. simworld publishes ``Sense(t)``; each running robot takes it and publishes its beacon;
3. each running robot takes its beacons (all are in: delivery is synchronous) and publishes
   ``Cmd(t)``;
4. simworld takes the commands and advances.

A paused robot is not driven and withdraws its liveliness token (as its lease would run out
in a process); it is resumed with its token back. A killed robot's endpoint is closed.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Optional, Sequence

from agent.node import RobotNode
from agent.process import RobotDriver
from coordinator.runtime.configs import header_fields, robot_configs
from coordinator.runtime.faults import ClaimTracker, FaultInjector, FaultPlan
from coordinator.runtime.garbage import GarbageSource
from simworld.node import SimworldNode
from simworld.process import SimworldDriver
from simworld.scenario import Scenario
from simworld.session import WorldSession
from wire import codec
from wire.bus import Inbox
from wire.keys import Keys
from wire.memory_bus import MemoryNetwork
from wire.messages import Cmd, Control
from wire.ticklog import TickLogWriter

RUN_ID = "inproc"


class InprocRun:
    """One run's nodes on one in-memory network (module docstring)."""

    def __init__(self, scenario: Scenario, run_dir: Path, method: str = "shoal", fault_plan: Sequence[str] = ()):
        self.scenario = scenario
        self.keys = keys = Keys(RUN_ID)
        self.net = MemoryNetwork(scenario.seed)
        self.writer = TickLogWriter(Path(run_dir) / "ticks.log")
        session = WorldSession(scenario, self.writer.write,
                               header_fields(scenario, method, "inproc", "lockstep", fault_plan))
        self.sim = SimworldDriver(SimworldNode(session, keys, "lockstep"), self.net.endpoint("simworld"))
        self.robots: dict[int, RobotDriver] = {}
        for rid, config in robot_configs(scenario, method, "lockstep").items():
            self.robots[rid] = RobotDriver(RobotNode(config, keys), self.net.endpoint(f"r{rid}"))
        self.paused: set[int] = set()
        self.coordinator = self.net.endpoint("coordinator")
        self.cmds = Inbox()
        self._cmd_sub = self.coordinator.subscribe(keys.cmd_all(), self.cmds)
        self.claims = ClaimTracker()
        self.garbage: list[tuple[GarbageSource, float]] = []  # (source, end time_s)

    @property
    def session(self) -> WorldSession:
        return self.sim.node.session

    def control(self, kind: str, tick: int, **args) -> None:
        self.coordinator.publish(self.keys.ctl(), codec.encode(Control(kind=kind, tick=tick, args=args)))

    def step(self) -> None:
        """One lockstep tick (module docstring)."""
        sim = self.sim
        sim.take_inputs()
        tick, time_s = sim.node.tick, sim.node.session.world.time_s
        for source, end_s in self.garbage:
            if time_s < end_s:
                source.publish_round(self.coordinator, tick, time_s)
        sim.take_inputs()
        sim.publish(sim.node.begin_tick())
        active = [self.robots[rid] for rid in sorted(self.robots) if rid not in self.paused]
        begun = []
        for robot in active:
            robot.take_control_and_senses()
            sense = robot.node.next_sense()
            if sense is not None:
                robot.begin(sense)
                begun.append(robot)
        for robot in begun:
            robot.take_beacons()
            robot.finish(timed_out=not robot.node.ready())
        sim.take_inputs()
        sim.publish(sim.node.advance())
        for _key, payload in self.cmds.drain():
            cmd = codec.decode(payload, expect=Cmd)
            self.claims.take(cmd)

    def close(self, reason: Optional[str] = None) -> str:
        reason = self.sim.node.close(reason)
        for robot in self.robots.values():
            robot.close()
        self._cmd_sub.undeclare()
        self.sim.close()
        self.writer.close()
        return reason


class NodeActuator:
    """Faults on robot nodes in one process: the in-process side of ``FaultInjector``. It has
    no network, so a plan with network faults fails at start (``network`` false)."""

    network = False

    def __init__(self, run: InprocRun):
        self.run = run

    def running(self, robot: int) -> bool:
        """Not killed: a paused robot still runs (as a SIGSTOPped process does for the processes
        runtime's actuator), so its pause ends with a resume."""
        return robot in self.run.robots

    def kill(self, robot: int) -> None:
        driver = self.run.robots.pop(robot)
        driver.close()
        driver.bus.close()  # its tokens vanish: simworld drops the robot, neighbours stop waiting
        self.run.paused.discard(robot)

    def pause(self, robot: int) -> None:
        self.run.paused.add(robot)
        self.run.robots[robot].withdraw()

    def resume(self, robot: int) -> None:
        self.run.paused.discard(robot)
        if robot in self.run.robots:
            self.run.robots[robot].announce()

    def impair(self, fault) -> None:  # pragma: no cover - refused at start (network = False)
        raise NotImplementedError("the in-process runtime has no network")

    restore = impair

    def start_garbage(self, duration_s: float) -> None:
        r = self.run
        r.garbage.append((GarbageSource(r.keys, len(r.scenario.robots), r.scenario.seed),
                          r.session.world.time_s + duration_s))


def run_inproc(scenario: Scenario, run_dir: Path, method: str = "shoal",
               faults: Optional[FaultPlan] = None,
               progress: Optional[Callable[[dict], None]] = None) -> str:
    """Run ``scenario`` to its end; the tick log is written to ``run_dir``. Returns how it ended."""
    faults = faults or FaultPlan([])
    run = InprocRun(scenario, run_dir, method, [f.spec for f in faults.faults])
    injector = FaultInjector(faults, NodeActuator(run), run.control)
    world = run.session.world
    try:
        while run.session.finished is None:
            injector.poll(world.time_s, world.tick, run.claims)
            run.step()
            if progress is not None and (world.tick % 50 == 0 or run.session.finished):
                progress({"tick": world.tick, "time_s": round(world.time_s, 2), "alive": len(world.live_ids),
                          "groups": run.claims.groups(), "epoch": run.claims.epoch(),
                          "captures": sum(t.foraged_s is not None for t in world.targets),
                          "targets": len(world.targets)})
    except KeyboardInterrupt:
        run.close("interrupted")
        raise
    except BaseException:
        run.close("error")
        raise
    return run.close()
