"""Fault injection from the command line: parsing ``--fault`` specs and applying them.

Spec grammar (repeatable flag)::

    kill:r3@5            SIGKILL robot 3 at t = 5 s
    pause:r3@5+3         SIGSTOP robot 3 for 3 s, then SIGCONT
    garbage:all@0+60     a separate process publishes malformed/hostile payloads on every key for 60 s
    kill:pilot@4         the pilot of group 0 at that time (pilot:all = every pilot)
    pause:pilot@4+3
    partition:x<35@3+6   robots on either side of x = 35 cannot hear each other for 6 s (also y<...)

Every applied fault is recorded in the tick log as an event ``fault`` with ``fault_kind``,
``target``, ``at_s`` (and ``robots`` actually hit); metrics derive ``detected_after_s`` and
``recovered_after_s`` from the log.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Optional


_SPEC = re.compile(r"^(kill|pause|garbage|partition):([^@]+)@([0-9.]+)(?:\+([0-9.]+))?$")


class FaultSpecError(ValueError):
    pass


@dataclass
class Fault:
    kind: str  # kill | pause | garbage | partition
    target: str  # "r3" | "pilot" | "pilot:all" | "all" | "x<35"
    at_s: float
    duration_s: Optional[float] = None
    robots: list[int] = field(default_factory=list)  # resolved when applied
    started: bool = False
    ended: bool = False

    @property
    def spec(self) -> str:
        d = f"+{self.duration_s:g}" if self.duration_s is not None else ""
        return f"{self.kind}:{self.target}@{self.at_s:g}{d}"


def parse_fault(spec: str) -> Fault:
    m = _SPEC.match(spec.strip())
    if not m:
        raise FaultSpecError(f"--fault {spec!r}: expected KIND:TARGET@T[+D], e.g. kill:r3@5, "
                             "pause:r3@5+3, garbage:all@0+60, kill:pilot@4, partition:x<35@3+6")
    kind, target, at, dur = m.group(1), m.group(2), float(m.group(3)), m.group(4)
    duration = float(dur) if dur is not None else None
    if kind in ("pause", "garbage", "partition") and duration is None:
        raise FaultSpecError(f"--fault {spec!r}: {kind} needs a duration: {kind}:{target}@{at:g}+D")
    if kind == "kill" and duration is not None:
        raise FaultSpecError(f"--fault {spec!r}: a kill has no duration: kill:{target}@{at:g} "
                             f"(pause:{target}@{at:g}+{duration:g} stops and resumes)")
    if kind in ("kill", "pause") and not (re.fullmatch(r"r\d+", target) or target in ("pilot", "pilot:all")):
        raise FaultSpecError(f"--fault {spec!r}: target must be rN, pilot or pilot:all")
    if kind == "garbage" and target != "all":
        raise FaultSpecError(f"--fault {spec!r}: garbage targets 'all'")
    if kind == "partition" and not re.fullmatch(r"[xy]<-?[0-9.]+", target):
        raise FaultSpecError(f"--fault {spec!r}: partition target must be x<N or y<N")
    return Fault(kind, target, at, duration)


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


def resolve_targets(fault: "Fault", claims) -> list[int]:
    """The robots a kill/pause fault hits now."""
    if fault.target.startswith("r"):
        return [int(fault.target[1:])]
    return pilots_claimed(claims, fault.target)


class FaultPlan:
    def __init__(self, faults: list[Fault]):
        self.faults = faults

    @classmethod
    def parse(cls, specs: list[str], robot_ids=None) -> "FaultPlan":
        """``robot_ids``: the scenario's robots; a fault naming another robot fails here, at start."""
        plan = cls([parse_fault(s) for s in specs])
        if robot_ids is not None:
            ids = sorted(robot_ids)
            for f in plan.faults:
                if f.target.startswith("r") and int(f.target[1:]) not in ids:
                    raise FaultSpecError(f"--fault {f.spec!r}: robot {f.target[1:]} does not exist "
                                         f"(the scenario has robots {ids[0]}..{ids[-1]})")
        return plan

    def apply_inproc(self, session, agents: dict, paused: set[int]) -> set[int]:
        """Start and end faults due at the session's current time; returns the paused set."""
        now = session.world.time_s + 1e-9
        paused = set(paused)
        for f in self.faults:
            if not f.started and now >= f.at_s:
                f.started = True
                if f.kind in ("kill", "pause"):
                    claims = []
                    for rid, agent in agents.items():
                        if rid in paused:
                            continue
                        a = agent.current_assignment()
                        if a is not None and rid in a.group_of:
                            group = a.group_of[rid]
                            claims.append((rid, group, a.pilot_of.get(group) == rid))
                    f.robots = [r for r in resolve_targets(f, claims) if r in agents]
                    for rid in f.robots:
                        if f.kind == "kill":
                            agents.pop(rid)
                            session.kill(rid, "killed")
                        else:
                            paused.add(rid)
                elif f.kind == "partition":
                    session.set_partition(f.target)
                # garbage needs a wire: in-process it has no receiver to hit (recorded only)
                session.note("fault", fault_kind=f.kind, target=f.target, at_s=f.at_s,
                             duration_s=f.duration_s, robots=f.robots, spec=f.spec)
            if f.started and not f.ended and f.duration_s is not None and now >= f.at_s + f.duration_s:
                f.ended = True
                if f.kind == "pause":
                    paused -= set(f.robots)
                elif f.kind == "partition":
                    session.set_partition(None)
                session.note("fault_end", fault_kind=f.kind, target=f.target, robots=f.robots, spec=f.spec)
        return paused
