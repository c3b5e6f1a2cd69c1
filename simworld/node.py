"""The simworld node: the world's side of the protocol, without I/O (h11's shape).

It owns a ``WorldSession`` (ground truth, tick order, tick-log records to a sink) and speaks to
robots in payloads: ``Sense`` out, ``Cmd`` in, ``TickEvent`` out, liveliness of the robots'
tokens in (a robot whose token vanished is dropped from the run, its body left standing in the
world, one whose token is back is re-admitted; a robot a kill fault hit leaves the field once
dropped: ``simworld.world``). ``simworld.process`` drives it on zenoh; the in-process runner
drives the same class on the in-memory bus.

Inputs: ``on_cmd(key, payload)``, ``on_control(key, payload)`` (stop, fault notes),
``on_liveliness(key, alive)``. Every payload is validated; a rejected one is counted. The
planned partitions come with the header (``partition_schedule``): the world switches each at its
start and end ticks itself and notes ``partition`` and ``fault``/``fault_end``,
so both runtimes cut the radio at the same tick.

Per tick ``t``:

1. ``begin_tick()`` -> one ``Sense(t)`` per live robot to publish;
2. feed ``Cmd`` payloads with ``on_cmd`` until ``ready()`` (lockstep: every live robot's
   ``Cmd(t)`` is in) or the driver's deadline passes;
3. ``advance()`` (lockstep, and real time's tick 0) or ``advance_realtime()`` (each robot's latest
   command; one older than ``stale_ticks`` decays to a stop, its speed halving each stale tick)
   -> the ``TickEvent`` to publish. ``finished`` tells when the run is over.

A late command (for a tick already advanced) is counted and ignored; a command for a tick not
yet sensed is rejected (a forged far-future one would otherwise outrank every genuine one).
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Optional

from simworld.session import WorldSession
from wire import codec
from wire.codec import RejectCounter
from wire.keys import Keys
from wire.messages import Cmd, Control, TickEvent

Outgoing = list[tuple[str, bytes]]


class SimworldNode:
    def __init__(self, session: WorldSession, keys: Keys, clock: str, stale_ticks: int = 5,
                 wall_clock: Optional[Callable[[], float]] = None, t0_monotonic: float = 0.0):
        """``wall_clock``/``t0_monotonic``: the process's wall seconds since start and its
        CLOCK_MONOTONIC origin, to place injected faults in wall time (None in-process)."""
        self.session = session
        self.keys = keys
        self.clock = clock
        self.stale_ticks = stale_ticks
        self.wall_clock = wall_clock
        self.t0_monotonic = t0_monotonic
        self.guard = RejectCounter("simworld")
        self.counts = {"in_range_total": 0, "robot_ticks": 0, "late_commands": 0,
                       "late_cmds_ignored": 0, "tx_bytes": 0, "tx_msgs": 0}
        self.stop_requested = False
        self.alive: set[int] = set()  # robots whose liveliness token is up
        self._liveliness: list[tuple[int, bool]] = []  # not yet applied to the world
        self._got: dict[int, Cmd] = {}  # lockstep: this tick's commands
        self._latest: dict[int, Cmd] = {}  # real time: each robot's latest command
        self._sensed: frozenset[int] = frozenset()

    @property
    def tick(self) -> int:
        return self.session.tick

    @property
    def finished(self) -> Optional[str]:
        return self.session.finished

    # -- inputs --------------------------------------------------------------------------------
    def on_liveliness(self, key: str, alive: bool) -> None:
        try:
            rid = self.keys.robot_of(key)
        except ValueError:
            return  # simworld's own token, or garbage
        (self.alive.add if alive else self.alive.discard)(rid)
        self._liveliness.append((rid, alive))

    def on_control(self, key: str, payload: bytes) -> None:
        msg = self.guard.decode(payload, key, expect=Control)
        if msg is None:
            return
        if msg.kind == "stop":
            self.stop_requested = True
        elif msg.kind == "fault":
            self._note_fault(dict(msg.args))

    def on_cmd(self, key: str, payload: bytes) -> None:
        tick = self.session.tick
        msg = self.guard.decode(payload, key, expect=Cmd, tick_window=(0, tick))
        if msg is None:
            return
        if self.clock == "lockstep" or tick == 0:
            if msg.tick != tick:
                self.counts["late_cmds_ignored"] += 1
            else:
                self._got[msg.sender] = msg
        else:
            old = self._latest.get(msg.sender)
            if old is None or msg.tick >= old.tick:
                self._latest[msg.sender] = msg

    # -- the run -------------------------------------------------------------------------------
    def robots_up(self) -> bool:
        """Every robot of the scenario has its token up: the run may start. The start-up
        "alive" events are then moot (a loss since is not)."""
        if not set(self.session.world.robots) <= self.alive:
            return False
        self._liveliness = [e for e in self._liveliness if not e[1]]
        return True

    def begin_tick(self) -> Outgoing:
        """Switch the partitions due at ``t``, apply liveliness news, then ``Sense(t)`` for every
        live robot."""
        self._switch_partitions()
        self.apply_liveliness()
        self._got = {}
        out = []
        sensed = self.session.sense_all()
        for rid, sense in sensed.items():
            payload = codec.encode(sense)
            out.append((self.keys.sense(rid), payload))
            self.counts["tx_bytes"] += len(payload)
            self.counts["tx_msgs"] += 1
            self.counts["in_range_total"] += len(sense.in_range)
            self.counts["robot_ticks"] += 1
        self._sensed = frozenset(sensed)
        return out

    def ready(self) -> bool:
        """Every live robot's command for this tick is in (lockstep, and real time's tick 0)."""
        self.apply_liveliness()
        live = set(self.session.world.live_ids)
        return (self._sensed & live) <= self._got.keys()

    def missing(self) -> list[int]:
        """Live robots sensed this tick whose command is not in yet, by id."""
        live = set(self.session.world.live_ids)
        return sorted((self._sensed & live) - self._got.keys())

    def advance(self) -> Outgoing:
        """Lockstep: integrate tick t with the commands that came; the missing ones are late."""
        live = set(self.session.world.live_ids)
        cmds = {r: c for r, c in self._got.items() if r in live}
        late = sorted(live - cmds.keys())
        if self.clock == "realtime":  # tick 0 of real time is a lockstep tick
            self._latest.update(cmds)
        return self._advance(cmds, late)

    def advance_realtime(self) -> Outgoing:
        """Real time: integrate tick t with each live robot's latest command (module doc)."""
        tick = self.session.tick
        cmds, late = {}, []
        for rid in self.session.world.live_ids:
            c = self._latest.get(rid)
            if c is None:
                late.append(rid)
                continue
            age = tick - c.tick
            if age > 0:
                late.append(rid)
            if age > self.stale_ticks:  # stale: decay to a stop
                c = dataclasses.replace(c, speed_mps=c.speed_mps * 0.5 ** (age - self.stale_ticks))
            cmds[rid] = c
        return self._advance(cmds, late)

    def _advance(self, cmds: dict[int, Cmd], late: list[int]) -> Outgoing:
        self.counts["late_commands"] += len(late)
        self.session.advance(cmds, late)
        w = self.session.world
        ev = TickEvent(tick=w.tick, time_s=w.time_s, live=tuple(w.live_ids), late=len(late),
                       captures=sum(t.foraged_s is not None for t in w.targets))
        return [(self.keys.tick(), codec.encode(ev))]

    def close(self, reason: Optional[str] = None) -> str:
        """End the run (idempotent): the end record carries the counters."""
        return self.session.close(reason, **self.counts, simworld_rejected=self.guard.rejected,
                                  simworld_rejects=dict(self.guard.counts))

    # -- internals -----------------------------------------------------------------------------
    def apply_liveliness(self) -> None:
        events, self._liveliness = self._liveliness, []
        world = self.session.world
        for rid, alive in events:
            if rid not in world.robots:
                continue
            if not alive and world.robots[rid].alive:
                self.session.kill(rid, "liveliness_lost")
            elif alive and not world.robots[rid].alive:
                self.session.revive(rid, "liveliness_back")

    def _switch_partitions(self) -> None:
        """The header's ``partition_schedule`` entries that start or end at this tick, in plan
        order (each one's start before its end). A resumed simworld replayed the earlier ones."""
        tick = self.session.tick
        for p in self.session.header.get("partition_schedule") or ():
            for phase, at in (("start", p["start_tick"]), ("end", p["end_tick"])):
                if at != tick:
                    continue
                self.session.set_partition(p["rule"], end=phase == "end")
                self.session.note("partition", rule=p["rule"], **({"op": "end"} if phase == "end" else {}))
                self.session.note("fault" if phase == "start" else "fault_end", fault_kind="partition",
                                  target=p["rule"], at_s=float(p["at_s"]), duration_s=p["duration_s"], robots=[],
                                  spec=p["spec"])

    def _note_fault(self, args: dict) -> None:
        robots = [int(r) for r in str(args.pop("robots", "")).split(",") if r != ""]
        injected = args.pop("injected_monotonic", None)
        extra = {}
        if self.wall_clock is not None and isinstance(injected, float):
            extra["wall_s"] = round(injected - self.t0_monotonic, 4)
        duration = args.get("duration_s", -1)
        start = args.pop("phase", "start") == "start"
        self.session.note("fault" if start else "fault_end", **extra,
                          fault_kind=args.get("fault_kind"), target=args.get("target"),
                          at_s=float(args.get("at_s", 0.0)),
                          duration_s=duration if isinstance(duration, (int, float)) and duration >= 0 else None,
                          robots=robots, spec=args.get("spec"))
        if start and args.get("fault_kind") == "kill":
            for rid in robots:  # a killed robot's body leaves the field once it is dropped
                self.session.leave(rid)
