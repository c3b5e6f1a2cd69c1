"""The simworld process (``python -m simworld``): the only holder of ground truth.

It owns a ``WorldSession`` (world model + tick log) and talks to the robots over zenoh:
``Sense`` to each robot, ``Cmd`` back, ``TickEvent`` to the coordinator, liveliness tokens
``alive/<robot>`` watched to drop dead robots (and re-admit resumed ones).

Lockstep clock: tick ``t`` advances when every live robot's ``Cmd(t)`` has arrived or the tick
deadline passed (missed robots are counted late for that tick; a late command arriving after is
counted and ignored). Real-time clock: tick 0 is a lockstep tick (the mission clock starts once
every robot has decided once: process boot and the first field warm-up are not mission time),
then ticks run at a fixed wall rate (``dt_s``), each robot's latest command applies; a command
older than ``stale_ticks`` decays to a stop (speed halves each stale tick).
simworld never relays one robot's pose to another.
"""

from __future__ import annotations

import argparse
import logging
import math
import threading
import time
from pathlib import Path

from simworld.scenario import load_scenario
from simworld.session import WorldSession
from wire import codec
from wire.bus import Inbox
from wire.codec import RejectCounter
from wire.lifecycle import sigterm_as_keyboard_interrupt, watch_parent
from wire.keys import Keys
from wire.messages import Cmd, Control, Sense, Target, TickEvent

log = logging.getLogger("shoal.simworld")


class SimworldProcess:
    def __init__(self, run_dir: Path, run_id: str, connect: str, method: str, clock: str,
                 deadline_s: float, stale_ticks: int = 5, bus=None):
        self.run_dir = run_dir
        self.scenario = load_scenario(run_dir / "scenario.toml")
        self.clock = clock
        self.deadline_s = deadline_s
        self.stale_ticks = stale_ticks
        self.t0 = t0 = time.monotonic()  # CLOCK_MONOTONIC is system-wide: comparable across processes
        self.session = WorldSession(self.scenario, run_dir, {"method": method, "runtime": "processes",
                                                             "clock": clock},
                                    wall_clock=lambda: time.monotonic() - t0)
        self.keys = Keys(run_id)
        if bus is None:
            from wire.zenoh_bus import ZenohBus

            # simworld's own lease is longer than a robot's: robots are detected by *their* lease
            # (1 s); a starved simworld must not lose its own session and with it every token
            bus = ZenohBus(connect, name="simworld", lease_ms=3000)
        self.bus = bus
        self.cmd_inbox, self.ctl_inbox = Inbox(), Inbox()
        self.guard = RejectCounter("simworld")
        self._alive_lock = threading.Lock()
        self._alive: set[int] = set()
        self._liveliness_events: list[tuple[int, bool]] = []
        self._subs = [bus.subscribe(self.keys.cmd_all(), self.cmd_inbox),
                      bus.subscribe(self.keys.ctl(), self.ctl_inbox),
                      bus.watch_liveliness(self.keys.alive_all(), self._on_alive, history=True)]
        self.token = bus.declare_token(self.keys.alive_simworld())
        log_key = self.keys.log()
        self.session.log.on_frame = lambda body: self.bus.publish(log_key, body)
        self.counts = {"in_range_total": 0, "robot_ticks": 0, "late_commands": 0,
                       "late_cmds_ignored": 0, "tx_bytes": 0, "tx_msgs": 0}
        self._latest_cmd: dict[int, tuple[int, tuple]] = {}  # realtime: robot -> (tick, cmd)
        self.stop_requested = False

    def _on_alive(self, key: str, alive: bool) -> None:  # bus thread: keep it trivial
        try:
            rid = self.keys.robot_of(key)
        except ValueError:
            return  # simworld's own token, or garbage
        with self._alive_lock:
            (self._alive.add if alive else self._alive.discard)(rid)
            self._liveliness_events.append((rid, alive))

    def alive_now(self) -> set[int]:
        with self._alive_lock:
            return set(self._alive)

    # -- control -------------------------------------------------------------------------------
    def _apply_controls(self) -> None:
        for key, payload in self.ctl_inbox.drain():
            msg = self.guard.decode(payload, key, expect=Control)
            if msg is None:
                continue
            if msg.kind == "stop":
                self.stop_requested = True
            elif msg.kind == "partition":
                self.session.set_partition(msg.args.get("rule") or None)
            elif msg.kind == "fault":
                args = dict(msg.args)
                robots = [int(r) for r in str(args.pop("robots", "")).split(",") if r != ""]
                injected = args.pop("injected_monotonic", None)
                extra = {"wall_s": round(injected - self.t0, 4)} if isinstance(injected, float) else {}
                self.session.note("fault" if args.pop("phase", "start") == "start" else "fault_end", **extra,
                                  fault_kind=args.get("fault_kind"), target=args.get("target"),
                                  at_s=float(args.get("at_s", 0.0)),
                                  duration_s=args.get("duration_s") if args.get("duration_s", -1) >= 0 else None,
                                  robots=robots, spec=args.get("spec"))

    def _apply_liveliness(self) -> None:
        with self._alive_lock:
            events, self._liveliness_events = self._liveliness_events, []
        world = self.session.world
        for rid, alive in events:
            if rid not in world.robots:
                continue
            if not alive and world.robots[rid].alive:
                self.session.kill(rid, "liveliness_lost")
            elif alive and not world.robots[rid].alive:
                self.session.revive(rid, "liveliness_back")

    # -- ticks ---------------------------------------------------------------------------------
    def wait_for_robots(self, timeout_s: float) -> bool:
        want = set(self.session.world.robots)
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self._apply_controls()
            if self.stop_requested:
                return False
            if want <= self.alive_now():
                with self._alive_lock:  # the start-up "alive" events are moot; a loss since is not
                    self._liveliness_events = [e for e in self._liveliness_events if not e[1]]
                return True
            time.sleep(0.01)
        return False

    def _send_sense(self) -> dict:
        sensed = self.session.sense_all()
        for rid, s in sensed.items():
            msg = Sense(robot=rid, tick=s.tick, time_s=s.time_s, x_m=s.x_m, y_m=s.y_m,
                        heading_rad=math.atan2(math.sin(s.heading_rad), math.cos(s.heading_rad)),
                        obstacle_cells=tuple(int(v) for v in s.obstacle_cells.reshape(-1)),
                        targets=tuple(Target(id=t[0], x_m=t[1], y_m=t[2], open=t[3]) for t in s.targets),
                        in_range=s.in_range, alive=True)
            payload = codec.encode(msg)
            self.bus.publish(self.keys.sense(rid), payload)
            self.counts["tx_bytes"] += len(payload)
            self.counts["tx_msgs"] += 1
            self.counts["in_range_total"] += len(s.in_range)
            self.counts["robot_ticks"] += 1
        return sensed

    def _collect(self, tick: int, want: set[int], deadline: float) -> dict[int, tuple]:
        got: dict[int, tuple] = {}
        item = None
        while True:
            for key, payload in ([item] if item is not None else []) + self.cmd_inbox.drain():
                msg = self.guard.decode(payload, key, expect=Cmd, tick_window=(0, tick))
                if msg is None:
                    continue
                if msg.tick != tick:
                    self.counts["late_cmds_ignored"] += 1
                    continue
                got[msg.sender] = (msg.heading_rad, msg.speed_mps, msg.epoch, msg.group, msg.is_pilot,
                                   msg.pilot_id, msg.followed_epoch)
            self._apply_liveliness()
            live = set(self.session.world.live_ids)
            want &= live
            if want <= got.keys() or time.monotonic() >= deadline:
                return {r: c for r, c in got.items() if r in live}
            item = self.cmd_inbox.get(timeout_s=min(0.02, max(deadline - time.monotonic(), 0)))

    def run(self) -> str:
        period = self.scenario.dt_s
        self.bus.publish(self.keys.log(), self.session.header_body)  # live viewers: the header first
        next_wall = time.monotonic()
        while self.session.finished is None:
            self._apply_controls()
            self._apply_liveliness()
            if self.stop_requested:
                return self.session.close("interrupted", **self.counts, **self._reject_counts())
            tick = self.session.tick
            sensed = self._send_sense()
            if self.clock == "lockstep" or tick == 0:
                # real time too starts with a lockstep tick: the mission clock runs from the moment
                # every robot made its first decision (boot, first field warm-up), not before
                cmds = self._collect(tick, set(sensed), time.monotonic() + self.deadline_s)
                late = sorted(set(self.session.world.live_ids) - cmds.keys())
                if self.clock == "realtime":
                    self._latest_cmd.update({r: (tick, c) for r, c in cmds.items()})
                    next_wall = time.monotonic()
            else:
                # fixed wall rate; after an overrun, resynchronise instead of bursting to catch up
                next_wall = max(next_wall + period, time.monotonic())
                cmds, late = self._realtime_commands(tick, next_wall)
            self.counts["late_commands"] += len(late)
            self.session.advance(cmds, late)
            w = self.session.world
            ev = TickEvent(tick=w.tick, time_s=w.time_s, live=tuple(w.live_ids), late=len(late),
                           captures=sum(t.foraged_s is not None for t in w.targets))
            self.bus.publish(self.keys.tick(), codec.encode(ev))
        return self.session.close(None, **self.counts, **self._reject_counts())

    def _realtime_commands(self, tick: int, wall_deadline: float) -> tuple[dict, list]:
        while True:
            for key, payload in self.cmd_inbox.drain():
                # never a command for a tick not yet sensed: a far-future one would outrank every
                # genuine command from then on and steer the robot for the rest of the run
                msg = self.guard.decode(payload, key, expect=Cmd, tick_window=(0, tick))
                if msg is None:
                    continue
                old = self._latest_cmd.get(msg.sender)
                if old is None or msg.tick >= old[0]:
                    self._latest_cmd[msg.sender] = (msg.tick, (msg.heading_rad, msg.speed_mps, msg.epoch, msg.group,
                                                               msg.is_pilot, msg.pilot_id, msg.followed_epoch))
            remaining = wall_deadline - time.monotonic()
            if remaining <= 0:
                break
            time.sleep(min(remaining, 0.005))
        cmds, late = {}, []
        for rid in self.session.world.live_ids:
            if rid not in self._latest_cmd:
                late.append(rid)
                continue
            t_cmd, c = self._latest_cmd[rid]
            age = tick - t_cmd
            if age > 0:
                late.append(rid)
            if age > self.stale_ticks:
                c = (c[0], c[1] * 0.5 ** (age - self.stale_ticks), *c[2:])  # stale: decay to a stop
            cmds[rid] = c
        return cmds, late

    def _reject_counts(self) -> dict:
        return {"simworld_rejected": self.guard.rejected,
                "simworld_rejects": dict(self.guard.counts)}

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self.token.undeclare()
        self.bus.close()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m simworld", description="the Shoal world process")
    p.add_argument("--run-dir", type=Path, required=True)
    p.add_argument("--run-id", required=True)
    p.add_argument("--connect", default="tcp/127.0.0.1:7447")
    p.add_argument("--method", choices=["shoal", "fira"], default="shoal")
    p.add_argument("--clock", choices=["lockstep", "realtime"], default="lockstep")
    p.add_argument("--deadline-s", type=float, default=3.0,
                   help="lockstep: wait at most this for commands (longer than a robot's beacon wait)")
    p.add_argument("--start-timeout-s", type=float, default=120.0)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="simworld %(levelname)s %(message)s")
    sigterm_as_keyboard_interrupt()
    watch_parent()
    proc = SimworldProcess(args.run_dir, args.run_id, args.connect, args.method, args.clock, args.deadline_s)
    reason = "error"
    try:
        if not proc.wait_for_robots(args.start_timeout_s):
            reason = proc.session.close("no_robots" if not proc.stop_requested else "interrupted")
        else:
            reason = proc.run()
    except KeyboardInterrupt:
        reason = proc.session.close("interrupted", **proc.counts)
    except BaseException:
        proc.session.close("error", **proc.counts)
        raise
    finally:
        proc.close()
    print(f"simworld ended: {reason}", flush=True)
    return 0
