"""A seeded discrete-event model of the processes runtime's real-time clock, for tests.

It drives the very nodes a real-time run drives (``simworld.node.SimworldNode`` with the
real-time clock, one ``agent.node.RobotNode`` per robot), with every payload through the codec,
on a virtual clock: simworld ticks at a fixed rate (``dt_s``) on each robot's latest command;
each robot takes the newest ``Sense`` when it is scheduled, publishes its beacon, decides on
the beacons delivered by then and publishes its command after its compute time. Delivery
latencies, compute times, per-robot stalls (a starved process) and machine-wide stalls (every
robot, not simworld: the world keeps time) are drawn from a seeded generator, so a run is a
function of (scenario, seed, load): a real-time run's jitter, reproducible and in one process.

It is a model, not the runtime: no zenoh, no liveliness leases. ``run_rt_sim`` writes a run
directory (tick log, metrics) that ``coordinator.check.invariants.check_run`` reads like any other.
"""

from __future__ import annotations

import heapq
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from agent.node import RobotNode
from wire.liveliness import LOCKSTEP_BEACON_WAIT_S
from coordinator.report.metrics import compute_metrics
from coordinator.runtime.configs import header_fields, robot_configs
from simworld.node import SimworldNode
from simworld.scenario import Scenario
from simworld.session import WorldSession
from wire import codec
from wire.keys import Keys
from wire.messages import Cmd
from wire.ticklog import TickLogWriter, load_run


@dataclass(frozen=True)
class Load:
    """The machine, as the robots feel it (seconds)."""

    compute_s: float = 0.004  # a decision's CPU time (median)
    compute_sigma: float = 0.5  # lognormal spread of it
    latency_s: float = 0.002  # a message's delivery time (median)
    latency_sigma: float = 0.6
    wake_s: float = 0.002  # from a Sense's delivery to the robot's loop taking it (median)
    stall_p: float = 0.0  # per decision: the robot's process is starved after it
    stall_s: float = 0.15  # mean of such a stall (exponential)
    machine_stall_every_s: float = 0.0  # mean time between machine-wide stalls (0: none)
    machine_stall_s: float = 0.3  # mean length of one
    warmup_s: float = 0.02  # added to a decision whose epoch changed (the fields warm up: 120 sub-steps)


IDLE = Load()
LOADED = Load(compute_s=0.02, compute_sigma=0.8, latency_s=0.01, latency_sigma=1.0, wake_s=0.01,
              stall_p=0.01, stall_s=0.25, machine_stall_every_s=4.0, machine_stall_s=0.3, warmup_s=0.3)


class _Robot:
    def __init__(self, node: RobotNode):
        self.node = node
        self.busy_until = 0.0
        self.scheduled = False
        self.inbox: list[tuple[str, bytes]] = []  # beacons delivered, not yet taken
        self.epoch = -1  # the epoch of its last command
        self.waiting = False  # between begin and decide: waiting for ready()
        self.waiting_until = 0.0


class RealtimeSim:
    RUN_ID = "rtsim"

    def __init__(self, scenario: Scenario, run_dir: Path, load: Load = IDLE, seed: int = 0,
                 method: str = "shoal"):
        self.scenario = scenario
        self.load = load
        self.rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(0x5E,)))
        self.keys = keys = Keys(self.RUN_ID)
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        (self.run_dir / "scenario.toml").write_text(scenario.to_toml())
        self.writer = TickLogWriter(self.run_dir / "ticks.log")
        session = WorldSession(scenario, self.writer.write, header_fields(scenario, method, "rtsim", "realtime"))
        self.sim = SimworldNode(session, keys, "realtime")
        self.robots = {rid: _Robot(RobotNode(c, keys)) for rid, c in robot_configs(scenario, method, "realtime").items()}
        self.now = 0.0
        self._events: list = []
        self._seq = 0
        self._stall_until = 0.0  # a machine-wide stall of every robot
        self.beacon_wait_s = LOCKSTEP_BEACON_WAIT_S  # agent.process's default

    # -- randomness ----------------------------------------------------------------------------
    def _lognormal(self, median: float, sigma: float) -> float:
        return float(median * np.exp(sigma * self.rng.standard_normal()))

    def _latency(self) -> float:
        return self._lognormal(self.load.latency_s, self.load.latency_sigma)

    def _at(self, t: float, fn, *args) -> None:
        self._seq += 1
        heapq.heappush(self._events, (t, self._seq, fn, args))

    # -- the robot's loop ----------------------------------------------------------------------
    def _deliver_sense(self, rid: int, key: str, payload: bytes) -> None:
        r = self.robots.get(rid)
        if r is None:
            return
        r.node.on_sense(key, payload)
        self._schedule(r)

    def _deliver_beacon(self, rid: int, key: str, payload: bytes) -> None:
        r = self.robots[rid]
        r.inbox.append((key, payload))
        if r.waiting:
            self._take_and_maybe_decide(r)

    def _schedule(self, r: _Robot) -> None:
        if r.scheduled:
            return
        r.scheduled = True
        t = max(self.now, r.busy_until, self._stall_until) + self._lognormal(self.load.wake_s, 0.5)
        self._at(t, self._wake, r)

    def _wake(self, r: _Robot) -> None:
        r.scheduled = False
        if self.now < self._stall_until:
            self._schedule(r)
            return
        node = r.node
        sense = node.next_sense()
        if sense is None:
            return
        out = node.begin_tick(sense)
        for key, payload in out:
            self._publish_beacon(node.robot_id, key, payload)
        r.waiting_until = self.now + self.beacon_wait_s
        self._take_and_maybe_decide(r)

    def _take_and_maybe_decide(self, r: _Robot) -> None:
        """The driver's wait for ``ready()`` (real time: tick 0 only), bounded by its beacon wait."""
        node = r.node
        items, r.inbox = r.inbox, []
        for key, payload in items:
            node.on_beacon(key, payload)
        if node.ready():
            self._decide(r, False)
        elif self.now >= r.waiting_until:
            self._decide(r, True)
        elif not r.waiting:
            r.waiting = True
            self._at(r.waiting_until, self._wait_over, r)

    def _wait_over(self, r: _Robot) -> None:
        if r.waiting:
            self._take_and_maybe_decide(r)

    def _decide(self, r: _Robot, timed_out: bool) -> None:
        node = r.node
        r.waiting = False
        cmd = node.decide(timed_out)
        compute = self._lognormal(self.load.compute_s, self.load.compute_sigma)
        if self.rng.random() < self.load.stall_p:
            compute += float(self.rng.exponential(self.load.stall_s))
        for key, payload in cmd:
            if "/cmd/" in key:
                epoch = codec.decode(payload, key, expect=Cmd).epoch
                if epoch != r.epoch:
                    r.epoch = epoch
                    compute += self._lognormal(self.load.warmup_s, 0.5)
        done = self.now + compute
        r.busy_until = done
        for key, payload in cmd:
            if "/cmd/" in key:
                self._at(done + self._latency(), self._deliver_cmd, key, payload)
        self._at(done, self._after, r)

    def _after(self, r: _Robot) -> None:
        if r.node._senses:
            self._schedule(r)

    def _publish_beacon(self, sender: int, key: str, payload: bytes) -> None:
        for rid in self.robots:
            if rid != sender:
                self._at(self.now + self._latency(), self._deliver_beacon, rid, key, payload)

    def _deliver_cmd(self, key: str, payload: bytes) -> None:
        self.sim.on_cmd(key, payload)

    # -- simworld's loop -----------------------------------------------------------------------
    def _begin(self) -> None:
        for key, payload in self.sim.begin_tick():
            rid = int(key.rsplit("/", 1)[1])
            self._at(self.now + self._latency(), self._deliver_sense, rid, key, payload)

    def _machine_stall(self) -> None:
        self._stall_until = max(self._stall_until, self.now + float(self.rng.exponential(self.load.machine_stall_s)))
        self._at(self.now + float(self.rng.exponential(self.load.machine_stall_every_s)), self._machine_stall)

    def run(self, max_wall_s: Optional[float] = None) -> str:
        dt = self.scenario.dt_s
        sim = self.sim
        if self.load.machine_stall_every_s > 0:
            self._at(float(self.rng.exponential(self.load.machine_stall_every_s)) + 1.0, self._machine_stall)
        self._begin()
        while not sim.ready():  # tick 0: every robot decides once (the boot barrier)
            self._step()
        sim.advance()
        next_wall = self.now
        while sim.finished is None:
            self._begin()
            next_wall = next_wall + dt
            while self._events and self._events[0][0] <= next_wall:
                self._step()
            self.now = next_wall
            sim.advance_realtime()
        reason = sim.close()
        self.writer.close()
        return reason

    def _step(self) -> None:
        t, _seq, fn, args = heapq.heappop(self._events)
        self.now = max(self.now, t)
        fn(*args)

    def counts(self) -> dict[str, int]:
        total: dict[str, int] = {}
        for r in self.robots.values():
            for k, v in r.node.counts.items():
                total[k] = total.get(k, 0) + v
            g = r.node.agent.grouping
            if g is not None:
                for cause, n in g.events.items():
                    total[f"ev_{cause}"] = total.get(f"ev_{cause}", 0) + n
        return total


def run_rt_sim(scenario: Scenario, run_dir: Path, load: Load = IDLE, seed: int = 0) -> dict:
    """Run ``scenario`` in the model; returns its metrics (also in ``run_dir/metrics.json``)
    plus ``counts`` (the robots' counters summed, epochs started by cause as ``ev_<cause>``)."""
    sim = RealtimeSim(scenario, run_dir, load, seed)
    sim.run()
    header, ticks, end = load_run(run_dir)
    metrics = compute_metrics(header, ticks, end)
    metrics["counts"] = sim.counts()
    (Path(run_dir) / "metrics.json").write_text(json.dumps(metrics, indent=2, default=str) + "\n")
    return metrics
