"""Fault injection: parsing ``--fault`` specs and applying them, in either runtime.

Spec grammar (repeatable flag)::

    kill:r3@5            SIGKILL robot 3 at t = 5 s
    pause:r3@5+3         SIGSTOP robot 3 for 3 s, then SIGCONT
    garbage:all@0+60     a separate process publishes malformed/hostile payloads on every key for 60 s
    kill:pilot@4         the pilot of group 0 at that time (pilot:all = every pilot)
    kill:router@10+2     SIGKILL the zenoh router, restart it on its endpoint 2 wall seconds later
    kill:simworld@10+2   SIGKILL simworld, restart it 2 wall seconds later from its tick log
    pause:pilot@4+3
    partition:x<35@3+6   robots on either side of x = 35 cannot hear each other for 6 s (also y<...);
                         overlapping partitions compose: each one's end removes its own rule

Network faults act below zenoh, on the robot processes' own links (processes runtime only; the
network layer is ``coordinator.runtime.netns``, ``netfaults`` and ``delay_relay``)::

    loss:all@0+999=10%       drop 10 % of the target's packets, both directions
    delay:r3@5+10=50,25      delay its traffic by 50 ms +- 25 ms (uniform, seeded), both directions
    cut:pilot@5+3            black-hole its traffic for 3 s (no FIN, no RST: leases expire)
    bandwidth:all@2+20=200kbit   limit its link to 200 kbit/s each way (bit, kbit, mbit, gbit)

Their targets are ``all``, ``rN``, ``pilot`` or ``pilot:all``; each needs a duration and (but
``cut``) a value after ``=``. A runtime whose actuator cannot carry them out (``network`` false:
the in-process runtime) fails at start (``FaultPlan.check_runtime``, ``FaultInjector``).

Every fault kind behaves the same in both runtimes (``FaultInjector``, one actuator per runtime)
or fails at start.
Every applied fault is recorded in the tick log as an event ``fault`` with ``fault_kind``,
``target``, ``at_s`` (and ``robots`` actually hit); every planned fault is in the tick-log header
(``fault_plan``), so metrics also tell a fault that never applied (``coordinator.report.fault_metrics``),
and derive ``detected_after_s`` and ``recovered_after_s`` from the log.
"""

from __future__ import annotations

import math
import re
import time
from dataclasses import dataclass, field
from typing import Callable, Optional, Protocol

from simworld.radio import parse_partition

PROCESS_TARGETS = ("router", "simworld")  # infrastructure a kill crashes and restarts (processes only)
NETWORK_KINDS = ("loss", "delay", "cut", "bandwidth")
KINDS = ("kill", "pause", "garbage", "partition", *NETWORK_KINDS)
_SPEC = re.compile(r"^([a-z]+):([^@=]+)@([^+=]*)(?:\+([^=]*))?(?:=(.+))?$")
_NUMBER = re.compile(r"^(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)$")
_RATE_UNITS = {"bit": 1, "kbit": 1_000, "mbit": 1_000_000, "gbit": 1_000_000_000}


class FaultSpecError(ValueError):
    pass


class FaultUnsupported(FaultSpecError):
    """A well-formed fault this runtime or machine cannot carry out (raised at start)."""


@dataclass
class Fault:
    kind: str  # kill | pause | garbage | partition | loss | delay | cut | bandwidth
    target: str  # "r3" | "pilot" | "pilot:all" | "all" | "x<35"
    at_s: float
    duration_s: Optional[float] = None
    value: Optional[str] = None  # network faults: "10%" (loss), "50,25" (delay), "200kbit" (bandwidth)
    robots: list[int] = field(default_factory=list)  # resolved when applied
    started: bool = False
    ended: bool = False
    wall_start: float = 0.0  # CLOCK_MONOTONIC when a router/simworld crash began
    crash_tick: int = -1  # the run's tick when it crashed
    noted: bool = False  # its notes went out (after the restart)

    @property
    def spec(self) -> str:
        d = f"+{_seconds(self.duration_s)}" if self.duration_s is not None else ""
        v = f"={self.value}" if self.value is not None else ""
        return f"{self.kind}:{self.target}@{_seconds(self.at_s)}{d}{v}"

    @property
    def network(self) -> bool:
        return self.kind in NETWORK_KINDS

    @property
    def loss_fraction(self) -> float:
        """loss: the fraction of packets dropped (``10%`` -> 0.1)."""
        return _loss(self.value) / 100.0

    @property
    def delay_ms(self) -> tuple[float, float]:
        """delay: (mean, jitter) in ms; each chunk waits mean +- jitter (uniform)."""
        return _delay(self.value)

    @property
    def rate_bit_s(self) -> int:
        """bandwidth: the rate in bit/s (``200kbit`` -> 200000)."""
        return _rate(self.value)


def _seconds(x: float) -> str:
    """``5.0`` -> ``"5"``, ``2.5`` -> ``"2.5"``: as short as ``:g`` and, unlike it, never an
    exponent or a rounding (a spec parses back to the same fault)."""
    g = f"{x:g}"
    if "e" not in g and float(g) == x:
        return g
    return f"{x:.17f}".rstrip("0").rstrip(".")


def _loss(value: Optional[str]) -> float:
    m = re.fullmatch(r"([0-9]+(?:\.[0-9]*)?)%", value or "")
    if not m or not 0.0 <= float(m.group(1)) <= 100.0:
        raise ValueError("a percentage 0..100 with its %, e.g. 10%")
    return float(m.group(1))


def _delay(value: Optional[str]) -> tuple[float, float]:
    m = re.fullmatch(r"([0-9]+(?:\.[0-9]*)?)(?:,([0-9]+(?:\.[0-9]*)?))?", value or "")
    if not m:
        raise ValueError("MEAN[,JITTER] in milliseconds, e.g. 50 or 50,25")
    mean, jitter = float(m.group(1)), float(m.group(2) or 0.0)
    if jitter > mean or mean > 10_000:
        raise ValueError("a jitter no larger than the mean (delays stay >= 0) and a mean <= 10000 ms")
    return mean, jitter


def _rate(value: Optional[str]) -> int:
    m = re.fullmatch(r"([0-9]+(?:\.[0-9]*)?)(bit|kbit|mbit|gbit)", (value or "").lower())
    if not m or float(m.group(1)) * _RATE_UNITS[m.group(2)] < 8_000:
        raise ValueError("a rate of at least 8kbit with its unit (bit, kbit, mbit, gbit), e.g. 200kbit")
    return int(float(m.group(1)) * _RATE_UNITS[m.group(2)])


def parse_fault(spec: str) -> Fault:
    m = _SPEC.match(spec.strip())
    if not m:
        raise FaultSpecError(f"--fault {spec!r}: expected KIND:TARGET@T[+D][=VALUE], e.g. kill:r3@5, "
                             "pause:r3@5+3, garbage:all@0+60, kill:pilot@4, partition:x<35@3+6, "
                             "loss:all@0+60=10%, delay:r3@5+10=50,25, cut:pilot@5+3, bandwidth:all@0+60=200kbit")
    kind, target, at_s, dur, value = m.group(1), m.group(2), m.group(3), m.group(4), m.group(5)
    if kind not in KINDS:
        raise FaultSpecError(f"--fault {spec!r}: unknown kind {kind!r}; expected KIND:TARGET@T[+D][=VALUE] with "
                             f"KIND one of {', '.join(KINDS)}")
    for what, text in (("time T", at_s), ("duration D", dur)):
        if text is not None and not _NUMBER.match(text):
            raise FaultSpecError(f"--fault {spec!r}: the {what} {text!r} is not a number of seconds "
                                 "(like 5 or 2.5)")
    at = float(at_s)
    duration = float(dur) if dur is not None else None
    if kind in NETWORK_KINDS:
        return _network_fault(spec, kind, target, at, duration, value)
    if value is not None:
        raise FaultSpecError(f"--fault {spec!r}: {kind} takes no value (=...)")
    if kind in ("pause", "garbage", "partition") and duration is None:
        raise FaultSpecError(f"--fault {spec!r}: {kind} needs a duration: {kind}:{target}@{at:g}+D")
    if kind == "kill" and target in PROCESS_TARGETS:
        if duration is None:
            raise FaultSpecError(f"--fault {spec!r}: a {target} crash needs the outage in wall seconds: "
                                 f"kill:{target}@{at:g}+D (it is restarted after D)")
        return Fault(kind, target, at, duration)
    if kind == "kill" and duration is not None:
        raise FaultSpecError(f"--fault {spec!r}: a kill has no duration: kill:{target}@{at:g} "
                             f"(pause:{target}@{at:g}+{duration:g} stops and resumes)")
    if kind in ("kill", "pause") and not (re.fullmatch(r"r\d+", target) or target in ("pilot", "pilot:all")):
        raise FaultSpecError(f"--fault {spec!r}: target must be rN, pilot or pilot:all")
    if kind == "garbage" and target != "all":
        raise FaultSpecError(f"--fault {spec!r}: garbage targets 'all'")
    if kind == "partition":
        try:
            parse_partition(target)  # the rule simworld's radio will apply: one grammar for both
        except ValueError:
            raise FaultSpecError(f"--fault {spec!r}: partition target must be x<N or y<N "
                                 "(N a number of metres)") from None
    return Fault(kind, target, at, duration)


_VALUE_EXAMPLE = {"loss": "=10%", "delay": "=50,25", "bandwidth": "=200kbit"}


def _network_fault(spec: str, kind: str, target: str, at: float, duration: Optional[float],
                   value: Optional[str]) -> Fault:
    if not (re.fullmatch(r"r\d+", target) or target in ("all", "pilot", "pilot:all")):
        raise FaultSpecError(f"--fault {spec!r}: target must be all, rN, pilot or pilot:all")
    if duration is None:
        raise FaultSpecError(f"--fault {spec!r}: {kind} needs a duration: "
                             f"{kind}:{target}@{at:g}+D{_VALUE_EXAMPLE.get(kind, '')}")
    if kind == "cut":
        if value is not None:
            raise FaultSpecError(f"--fault {spec!r}: cut takes no value (it drops everything)")
    else:
        if value is None:
            raise FaultSpecError(f"--fault {spec!r}: {kind} needs a value: "
                                 f"{kind}:{target}@{at:g}+{duration:g}{_VALUE_EXAMPLE[kind]}")
        try:
            {"loss": _loss, "delay": _delay, "bandwidth": _rate}[kind](value)
        except ValueError as exc:
            raise FaultSpecError(f"--fault {spec!r}: {kind} value {value!r}: expected {exc}") from None
    return Fault(kind, target, at, duration, value)


def pilots_claimed(claims, which: str) -> list[int]:
    """From ``(robot, group, is_pilot)`` claims of live robots: the pilot of group 0 (the lowest
    group id; the lowest robot id if two claim it) or, for ``pilot:all``, every group's pilot.
    Both runtimes resolve ``pilot`` targets through this, from what the robots themselves claim."""
    pilots: dict[int, int] = {}
    for rid, group, is_pilot in sorted(claims):
        if is_pilot and group >= 0:
            pilots.setdefault(group, rid)
    if not pilots:
        return []
    return sorted(pilots.values()) if which == "pilot:all" else [pilots[min(pilots)]]


def resolve_targets(fault: "Fault", claims, everyone=()) -> list[int]:
    """The robots a kill/pause/network fault hits now (``all``: ``everyone``)."""
    if fault.target == "all":
        return sorted(everyone)
    if re.fullmatch(r"r\d+", fault.target):
        return [int(fault.target[1:])]
    return pilots_claimed(claims, fault.target)


class FaultPlan:
    def __init__(self, faults: list[Fault], robot_ids=None):
        self.faults = faults
        self.robot_ids = sorted(robot_ids) if robot_ids is not None else None

    @property
    def network(self) -> bool:
        """Does the plan hold a network fault (the run then needs ``coordinator.runtime.netns``)?"""
        return any(f.network for f in self.faults)

    def check_runtime(self, runtime: str) -> None:
        """Fail at start if ``runtime`` cannot carry out every fault of the plan: network faults
        and router/simworld crashes need processes."""
        for f in self.faults:
            if runtime == "inproc" and f.kind == "kill" and f.target in PROCESS_TARGETS:
                raise FaultSpecError(f"--fault {f.spec!r}: the in-process runtime has no {f.target} process "
                                     "to crash (use --runtime processes)")
        if runtime != "processes" and self.network:
            bad = ", ".join(f.spec for f in self.faults if f.network)
            raise FaultUnsupported(f"--fault {bad}: network faults act on the robot processes' links; "
                                   f"the {runtime} runtime has none (use --runtime processes)")

    @classmethod
    def parse(cls, specs: list[str], robot_ids=None) -> "FaultPlan":
        """``robot_ids``: the scenario's robots; a fault naming another robot fails here, at start."""
        plan = cls([parse_fault(s) for s in specs], robot_ids)
        if robot_ids is not None:
            ids = sorted(robot_ids)
            for f in plan.faults:
                if re.fullmatch(r"r\d+", f.target) and int(f.target[1:]) not in ids:
                    raise FaultSpecError(f"--fault {f.spec!r}: robot {f.target[1:]} does not exist "
                                         f"(the scenario has robots {ids[0]}..{ids[-1]})")
        return plan


def first_tick_at(time_s: float, dt_s: float) -> int:
    """The first tick ``t`` whose mission time ``t * dt_s`` reaches ``time_s`` (to 1e-9 s): the
    tick at which ``FaultInjector.poll`` starts a fault due at ``time_s``."""
    t = max(0, math.ceil((time_s - 1e-9) / dt_s))
    while t > 0 and (t - 1) * dt_s + 1e-9 >= time_s:
        t -= 1
    while t * dt_s + 1e-9 < time_s:
        t += 1
    return t


def partition_schedule(plan: FaultPlan, dt_s: float) -> list[dict]:
    """The plan's partitions as simworld applies them (tick-log header ``partition_schedule``):
    ``spec``, ``rule``, ``at_s``, ``duration_s``, ``start_tick`` and ``end_tick`` (first ticks at
    or after start and end, ``first_tick_at``), in plan order. A partition is a property of the
    world's radio, so the world switches it at its tick itself; a message from the coordinator
    would land a tick or two late in the processes runtime, and the runtimes would disagree."""
    return [{"spec": f.spec, "rule": f.target, "at_s": f.at_s, "duration_s": f.duration_s,
             "start_tick": first_tick_at(f.at_s, dt_s), "end_tick": first_tick_at(f.at_s + f.duration_s, dt_s)}
            for f in plan.faults if f.kind == "partition"]


class Actuator(Protocol):
    """How a runtime carries out the faults that act on robots: signals to processes
    (``coordinator.runtime.processes``) or calls on nodes (``coordinator.runtime.inproc``)."""

    def running(self, robot: int) -> bool: ...

    def kill(self, robot: int) -> None: ...

    def pause(self, robot: int) -> None: ...

    def resume(self, robot: int) -> None: ...

    def start_garbage(self, duration_s: float) -> None: ...

    def crash(self, process: str) -> None:
        """SIGKILL ``router`` or ``simworld``."""

    def restart(self, process: str) -> None:
        """Start it again (simworld resumes from its tick log)."""

    # network faults (``NETWORK_KINDS``): an actuator that cannot carry them out says so with
    # ``network = False``, and a plan holding one fails when the injector is made
    network: bool

    def impair(self, fault: Fault) -> None:
        """Start network fault ``fault`` on ``fault.robots`` (resolved by the injector)."""

    def restore(self, fault: Fault) -> None:
        """End network fault ``fault``; what the network layer measured is its own record."""


ControlSender = Callable[..., None]  # control(kind, tick, **args): a Control message to the run


class FaultInjector:
    """The one fault injector of both runtimes. ``poll`` starts and ends the faults due at the
    mission time it is given; robot faults go to the runtime's ``Actuator``, the fault records
    (``fault``, ``fault_end`` notes in the tick log) go to simworld as ``Control`` messages over
    the run's bus, the same in both runtimes. Partitions are not the injector's: simworld switches
    them at their ticks from the header's ``partition_schedule``. ``pilot`` targets resolve from
    the robots' own claims (``ClaimTracker``), never from anyone's decision."""

    def __init__(self, plan: FaultPlan, actuator: Actuator, control: ControlSender,
                 stamp_wall: bool = False):
        """``stamp_wall``: fault notes carry the coordinator's CLOCK_MONOTONIC (processes).
        Raises ``FaultUnsupported`` if the plan holds a network fault the actuator cannot do."""
        if plan.network and not getattr(actuator, "network", False):
            raise FaultUnsupported(f"--fault {', '.join(f.spec for f in plan.faults if f.network)}: "
                                   "this runtime cannot apply network faults")
        self.plan, self.actuator, self.control = plan, actuator, control
        self.stamp_wall = stamp_wall

    def poll(self, time_s: float, tick: int, claims: "ClaimTracker") -> None:
        now = time_s + 1e-9
        for f in self.plan.faults:
            if f.kind == "partition":
                continue  # simworld's (partition_schedule)
            if f.kind == "kill" and f.target in PROCESS_TARGETS:
                self._outage(f, now, tick)
                continue
            if not f.started and now >= f.at_s:
                f.started = True
                if f.kind in ("kill", "pause") or f.network:
                    live = claims.live(self.actuator.running)
                    everyone = self.plan.robot_ids if self.plan.robot_ids is not None else [c[0] for c in live]
                    f.robots = [r for r in resolve_targets(f, live, everyone) if self.actuator.running(r)]
                if f.network:
                    self.actuator.impair(f)
                elif f.kind in ("kill", "pause"):
                    for rid in f.robots:
                        (self.actuator.kill if f.kind == "kill" else self.actuator.pause)(rid)
                elif f.kind == "garbage":
                    self.actuator.start_garbage(float(f.duration_s or 0.0))
                self._note(f, "start")
            if f.started and not f.ended and f.duration_s is not None and now >= f.at_s + f.duration_s:
                f.ended = True
                if f.kind == "pause":
                    for rid in f.robots:
                        if self.actuator.running(rid):
                            self.actuator.resume(rid)
                elif f.network:
                    self.actuator.restore(f)
                self._note(f, "end")

    def _outage(self, f: Fault, now_s: float, tick: int) -> None:
        """A router or simworld crash: mission time stands still while it is down, so its
        duration is wall time. Both notes go out once the run ticks again after the restart
        (before that nobody may be there to log them)."""
        if not f.started and now_s >= f.at_s:
            f.started = True
            f.wall_start = time.monotonic()
            f.crash_tick = tick
            self.actuator.crash(f.target)
        elif f.started and not f.ended and time.monotonic() - f.wall_start >= (f.duration_s or 0.0):
            f.ended = True
            self.actuator.restart(f.target)
        elif f.ended and not f.noted and tick > f.crash_tick:
            f.noted = True
            self._note(f, "start")
            self._note(f, "end")

    def outage_running(self) -> bool:
        """A crashed router or simworld has not been restarted yet."""
        return any(f.kind == "kill" and f.target in PROCESS_TARGETS and f.started and not f.ended
                   for f in self.plan.faults)

    def _note(self, f: Fault, phase: str) -> None:
        extra = {"injected_monotonic": time.monotonic()} if self.stamp_wall else {}
        self.control("fault", 0, phase=phase, fault_kind=f.kind, target=f.target, at_s=f.at_s,
                     duration_s=f.duration_s if f.duration_s is not None else -1.0,
                     robots=",".join(str(r) for r in f.robots), spec=f.spec, **extra)


class ClaimTracker:
    """What each robot last claimed in its ``Cmd`` (epoch, group, is_pilot), as the coordinator
    hears it on ``cmd/*``: the input of ``pilot`` fault targets and of the progress line."""

    def __init__(self) -> None:
        self.claims: dict[int, tuple[int, int, bool]] = {}

    def take(self, cmd) -> None:
        self.claims[cmd.sender] = (cmd.epoch, cmd.group, cmd.is_pilot)

    def live(self, running: Callable[[int], bool]) -> list[tuple[int, int, bool]]:
        """(robot, group, is_pilot) of the robots still running, sorted by robot."""
        return [(rid, group, is_pilot) for rid, (_e, group, is_pilot) in sorted(self.claims.items())
                if running(rid)]

    def groups(self) -> int:
        return len({c[1] for c in self.claims.values() if c[1] >= 0})

    def epoch(self) -> int:
        return max((c[0] for c in self.claims.values()), default=-1)
